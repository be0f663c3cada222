"""The picking task's rules, shared by the simulation and the robot.

One place for what the environment, the serial emulator, the deployment adapter, the residual
composer and the evaluation's picking cycle must agree on: how an action moves the joint target,
when the cut pose counts as reached (the success test), how contacts between the arm and the world
are classified, the bound of the observation, and the world of an episode built from (config,
seed). The tolerance and contact-force fields of PickConfig are read here only
(tests/envs/test_task.py checks). docs/env.md has the tables.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from gymnasium.utils import seeding

from envs.camera import Camera
from envs.config import PickConfig
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.robot.controller import LowerController
from envs.scene.orchard import ARM_CONTACT_SLOTS, N_BRANCHES, Layout, SceneHandles, load_scene_model
from envs.scene.sampler import Scene, SceneSampler
from envs.target import PoseErrors, Target, pose_errors

#: Every observation element lies in [-OBS_BOUND, OBS_BOUND] (the Box limit; values are clipped).
OBS_BOUND = 10.0


# -- action -> joint target --------------------------------------------------------------------------
class ActionError(ValueError):
    """An action of the wrong shape or with a non-finite element."""


def check_action(action: Any) -> np.ndarray:
    """The action as 6 floats; ActionError naming the joint if one is not finite, or the shape."""
    a = np.asarray(action, dtype=float)
    if a.shape != (P.N_JOINTS,):
        raise ActionError(f"action must have shape ({P.N_JOINTS},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        j = int(np.flatnonzero(~np.isfinite(a))[0])
        raise ActionError(f"action[{j}] ({P.JOINT_NAMES[j]}) is {a[j]}, expected a finite number in [-1, 1]")
    return a


@dataclass(frozen=True)
class TargetStep:
    """One joint-target update: the action as asked and as applied, the target before and after the range."""

    requested: np.ndarray  # the action as given (finite)
    action: np.ndarray  # clipped to [-1, 1]
    raw: np.ndarray  # q_cmd + action * action_step [rad, J2 m], before the joint range
    q_cmd: np.ndarray  # the new joint target: raw clipped to the joint range (Table 1)

    @property
    def action_clipped(self) -> np.ndarray:
        """Mask of the joints whose action was outside [-1, 1]."""
        return self.action != self.requested

    @property
    def range_clipped(self) -> np.ndarray:
        """Mask of the joints whose target was held at the joint range."""
        return self.q_cmd != self.raw


def _clamp(x: np.ndarray, lo, hi) -> np.ndarray:
    """np.clip for finite values, at a fraction of its call cost (this runs every control step)."""
    return np.minimum(np.maximum(x, lo), hi)


def joint_target_step(q_cmd: np.ndarray, action: Any, action_step: np.ndarray | Sequence[float]) -> TargetStep:
    """How an action moves the joint target: clip it to [-1, 1], add action * action_step, clip to
    the joint range. A non-finite action is an ActionError naming the joint (nothing is clipped away)."""
    a = check_action(action)
    a_c = _clamp(a, -1.0, 1.0)  # out-of-range actions are clipped, not rejected
    raw = q_cmd + a_c * np.asarray(action_step, dtype=float)
    return TargetStep(a, a_c, raw, _clamp(raw, P.JOINT_LOWER, P.JOINT_UPPER))


def joint_target(q_cmd: np.ndarray, action: Any, action_step: np.ndarray | Sequence[float]) -> np.ndarray:
    """The new joint target of joint_target_step (the environment's step, the composer's shield)."""
    return joint_target_step(q_cmd, action, action_step).q_cmd


# -- the success test -----------------------------------------------------------------------------------
def pose_errors_at(q: np.ndarray, target: Target) -> PoseErrors:
    """Pose errors of the TCP at joints q against a cut pose."""
    return pose_errors(K.fk_unchecked(np.asarray(q, dtype=float)), target)


def _as_errors(errors: PoseErrors | Sequence[float] | Mapping[str, float]) -> tuple[float, float, float]:
    if isinstance(errors, Mapping):
        missing = [k for k in PoseErrors._fields if k not in errors]
        if missing:
            raise ValueError(f"pose errors {dict(errors)!r} lack {missing}, expected keys {list(PoseErrors._fields)}")
        return errors["position"], errors["axis"], errors["roll"]
    if len(errors) != 3:
        raise ValueError(f"pose errors {errors!r}, expected (position, axis, roll)")
    pos, axis, roll = errors
    return pos, axis, roll


def at_cut_pose(errors: PoseErrors | Sequence[float] | Mapping[str, float], config: PickConfig) -> bool:
    """The TCP within the position, axis and roll tolerances of the cut pose (contacts aside)."""
    pos, axis, roll = _as_errors(errors)
    return bool(pos <= config.position_tolerance and axis <= config.axis_tolerance and roll <= config.roll_tolerance)


def tolerances(config: PickConfig) -> dict[str, float]:
    """The cut pose's tolerances by error name (position [m], axis and roll [rad]), for reports."""
    return {"position": config.position_tolerance, "axis": config.axis_tolerance, "roll": config.roll_tolerance}


