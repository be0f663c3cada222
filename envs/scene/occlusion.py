"""How hidden the fruit is, by ray casts: camera -> fruit (can it be seen?) and along the arm's
straight joint-space approach (is the paper's straight path blocked?).

occlusion = max(view, path): `view` is the fraction of camera rays to points on the fruit that a
branch blocks, `path` the fraction of intermediate configurations of the straight approach whose arm
segments (link 3, upper arm, forearm, cutter) cross a branch. Buckets: `none` (nothing in the way),
`heavy` (the straight path is blocked, or at least half the view), `partial` (the rest)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from envs.robot import kinematics as K
from envs.robot import params as P
from envs.scene.orchard import GROUP_BRANCH, Fruit

BUCKETS = ("none", "partial", "heavy")
HEAVY_VIEW = 0.5  # view fraction at or above which a scene is heavy even with a clear path
N_PATH = 10  # intermediate configurations of the straight approach that are ray cast
_BRANCHES_ONLY = np.zeros(6, dtype=np.uint8)
_BRANCHES_ONLY[GROUP_BRANCH] = 1
_BASE = np.array([0.0, 0.0, P.BASE_HEIGHT])
# Points carried by links 3..6 in the zero pose: J3 end of link 3, J4, J5, J6 flange; then the TCP.
_LINK_POINTS = np.array(
    [[-P.L11, 0, P.D1], [-P.L1, 0, P.D1], [-(P.L1 + P.L2), 0, P.D1], [-(P.L1 + P.L2 + P.L31), 0, P.D1]]
)
_LINK_OF_POINT = (2, 3, 4, 5)  # joint index whose transform product places each point


@dataclass(frozen=True)
class Occlusion:
    """An episode's occlusion: the fractions of the camera's view and of the approach corridor that branches block."""

    view: float
    path: float

    @property
    def value(self) -> float:
        """The larger of the two fractions (the episode's one number)."""
        return max(self.view, self.path)

    @property
    def bucket(self) -> str:
        """none / partial / heavy (bucket_of)."""
        return bucket_of(self.view, self.path)


def bucket_of(view: float, path: float) -> str:
    """none / partial / heavy from the view and path fractions (module docstring)."""
    if path > 0 or view >= HEAVY_VIEW:
        return "heavy"
    return "partial" if view > 0 else "none"


def arm_polylines(q: np.ndarray) -> np.ndarray:
    """Base-frame polyline (..., 5, 3) of the arm: link 3 start, J4, J5, J6 flange, TCP."""
    E = K.joint_transforms(q)
    pts = []
    g = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4))
    for i in range(6):
        g = g @ E[..., i, :, :]
        if i in _LINK_OF_POINT:
            p = _LINK_POINTS[_LINK_OF_POINT.index(i)]
            pts.append(g[..., :3, :3] @ p + g[..., :3, 3])
    pts.append(K.fk_unchecked(q)[..., :3, 3])
    return np.stack(pts, axis=-2)


def _blocked(model: mujoco.MjModel, data: mujoco.MjData, a: np.ndarray, b: np.ndarray) -> bool:
    """True when a branch lies on the segment a -> b (world)."""
    gid = np.zeros(1, dtype=np.int32)
    dist = mujoco.mj_ray(model, data, a, b - a, _BRANCHES_ONLY, 1, -1, gid)
    return 0 <= dist <= 1.0


def view_targets(camera: np.ndarray, fruit: Fruit) -> list[np.ndarray]:
    """The 9 points the camera's rays to the fruit aim at: its centre, 6 rim points, tip, cut point."""
    centre = fruit.cut_point + fruit.axis * (fruit.length / 2 - fruit.embed)
    view = centre - camera
    view /= np.linalg.norm(view)
    u = K.cross3(view, fruit.axis)
    if np.linalg.norm(u) < 1e-6:
        u = K.cross3(view, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = K.cross3(view, u)
    r = 0.8 * fruit.radius
    rim = [centre + r * (np.cos(t) * u + np.sin(t) * v) for t in np.linspace(0, 2 * np.pi, 6, endpoint=False)]
    return [centre, *rim, fruit.cut_point + fruit.axis * (fruit.length - fruit.embed) * 0.9, fruit.cut_point]


def view_fraction(model: mujoco.MjModel, data: mujoco.MjData, camera: np.ndarray, fruit: Fruit) -> float:
    """Fraction of 9 camera rays (fruit centre, 6 rim points, tip, cut point) that a branch blocks."""
    return float(np.mean([_blocked(model, data, camera, t) for t in view_targets(camera, fruit)]))


def path_fraction(model: mujoco.MjModel, data: mujoco.MjData, q_start: np.ndarray, q_goal: np.ndarray) -> float:
    """Fraction of the straight approach's intermediate configurations whose arm crosses a branch."""
    u = np.linspace(0.0, 1.0, N_PATH + 2)[1:-1, None]
    lines = arm_polylines(q_start + u * (q_goal - q_start)) + _BASE
    hits = 0
    for line in lines:
        hits += any(_blocked(model, data, line[k], line[k + 1]) for k in range(len(line) - 1))
    return hits / N_PATH


def measure(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    camera: np.ndarray,
    fruit: Fruit,
    q_start: np.ndarray,
    q_goal: np.ndarray,
) -> Occlusion:
    """Occlusion of the current scene (mocap positions must be current: call mj_kinematics first)."""
    return Occlusion(view_fraction(model, data, camera, fruit), path_fraction(model, data, q_start, q_goal))
