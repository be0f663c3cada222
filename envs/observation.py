"""The observation a real robot can build: motor feedback, the camera's target and its IK joints,
and clearance from the arm links to the branches the camera sees. Shared by the environment and the
deployment adapter so that both build the same vector; OBS_LAYOUT says what each element is.
(Target and pose_errors live in envs.target and are re-exported here.)"""

from __future__ import annotations

import mujoco
import numba
import numpy as np

from envs.camera import MAX_AGE
from envs.detections import DETECTION_DIM, DETECTION_LAYOUT, N_NEAREST, LayoutArrays, detection_features
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.scene.orchard import Layout, SceneHandles
from envs.scene.sampler import BASE
from envs.target import PoseErrors, Target, nearest_claw_turn, pose_errors, roll_error_signed
from envs.task import OBS_BOUND

__all__ = [
    "LAYOUTS",
    "OBS_DIM",
    "OBS_DIM_LIVE",
    "OBS_DIM_V1",
    "OBS_LAYOUT",
    "OBS_LAYOUT_LIVE",
    "OBS_LAYOUT_V1",
    "Observer",
    "PoseErrors",
    "Target",
    "obs_layout",
    "obs_slice",
    "pose_errors",
    "roll_error_signed",
]

#: Arm geoms whose clearance to the nearest seen branch is observed (link 3 to the cutter).
CLEARANCE_GEOMS = ("link3", "upper_arm", "forearm", "motor6", "bucket")
CLEARANCE_MAX = 0.3  # m: clearances are reported up to this distance
#: m: ten times MuJoCo's convex-collision tolerance (opt.ccd_tolerance, 1e-6), which bounds
#: mj_geomDistance's error for the cylinders; far below any clearance that matters
_LOWER_BOUND_MARGIN = 1e-5

#: The observation vector, in order: (name, size, meaning, unit, scaling). The class docstring of
#: DragonFruitPickEnv and docs/env.md are generated from it (envs.reference).
OBS_LAYOUT: tuple[tuple[str, int, str, str, str], ...] = (
    ("q", 6, "joint positions J1-J6 (motor feedback)", "rad (J2: m)", "-"),
    ("qd", 6, "joint velocities J1-J6 (motor feedback)", "rad/s (J2: m/s)", "/ V_MAX of the joint"),
    ("target_lead", 6, "joint target minus joint position, q_cmd - q", "rad (J2: m)", "-"),
    ("goal_error", 6, "the camera's IK joint goal minus q", "rad (J2: m)", "-"),
    ("point_error", 3, "the camera's cut point minus the TCP position (x, y, z, base frame)", "m", "-"),
    ("axis_error", 3, "the camera's approach axis minus the tool axis (x, y, z)", "unit vector", "-"),
    (
        "roll",
        2,
        "sin, cos of 4x the signed roll error to the camera's stem direction",
        "-",
        "4x: the claws' 90 deg symmetry",
    ),
    (
        "camera",
        2,
        "camera flags: this step's frame had a detection (1/0), age of the report",
        "-, steps",
        f"age: min(age, {MAX_AGE}) / {MAX_AGE}",
    ),
    *(
        (
            f"clearance_{g}",
            4,
            f"{g}: distance to the nearest seen branch, unit direction to it (x, y, z)",
            "m, -",
            f"distance / {CLEARANCE_MAX} m, capped at 1",
        )
        for g in CLEARANCE_GEOMS
    ),
    ("time_left", 1, "1 - steps / max_steps", "-", "-"),
)
OBS_DIM = sum(size for _, size, *_ in OBS_LAYOUT)


@numba.njit(cache=True, nogil=True)
def _lower_bounds(geom_xpos, geom_xmat, geom_size, links, rbound, boxes, margin):
    """(links, boxes): distance from each link geom's bounding sphere to each box geom, less `margin`
    (the distance solver's tolerance); never above the pair's true distance."""
    out = np.empty((len(links), len(boxes)))
    for a in range(len(links)):
        c = geom_xpos[links[a]]
        for v in range(len(boxes)):
            b = boxes[v]
            p, R, half = geom_xpos[b], geom_xmat[b], geom_size[b]
            acc = 0.0
            for j in range(3):  # the centre in the box's frame, its excess over the half-size
                x = (c[0] - p[0]) * R[j] + (c[1] - p[1]) * R[3 + j] + (c[2] - p[2]) * R[6 + j]
                e = abs(x) - half[j]
                if e > 0.0:
                    acc += e * e
            out[a, v] = np.sqrt(acc) - rbound[a] - margin
    return out


