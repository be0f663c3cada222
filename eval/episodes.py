"""One evaluated episode of a picking policy on DragonFruitPick-v0, and the rest of its picking cycle.

Seeds. Episode i of a run with seed S resets the environment with seed `S * 100003 + i`
(`episode_seed`). The scene, the camera's noise and dropouts all come from that seed and do not depend
on what the policy does, so every policy sees the same scenes on the same seeds, and a run gives the
same per-episode results whether it runs in one process or in many.

A randomized policy is reproducible per episode only if it draws from a generator seeded per episode:
the runner calls `policy.set_episode_seed(seed)` (the episode's env seed) before `reset` where a
policy has that method.

Failure reasons of an episode that did not succeed, first match wins:
  1. "collision"    a hard collision ended it, or the arm touched the world at any step (under the
                    living orchard's gentle contact rule, contact="gentle": a contact that blocks
                    success: a bruise, a hard one or a touch of the trellis or the ground; an allowed
                    push on a cladode is not a collision);
  2. "unreachable"  the policy's stats say `unreachable` (no IK solution / no plan);
  3. "target_lost"  the stem was hidden (where the env exposes a `stem_hidden` flag), or the camera
                    had no valid detection at the end (info camera_valid False);
  4. "timeout"      the episode was truncated at max_steps;
  5. "other"        it ended otherwise (terminated without success or hard collision).
Collision comes first because it is what physically happened; unreachable before the others because
a policy that gave up explains the timeout that follows. Note that camera dropouts are random per
step (VisionConfig.dropout, more under occlusion), so some timeouts end on a dropped frame and count
as target_lost.

The picking cycle (`cycle=True`, the paper's Sec. 2.3 / 5.2.2): after a successful approach (p1, by
the policy under test, which ends once the arm has come to rest at the pick pose) the environment's
lower controller runs the rest with the trapezoid law: the cut (J6 +90 deg and back; -90 deg where +90
would pass the J6 limit), p2 to the placement pose params.Q_PLACE, p3 back to params.Q_PRE_PICK. Each
stage reports its time (trapezoid duration plus a SETTLE_S settle), J3-J6 peak torque and energy; the
cycle time is their sum (arm motion only: no detection, claw closing or chassis time, which the
paper's 42.4 s per fruit includes). A planner-free policy with a `plan_move(start, goal)` (policies.
proposals) checks p2 and p3 as it checks its approach, and they run as its approach does, the joint
target stepped per control period. The record's fields: eval/records.py.

Worlds (`python -m eval --world NAME`, `World`): the environment's config is a preset of
envs.config.PRESETS or a YAML file of PickConfig fields, with the run's mix on top (`env_config`).
A world with living-orchard options (PickConfig.living) is DragonFruitPick-v1 for every policy: the
baselines read only the first 55 elements of the observation (v0's layout) or the env itself, so they
act there as in v0; a learned policy must have been trained on the observation the world gives
(`check_policy_world`). The gentle rule's blocking contacts are read per step from the info's
`contact_blocks` (a bruise, the fruit touched, a hard contact, the trellis or the ground).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from envs.jsonable import jsonable
from envs.task import joint_target
from eval.records import CycleRecord, EpisodeRecord, StageRecord
from policies.base import env_version, seed_episode, toward, world_env_version  # env versions: also eval's API

SEED_STRIDE = 100003
FAILURE_REASONS = ("collision", "unreachable", "target_lost", "timeout", "other")
SETTLE_S = 0.1  # s of hold after each cycle stage's trapezoid, counted in the stage time
CUT_ANGLE = math.pi / 2  # J6 turn of the cut (Sec. 2.3: "Joint 6 is actuated to rotate and cut")
STAGES = ("p1", "cut", "p2", "p3")


def episode_seed(seed: int, index: int) -> int:
    """Environment seed of episode `index` in a run with seed `seed`."""
    return int(seed) * SEED_STRIDE + int(index)


@dataclass(frozen=True)
class World:
    """A named environment config of an evaluation (`--world`): `name` as given (a preset of
    envs.config.PRESETS or a YAML path), `fields` the PickConfig fields it sets (the run's mix goes on
    top, `env_config`)."""

    name: str
    fields: dict[str, Any]

    @property
    def mix(self) -> Any:
        """The world's own mix (a preset's or the YAML's; a YAML "preset" key's counts), None without one."""
        from envs.config import expand_preset

        return expand_preset(dict(self.fields)).get("mix")


def resolve_world(name: "str | World") -> World:
    """The world `name` names: a preset of envs.config.PRESETS, else a YAML file of PickConfig fields
    (a "preset" key allowed). ValueError, one line naming the world: unknown preset and no such file,
    a file that cannot be read, not YAML, not a mapping, or a bad field."""
    from envs.config import PickConfig, world_fields

    if isinstance(name, World):
        return name
    world = World(name, world_fields(name))
    try:
        PickConfig.from_dict(dict(world.fields))
    except (ValueError, TypeError) as e:
        raise ValueError(f"world {name}: {' '.join(str(e).split())}") from None
    return world


def results_world(results: dict) -> World | None:
    """The world an evaluation ran on, from its results' record (None: v1's or v0's defaults)."""
    w = results.get("world")
    return None if w is None else World(str(w["name"]), dict(w["fields"]))


def env_config(mix: Any = None, world: "World | str | None" = None):
    """The env config of a run: without a world PickConfig(mix=mix) (None: "default"), as eval always
    built it; with one, the world's fields with `mix` on top (None: the world's own mix, else
    "default"), validated (ValueError naming the world)."""
    from envs.config import PickConfig, world_config

    if world is None:
        return PickConfig(mix="default" if mix is None else mix)
    world = resolve_world(world)
    try:
        return world_config(world.fields, mix)
    except (ValueError, TypeError) as e:
        raise ValueError(f"world {world.name}: {' '.join(str(e).split())}") from None


def config_diff(config) -> dict[str, Any]:
    """The fields of a PickConfig that differ from the defaults, JSON-ready (vision and reward as
    mappings of their differing keys): PickConfig.from_dict of it is the config again."""
    from envs.config import PickConfig

    got, base = dataclasses.asdict(config), dataclasses.asdict(PickConfig())
    out: dict[str, Any] = {}
    for key, value in got.items():
        if isinstance(value, dict) and isinstance(base[key], dict):
            sub = {k: jsonable(v) for k, v in value.items() if jsonable(v) != jsonable(base[key][k])}
            if sub:
                out[key] = sub
        elif jsonable(value) != jsonable(base[key]):
            out[key] = jsonable(value)
    return out


def world_record(world: "World | str", config) -> dict[str, Any]:
    """What results.json records of a world: its name and the resolved fields that differ from the
    defaults (the run's mix included)."""
    return {"name": resolve_world(world).name, "fields": config_diff(config)}


def check_policy_world(policy, spec: str, config, world: "World | str | None") -> None:
    """ValueError (one line naming the policy and the world) if a learned policy cannot act in the env
    `config` makes: trained on v0 while the world needs v1, or on observations of another length (a
    policy trained in a world of its own is told to run there)."""
    from envs.observation import obs_layout

    obs_dim = getattr(policy, "obs_dim", None)
    if obs_dim is None:  # a baseline reads v0's part of any observation, or the env
        return
    name = "the default world (no --world)" if world is None else repr(resolve_world(world).name)
    meta = getattr(policy, "meta", None) or {}
    trained_in = meta.get("world")
    hint = f"; it was trained in world {trained_in!r}: evaluate it with --world {trained_in}" if trained_in else ""
    version = world_env_version(policy, config)
    trained = env_version(policy)
    if trained != version:
        raise ValueError(
            f"policy {spec!r} was trained on DragonFruitPick-{trained}, but world {name} has living-orchard "
            f"options, which only DragonFruitPick-{version} has: its observation layout would not match"
        )
    dim = sum(size for _, size, *_ in obs_layout(version, config.detection))
    if dim != obs_dim:
        raise ValueError(
            f"policy {spec!r} reads observations of {obs_dim} elements, but {'' if world is None else 'world '}"
            f"{name} gives {dim} (detection={config.detection!r}): its observation layout would not match{hint}"
        )


def failure_reason(
    success: bool, hard: bool, contact: bool, unreachable: bool, target_lost: bool, truncated: bool
) -> str | None:
    """The failure reason of an episode (module docstring for the precedence); None on success."""
    if success:
        return None
    if hard or contact:
        return "collision"
    if unreachable:
        return "unreachable"
    if target_lost:
        return "target_lost"
    if truncated:
        return "timeout"
    return "other"


