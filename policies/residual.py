"""A learned residual on top of the RRT-Connect path follower.

The planner (which the paper's host already ran, Sec. 5.1) gives a base action toward its next
waypoint; the network sees the observation plus that waypoint and the base action, and adds a
bounded correction. Training and deployment both compose actions here, so they cannot drift apart.
"""

from __future__ import annotations

import numpy as np

from envs.observation import OBS_DIM
from policies.base import RobotView
from policies.planner import RRTConnectPolicy

#: observation + (next waypoint - q) + base action
AUG_DIM = OBS_DIM + 12
CORNER_TOL = 0.05  # rad (J2: m)
CORNER_SPEED = 0.3  # rad/s: the base slows into corners without stopping


class ResidualComposer:
    """Owns the planner; augments observations and composes base + residual actions."""

    def __init__(self, scale: float = 0.5, seed: int = 0):
        if not (np.isfinite(scale) and 0 < scale <= 2):
            raise ValueError(f"residual scale {scale!r}, expected a number in (0, 2]")
        self.scale = float(scale)
        # The residual moves the joint target off the path, so corners count as passed nearby: the
        # network, trained with the contact penalty, owns the deviation.
        self.planner = RRTConnectPolicy(seed=seed, corner_tol=CORNER_TOL, corner_speed=CORNER_SPEED)
        self.view: RobotView | None = None
        self.base = np.zeros(6)

    def reset(self, view: RobotView) -> None:
        self.view = view
        self.planner.reset(view)

    def augment(self, obs: np.ndarray) -> np.ndarray:
        """Observation for the network; also fixes this step's base action."""
        self.base = np.asarray(self.planner.act(obs), dtype=float)
        wp = self.planner.waypoint
        wp = self.view.q_cmd if wp is None else wp
        return np.concatenate([obs, np.clip(wp - self.view.q, -10, 10), self.base]).astype(np.float32)

    def compose(self, residual: np.ndarray) -> np.ndarray:
        """The environment action: base plus the scaled residual, within [-1, 1]."""
        return np.clip(self.base + self.scale * np.clip(residual, -1.0, 1.0), -1.0, 1.0)

    def stats(self) -> dict:
        return self.planner.stats()
