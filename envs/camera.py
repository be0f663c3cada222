"""The depth camera's model: which branches it detects (ray casts from the camera), and its report
of the cut pose: a per-episode bias, per-step jitter, dropouts that grow with the occlusion of the
view (the last report is held), and a guessed stem direction when the stem is hidden.
docs/env.md (Camera) has the numbers; envs.config.VisionConfig holds them."""

from __future__ import annotations

import mujoco
import numpy as np

from envs.config import VisionConfig
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.scene.orchard import GROUP_BRANCH, Layout, SceneHandles
from envs.target import Target

#: Points along each branch (fractions of its length) that the camera casts a ray to.
RAY_POINTS = (0.15, 0.5, 0.85)
#: Oldest report age the observation distinguishes (control steps).
MAX_AGE = 10


class Camera:
    """The camera pipeline of one compiled scene: detections at reset, the target report each step."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, handles: SceneHandles, config: VisionConfig):
        self.model, self.data, self.handles, self.config = model, data, handles, config
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "depth_camera")
        self.report: Target | None = None  # the latest report (held through dropouts)
        self.valid = 0.0  # 1.0 if this step's frame had a detection
        self.age = 0  # control steps since the last detection
        self.stem_hidden = False
        self._truth: Target | None = None
        self._bias = np.zeros(6)
        self._jac_pinv = np.zeros((6, 6))
        self._frame = np.eye(3)
        #: the per-step jitter's standard deviations (point, axis twice, roll), before the jitter factor
        self._std = np.array([config.position_noise] * 3 + [config.axis_noise] * 2 + [config.roll_noise])

    def detect(self, layout: Layout) -> np.ndarray:
        """Wing geoms of the branches the camera sees (a ray to the branch centre or either end hits it)."""
        m, d = self.model, self.data
        cam = d.cam_xpos[self.cam_id].copy()
        out = []
        geomid = np.zeros(1, dtype=np.int32)
        group = np.zeros(6, dtype=np.uint8)
        group[GROUP_BRANCH] = 1
        for b, br in enumerate(layout.branches):
            wings = set(self.handles.branch_geoms[b])
            for t in RAY_POINTS:
                p = br.start + br.direction * br.length * t
                if mujoco.mj_ray(m, d, cam, p - cam, group, 1, -1, geomid) >= 0 and int(geomid[0]) in wings:
                    out.extend(self.handles.branch_geoms[b])
                    break
        return np.array(out, dtype=int)

    def reset(self, rng: np.random.Generator, truth: Target) -> None:
        """New episode: draw the bias (and whether the stem is hidden), then the first report."""
        v = self.config
        self._truth = truth
        self._bias = np.concatenate(
            [rng.normal(0, v.position_noise, 3), rng.normal(0, v.axis_noise, 2), rng.normal(0, v.roll_noise, 1)]
        )
        self.stem_hidden = bool(rng.random() < v.stem_hidden)
        if self.stem_hidden:  # the camera guesses the stem direction
            self._bias[5] += rng.uniform(-np.pi / 4, np.pi / 4)
        self._jac_pinv = np.linalg.pinv(K.tcp_jacobian(truth.q, limits=False))
        self._frame = K.tool_rotation(truth.approach, 0.0)
        self.report = self._measure(rng)
        self.valid = 1.0
        self.age = 0

    def step(self, rng: np.random.Generator, view_occlusion: float) -> None:
        """One control period: a new report, or a dropout (likelier the more the view is occluded)."""
        v = self.config
        p_drop = min(v.dropout_max, v.dropout * (1.0 + v.dropout_occlusion_gain * view_occlusion))
        if rng.random() < p_drop:
            self.valid = 0.0
            self.age += 1
        else:
            self.report = self._measure(rng)
            self.valid = 1.0
            self.age = 0

    def _measure(self, rng: np.random.Generator) -> Target:
        """What the camera pipeline reports: the true target plus bias and jitter, with the IK
        joints for it to first order (J^-1 of the pose error, exact for the noise levels used)."""
        v = self.config
        err = self._bias.copy()
        if v.jitter > 0:
            err += rng.normal(0, 1, 6) * self._std * v.jitter
        t = self._truth
        R = self._frame
        # axis error as small rotations about the tool x and y axes, roll about the tool axis
        rotvec = R[:, 0] * err[3] + R[:, 1] * err[4] + t.approach * err[5]
        Rerr = rodrigues(rotvec)
        approach = Rerr @ t.approach
        roll_ref = Rerr @ t.roll_ref
        point = t.point + err[:3]
        dq = self._jac_pinv @ np.concatenate([err[:3], rotvec])
        q = np.minimum(np.maximum(t.q + dq, P.JOINT_LOWER), P.JOINT_UPPER)  # np.clip, cheaper to call
        return Target(point, approach, roll_ref, q)


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of rotation vector w (rad)."""
    th = np.linalg.norm(w)
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx
