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

from envs.camera import Camera, ExactIK
from envs.config import PickConfig
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.robot.controller import LowerController
from envs.scene.compliance import WIND_PRESETS, Gusts
from envs.scene.orchard import ARM_CONTACT_SLOTS, N_BRANCHES, Layout, SceneHandles, frame_from_z, load_scene_model
from envs.scene.sampler import BASE, Scene, SceneSampler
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
    """The success test, checked at the end of each control period: at the cut pose, no blocking arm
    contact during the period (`contact`: any contact under the strict rule, Contact.blocks under the
    gentle one), and no hard contact before (`hard_contact`: the episode has ended)."""
    return at_cut_pose(errors, config) and not contact and not hard_contact


# -- contacts ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Contact:
    """The arm touched the world during a physics step (or a control period); how, and what the
    config's contact rule (PickConfig.contact) makes of it."""

    #: the contact fails the episode (it ends): a normal force above PickConfig.hard_contact_force;
    #: contact="gentle": also the fruit body touched
    hard: bool
    unseen: bool  # a branch the camera did not detect was touched
    #: the contact blocks success and pays reward.collision: "strict", every contact; "gentle", all
    #: but pushes on cladodes at most bruise_force (which are allowed, and free; a harder push bruises
    #: the cladode: it blocks and pays, and branch_force_peak keeps it)
    blocks: bool = True
    branch_force: float = 0.0  # N, the largest normal force of an arm-cladode contact; 0.0 without one
    fruit: bool = False  # the arm touched the fruit body (compliant scenes; link 6 takes it in, excluded)


class AmbiguousContacts(Exception):
    """A period's contact sensors cannot tell whether a contact was hard (more contacts than sensor
    slots, all pushing harder than the threshold in total force), or how hard the cladodes were pushed
    (slots that may hold contacts with the ground, the row or the fruit): re-run it step by step."""


