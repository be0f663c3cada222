"""The task contract (envs.task): one target update, one success test, one contact classification,
one episode world; the environment uses them, and nobody else keeps a copy."""

import re
from pathlib import Path

import numpy as np
import pytest

from envs.config import PickConfig, VisionConfig
from envs.picking import DragonFruitPickEnv
from envs.robot import params as P
from envs.scene.sampler import Scene
from envs.task import (
    OBS_BOUND,
    ActionError,
    World,
    at_cut_pose,
    episode_rng,
    is_success,
    joint_target,
    joint_target_step,
    pose_errors_at,
)

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("envs", "policies", "training", "eval")

#: What only the contract does, as a pattern of the code that does it, and the files allowed to
#: contain it besides the contract (the config declares and validates the fields it reads; the
#: scene defines the arm-geom mask).
CONTRACT_ONLY = {
    "tolerance fields": (
        r"\.(position_tolerance|axis_tolerance|roll_tolerance|hard_contact_force)\b",
        {"envs/config.py"},
    ),
    "contact force": (r"\bmj_contactForce\b", set()),
    "arm-geom mask": (r"\.is_arm_geom\b", {"envs/scene/orchard.py"}),
}
#: Files that may still keep their own copy while being wired to envs.task: none (the emulator, the
#: adapter and the runner's picking cycle call the contract). An entry that no longer needs its
#: exemption fails the test, so the list cannot go stale.
PENDING_WIRING: dict[str, set[str]] = {}


def _sources():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), path.read_text()


def test_only_the_contract_reads_the_tolerances_and_classifies_contacts():
    offenders, unused = [], []
    for rel, text in _sources():
        for what, (pattern, allowed) in CONTRACT_ONLY.items():
            found = re.search(pattern, text) is not None
            pending = what in PENDING_WIRING.get(rel, set())
            if found and rel != "envs/task.py" and rel not in allowed and not pending:
                offenders.append(f"{rel}: {what}")
            if pending and not found:
                unused.append(f"{rel}: {what}")
    assert not offenders, f"only envs/task.py may do these (call the contract instead): {offenders}"
    assert not unused, f"PENDING_WIRING entries no longer needed, remove them: {unused}"


def test_the_contract_itself_reads_every_guarded_field():
    text = (ROOT / "envs" / "task.py").read_text()
    for what, (pattern, _) in CONTRACT_ONLY.items():
        if what != "arm-geom mask":
            assert re.search(pattern, text), what
    for name in ("position_tolerance", "axis_tolerance", "roll_tolerance", "hard_contact_force"):
        assert f".{name}" in text, name


# -- action -> joint target -----------------------------------------------------------------------------
def test_joint_target_clips_the_action_then_the_joint_range():
    step = np.array(PickConfig().action_step)
    q = P.JOINT_UPPER - np.array([0.05, 0.01, 0.5, 0.5, 0.5, 0.5])
    s = joint_target_step(q, [2.0, 1.0, -3.0, 0.5, 0.0, -1.0], step)
    assert s.action.tolist() == [1.0, 1.0, -1.0, 0.5, 0.0, -1.0]
    assert s.action_clipped.tolist() == [True, False, True, False, False, False]
    assert s.q_cmd[0] == P.JOINT_UPPER[0] and s.q_cmd[1] == P.JOINT_UPPER[1]  # 0.1 > 0.05, 0.03 > 0.01
    assert s.range_clipped.tolist() == [True, True, False, False, False, False]
    assert np.allclose(s.q_cmd[2:], q[2:] + s.action[2:] * step[2:])
    assert np.array_equal(joint_target(q, [2.0, 1.0, -3.0, 0.5, 0.0, -1.0], step), s.q_cmd)


@pytest.mark.parametrize(
    "bad, match", [([0, 0, 0, np.inf, 0, 0], r"action\[3\] \(j4\) is inf"), ([0.0] * 5, r"shape \(6,\)")]
)
def test_bad_action_is_an_error_naming_it(bad, match):
    with pytest.raises(ActionError, match=match):
        joint_target(np.zeros(6), bad, np.full(6, 0.1))


def test_env_step_moves_the_target_as_the_contract_says():
    env = DragonFruitPickEnv()
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = rng.uniform(-1.5, 1.5, 6)
        want = joint_target(env.q_cmd.copy(), a, env.step_size)
        env.step(a)
        assert np.array_equal(env.q_cmd, want)


# -- the success test -------------------------------------------------------------------------------------
def test_success_tolerances_are_inclusive_and_contacts_veto():
    cfg = PickConfig()
    at = (cfg.position_tolerance, cfg.axis_tolerance, cfg.roll_tolerance)
    assert at_cut_pose(at, cfg) and is_success(at, cfg, contact=False)
    assert at_cut_pose({"position": at[0], "axis": at[1], "roll": at[2]}, cfg)
    for i in range(3):
        off = list(at)
        off[i] = np.nextafter(off[i], 1.0)
        assert not at_cut_pose(off, cfg), i
    assert not is_success(at, cfg, contact=True)
    assert not is_success(at, cfg, contact=False, hard_contact=True)
    with pytest.raises(ValueError, match="expected keys"):
        at_cut_pose({"position": 0.0}, cfg)


def _recorded_states():
    """(errors, contact, hard, the env's is_success) of every step of a few episodes that succeed,
    touch branches and wander."""
    from policies.registry import make_policy

    states = []
    pol = make_policy("scripted")
    for mix, seeds in (("clear", range(3)), ("heavy", range(3)), ("default", range(2))):
        env = DragonFruitPickEnv(PickConfig(mix=mix))
        for seed in seeds:
            env.reset(seed=seed)
            pol.reset(env)
            rng = np.random.default_rng(seed)
            done = False
            while not done:
                a = pol.act(None) if mix != "default" else rng.uniform(-1, 1, 6)
                _, _, term, trunc, info = env.step(a)
                done = term or trunc
                states.append(
                    (
                        (info["position_error"], info["axis_error"], info["roll_error"]),
                        info["collision"],
                        info["hard_collision"],
                        info["is_success"],
                    )
                )
    return states


def test_every_success_decision_agrees_on_recorded_states():
    cfg = PickConfig()
    states = _recorded_states()
    assert any(s[3] for s in states) and any(s[1] for s in states) and not all(s[3] or s[1] for s in states)
    for errors, contact, hard, env_success in states:
        pos, axis, roll = errors
        spec = pos <= 0.015 and axis <= np.radians(15) and roll <= np.radians(20) and not contact  # docs/env.md
        assert is_success(errors, cfg, contact=contact, hard_contact=hard) == env_success == spec, errors


# -- contacts ----------------------------------------------------------------------------------------------
def _scripted_run(config, seed, options=None):
    """The scripted policy on a heavy scene; every step also checks touching() against classify()."""
    from policies.registry import make_policy

    env, pol = DragonFruitPickEnv(config), make_policy("scripted")
    env.reset(seed=seed, options=options)
    pol.reset(env)
    done, agree = False, True
    while not done:
        _, _, term, trunc, info = env.step(pol.act(None))
        done = term or trunc
        agree &= env.contacts.touching() == (env.contacts.classify() is not None)
    return env, info, agree


def test_contact_classes_any_hard_and_undetected():
    soft = PickConfig(mix="heavy", hard_contact_force=1e5)
    # heavy seed 5: the scripted arm pushes through a branch the camera did not detect
    env, info, agree = _scripted_run(soft, 5)
    assert agree and info["contact_steps"] > 0 and info["contact_unseen"] and not info["hard_collision"]
    assert len(env.seen_layout().branches) < len(env.scene.layout.branches)
    _, info, _ = _scripted_run(soft, 5, {"detect_all": True})  # an oracle camera: nothing is unseen
    assert info["contact_steps"] > 0 and not info["contact_unseen"]
    env, info, _ = _scripted_run(PickConfig(mix="heavy", hard_contact_force=1e-3), 5)
    assert info["hard_collision"] and info["contact_steps"] == 1 and env.contacts.hard_force == 1e-3


# -- the episode's world ------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed, options", [(11, None), (12, {"bucket": "heavy"}), (13, {"detect_all": True})])
def test_world_for_seed_is_the_envs_reset(seed, options):
    cfg = PickConfig()
    env = DragonFruitPickEnv(cfg)
    env.reset(seed=seed, options=options)
    world = World.for_seed(cfg, seed, options)
    ep = world.episode
    assert np.array_equal(ep.scene.q_start, env.scene.q_start) and np.array_equal(ep.scene.q_goal, env.scene.q_goal)
    assert ep.scene.occlusion == env.scene.occlusion
    for a, b in ((ep.true_target, env.true_target), (world.camera.report, env.camera_target)):
        for f in ("point", "approach", "roll_ref", "q"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
    seen, env_seen = ep.seen_layout(), env.seen_layout()
    assert np.array_equal(seen.fruit.cut_point, env_seen.fruit.cut_point) and len(seen.branches) == len(
        env_seen.branches
    )
    for a, b in zip(seen.branches, env_seen.branches):
        assert np.array_equal(a.start, b.start) and np.array_equal(a.direction, b.direction) and a.length == b.length
    assert np.array_equal(world.controller.q, env.q) and np.array_equal(world.data.mocap_pos, env.data.mocap_pos)
    assert world.camera.stem_hidden == env.stem_hidden


def test_episode_rng_is_gymnasiums():
    import gymnasium as gym

    env = DragonFruitPickEnv()
    gym.Env.reset(env, seed=5)  # what DragonFruitPickEnv.reset seeds before it draws
    assert np.array_equal(env.np_random.random(4), episode_rng(5).random(4))


def test_bad_reset_options_are_errors_naming_them():
    env = DragonFruitPickEnv()
    with pytest.raises(ValueError, match=r"unknown reset option 'buckets'.*\['scene', 'bucket', 'detect_all'\]"):
        env.reset(seed=0, options={"buckets": "heavy"})
    with pytest.raises(ValueError, match="detect_all"):
        env.reset(seed=0, options={"detect_all": 1})
    with pytest.raises(ValueError, match="expected an envs.scene.sampler.Scene"):
        env.reset(seed=0, options={"scene": {"q_start": [0] * 6}})
    assert isinstance(env.reset(seed=0)[1], dict) and isinstance(env.scene, Scene)


def test_observation_bound_is_the_box():
    env = DragonFruitPickEnv()
    assert np.all(env.observation_space.high == OBS_BOUND) and np.all(env.observation_space.low == -OBS_BOUND)


def test_pose_errors_at_is_zero_at_the_goal():
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect()))
    env.reset(seed=2)
    e = pose_errors_at(env.true_target.q, env.true_target)
    assert e.position < 1e-9 and e.axis < 1e-6 and e.roll < 1e-6
