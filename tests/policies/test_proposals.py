"""The planner-free proposal policy on DragonFruitPick-v1: straight where the seen branches leave the
line clear, else the fastest clear proposal, whose predicted motion the check covered; reproducible per
episode seed; no OMPL anywhere."""

import subprocess
import sys

import numpy as np
import pytest

from envs.picking import DragonFruitPickV1Env
from envs.robot import params as P
from policies.base import seed_episode
from policies.proposals import ProposalPolicy, uniform_proposals
from policies.registry import make_policy
from policies.via_decision import coarse_to_fine, decode, encode, thin
from policies.via_motion import MAX_SWITCH


def _episode(policy, env, seed, bucket):
    obs, _ = env.reset(seed=seed, options={"bucket": bucket})
    seed_episode(policy, seed)
    policy.reset(env)
    done = False
    while not done:
        obs, _, te, tr, info = env.step(policy.act(obs))
        done = te or tr
    return policy.stats(), info, env.steps


def test_straight_when_clear_and_checked_via_points_when_blocked():
    env, pol = DragonFruitPickV1Env(), make_policy("blend_random32")
    stats, info, _ = _episode(pol, env, 3, "none")
    assert stats["straight"] and not stats["via"] and info["is_success"]
    vias = 0
    for seed in range(8):
        stats, info, steps = _episode(pol, env, seed, "heavy")
        if stats["via"]:
            vias += 1
            d, c = pol.decision, pol.checker
            start = pol.start
            samples, n = c.motion.predict(start, d.via, pol.goal, d.switch)
            zones = c.zones(pol.start, pol.goal, d.margin)
            assert c.clear(samples, zones) and n == d.steps and d.relaxed == zones.relaxed
            assert not c.clear(c.motion.predict(start, pol.goal, pol.goal, 0)[0], zones)  # the line was blocked
            # only a branch the camera missed can be touched on a checked path
            assert info["is_success"] or info["contact_unseen"], (seed, stats, info)
    assert vias >= 4


def test_episodes_repeat_with_their_seed():
    env = DragonFruitPickV1Env()
    a = _episode(make_policy("blend_random8"), env, 5, "heavy")
    b = _episode(ProposalPolicy(uniform_proposals, 8, "other", seed=99), env, 5, "heavy")
    assert a[0]["switch"] == b[0]["switch"] and a[2] == b[2] and a[1]["energy"] == b[1]["energy"]


def test_proposals_decode_and_encode():
    rng = np.random.default_rng(0)
    vias, sw = uniform_proposals(None, None, None, 500, rng)
    assert np.all(vias >= P.JOINT_LOWER) and np.all(vias <= P.JOINT_UPPER)
    assert sw.min() >= 1 and sw.max() <= MAX_SWITCH
    start, goal = vias[0], vias[1]
    v2, s2 = decode(encode(vias[2:], sw[2:], start, goal), start, goal)
    inside = np.all(np.abs(encode(vias[2:], sw[2:], start, goal)) < 1, axis=1)
    np.testing.assert_allclose(v2[inside], vias[2:][inside], atol=1e-12)
    assert np.array_equal(s2, sw[2:])
    with pytest.raises(ValueError, match="13 values, expected K x 7"):
        decode(np.zeros(13), start, goal)


def test_thinning_and_check_order():
    path = np.linspace(0, 1, 301)[:, None] * np.ones(6)
    kept = thin(path, 0.02)
    assert np.array_equal(kept[-1], path[-1]) and np.abs(np.diff(kept, axis=0)).max() <= 0.02 + 1 / 300
    assert sorted(coarse_to_fine(37)) == list(range(37))


def test_act_before_reset_and_bad_k():
    with pytest.raises(RuntimeError, match="call reset"):
        make_policy("blend_random8").act(np.zeros(171))
    with pytest.raises(ValueError, match="k = 0, expected an integer >= 1"):
        ProposalPolicy(uniform_proposals, 0, "x")


def test_runs_without_ompl():
    code = (
        "import sys; sys.modules['ompl'] = None\n"
        "from envs.picking import DragonFruitPickV1Env\n"
        "from policies.registry import make_policy\n"
        "env = DragonFruitPickV1Env(); obs, _ = env.reset(seed=1, options={'bucket': 'heavy'})\n"
        "p = make_policy('blend_random8'); p.reset(env); env.step(p.act(obs))\n"
        "assert 'ompl' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_cycle_moves_are_checked_and_dodge_a_branch_on_the_place_pose():
    from eval.episodes import EpisodeRunner

    env = DragonFruitPickV1Env()
    pol = make_policy("blend_random32")
    obs, _ = env.reset(seed=300010)  # a seen branch lies on the paper's placement pose
    pol.reset(env)
    pol.act(obs)
    assert not pol.checker.scene.keeps_clear(P.Q_PLACE, 0.0)
    d, goal = pol.plan_move(pol.goal, P.Q_PLACE)
    assert not np.array_equal(goal, P.Q_PLACE) and np.array_equal(goal[2:], P.Q_PLACE[2:])
    assert pol.checker.scene.keeps_clear(goal, pol.checker.margin) and d.clear
    rec = EpisodeRunner("blend_random32", cycle=True).run(0, 300000)
    assert rec.success and rec.cycle is not None
    assert {"p2", "p3"} <= set(rec.cycle.stages) and rec.cycle.stages["p2"].motion_s > 0


def test_without_a_clear_candidate_the_arm_holds_and_gives_up():
    from eval.episodes import EpisodeRunner

    pol = ProposalPolicy(uniform_proposals, 1, "one")
    runner = EpisodeRunner("blend_random8", mix="heavy", policy=pol)
    held = 0
    for i in range(12):
        rec = runner.run(i, 500 + i)
        if rec.policy_stats["no_clear_candidate"]:
            held += 1
            assert rec.policy_stats["unreachable"] and rec.failure == "unreachable"
            assert not rec.collision and np.array_equal(runner.env.q_cmd, pol.start)  # it never moved
    assert held >= 2


def test_a_shipped_via_policy_seeds_its_cycle_draws_per_episode():
    env = DragonFruitPickV1Env()
    pol = make_policy("proposal_ppo8")
    draws = []
    for _ in range(2):
        obs, _ = env.reset(seed=300010)
        seed_episode(pol, 300010)
        pol.reset(env)
        pol.act(obs)
        d, goal = pol.plan_move(pol.via.goal, P.Q_PLACE)
        draws.append((d.via.tolist(), d.switch, goal.tolist()))
    assert draws[0] == draws[1]
