"""DragonFruitPick-v0: reach the fruit's V-cut pose past randomized occluding branches.

The action moves the joint target by a bounded step each control period; the simulated lower
controller executes it with the trapezoid motion law, so what is trained is what the STM32 runs.
The observation holds only what the real robot knows (motor feedback, the camera's target and the
IK solution for it, clearance from the arm links to the branches the camera sees); privileged
state for a critic is kept apart in `privileged_observation()`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from envs.config import PickConfig
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.observation import OBS_DIM, Observer, Target, pose_errors
from envs.robot.controller import LowerController
from envs.scene.orchard import Layout, SceneHandles, load_scene_model
from envs.scene.sampler import BASE, Scene, SceneSampler

#: Per-joint scale (rad, J2 in m) of the joint-space distance in the progress potential.
JOINT_WEIGHT = np.array([1.0, 2.0, 1.0, 1.0, 1.0, 0.3])


class DragonFruitPickEnv(gym.Env):
    """Gymnasium environment of the paper's arm in an orchard row (see module docstring)."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, config: PickConfig | dict | None = None, render_mode: str | None = None):
        if config is None:
            config = PickConfig()
        elif isinstance(config, dict):
            config = PickConfig.from_dict(config)
        elif not isinstance(config, PickConfig):
            raise ValueError(f"config must be a PickConfig or a dict, got {type(config).__name__}")
        self.config = config.validate()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}, expected one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.model = load_scene_model(self.config.physics_dt)
        self.data = mujoco.MjData(self.model)
        self.handles = SceneHandles(self.model)
        self.sampler = SceneSampler(self.model, self.data, self.handles)
        self.controller = LowerController(self.model, self.data)
        self.n_sub = int(round(self.config.control_dt / self.config.physics_dt))
        self.action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (OBS_DIM,), np.float32)
        self._step_size = np.asarray(self.config.action_step)
        self.observer = Observer(self.model, self.data, self.handles)
        self._geom_branch = np.full(self.model.ngeom, -1)  # branch index of each wing geom
        for b, geoms in enumerate(self.handles.branch_geoms):
            self._geom_branch[geoms] = b
        self._renderer = None
        self._viewer = None
        self._g_q: np.ndarray | None = None
        self.scene: Scene | None = None

    # -- episode ----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """New scene. options: `scene` (a Scene to replay), `bucket` (force none/partial/heavy),
        `detect_all` (every branch counts as detected: an oracle camera, for failure analysis)."""
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        mujoco.mj_resetData(self.model, self.data)  # before the scene: it resets the mocap bodies
        scene = options.get("scene")
        if scene is None:
            scene = self.sampler.sample(rng, mix=self.config.mix_weights, bucket=options.get("bucket"))
        else:
            self.handles.apply(self.data, scene.layout)
        self.scene = scene
        self.controller.reset(scene.q_start)
        self.true_target = self._true_target(scene)
        self._vision_reset(rng)
        detect_all = options.get("detect_all", False)
        if not isinstance(detect_all, bool):
            raise ValueError(f"reset option 'detect_all' = {detect_all!r}, expected True or False")
        if detect_all:
            self._visible = self.handles.branch_geoms[: len(scene.layout.branches)].ravel().copy()
        else:
            self._visible = self.observer.visible_branches(self.scene.layout)
        self._seen_branch = np.zeros(len(self.handles.branch_mocap), bool)
        self._seen_branch[self._geom_branch[np.asarray(self._visible, int)]] = True
        self.contact_unseen = False
        self.q_cmd = scene.q_start.copy()
        self.steps = 0
        self.energy = 0.0
        self.peak_torque = np.zeros(6)
        self.contact_steps = 0
        self._contact = self._hard = False
        self._potential = self._phi()
        obs = self._obs()
        return obs, self._info(False, {})

    def step(self, action):
        a = np.asarray(action, dtype=float)
        if a.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            j = int(np.flatnonzero(~np.isfinite(a))[0])
            raise ValueError(f"action[{j}] ({P.JOINT_NAMES[j]}) is {a[j]}, expected a finite number in [-1, 1]")
        a = np.clip(a, -1.0, 1.0)  # out-of-range actions are clipped, not rejected
        self.q_cmd = np.clip(self.q_cmd + a * self._step_size, P.JOINT_LOWER, P.JOINT_UPPER)
        self.controller.command(self.q_cmd)
        self._contact, self._hard = False, False
        stats = self.controller.advance(self.config.control_dt, on_contact=self._check_contacts)
        self.steps += 1
        step_energy = float(stats.energy.sum())
        self.energy += step_energy
        np.maximum(self.peak_torque, stats.peak_torque, out=self.peak_torque)
        self.contact_steps += int(self._contact)
        self._vision_step(self.np_random)

        g = self._tcp()
        pos, axis, roll = pose_errors(g, self.true_target)
        cfg = self.config
        success = (
            pos <= cfg.position_tolerance and axis <= cfg.axis_tolerance and roll <= cfg.roll_tolerance and not self._contact
        )
        phi = self._phi()
        w = cfg.reward
        terms = {
            "progress": w.progress * (phi - self._potential),
            "collision": w.collision if self._contact else 0.0,
            "hard_collision": w.hard_collision if self._hard else 0.0,
            "energy": w.energy * step_energy,
            "success": w.success if success else 0.0,
            "time": w.time,
        }
        self._potential = phi
        reward = float(sum(terms.values()))
        terminated = bool(success or self._hard)
        truncated = bool(not terminated and self.steps >= cfg.max_steps)
        obs = self._obs()
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, self._info(success, terms)

    def set_mix(self, mix: dict[str, float] | str) -> None:
        """Change the occlusion mix of future resets (a curriculum uses it); validated."""
        self.config = dataclasses.replace(self.config, mix=mix).validate()

    # -- what the robot knows (the view a policy gets; the deployment adapter offers the same) ----
    @property
    def camera_target(self) -> Target:
        """The camera pipeline's latest report of the cut pose (held through dropouts)."""
        return self._cam

    @property
    def step_size(self) -> np.ndarray:
        """Largest joint-target change per control step (action 1.0)."""
        return self._step_size

    @property
    def q(self) -> np.ndarray:
        return self.controller.q

    @property
    def qd(self) -> np.ndarray:
        return self.controller.qd

    def seen_layout(self) -> Layout:
        """The scene as the camera sees it: the fruit and the branches it detected."""
        lay = self.scene.layout
        return Layout(lay.fruit, lay.row_x, tuple(b for i, b in enumerate(lay.branches) if self._seen_branch[i]))

    # -- pieces -----------------------------------------------------------------------------------
    def _true_target(self, scene: Scene) -> Target:
        return Target(scene.cut_point, scene.approach, scene.roll_ref, scene.q_goal.copy())

    def _tcp(self) -> np.ndarray:
        """TCP pose at the current joints, computed once per control step."""
        q = self.controller.q
        if self._g_q is None or not np.array_equal(q, self._g_q):
            self._g_q, self._g = q, K.fk_unchecked(q)
        return self._g

    def _phi(self) -> float:
        """Progress potential: minus a weighted distance to the true cut pose (Cartesian and joint)."""
        g = self._tcp()
        pos, axis, roll = pose_errors(g, self.true_target)
        joint = np.linalg.norm((self.controller.q - self.true_target.q) * JOINT_WEIGHT)
        return -(2.0 * pos + 0.3 * axis + 0.3 * roll + 0.5 * joint)

    def _check_contacts(self) -> bool:
        d = self.data
        if d.ncon == 0:
            return False
        arm = self.handles.is_arm_geom
        pairs = np.flatnonzero(arm[d.contact.geom1] != arm[d.contact.geom2])  # arm vs world
        if len(pairs) == 0:
            return False
        force = np.zeros(6)
        for i in pairs:
            c = d.contact[int(i)]
            b = self._geom_branch[c.geom2 if arm[c.geom1] else c.geom1]
            if b >= 0 and not self._seen_branch[b]:
                self.contact_unseen = True
            mujoco.mj_contactForce(self.model, d, int(i), force)
            if force[0] > self.config.hard_contact_force:
                self._hard = True
        self._contact = True
        return True

    # -- vision -----------------------------------------------------------------------------------
    def _vision_reset(self, rng: np.random.Generator) -> None:
        v = self.config.vision
        self._bias = np.concatenate([rng.normal(0, v.position_noise, 3), rng.normal(0, v.axis_noise, 2), rng.normal(0, v.roll_noise, 1)])
        self.stem_hidden = bool(rng.random() < v.stem_hidden)
        if self.stem_hidden:  # the camera guesses the stem direction
            self._bias[5] += rng.uniform(-np.pi / 4, np.pi / 4)
        self._jac_pinv = np.linalg.pinv(K.tcp_jacobian(self.true_target.q, limits=False))
        self._frame = K.tool_rotation(self.true_target.approach, 0.0)
        self._cam = self._measure(rng, jitter=True)
        self._cam_valid = 1.0
        self._cam_age = 0

    def _measure(self, rng: np.random.Generator, jitter: bool) -> Target:
        """What the camera pipeline reports: the true target plus bias (and jitter), with the IK
        joints for it to first order (J^-1 of the pose error, exact for the noise levels used)."""
        v = self.config.vision
        err = self._bias.copy()
        if jitter and v.jitter > 0:
            err += rng.normal(0, 1, 6) * np.array([v.position_noise] * 3 + [v.axis_noise] * 2 + [v.roll_noise]) * v.jitter
        t = self.true_target
        R = self._frame
        # axis error as small rotations about the tool x and y axes, roll about the tool axis
        rotvec = R[:, 0] * err[3] + R[:, 1] * err[4] + t.approach * err[5]
        Rerr = _rodrigues(rotvec)
        approach = Rerr @ t.approach
        roll_ref = Rerr @ t.roll_ref
        point = t.point + err[:3]
        dq = self._jac_pinv @ np.concatenate([err[:3], rotvec])
        q = np.clip(t.q + dq, P.JOINT_LOWER, P.JOINT_UPPER)
        return Target(point, approach, roll_ref, q)

    def _vision_step(self, rng: np.random.Generator) -> None:
        v = self.config.vision
        p_drop = min(0.95, v.dropout * (1.0 + 2.0 * self.scene.occlusion.view))
        if rng.random() < p_drop:
            self._cam_valid = 0.0
            self._cam_age += 1
        else:
            self._cam = self._measure(rng, jitter=True)
            self._cam_valid = 1.0
            self._cam_age = 0

    def _obs(self) -> np.ndarray:
        c = self.controller
        mujoco.mj_kinematics(self.model, self.data)  # geom poses at the current q (mj_step leaves them one step old)
        return self.observer.build(
            c.q, c.qd, self.q_cmd, self._cam, self._cam_valid, self._cam_age, self._visible, 1.0 - self.steps / self.config.max_steps, g=self._tcp()
        )

    def privileged_observation(self) -> np.ndarray:
        """State a real robot cannot know, for an asymmetric critic: true target and all branches."""
        t = self.true_target
        br = np.zeros((len(self.handles.branch_mocap), 7))
        for i, b in enumerate(self.scene.layout.branches):
            br[i] = (*(b.start - BASE), *b.direction, b.length)
        return np.concatenate([t.point, t.approach, t.roll_ref, t.q, br.ravel()]).astype(np.float32)

    def _info(self, success: bool, terms: dict) -> dict[str, Any]:
        g = self._tcp()
        pos, axis, roll = pose_errors(g, self.true_target)
        occ = self.scene.occlusion
        return {
            "is_success": bool(success),
            "occlusion": float(occ.value),
            "occlusion_view": float(occ.view),
            "occlusion_path": float(occ.path),
            "occlusion_bucket": occ.bucket,
            "collision": bool(self._contact),
            "hard_collision": bool(self._hard),
            "position_error": pos,
            "axis_error": axis,
            "roll_error": roll,
            "energy": float(self.energy),
            "peak_torque": self.peak_torque.copy(),
            "contact_steps": int(self.contact_steps),
            "contact_unseen": bool(self.contact_unseen),  # touched a branch the camera did not detect
            "camera_valid": bool(self._cam_valid),
            "stem_hidden": self.stem_hidden,
            "reward_terms": dict(terms),
            "time": self.steps * self.config.control_dt,
        }

    # -- rendering --------------------------------------------------------------------------------
    def render(self):
        if self.render_mode == "rgb_array":
            if self._renderer is None:
                self._renderer = mujoco.Renderer(self.model, 480, 640)
                self._cam_view = mujoco.MjvCamera()
                self._vis = mujoco.MjvOption()
                self._vis.geomgroup[:] = 1  # the fruit's group (3) is hidden by default
            fruit = self.scene.layout.fruit.cut_point
            self._cam_view.lookat[:] = (0.5 * (fruit[0] - 0.3), 0.5 * fruit[1], 0.5 * (fruit[2] + 1.2))
            self._cam_view.distance, self._cam_view.azimuth, self._cam_view.elevation = 2.3, 230, -12
            self._renderer.update_scene(self.data, self._cam_view, self._vis)
            return self._renderer.render()
        if self.render_mode == "human":
            if self._viewer is None:
                from mujoco import viewer  # needs a display; imported only for human mode

                self._viewer = viewer.launch_passive(self.model, self.data)
            self._viewer.sync()
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None


def _rodrigues(w: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(w)
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx
