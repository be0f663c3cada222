"""Issue 13's agreement: the environment, the emulator (the twin's verdict) and the host adapter (its
estimate from telemetry) decide success the same way on the same recorded states."""

from __future__ import annotations

import numpy as np

from envs.config import PickConfig, VisionConfig
from envs.picking import DragonFruitPickEnv
from envs.task import at_cut_pose, pose_errors_at
from policies.deploy import protocol as p
from policies.deploy.emulator import Emulator, EmulatorConfig
from policies.deploy.host import Adapter, AdapterConfig, DictTarget
from policies.deploy.link import TelemetrySample
from policies.registry import make_policy


class _NoWire:
    """Just enough of a Link for the adapter's own arithmetic (nothing is sent)."""

    tick, telemetry_period, url, error, on_telemetry = 1e-3, 0.02, "none://", None, None
    stats = {"stop_sent": 0}
    decoder = p.Decoder()


def _episode(mix: str, seed: int, scripted: bool) -> tuple[DragonFruitPickEnv, list[tuple]]:
    """(env, [(q, contact, hard, env success)]) along one episode, perfect vision."""
    env = DragonFruitPickEnv(PickConfig(mix=mix, vision=VisionConfig.perfect()))
    env.reset(seed=seed)
    pol = make_policy("scripted")
    pol.reset(env)
    rng = np.random.default_rng(seed)
    states, done = [], False
    while not done:
        a = pol.act(None) if scripted else rng.uniform(-1, 1, 6)
        _, _, term, trunc, info = env.step(a)
        states.append((env.q.copy(), bool(env._contact), bool(env._hard), bool(info["is_success"])))
        done = term or trunc
    return env, states


def test_env_emulator_and_host_agree_on_success():
    cases = [("clear", 1, True), ("heavy", 5, True), ("default", 3, False)]
    seen = {"success": 0, "contact": 0, "miss": 0}
    for mix, seed, scripted in cases:
        env, states = _episode(mix, seed, scripted)
        em = Emulator(EmulatorConfig(scene_seed=seed, mix=mix, vision="perfect"))
        try:
            twin = em.twin()
            ad = Adapter(_NoWire(), make_policy("scripted"), DictTarget(twin), AdapterConfig(pick=em.pick))
            ad.info = DictTarget(twin).get(env.q)
            for q, contact, hard, env_success in states:
                em.data.qpos[em.ctrl.qadr] = q
                em.reached_at, em.hard_contact_at = None, (0.0 if hard else None)
                em._contact_window, em._first_seg_step = contact, em.steps
                em._check_target()  # the twin's verdict on the env's control grid
                assert (em.reached_at is not None) == env_success, (mix, seed, q)
                pose_ok = at_cut_pose(pose_errors_at(q, env.true_target), em.pick)
                assert em.at_target() == pose_ok
                ad._take(TelemetrySample(p.Telemetry(0, 0, 0, 0, p.McuState.IDLE, q, np.zeros(6), np.zeros(6)), 0.0))
                assert ad.summary()["estimated_reached"] == pose_ok  # the host sees no contacts
                seen["success" if env_success else "contact" if contact else "miss"] += 1
        finally:
            em.stop()
    assert all(seen.values()), seen  # the states cover successes, contacts and plain misses
