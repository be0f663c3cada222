"""The depth camera's model: which branches it detects (ray casts from the camera), and its report
of the cut pose: a per-episode bias, per-step jitter, dropouts that grow with the occlusion of the
view (the last report is held), and a guessed stem direction when the stem is hidden.
docs/env.md (Camera) has the numbers; envs.config.VisionConfig holds them.

With PickConfig.detection="live" the camera also captures a Frame every control step (capture()):
the branches it sees from its mount in the current geometry, the arm occluding as well as the
branches, and how much of the fruit the two hide (which drives that step's dropout)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from envs.config import VisionConfig
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.robot.model import joint_ids
from envs.scene.occlusion import view_targets
from envs.scene.orchard import GROUP_ARM, GROUP_BRANCH, Fruit, Layout, SceneHandles
from envs.scene.sampler import BASE
from envs.target import Target

#: Points along each branch (fractions of its length) that the camera casts a ray to.
RAY_POINTS = (0.15, 0.5, 0.85)
#: Oldest report age the observation distinguishes (control steps).
MAX_AGE = 10
#: v1's exact IK: the damping of the per-step first-order step (m^2, rad^2), and the smallest singular
#: value of the TCP Jacobian below which every report is solved exactly instead.
_IK_DAMPING = 1e-6
_NEAR_SINGULAR = 0.05
#: Geom groups that block the camera's rays: at reset the branches only (v0's detection), live
#: the arm as well
_BRANCH_GROUPS = np.zeros(6, dtype=np.uint8)
_BRANCH_GROUPS[GROUP_BRANCH] = 1
_LIVE_GROUPS = _BRANCH_GROUPS.copy()
_LIVE_GROUPS[GROUP_ARM] = 1
_RAY_T = np.array(RAY_POINTS)[:, None]


@dataclass(frozen=True, eq=False)
class Frame:
    """One live camera frame (Camera.capture): the layout it was captured from (the geometry at the
    time), which of its branches the camera saw, and the fraction of its fruit view blocked."""

    layout: Layout
    seen: np.ndarray  # bool, one per branch of `layout`
    view: float  # fraction of the fruit's view rays that the arm or a branch blocks (view_fraction's rays)


class Camera:
    """The camera pipeline of one compiled scene: detections at reset, the target report each step."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        handles: SceneHandles,
        config: VisionConfig,
        exact_ik: bool = False,
    ):
        self.model, self.data, self.handles, self.config = model, data, handles, config
        #: v1: the report's joints are the exact IK of the episode's biased pose (Gauss-Newton on
        #: MuJoCo's kinematics, once per episode), to first order only in the per-step jitter; v0: to
        #: first order in the whole error around the true pose's IK, which lands up to tens of mm off
        #: the reported point for larger biases
        self.exact_ik = exact_ik
        self.ik_fallbacks = 0  # v1 episodes whose biased pose has no exact IK within the joint ranges
        self._ik = ExactIK(model) if exact_ik else None
        self._q0, self._err0 = np.zeros(6), np.zeros(6)  # the joints of the pose with error _err0
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "depth_camera")
        self._geom_branch = np.full(model.ngeom, -1)  # pool branch of each wing geom, -1 elsewhere
        for b, geoms in enumerate(handles.branch_geoms):
            self._geom_branch[geoms] = b
        #: the last rays cast: (layout or fruit, camera position, rays), reused while both are the same
        self._branch_rays: tuple = (None, None, [])
        self._view_rays: tuple = (None, None, np.zeros((0, 3)))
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
        seen = self.sees(layout, arm=False)
        return np.array(self.handles.branch_geoms[: len(seen)][seen].ravel(), dtype=int)

    def sees(self, layout: Layout, arm: bool = True) -> np.ndarray:
        """Per branch of `layout`: the camera sees it (a ray to one of its RAY_POINTS hits that branch
        first); `arm`: the arm's geoms block the rays too (the live camera), else only branches do."""
        m, d = self.model, self.data
        cam, rays = self._rays(layout)
        seen = np.zeros(len(layout.branches), bool)
        geomid = np.zeros(1, dtype=np.int32)
        group = _LIVE_GROUPS if arm else _BRANCH_GROUPS
        for b, vecs in enumerate(rays):
            for vec in vecs:
                if mujoco.mj_ray(m, d, cam, vec, group, 1, -1, geomid) >= 0 and self._geom_branch[geomid[0]] == b:
                    seen[b] = True
                    break
        return seen

    def view_occlusion(self, fruit: Fruit, arm: bool = True) -> float:
        """envs.scene.occlusion.view_fraction of `fruit` from the camera (the same 9 rays): the fraction
        that a branch or, with `arm`, an arm geom blocks."""
        m, d = self.model, self.data
        cam = d.cam_xpos[self.cam_id].copy()
        if self._view_rays[0] is not fruit or not np.array_equal(self._view_rays[1], cam):
            self._view_rays = (fruit, cam, np.array(view_targets(cam, fruit)) - cam)
        group = _LIVE_GROUPS if arm else _BRANCH_GROUPS
        geomid = np.zeros(1, dtype=np.int32)
        blocked = 0
        rays = self._view_rays[2]
        for vec in rays:
            dist = mujoco.mj_ray(m, d, cam, vec, group, 1, -1, geomid)
            blocked += 0 <= dist <= 1.0
        return blocked / len(rays)

    def _rays(self, layout: Layout) -> tuple[np.ndarray, list[np.ndarray]]:
        """The camera position and, per branch of `layout`, the rays (3, 3) to its RAY_POINTS; kept
        while the layout object is the same (a rigid scene's, every step)."""
        cam = self.data.cam_xpos[self.cam_id].copy()
        if self._branch_rays[0] is not layout or not np.array_equal(self._branch_rays[1], cam):
            rays = [br.start + (br.direction * br.length) * _RAY_T - cam for br in layout.branches]
            self._branch_rays = (layout, cam, rays)
        return cam, self._branch_rays[2]

    def capture(self, layout: Layout, all_seen: bool = False) -> Frame:
        """The live camera's frame of `layout`, the geometry as it is now (kinematics must be current:
        SceneHandles.current_layout gives it): the branches seen with the arm occluding (every one with
        `all_seen`, the oracle camera) and the fruit view's occlusion by the arm and the branches."""
        seen = np.ones(len(layout.branches), bool) if all_seen else self.sees(layout)
        return Frame(layout, seen, self.view_occlusion(layout.fruit))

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
        self._q0, self._err0 = truth.q, np.zeros(6)
        self.ik_fallbacks += not self._aim(truth, truth.q)
        self.report = self._measure(rng)
        self.valid = 1.0
        self.age = 0

    def follow(self, truth: Target) -> None:
        """The fruit moved (a swaying cladode carries it): later reports are of `truth`, with the
        episode's bias and the same jitter; the biased pose's exact IK from the last one's joints."""
        self._aim(truth, self._q0)

    def _aim(self, truth: Target, q_from: np.ndarray) -> bool:
        """Report `truth` from now on: its frame, and the joints of its biased pose (v1: exact IK from
        q_from) with the Jacobian inverse the jitter is mapped by. False: no exact IK (v1)."""
        self._truth = truth
        self._frame = K.tool_rotation(truth.approach, 0.0)
        self._refine = False
        if self._ik is None:
            self._q0 = truth.q
            self._jac_pinv = np.linalg.pinv(K.tcp_jacobian(truth.q, limits=False))
            return True
        point, approach, roll_ref, _ = self._pose(self._bias)
        q, exact = self._ik.solve(q_from, point, approach, roll_ref)
        self._q0, self._err0 = q, self._bias.copy()
        J = K.tcp_jacobian(q, limits=False)
        # damped least squares: a bounded step where J is nearly singular; there (or without an
        # exact IK) each report is solved exactly too, as first order is not good enough
        self._jac_pinv = J.T @ np.linalg.inv(J @ J.T + _IK_DAMPING * np.eye(6))
        self._refine = not exact or np.linalg.svd(J, compute_uv=False).min() < _NEAR_SINGULAR
        return exact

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
        point, approach, roll_ref, rotvec = self._pose(err)
        if self._ik is None:
            dq = self._jac_pinv @ np.concatenate([err[:3], rotvec])
        else:  # the jitter beyond the biased pose whose exact IK is _q0
            d = err - self._err0
            dq = self._jac_pinv @ np.concatenate([d[:3], self._rotvec(d)])
        q = np.minimum(np.maximum(self._q0 + dq, P.JOINT_LOWER), P.JOINT_UPPER)  # np.clip, cheaper to call
        if self._refine:  # from the episode's joints, which the nearest answer is never worse than
            q = self._ik.solve(self._q0, point, approach, roll_ref)[0]
        return Target(point, approach, roll_ref, q)

    def _rotvec(self, err: np.ndarray) -> np.ndarray:
        """The axis error as small rotations about the tool x and y axes, roll about the tool axis."""
        R = self._frame
        return R[:, 0] * err[3] + R[:, 1] * err[4] + self._truth.approach * err[5]

    def _pose(self, err: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(point, approach, roll reference, rotation vector) of the true cut pose with this error."""
        t = self._truth
        rotvec = self._rotvec(err)
        Rerr = rodrigues(rotvec)
        return t.point + err[:3], Rerr @ t.approach, Rerr @ t.roll_ref, rotvec


class ExactIK:
    """Gauss-Newton on MuJoCo's kinematics of the arm (its own MjData): the joints that put the TCP
    exactly on a cut pose, from an estimate nearby; the claws' roll to the claw-equivalent of the
    reference nearest the estimate's, so J6 stays within 45 deg of it."""

    ITERS = 12
    TOL = 1e-9  # m and rad
    DAMPING = 1e-6  # (m or rad)^2: negligible but where the Jacobian is nearly singular

    def __init__(self, model: mujoco.MjModel):
        self.model, self.data = model, mujoco.MjData(model)
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        self.qadr, self.dadr = joint_ids(model)
        self._jacp, self._jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))

    def _pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        d.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, d)
        return d.site_xpos[self.site] - BASE, d.site_xmat[self.site].reshape(3, 3)

    def solve_target(self, target: Target) -> tuple[np.ndarray, bool]:
        """solve() for a camera report, from its own joint estimate: (joints, exact)."""
        return self.solve(np.asarray(target.q, float), target.point, target.approach, target.roll_ref)

    def solve(
        self, q: np.ndarray, point: np.ndarray, approach: np.ndarray, roll_ref: np.ndarray
    ) -> tuple[np.ndarray, bool]:
        """(joints, exact) for the cut pose (point, approach, roll_ref) in the base frame, from estimate
        q: the exact IK within the joint ranges (exact True), or, where none converges (a pose past
        the workspace or the joint ranges), the reachable joints nearest it in pose error."""
        p, R = self._pose(q)
        psi = np.arctan2(roll_ref @ R[:, 1], roll_ref @ R[:, 0])
        turn = -np.round(psi / (np.pi / 2)) * (np.pi / 2)  # the claw-equivalent reference nearest R's x
        x = np.cos(turn) * roll_ref + np.sin(turn) * K.cross3(approach, roll_ref)
        x = x - approach * (x @ approach)
        x /= np.linalg.norm(x)
        target = np.column_stack([x, K.cross3(approach, x), approach])
        m, d = self.model, self.data
        best, best_err = q, np.inf
        for k in range(self.ITERS + 1):
            e = np.concatenate([point - p, K.rotation_error(target, R)])
            err = np.abs(e).max()
            inside = bool(np.all(q >= P.JOINT_LOWER) and np.all(q <= P.JOINT_UPPER))
            if err < self.TOL and inside:
                return q, True
            if inside and err < best_err:
                best, best_err = q, err
            if k == self.ITERS:
                break
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site)
            J = np.vstack([self._jacp[:, self.dadr], self._jacr[:, self.dadr]])
            # damped least squares (Levenberg-Marquardt): Newton's step away from singular poses
            q = q + np.linalg.solve(J.T @ J + self.DAMPING * np.eye(P.N_JOINTS), J.T @ e)
            p, R = self._pose(q)
        return np.minimum(np.maximum(best, P.JOINT_LOWER), P.JOINT_UPPER), False


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of rotation vector w (rad)."""
    th = np.linalg.norm(w)
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx
