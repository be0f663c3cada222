"""DragonFruitPick-v0: reach the fruit's V-cut pose past randomized occluding branches.

The action moves the joint target by a bounded step each control period; the simulated lower
controller executes it with the trapezoid motion law, so what is trained is what the STM32 runs.
The observation holds only what the real robot knows (motor feedback, the camera's target and the
IK solution for it, clearance from the arm links to the branches the camera sees); privileged
state for a critic is kept apart in `privileged_observation()`. The task's rules (target update,
success test, contacts, the episode's world) are envs.task's; docs/env.md lists the interface.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from envs.config import PickConfig
from envs.observation import OBS_DIM, Observer, Target, pose_errors
from envs.robot import kinematics as K
from envs.scene.orchard import Layout
from envs.scene.sampler import BASE, Scene
from envs.task import OBS_BOUND, Episode, World, is_success, joint_target

#: Per-joint scale (rad, J2 in m) of the joint-space distance in the progress potential.
JOINT_WEIGHT = np.array([1.0, 2.0, 1.0, 1.0, 1.0, 0.3])

#: The reward is the plain sum of these terms (each is in info["reward_terms"]): (name, weight
#: field of RewardConfig, when it is paid).
REWARD_TERMS = (
    ("progress", "progress", "every step: the weight times the change of the progress potential (potential_* weights)"),
    ("collision", "collision", "each step with any arm contact"),
    ("hard_collision", "hard_collision", "the step with a hard contact (it ends the episode)"),
    ("energy", "energy", "every step: the weight times the motor work of the step [J], sum of abs(tau * qdot) dt"),
    ("success", "success", "the step that reaches the cut pose"),
    ("time", "time", "every step"),
)

#: Keys of the info dict of reset() and step(): (key, type, meaning).
INFO_KEYS = (
    ("is_success", "bool", "this step reached the cut pose (the success test, envs.task.is_success)"),
    ("occlusion", "float", "occlusion level of the scene in [0, 1]"),
    ("occlusion_view", "float", "its part from the camera's view of the fruit"),
    ("occlusion_path", "float", "its part from branches on the approach corridor"),
    ("occlusion_bucket", "str", "none, partial or heavy"),
    ("collision", "bool", "any arm contact during this step"),
    ("hard_collision", "bool", "a contact harder than hard_contact_force during this step"),
    ("position_error", "float", "m, TCP to the true cut point"),
    ("axis_error", "float", "rad, tool axis to the fruit axis"),
    ("roll_error", "float", "rad, claw roll to the stem, modulo 90 deg"),
    ("energy", "float", "J, motor work since reset"),
    ("peak_torque", "ndarray (6,)", "N m, largest abs torque per joint since reset"),
    ("contact_steps", "int", "steps with any arm contact since reset"),
    ("contact_unseen", "bool", "the arm touched a branch the camera did not detect, since reset"),
    ("camera_valid", "bool", "this step's camera frame had a detection"),
    ("stem_hidden", "bool", "the stem is hidden this episode (the camera guesses its direction)"),
    ("reward_terms", "dict", "this step's reward terms (REWARD_TERMS); empty after reset"),
    ("time", "float", "s since reset"),
)


class _EpisodeState:
    """A read-only attribute of the episode that is a RuntimeError before the first reset()."""

    def __init__(self, attr: str, doc: str):
        self.attr, self.__doc__ = attr, doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, env: Any, owner: type | None = None) -> Any:
        if env is None:
            return self
        env._ep(self.name)
        return getattr(env, self.attr)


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
        self.world = world = World(self.config)
        self.model, self.data, self.handles = world.model, world.data, world.handles
        self.sampler, self.controller, self.camera, self.contacts = world.sampler, world.controller, world.camera, world.contacts
        self.n_sub = int(round(self.config.control_dt / self.config.physics_dt))
        self.action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (OBS_DIM,), np.float32)
        self._step_size = np.asarray(self.config.action_step)
        self.observer = Observer(self.model, self.data, self.handles)
        self._renderer = None
        self._viewer = None
        self._cam_view: mujoco.MjvCamera | None = None
        self._vis: mujoco.MjvOption | None = None
        # episode state: set by reset(); the public views of it raise until then
        self._episode: Episode | None = None
        self._q_cmd = np.zeros(6)
        self._steps = 0
        self._energy = 0.0
        self._peak_torque = np.zeros(6)
        self._contact_steps = 0
        self._contact_unseen = False
        self._contact = self._hard = False  # during the current step
        self._potential = 0.0
        self._g_q: np.ndarray | None = None  # joints of the cached TCP pose
        self._g = np.eye(4)

    # -- episode ----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """New scene (envs.task.World.reset). options: `scene` (a Scene to replay), `bucket` (force
        none/partial/heavy), `detect_all` (every branch counts as detected: an oracle camera)."""
        super().reset(seed=seed)
        self._episode = self.world.reset(self.np_random, options)
        self._q_cmd = self._episode.scene.q_start.copy()
        self._steps = 0
        self._energy = 0.0
        self._peak_torque = np.zeros(6)
        self._contact_steps = 0
        self._contact_unseen = False
        self._contact = self._hard = False
        self._potential = self._phi()
        obs = self._obs()
        return obs, self._info(False, {})

    def step(self, action):
        """One control period: move the joint target (envs.task.joint_target), run the controller."""
        if self._episode is None:
            raise RuntimeError("DragonFruitPickEnv: call reset() before step()")
        self._q_cmd = joint_target(self._q_cmd, action, self._step_size)
        self.controller.command(self._q_cmd)
        self._contact, self._hard = False, False
        stats = self.controller.advance(self.config.control_dt, on_contact=self._check_contacts)
        self._steps += 1
        step_energy = float(stats.energy.sum())
        self._energy += step_energy
        np.maximum(self._peak_torque, stats.peak_torque, out=self._peak_torque)
        self._contact_steps += int(self._contact)
        self.camera.step(self.np_random, self._episode.scene.occlusion.view)

        cfg = self.config
        success = is_success(pose_errors(self._tcp(), self.true_target), cfg, contact=self._contact, hard_contact=self._hard)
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
        truncated = bool(not terminated and self._steps >= cfg.max_steps)
        obs = self._obs()
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, self._info(success, terms)

    def set_mix(self, mix: dict[str, float] | str) -> None:
        """Change the occlusion mix of future resets (a curriculum uses it); validated."""
        self.config = self.world.config = dataclasses.replace(self.config, mix=mix).validate()

    # -- episode state (RuntimeError before the first reset) ---------------------------------------
    def _ep(self, what: str) -> Episode:
        if self._episode is None:
            raise RuntimeError(f"DragonFruitPickEnv: call reset() before reading {what}")
        return self._episode

    @property
    def scene(self) -> Scene:
        """The episode's scene."""
        return self._ep("scene").scene

    @property
    def true_target(self) -> Target:
        """The true cut pose (privileged: the policy sees camera_target)."""
        return self._ep("true_target").true_target

    q_cmd = _EpisodeState("_q_cmd", "The joint target the controller runs toward (rad, J2 in m).")
    steps = _EpisodeState("_steps", "Control steps since reset.")
    energy = _EpisodeState("_energy", "Motor work since reset (J).")
    peak_torque = _EpisodeState("_peak_torque", "Largest absolute torque per joint since reset (N m).")
    contact_steps = _EpisodeState("_contact_steps", "Control steps with any arm contact since reset.")
    contact_unseen = _EpisodeState("_contact_unseen", "The arm touched a branch the camera did not detect, since reset.")

    @property
    def stem_hidden(self) -> bool:
        """The stem is hidden this episode (the camera guesses its direction)."""
        self._ep("stem_hidden")
        return self.camera.stem_hidden

    # -- what the robot knows (the view a policy gets; the deployment adapter offers the same) ----
    @property
    def camera_target(self) -> Target:
        """The camera pipeline's latest report of the cut pose (held through dropouts)."""
        self._ep("camera_target")
        return self.camera.report

    @property
    def step_size(self) -> np.ndarray:
        """Largest joint-target change per control step (action 1.0)."""
        return self._step_size

    @property
    def q(self) -> np.ndarray:
        """Joint positions (rad, J2 in m)."""
        return self.controller.q

    @property
    def qd(self) -> np.ndarray:
        """Joint velocities (rad/s, J2 in m/s)."""
        return self.controller.qd

    def seen_layout(self) -> Layout:
        """The scene as the camera sees it: the fruit and the branches it detected."""
        return self._ep("seen_layout()").seen_layout()

    # -- pieces -----------------------------------------------------------------------------------
    def _tcp(self) -> np.ndarray:
        """TCP pose at the current joints, computed once per control step."""
        q = self.controller.q
        if self._g_q is None or not np.array_equal(q, self._g_q):
            self._g_q, self._g = q, K.fk_unchecked(q)
        return self._g

    def _phi(self) -> float:
        """Progress potential: minus a weighted distance to the true cut pose (Cartesian and joint)."""
        g = self._tcp()
        t = self.true_target
        pos, axis, roll = pose_errors(g, t)
        joint = np.linalg.norm((self.controller.q - t.q) * JOINT_WEIGHT)
        w = self.config.reward
        return -(w.potential_position * pos + w.potential_axis * axis + w.potential_roll * roll + w.potential_joint * joint)

    def _check_contacts(self) -> bool:
        """After a physics step with contacts: note arm contacts of this step (envs.task.ArmContacts)."""
        c = self.contacts.classify()
        if c is None:
            return False
        self._hard |= c.hard
        self._contact_unseen |= c.unseen
        self._contact = True
        return True

    def _obs(self) -> np.ndarray:
        c, cam = self.controller, self.camera
        mujoco.mj_kinematics(self.model, self.data)  # geom poses at the current q (mj_step leaves them one step old)
        time_left = 1.0 - self._steps / self.config.max_steps
        return self.observer.build(c.q, c.qd, self._q_cmd, cam.report, cam.valid, cam.age, self._episode.visible, time_left, g=self._tcp())

    def privileged_observation(self) -> np.ndarray:
        """State a real robot cannot know, for an asymmetric critic: true target and all branches."""
        t = self.true_target
        br = np.zeros((len(self.handles.branch_mocap), 7))
        for i, b in enumerate(self.scene.layout.branches):
            br[i] = (*(b.start - BASE), *b.direction, b.length)
        return np.concatenate([t.point, t.approach, t.roll_ref, t.q, br.ravel()]).astype(np.float32)

    def _info(self, success: bool, terms: dict) -> dict[str, Any]:
        """The info dict (INFO_KEYS)."""
        pos, axis, roll = pose_errors(self._tcp(), self.true_target)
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
            "energy": float(self._energy),
            "peak_torque": self._peak_torque.copy(),
            "contact_steps": int(self._contact_steps),
            "contact_unseen": bool(self._contact_unseen),
            "camera_valid": bool(self.camera.valid),
            "stem_hidden": self.camera.stem_hidden,
            "reward_terms": dict(terms),
            "time": self._steps * self.config.control_dt,
        }

    # -- rendering --------------------------------------------------------------------------------
    def render(self):
        """The scene as an RGB array (rgb_array) or in a viewer window (human)."""
        if self.render_mode == "rgb_array":
            if self._renderer is None:
                self._renderer = mujoco.Renderer(self.model, 480, 640)
                self._cam_view = mujoco.MjvCamera()
                self._vis = mujoco.MjvOption()
                self._vis.geomgroup[:] = 1  # the fruit's group (3) is hidden by default
            fruit = self._ep("render()").scene.layout.fruit.cut_point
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
        """Release the renderer and the viewer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