def obs_slice(name: str, layout: tuple = OBS_LAYOUT) -> slice:
    """Indices of the named part of an observation layout (OBS_LAYOUT, or OBS_LAYOUT_V1)."""
    start = 0
    for part, size, *_ in layout:
        if part == name:
            return slice(start, start + size)
        start += size
    raise ValueError(f"no observation part {name!r}, expected one of {[n for n, *_ in layout]}")


#: DragonFruitPick-v1's observation: v0's, then the camera's detections (envs.detections).
#: v1's goal_error: the exact IK of the camera's pose, J6 turned to the claw-equivalent nearest q's.
_GOAL_ERROR_V1 = (
    "goal_error",
    6,
    "the camera's IK joint goal minus q: the exact IK of its pose, J6 turned by a multiple of 90 deg to the "
    "claw-equivalent nearest q's J6 (envs.target.nearest_claw_turn)",
    "rad (J2: m)",
    "-",
)
OBS_LAYOUT_V1 = tuple(_GOAL_ERROR_V1 if row[0] == "goal_error" else row for row in OBS_LAYOUT) + DETECTION_LAYOUT
OBS_DIM_V1 = OBS_DIM + DETECTION_DIM
#: The observation layout of each environment version.
LAYOUTS = {"v0": OBS_LAYOUT, "v1": OBS_LAYOUT_V1}
#: DragonFruitPick-v1 with PickConfig.detection="live": the camera detects every control step (one
#: frame late), the branch features hold each cladode as last seen, and one age per branch slot follows.
OBS_LAYOUT_LIVE = OBS_LAYOUT_V1 + (
    (
        "branch_age",
        N_NEAREST,
        f"detection='live': per branch slot (branch0 to branch{N_NEAREST - 1}, the same cladodes): control steps "
        "since the camera last saw it (its features hold it as last seen); 1 for an empty slot",
        "steps",
        f"min(age, {MAX_AGE}) / {MAX_AGE}",
    ),
)
OBS_DIM_LIVE = OBS_DIM_V1 + N_NEAREST


def obs_layout(version: str, detection: str = "reset") -> tuple:
    """The observation layout of an env version with its camera (PickConfig.detection): v1 with the
    live camera is OBS_LAYOUT_LIVE (the branch ages appended), otherwise LAYOUTS[version]."""
    return OBS_LAYOUT_LIVE if version == "v1" and detection == "live" else LAYOUTS[version]


