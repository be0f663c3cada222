"""The scene as the camera sees it, in a MuJoCo copy of its own: collision checks of arm configurations
and straight joint-space lines against the detected branches, with a clearance margin. OMPL-free, so
planner-free policies check paths with the planner's own test (policies.planner uses it too)."""

from __future__ import annotations

from collections.abc import Iterable

import mujoco
import numpy as np

from envs.scene.orchard import SceneHandles, load_scene_model
from policies.base import RobotView

#: Clearance kept from every seen branch [m] (tracking error and camera noise).
MARGIN = 0.012
#: Largest joint step [rad, m] between the configurations checked along a straight segment.
SEGMENT_STEP = 0.01
#: A waypoint counts as reached when every joint is this close [rad, m] and slower than
#: STRICT_CORNER_SPEED [rad/s]: a path's corners passed at rest, so each piece is the line checked.
WAYPOINT_TOL = 0.004
STRICT_CORNER_SPEED = 0.01  # rad/s


class SeenScene:
    """A MuJoCo copy of the seen scene (load() it with a robot view); `checks` counts valid() calls."""

    def __init__(self) -> None:
        self.model = load_scene_model()
        self.data = mujoco.MjData(self.model)
        self.h = SceneHandles(self.model)
        self.checks = 0

    def load(self, view: RobotView) -> None:
        """Put the fruit and the branches the camera sees (view.seen_layout()) into the copy."""
        mujoco.mj_resetData(self.model, self.data)
        self.h.apply(self.data, view.seen_layout())

    def set_margin(self, margin: float) -> None:
        """The clearance [m] every later check keeps (the arm geoms' collision margin)."""
        self.model.geom_margin[self.h.arm_geoms] = margin

    def valid(self, q: np.ndarray) -> bool:
        """q keeps the current margin from every seen branch and touches nothing else (counted)."""
        self.checks += 1
        return not self.h.arm_touches_world(self.data, q, branches_only=False)

    def all_clear(self, qs: Iterable[np.ndarray], margin: float) -> bool:
        """Every configuration of qs keeps `margin` from everything seen (not counted)."""
        self.set_margin(margin)
        try:
            return not any(self.h.arm_touches_world(self.data, q, branches_only=False) for q in qs)
        finally:
            self.set_margin(0.0)

    def keeps_clear(self, q: np.ndarray, margin: float) -> bool:
        """Configuration q keeps `margin` from everything seen (not counted)."""
        return self.all_clear([q], margin)

    def segment_clear(self, a: np.ndarray, b: np.ndarray, margin: float, step: float = SEGMENT_STEP) -> bool:
        """The straight joint-space line a -> b keeps `margin` from everything seen (checked every
        `step` of the largest joint's motion)."""
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        return self.all_clear((a + (b - a) * s for s in np.linspace(0, 1, n + 1)[1:]), margin)
