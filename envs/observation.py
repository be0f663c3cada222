"""The observation a real robot can build: motor feedback, the camera's target and its IK joints,
and clearance from the arm links to the branches the camera sees. Shared by the environment and the
deployment adapter so that both build the same vector."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from envs.robot import kinematics as K
from envs.robot import params as P
from envs.scene.orchard import GROUP_BRANCH, Layout, SceneHandles

#: Arm geoms whose clearance to the nearest seen branch is observed (link 3 to the cutter).
CLEARANCE_GEOMS = ("link3", "upper_arm", "forearm", "motor6", "bucket")
CLEARANCE_MAX = 0.3  # m: clearances are reported up to this distance
#: q, qd, target lead, IK goal error, point error, axis error, roll (sin, cos 4x), camera flags,
#: clearances (distance + direction per link), time left.
OBS_DIM = 6 + 6 + 6 + 6 + 3 + 3 + 2 + 2 + 4 * len(CLEARANCE_GEOMS) + 1


@dataclass
class Target:
    """A cut pose in the base frame: point, approach axis, roll reference, and the IK joints."""

    point: np.ndarray
    approach: np.ndarray
    roll_ref: np.ndarray
    q: np.ndarray


def pose_errors(g: np.ndarray, target: Target) -> tuple[float, float, float]:
    """(position [m], axis [rad], roll [rad, mod 90 deg]) errors of TCP pose g against the target."""
    pos = float(np.linalg.norm(g[:3, 3] - target.point))
    axis = float(np.arccos(np.clip(g[:3, 2] @ target.approach, -1.0, 1.0)))
    psi = np.arctan2(target.roll_ref @ g[:3, 1], target.roll_ref @ g[:3, 0])
    roll = float(abs((psi + np.pi / 4) % (np.pi / 2) - np.pi / 4))
    return pos, axis, roll


def roll_error_signed(g: np.ndarray, roll_ref: np.ndarray) -> float:
    psi = np.arctan2(roll_ref @ g[:3, 1], roll_ref @ g[:3, 0])
    return float((psi + np.pi / 4) % (np.pi / 2) - np.pi / 4)


class Observer:
    """Builds observations against a compiled scene model whose qpos holds the arm's state."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, handles: SceneHandles):
        self.model, self.data, self.handles = model, data, handles
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "depth_camera")
        self.clear_geoms = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in CLEARANCE_GEOMS])

    def visible_branches(self, layout: Layout) -> np.ndarray:
        """Wing geoms of the branches the camera sees (a ray to the branch centre or either end hits it)."""
        m, d = self.model, self.data
        cam = d.cam_xpos[self.cam_id].copy()
        out = []
        geomid = np.zeros(1, dtype=np.int32)
        group = np.zeros(6, dtype=np.uint8)
        group[GROUP_BRANCH] = 1
        for b, br in enumerate(layout.branches):
            wings = set(self.handles.branch_geoms[b])
            for t in (0.15, 0.5, 0.85):
                p = br.start + br.direction * br.length * t
                if mujoco.mj_ray(m, d, cam, p - cam, group, 1, -1, geomid) >= 0 and int(geomid[0]) in wings:
                    out.extend(self.handles.branch_geoms[b])
                    break
        return np.array(out, dtype=int)

    def clearances(self, visible: np.ndarray) -> np.ndarray:
        """Per arm link: distance to the nearest seen branch (capped) and the unit direction to it."""
        m, d = self.model, self.data
        out = np.zeros((len(self.clear_geoms), 4))
        out[:, 0] = CLEARANCE_MAX
        fromto = np.zeros(6)
        for i, ga in enumerate(self.clear_geoms):
            best = CLEARANCE_MAX
            for gb in visible:
                dist = mujoco.mj_geomDistance(m, d, int(ga), int(gb), best, fromto)
                if dist < best:
                    best = dist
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
    ) -> np.ndarray:
        """The observation vector (float32, clipped to +-10); geom poses must be current for q.
        `g` is the TCP pose at q if the caller has it already."""
        g = K.fk_unchecked(q) if g is None else g
        roll = roll_error_signed(g, cam.roll_ref)
        clear = self.clearances(visible) * np.tile([1 / CLEARANCE_MAX, 1, 1, 1], len(self.clear_geoms))
        obs = np.concatenate(
            [
                q,
                qd / P.V_MAX,
                q_cmd - q,
                cam.q - q,
                cam.point - g[:3, 3],
                cam.approach - g[:3, 2],
                [np.sin(4 * roll), np.cos(4 * roll)],
                [cam_valid, min(cam_age, 10) / 10],
                clear,
                [time_left],
            ]
        )
        return np.clip(obs, -10, 10).astype(np.float32)