class Observer:
    """Builds observations against a compiled scene model whose qpos holds the arm's state.
    `version` "v1" appends the camera's detections (the fruit and the nearest cladodes); `live` (v1
    only, PickConfig.detection="live") then the age of each branch slot (OBS_LAYOUT_LIVE)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        handles: SceneHandles,
        version: str = "v0",
        live: bool = False,
    ):
        if version not in LAYOUTS:
            raise ValueError(f"observation version {version!r}, expected one of {sorted(LAYOUTS)}")
        if live and version == "v0":
            raise ValueError("live detection (the branch ages) is DragonFruitPick-v1's observation, not v0's")
        self.version, self.live = version, live
        self.layout = OBS_LAYOUT_LIVE if live else LAYOUTS[version]
        self.dim = sum(size for _, size, *_ in self.layout)
        self.model, self.data, self.handles = model, data, handles
        self.clear_geoms = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in CLEARANCE_GEOMS])
        self._rbound = model.geom_rbound[self.clear_geoms].copy()
        self._fromto = np.zeros(6)
        self._clear_scale = np.tile([1 / CLEARANCE_MAX, 1, 1, 1], len(self.clear_geoms))
        self._buf = np.empty(self.dim)
        self._arrays: LayoutArrays | None = None

    def clearances(self, visible: np.ndarray) -> np.ndarray:
        """Per arm link: distance to the nearest seen branch (capped) and the unit direction to it.

        `visible` are wing geoms (boxes). A pair is measured (mj_geomDistance) only if a lower bound
        of its distance (the link's bounding sphere to the box) is below the nearest found so far:
        the others could not change the result."""
        m, d = self.model, self.data
        out = np.zeros((len(self.clear_geoms), 4))
        out[:, 0] = CLEARANCE_MAX
        if len(visible) == 0:
            return out.ravel()
        lower = _lower_bounds(
            d.geom_xpos, d.geom_xmat, m.geom_size, self.clear_geoms, self._rbound, visible, _LOWER_BOUND_MARGIN
        )
        fromto = self._fromto
        best = [CLEARANCE_MAX] * len(self.clear_geoms)
        for i, j in np.argwhere(lower < CLEARANCE_MAX).tolist():  # in order: link by link, box by box
            if lower[i, j] >= best[i]:
                continue
            dist = mujoco.mj_geomDistance(m, d, int(self.clear_geoms[i]), int(visible[j]), best[i], fromto)
            if dist < best[i]:
                best[i] = dist
                vec = fromto[3:] - fromto[:3]
                n = np.linalg.norm(vec)
                out[i] = (dist, *(vec / n if n > 1e-9 else np.zeros(3)))
        return out.ravel()

    def build(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        q_cmd: np.ndarray,
        cam: Target,
        cam_valid: float,
        cam_age: int,
        visible: np.ndarray,
        time_left: float,
        g: np.ndarray | None = None,
        seen: Layout | None = None,
        ages: np.ndarray | None = None,
    ) -> np.ndarray:
        """The observation vector (self.layout; float32, clipped to +-OBS_BOUND); geom poses must be current
        for q. `g` is the TCP pose at q if the caller has it already; `seen` is the scene as the camera
        reports it (the fruit and the detected cladodes), which v1 needs; `ages` (live only) the
        control steps since each of seen's branches was last seen (envs.detections.SeenBranches)."""
        g = K.fk_unchecked(q) if g is None else g
        roll = roll_error_signed(g, cam.roll_ref)
        o = self._buf  # OBS_LAYOUT, part by part
        o[0:6] = q
        np.divide(qd, P.V_MAX, out=o[6:12])
        np.subtract(q_cmd, q, out=o[12:18])
        goal = cam.q if self.version == "v0" else nearest_claw_turn(cam.q, q, P.JOINT_LOWER[5], P.JOINT_UPPER[5])
        np.subtract(goal, q, out=o[18:24])
        np.subtract(cam.point, g[:3, 3], out=o[24:27])
        np.subtract(cam.approach, g[:3, 2], out=o[27:30])
        o[30:34] = (np.sin(4 * roll), np.cos(4 * roll), cam_valid, min(cam_age, MAX_AGE) / MAX_AGE)
        np.multiply(self.clearances(visible), self._clear_scale, out=o[34:54])
        o[54] = time_left
        if self.version == "v1":
            if seen is None:
                raise ValueError("a v1 observation needs `seen`, the layout the camera reports")
            if self._arrays is None or self._arrays.layout is not seen:
                self._arrays = LayoutArrays(seen)
            tcp = g[:3, 3]
            arm = np.vstack([self.data.geom_xpos[self.clear_geoms] - BASE, tcp])
            slots = detection_features(self._arrays, arm, tcp, o[OBS_DIM:OBS_DIM_V1])
            if self.live:
                if ages is None or len(ages) != len(seen.branches):
                    raise ValueError("a live observation needs `ages`, one per branch of `seen`")
                filled = slots >= 0
                o[OBS_DIM_V1:] = 1.0  # an empty slot
                o[OBS_DIM_V1:][filled] = np.minimum(np.asarray(ages)[slots[filled]], MAX_AGE) / MAX_AGE
        return np.clip(o, -OBS_BOUND, OBS_BOUND).astype(np.float32)