class ArmContacts:
    """Classifies the contacts of the current physics step between the arm and anything else, under
    the config's contact rule (PickConfig.contact):

    - "strict" (v0's): every contact blocks success (and pays reward.collision); one whose normal
      force exceeds hard_contact_force is hard: it ends the episode.
    - "gentle": a cladode may be pushed: contacts with branches whose normal force stays at most
      bruise_force neither block success nor pay; a harder push on a cladode (a bruise) blocks and
      pays as a strict contact, and the episode goes on; any contact with the fruit body ends it
      (link 6, which takes the fruit in, cannot touch it);
      contacts with the rest of the world (ground, stakes, cable) are as in "strict".

    Either way Contact.branch_force reports the largest normal force on a cladode."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, handles: SceneHandles, config: PickConfig):
        self.model, self.data = model, data
        self.hard_force = float(config.hard_contact_force)  # N
        self.gentle = config.contact == "gentle"
        self.bruise_force = float(config.bruise_force)  # N, the gentle rule's limit on a cladode
        self.is_arm = handles.is_arm_geom
        self.is_fruit = model.geom_bodyid == handles.fruit_body  # the fruit body's geoms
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
        fruit = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "arm_fruit")  # compliant scenes only
        self._fruit_found = int(model.sensor_adr[fruit]) if fruit >= 0 else None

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
        """None without an arm-versus-world contact; otherwise the step's Contact: whether it fails
        the episode or blocks success under the rule, touched an unseen branch or the fruit, and the
        largest normal force on a cladode."""
        pairs = self.pairs()
        if len(pairs) == 0:
            return None
        d, arm = self.data, self.is_arm
        hard = unseen = fruit = other = False
        branch_force = 0.0
        for i in pairs:
            c = d.contact[int(i)]
            g = c.geom2 if arm[c.geom1] else c.geom1
            b = self.geom_branch[g]
            mujoco.mj_contactForce(self.model, d, int(i), self._force)
            normal = float(self._force[0])
            if normal > self.hard_force:
                hard = True
            if b >= 0:
                if not self.seen_branch[b]:
                    unseen = True
                branch_force = max(branch_force, normal)
            elif self.is_fruit[g]:
                fruit = True
            else:
                other = True
        return self._verdict(hard, unseen, branch_force, fruit, other)

    def _verdict(self, hard: bool, unseen: bool, branch_force: float, fruit: bool, other: bool) -> Contact:
        """The Contact of a step or period with an arm contact under the rule (`hard`: a normal force
        above hard_contact_force; `other`: a contact with neither a branch nor the fruit)."""
        if not self.gentle:
            return Contact(hard, unseen, True, branch_force, fruit)
        hard = hard or fruit
        return Contact(hard, unseen, hard or other or branch_force > self.bruise_force, branch_force, fruit)

    def period(self, sensordata: np.ndarray) -> Contact | None:
        """classify() over a control period from each physics step's contact sensors (steps x
        nsensordata, scene_sensors_xml): None without an arm contact. The same verdict as classify()
        after every step (its flags or-ed, branch_force the largest): the sensor keeps the contacts
        with the largest total forces, and a normal force never exceeds its total; the per-branch
        and fruit sensors count each step's contacts by what they touch. Where that cannot decide,
        AmbiguousContacts."""
        found = sensordata[:, self._found]
        touching = found > 0
        if not touching.any():
            return None
        rows = sensordata[touching]
        n = found[touching]
        f = rows[:, self._slot_force]  # (steps, slots, 3)
        hard = bool((f[:, :, 0] > self.hard_force).any())
        if not hard:
            full = n > ARM_CONTACT_SLOTS  # contacts beyond the slots were not reported
            if full.any() and (np.sqrt((f[full] ** 2).sum(axis=-1)).min(axis=-1) > self.hard_force).any():
                raise AmbiguousContacts(f"{int(found.max())} contacts in one step, {ARM_CONTACT_SLOTS} slots")
        per_branch = rows[:, self._branch_found]  # (steps, branches): contact counts
        unseen = bool(((per_branch > 0).any(axis=0) & ~self.seen_branch).any())
        on_branch = per_branch.sum(axis=1)
        on_fruit = rows[:, self._fruit_found] if self._fruit_found is not None else np.zeros_like(n)
        fruit = bool((on_fruit > 0).any())
        other = bool((n - on_branch - on_fruit > 0).any())
        branch_force = self._branch_force(n, on_branch, f) if on_branch.any() else 0.0
        return self._verdict(hard, unseen, branch_force, fruit, other)

    @staticmethod
    def _branch_force(n: np.ndarray, on_branch: np.ndarray, f: np.ndarray) -> float:
        """The period's largest normal force on a cladode from the steps' slots (f: steps x slots x 3,
        contact frame; n: all arm contacts, on_branch: those on a branch, per step). Per step it lies
        between `low` and `high`. `low`: k = on_branch - (n - reported) of the reported slots hold
        branch contacts for sure, so the step's peak is at least the k-th smallest reported normal
        force (0 where k < 1). `high`: the largest reported normal force, or for an unreported
        contact the smallest reported total force (a normal force never exceeds its total). The
        largest `low` is the period's peak exactly when no step's `high` exceeds it (all-branch steps
        with every contact reported have low == high); otherwise AmbiguousContacts."""
        slots = ARM_CONTACT_SLOTS
        reported = np.minimum(n, slots)
        used = np.arange(slots) < reported[:, None]  # the slots that hold a contact
        normal = f[:, :, 0]
        sure = (on_branch - (n - reported)).astype(int)  # branch contacts certainly among the slots
        ascending = np.sort(np.where(used, normal, np.inf), axis=1)
        low = np.where(sure > 0, ascending[np.arange(len(n)), np.clip(sure - 1, 0, slots - 1)], 0.0)
        high = np.where(used, normal, 0.0).max(axis=1)
        hidden = n > slots
        if hidden.any():
            total = np.where(used, np.sqrt((f**2).sum(axis=-1)), np.inf).min(axis=1)
            high = np.where(hidden, np.maximum(high, total), high)
        high = np.where(on_branch > 0, high, 0.0)
        peak = float(low.max())
        if (high > peak).any():
            raise AmbiguousContacts(
                f"{int(on_branch.max())} branch contacts among {int(n.max())} in one step: which slots are theirs"
            )
        return peak


# -- the world of an episode ---------------------------------------------------------------------------------
#: reset(options=...) keys: (name, type, meaning)
RESET_OPTIONS = (
    ("scene", "Scene", "replay this scene (envs.scene.sampler.Scene) instead of sampling one"),
    (
        "bucket",
        "str",
        "sample a scene of this occlusion bucket: none, partial or heavy; or enclosed (v1 with "
        "branches='compliant' and contact='gentle': no collision-free path, a gentle push reaches the cut pose)",
    ),
    ("detect_all", "bool", "every branch counts as detected: an oracle camera, for failure analysis"),
)


#: An enclosed scene's check (World._enclosed): candidates drawn before giving up, how long the
#: straight push may take [s], and the share of bruise_force it may use (room for the wind and for a
#: policy's less direct path).
ENCLOSED_TRIES = 200
PUSH_TIME = 12.0
PUSH_SAFETY = 0.7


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
        self.compliant = config.branches == "compliant"
        self.model = load_scene_model(config.physics_dt, compliant=self.compliant)
        self.data = mujoco.MjData(self.model)
        self.handles = SceneHandles(self.model)
        self.wind = WIND_PRESETS[config.wind]
        #: the episode's gust process (compliant scenes with wind; drawn at reset)
        self.gusts: Gusts | None = None
        self._ik = ExactIK(self.model) if self.compliant else None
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
            bucket = options.get("bucket")
            if bucket is None:
                bucket = self.sampler.draw_bucket(rng, self.config.mix_weights)
            if bucket == "enclosed":
                scene = self._enclosed(rng)
            else:
                scene = self.sampler.sample(rng, bucket=bucket)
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
        self.gusts = None
        if self.compliant and self.wind.tip_std > 0:  # drawn last: the scene and camera are the calm world's
            n = len(scene.layout.branches)
            frames = [frame_from_z(b.direction, b.wing0) for b in scene.layout.branches]
            self.gusts = Gusts(self.wind, np.array(frames).reshape(n, 3, 3), np.random.default_rng(rng.integers(2**63)))
        return self.episode

    def _enclosed(self, rng: np.random.Generator) -> Scene:
        """An enclosed scene (SceneSampler.enclosed_candidate) that a gentle push does reach: the
        straight trapezoid from the start to the cut pose, run in this world's physics without wind,
        arrives within the tolerances with every cladode push below bruise_force, the fruit and the
        rest of the world untouched. The world is then put back at the scene's start."""
        cfg = self.config
        if not (self.compliant and cfg.contact == "gentle"):
            raise ValueError(
                "enclosed scenes need branches='compliant' and contact='gentle' (the arm must push a cladode "
                f"aside), got branches={cfg.branches!r}, contact={cfg.contact!r}"
            )
        for _ in range(ENCLOSED_TRIES):
            scene = self.sampler.enclosed_candidate(rng)
            ok = self._gentle_push_reaches(scene)
            mujoco.mj_resetData(self.model, self.data)
            self.handles.apply(self.data, scene.layout)
            if ok:
                return scene
        raise RuntimeError(f"no enclosed scene that a gentle push reaches in {ENCLOSED_TRIES} candidates")

    def _gentle_push_reaches(self, scene: Scene) -> bool:
        """The enclosed scene's check: the straight push (each control period the joint target steps
        toward the cut pose as far as action_step allows, envs.task.joint_target) reaches the cut
        pose under the gentle rule, every cladode push below PUSH_SAFETY of bruise_force."""
        m, d, ctrl, cfg = self.model, self.data, self.controller, self.config
        mujoco.mj_resetData(m, d)
        self.handles.apply(d, scene.layout)
        ctrl.reset(scene.q_start)
        truth = Target(scene.cut_point, scene.approach, scene.roll_ref, scene.q_goal)
        step = np.asarray(cfg.action_step)
        q_cmd = scene.q_start.copy()
        bad = False

        def on_contact() -> bool:
            nonlocal bad
            c = self.contacts.classify()
            # the fruit, the trellis or the ground touched, or a push too hard
            bad |= c is not None and (c.blocks or c.branch_force >= cfg.bruise_force * PUSH_SAFETY)
            return True

        for _ in range(int(round(PUSH_TIME / cfg.control_dt))):
            q_cmd = joint_target(q_cmd, np.clip((scene.q_goal - q_cmd) / step, -1.0, 1.0), step)
            ctrl.command(q_cmd)
            ctrl.advance(cfg.control_dt, on_contact=on_contact)
            if bad:
                return False
            truth = self._fruit_target(truth.q)  # the fruit's cladode may have been pushed too
            if at_cut_pose(pose_errors_at(ctrl.q, truth), cfg):
                return True
        return False

    def _fruit_target(self, q_from: np.ndarray) -> Target:
        """The cut pose where the fruit body is now, its exact IK from q_from (compliant scenes)."""
        d, h = self.data, self.handles
        mujoco.mj_kinematics(self.model, d)  # a step leaves the poses one physics step old
        R = d.xmat[h.fruit_body].reshape(3, 3)
        point = d.xpos[h.fruit_body] - BASE
        approach, roll_ref = -R[:, 2], R[:, 0].copy()
        q, _ = self._ik.solve(q_from, point, approach, roll_ref)
        return Target(point, approach, roll_ref, q)

    def before_period(self, dt: float) -> None:
        """Ahead of a control period of dt [s]: the wind moves the cladodes' rest angles (the
        gusts hold through the period)."""
        if self.gusts is not None:
            angles = self.gusts.step(dt)
            n = len(angles)
            self.model.qpos_spring[self.handles.sway_qadr[:n].ravel()] = angles.ravel()

    def after_period(self) -> None:
        """After a control period: on a compliant scene the true cut pose follows the fruit where the
        cladode carried it, its IK from the last one's joints."""
        if not self.compliant or self.episode is None:
            return
        self.episode.true_target = self._fruit_target(self.episode.true_target.q)
        self.camera.follow(self.episode.true_target)  # the camera reports the fruit where it is