class EpisodeRunner:
    """Runs episodes of one policy in one environment (both built once, reused for every episode);
    `env`, `policy`: run with these (a sub-environment of a batch and its policy, eval/batch.py)
    instead of building them. run() is begin(), then act() and observe() per step, then finish()."""

    def __init__(self, spec: str, mix: str | None = "default", cycle: bool = False, env=None, policy=None, world=None):
        import envs  # noqa: F401  (registers the id)
        from envs.picking import ENV_CLASSES
        from policies.registry import make_policy

        self.policy = make_policy(spec) if policy is None else policy
        if env is None:
            # the env version the policy was trained on (a learned policy's file says; baselines: v0),
            # v1 for a world with living options (env_config, check_policy_world)
            config = env_config(mix, world)
            check_policy_world(self.policy, spec, config, world)
            env = ENV_CLASSES[world_env_version(self.policy, config)](config)
        self.env = env
        self.cycle = cycle
        cfg = env.config
        #: the gentle rule: the failure reason counts blocking contacts only (module docstring)
        self._gentle = cfg.contact == "gentle"
        #: a living world's records carry branch_force_peak and fruit_contact (eval/records.py)
        self._living = cfg.living

    def run(self, index: int, seed: int, options: dict | None = None, policy_seed: int | None = None) -> EpisodeRecord:
        """One episode on env seed `seed`. options: the env's reset options; policy_seed: seed the
        policy with this instead of `seed` (failure analysis replays a scene with other planner draws)."""
        obs = self.begin(index, seed, options, policy_seed)
        while not self.done:
            obs = self.observe(*self.env.step(self.act(obs)))
        return self.finish()

    def begin(self, index: int, seed: int, options: dict | None = None, policy_seed: int | None = None) -> np.ndarray:
        """Reset the env and the policy for episode `index` (run()'s arguments); the first observation."""
        env, policy = self.env, self.policy
        self._t0 = time.perf_counter()
        self._index, self._seed = index, seed
        env.controller.recording = self.cycle  # per-joint energy of p1 for the cycle report
        obs, self._info = env.reset(seed=seed, options=options)
        self._scene = env.scene
        seed_episode(policy, seed if policy_seed is None else policy_seed)
        policy.reset(env)
        self._terminated = self._truncated = self._hard = self._blocked = False
        return obs

    @property
    def done(self) -> bool:
        """The episode has ended (terminated or truncated)."""
        return self._terminated or self._truncated

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The policy's action for an observation of this episode."""
        return self.policy.act(obs)

    def observe(self, obs: np.ndarray, reward: float, terminated: bool, truncated: bool, info: dict) -> np.ndarray:
        """Take one env step's result (env.step's tuple); returns the observation."""
        self._terminated, self._truncated, self._info = bool(terminated), bool(truncated), info
        self._hard |= bool(info["hard_collision"])
        self._blocked |= bool(info["contact_blocks"])
        return obs

    def finish(self) -> EpisodeRecord:
        """The ended episode's record (and the rest of its picking cycle, with cycle=True)."""
        env, info, scene, hard = self.env, self._info, self._scene, self._hard
        terminated, truncated = self._terminated, self._truncated
        env.controller.recording = False
        stats = jsonable(dict(self.policy.stats() or {}))
        success = bool(info["is_success"])
        contact = int(info["contact_steps"]) > 0
        blocking = (hard or self._blocked) if self._gentle else contact  # what counts as "collision"
        stem_hidden = bool(getattr(env, "stem_hidden", getattr(scene, "stem_hidden", False)))
        target_lost = stem_hidden or not bool(info["camera_valid"])
        unreachable = bool(stats.get("unreachable", False))
        time_s = float(env.steps * env.config.control_dt)
        cycle = self._cycle(time_s, contact) if self.cycle and success else None
        return EpisodeRecord(
            index=int(self._index),
            seed=int(self._seed),
            success=success,
            bucket=info["occlusion_bucket"],
            requested_bucket=scene.requested,
            occlusion=float(info["occlusion"]),
            occlusion_view=float(info["occlusion_view"]),
            occlusion_path=float(info["occlusion_path"]),
            collision=contact,
            hard_collision=hard,
            contact_unseen=bool(info["contact_unseen"]),
            contact_steps=int(info["contact_steps"]),
            steps=int(env.steps),
            time_s=time_s,
            energy=float(info["energy"]),
            peak_torque=_floats(info["peak_torque"]),
            position_error=float(info["position_error"]),
            axis_error=float(info["axis_error"]),
            roll_error=float(info["roll_error"]),
            camera_valid=bool(info["camera_valid"]),
            terminated=bool(terminated),
            truncated=bool(truncated),
            failure=failure_reason(success, hard, blocking, unreachable, target_lost, truncated),
            policy_stats=stats,
            cycle=cycle,
            wall_s=time.perf_counter() - self._t0,
            cycle_run=self.cycle,
            branch_force_peak=float(info["branch_force_peak"]) if self._living else None,
            fruit_contact=bool(info["fruit_contact"]) if self._living else None,
        )

    # -- the rest of the picking cycle ------------------------------------------------------------
    def _cycle(self, p1_time: float, p1_contact: bool) -> CycleRecord:
        from envs.robot import params as P

        env = self.env
        ctrl = env.controller
        arr = ctrl.record.arrays()
        p1_energy, p1_peak = np.abs(arr["power"]).sum(0) * ctrl.dt, np.abs(arr["tau"]).max(0)
        ctrl.record = type(ctrl.record)()
        touching = env.contacts.touching  # any arm-versus-world contact (envs.task)

        def move(targets: list[np.ndarray]) -> StageRecord:
            motion = total = 0.0
            energy, peak, hit = np.zeros(6), np.zeros(6), False
            for q in targets:
                seg = ctrl.command(np.clip(q, P.JOINT_LOWER, P.JOINT_UPPER))
                dur = math.ceil(seg.duration / ctrl.dt - 1e-9) * ctrl.dt + SETTLE_S
                st = ctrl.advance(dur, touching)
                motion += seg.duration
                total += dur
                energy += st.energy
                np.maximum(peak, st.peak_torque, out=peak)
                hit |= st.flagged
            return _stage(total, motion, energy, peak, hit)

        def walk(d, goal: np.ndarray) -> tuple[StageRecord, np.ndarray]:
            """A checked via-point move (policies.via_decision.Decision) to `goal`, stepped as the env
            steps it: the joint target walks toward the via-point, then the goal, re-planned every
            period; (its record, the goal)."""
            energy, peak, hit = np.zeros(6), np.zeros(6), False
            q_cmd, step = np.asarray(ctrl.setpoint()[0], float), env.step_size
            for k in range(d.steps):
                q_cmd = joint_target(q_cmd, toward(d.via if k < d.switch else goal, q_cmd, step), step)
                ctrl.command(q_cmd)
                st = ctrl.advance(env.control_dt, touching)
                energy += st.energy
                np.maximum(peak, st.peak_torque, out=peak)
                hit |= st.flagged
            st = ctrl.advance(SETTLE_S, touching)
            motion = d.steps * env.control_dt
            peak = np.maximum(peak, st.peak_torque)
            return _stage(motion + SETTLE_S, motion, energy + st.energy, peak, hit | st.flagged), goal

        # p1 ends when the arm has stopped at the pick pose (the claws close at rest): the env's
        # success test fires once the TCP is within tolerance, possibly while still moving.
        q_pick = np.asarray(env.q_cmd, float).copy()
        if ctrl.segment is not None:
            rest = max(0.0, ctrl.segment.duration - ctrl.t_seg)
            dur = math.ceil(rest / ctrl.dt - 1e-9) * ctrl.dt + SETTLE_S
            st = ctrl.advance(dur, touching)
            p1_time += dur
            p1_energy = p1_energy + st.energy
            p1_peak = np.maximum(p1_peak, st.peak_torque)
            p1_contact |= st.flagged
        stages = {"p1": _stage(p1_time, p1_time, p1_energy, p1_peak, p1_contact)}
        turn = CUT_ANGLE if q_pick[5] + CUT_ANGLE <= P.JOINT_UPPER[5] else -CUT_ANGLE
        q_cut = q_pick.copy()
        q_cut[5] += turn
        stages["cut"] = move([q_cut, q_pick])
        plan = getattr(self.policy, "plan_move", None)  # a planner-free policy checks these moves too
        if plan is None:
            stages["p2"], stages["p3"] = move([P.Q_PLACE]), move([P.Q_PRE_PICK])
        else:
            stages["p2"], q_place = walk(*plan(q_pick, P.Q_PLACE))
            stages["p3"], _ = walk(*plan(q_place, P.Q_PRE_PICK))
        return CycleRecord(stages, sum(s.time_s for s in stages.values()), math.degrees(turn))


def _floats(x: np.ndarray) -> tuple[float, ...]:
    """An array as a tuple of Python floats."""
    return tuple(float(v) for v in np.asarray(x, float))


def _stage(time_s: float, motion_s: float, energy: np.ndarray, peak: np.ndarray, contact: bool) -> StageRecord:
    """A cycle stage's record from its time and per-joint (J1..J6) energy and peak torque."""
    return StageRecord(
        time_s=float(time_s),
        motion_s=float(motion_s),
        energy_j3_j6=_floats(np.asarray(energy)[2:6]),
        energy_total=float(np.sum(energy)),
        peak_torque_j3_j6=_floats(np.asarray(peak)[2:6]),
        contact=bool(contact),
    )