def is_success(
    errors: PoseErrors | Sequence[float] | Mapping[str, float],
    config: PickConfig,
    *,
    contact: bool,
    hard_contact: bool = False,
) -> bool:
    """The success test, checked at the end of each control period: at the cut pose, no arm contact
    during the period (`contact`), and no hard contact before (`hard_contact`: the episode has ended)."""
    return at_cut_pose(errors, config) and not contact and not hard_contact


# -- contacts ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Contact:
    """The arm touched the world during a physics step (or a control period); how."""

    hard: bool  # a contact's normal force above PickConfig.hard_contact_force (damages the branch)
    unseen: bool  # a branch the camera did not detect was touched


class AmbiguousContacts(Exception):
    """A period's contact sensors cannot tell whether a contact was hard (more contacts than sensor
    slots, all pushing harder than the threshold in total force): re-run it step by step."""


class ArmContacts:
    """Classifies the contacts of the current physics step between the arm and anything else."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, handles: SceneHandles, config: PickConfig):
        self.model, self.data = model, data
        self.hard_force = float(config.hard_contact_force)  # N
        self.is_arm = handles.is_arm_geom
        self.geom_branch = np.full(model.ngeom, -1)  # branch index of each wing geom, -1 elsewhere
        for b, geoms in enumerate(handles.branch_geoms):
            self.geom_branch[geoms] = b
        #: branches the camera detected this episode (World.reset sets it)
        self.seen_branch = np.zeros(len(handles.branch_mocap), bool)
        self._force = np.zeros(6)
        sensor = lambda n: model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, n)]  # noqa: E731
        arm = sensor("arm_contact")
        self._found = arm
        self._slot_force = arm + np.arange(ARM_CONTACT_SLOTS)[:, None] * 4 + 1 + np.arange(3)  # (slots, 3)
        self._branch_found = np.array([sensor(f"arm_branch{b}") for b in range(N_BRANCHES)])

    def pairs(self) -> np.ndarray:
        """Indices into data.contact of the arm-versus-world contacts."""
        d = self.data
        if d.ncon == 0:
            return np.zeros(0, dtype=int)
        arm = self.is_arm
        return np.flatnonzero(arm[d.contact.geom1] != arm[d.contact.geom2])

    def touching(self) -> bool:
        """Any arm-versus-world contact now (a LowerController.advance on_contact callback)."""
        return len(self.pairs()) > 0

    def classify(self) -> Contact | None:
        """None without an arm-versus-world contact; otherwise whether one is hard and one unseen."""
        pairs = self.pairs()
        if len(pairs) == 0:
            return None
        d, arm = self.data, self.is_arm
        hard = unseen = False
        for i in pairs:
            c = d.contact[int(i)]
            b = self.geom_branch[c.geom2 if arm[c.geom1] else c.geom1]
            if b >= 0 and not self.seen_branch[b]:
                unseen = True
            mujoco.mj_contactForce(self.model, d, int(i), self._force)
            if self._force[0] > self.hard_force:
                hard = True
        return Contact(hard, unseen)

    def period(self, sensordata: np.ndarray) -> Contact | None:
        """classify() over a control period from each physics step's contact sensors (steps x
        nsensordata, scene_sensors_xml): None without an arm contact. The same verdict as classify()
        after every step: the sensor keeps the contacts with the largest total forces, and a normal
        force never exceeds its total; where that cannot decide, AmbiguousContacts."""
        found = sensordata[:, self._found]
        touching = found > 0
        if not touching.any():
            return None
        f = sensordata[touching][:, self._slot_force]  # (steps, slots, 3)
        hard = bool((f[:, :, 0] > self.hard_force).any())
        if not hard:
            full = found[touching] > ARM_CONTACT_SLOTS  # contacts beyond the slots were not reported
            if full.any() and (np.sqrt((f[full] ** 2).sum(axis=-1)).min(axis=-1) > self.hard_force).any():
                raise AmbiguousContacts(f"{int(found.max())} contacts in one step, {ARM_CONTACT_SLOTS} slots")
        touched = (sensordata[:, self._branch_found] > 0).any(axis=0)
        unseen = bool((touched & ~self.seen_branch).any())
        return Contact(hard, unseen)


# -- the world of an episode ---------------------------------------------------------------------------------
#: reset(options=...) keys: (name, type, meaning)
RESET_OPTIONS = (
    ("scene", "Scene", "replay this scene (envs.scene.sampler.Scene) instead of sampling one"),
    ("bucket", "str", "sample a scene of this occlusion bucket: none, partial or heavy"),
    ("detect_all", "bool", "every branch counts as detected: an oracle camera, for failure analysis"),
)


def episode_rng(seed: int | None) -> np.random.Generator:
    """The generator that DragonFruitPickEnv.reset(seed=seed) draws from (Gymnasium's seeding)."""
    return seeding.np_random(seed)[0]


@dataclass
class Episode:
    """What a reset draws: the scene, the true cut pose and what the camera detected."""

    scene: Scene
    true_target: Target
    visible: np.ndarray  # wing geoms of the detected branches
    seen_branch: np.ndarray  # mask over the branch pool: detected

    def seen_layout(self) -> Layout:
        """The scene as the camera sees it: the fruit and the branches it detected."""
        lay = self.scene.layout
        return Layout(lay.fruit, lay.row_x, tuple(b for i, b in enumerate(lay.branches) if self.seen_branch[i]))


class World:
    """The compiled scene of a PickConfig with its handles, sampler, camera, lower controller and
    contact classes; reset() draws an episode exactly as DragonFruitPickEnv.reset does (`exact_ik`:
    the camera's, True for DragonFruitPick-v1)."""

    def __init__(self, config: PickConfig, exact_ik: bool = False):
        self.config = config
        self.model = load_scene_model(config.physics_dt)
        self.data = mujoco.MjData(self.model)
        self.handles = SceneHandles(self.model)
        self.sampler = SceneSampler(self.model, self.data, self.handles)
        self.controller = LowerController(self.model, self.data)
        self.camera = Camera(self.model, self.data, self.handles, config.vision, exact_ik=exact_ik)
        self.contacts = ArmContacts(self.model, self.data, self.handles, config)
        self.episode: Episode | None = None

    @classmethod
    def for_seed(
        cls, config: PickConfig, seed: int, options: dict[str, Any] | None = None, exact_ik: bool = False
    ) -> "World":
        """The world after DragonFruitPickEnv(config).reset(seed=seed, options=options) (exact_ik: v1's)."""
        world = cls(config, exact_ik=exact_ik)
        world.reset(episode_rng(seed), options)
        return world

    def reset(self, rng: np.random.Generator, options: dict[str, Any] | None = None) -> Episode:
        """New episode from rng: the scene (sampled, or options['scene']), the arm at rest at its
        start, the camera's first report and detections. options: see RESET_OPTIONS."""
        options = options or {}
        if not isinstance(options, Mapping):
            raise ValueError(f"reset options must be a dict, got {type(options).__name__}")
        known = [name for name, _, _ in RESET_OPTIONS]
        for key in options:
            if key not in known:
                raise ValueError(f"unknown reset option {key!r}, expected one of {known}")
        detect_all = options.get("detect_all", False)
        if not isinstance(detect_all, bool):
            raise ValueError(f"reset option 'detect_all' = {detect_all!r}, expected True or False")
        scene = options.get("scene")
        if scene is not None and not isinstance(scene, Scene):
            raise ValueError(f"reset option 'scene' is a {type(scene).__name__}, expected an envs.scene.sampler.Scene")
        mujoco.mj_resetData(self.model, self.data)  # before the scene: it resets the mocap bodies
        if scene is None:
            scene = self.sampler.sample(rng, mix=self.config.mix_weights, bucket=options.get("bucket"))
        else:
            self.handles.apply(self.data, scene.layout)
        self.controller.reset(scene.q_start)
        truth = Target(scene.cut_point, scene.approach, scene.roll_ref, scene.q_goal.copy())
        self.camera.reset(rng, truth)
        if detect_all:
            visible = self.handles.branch_geoms[: len(scene.layout.branches)].ravel().copy()
        else:
            visible = self.camera.detect(scene.layout)
        seen = np.zeros(len(self.handles.branch_mocap), bool)
        seen[self.contacts.geom_branch[np.asarray(visible, int)]] = True
        self.contacts.seen_branch = seen
        self.episode = Episode(scene, truth, visible, seen)
        return self.episode
