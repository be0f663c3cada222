"""Later decisions of the proposal policy (policies.via_refine), on real DragonFruitPick-v1 scenes: a
polish round only ever swaps the running path for a faster one whose predicted setpoints, from the
step it takes over, keep the check's zones, and the env runs exactly that prediction; a rescue round
starts the arm, after it held, on a clear candidate; the episodes repeat with their seed; without the
suffix the policy is the one shipped."""

import hashlib

import numpy as np
import pytest

from envs.picking import DragonFruitPickV1Env
from envs.robot.trapezoid import walk
from policies.base import seed_episode
from policies.proposals import ProposalPolicy, uniform_proposals
from policies.registry import make_policy, policy_label
from policies.via_motion import SAMPLES_PER_STEP
from policies.via_refine import REFINE, Plan, Refinement


def _run(policy, env, seed, bucket="heavy", watch=None):
    obs, _ = env.reset(seed=seed, options={"bucket": bucket})
    seed_episode(policy, seed)
    policy.reset(env)
    done, setpoints = False, []
    while not done:
        action = policy.act(obs)
        if watch is not None:
            watch(policy)
        obs, _, te, tr, info = env.step(action)
        setpoints.append(env.controller.setpoint()[0].copy())
        done = te or tr
    return policy.stats(), info, np.array(setpoints)


#: sha256 of walk()'s setpoints and steps on test_walk_keeps_its_one_via_results' inputs, computed with
#: the walk of commit d4a2980, before it took chains: one via-point must give exactly those bits
ONE_VIA_DIGEST = "46e17a363bfcf34ea15b24cd7f1f6f1bccc28a27b1788a020bfdc51b11c053d9"
STEP = np.array([0.1, 0.03, 0.1, 0.1, 0.1, 0.1])


def _ends(rng):
    scale, lift = np.array([1, 0.2, 1, 1, 1, 1]), np.array([0, 0.4, 0, 0, 0, 0])
    return [rng.uniform(-1, 1, 6) * scale + lift for _ in range(3)]


def test_walk_keeps_its_one_via_results_and_takes_a_chain():
    rng = np.random.default_rng(0)
    h = hashlib.sha256()
    for _ in range(20):
        start, via, goal = _ends(rng)
        samples, steps = walk(start, via, goal, int(rng.integers(0, 40)), STEP, 0.1, 150, 3)
        h.update(samples.tobytes() + bytes([steps]))
    assert h.hexdigest() == ONE_VIA_DIGEST
    start, via, goal = _ends(rng)
    a = walk(start, via, goal, 9, STEP, 0.1, 150, 3)
    b = walk(start, via[None], goal, np.array([9]), STEP, 0.1, 150, 3)
    assert a[1] == b[1] and np.array_equal(a[0], b[0])
    # a second via-point: the same setpoints until the first switch, then others
    c = walk(start, np.array([via, 0.5 * (via + goal)]), goal, np.array([9, 20]), STEP, 0.1, 150, 3)
    assert np.array_equal(c[0][:27], a[0][:27]) and not np.array_equal(c[0][27:60], a[0][27:60])


@pytest.mark.parametrize(
    "via, switch",
    [(np.zeros(6), [3, 5]), (np.zeros((0, 6)), np.zeros(0, int)), (np.zeros((2, 6)), 4), (np.zeros((2, 6)), [5, 3])],
)
def test_walk_refuses_a_chain_of_the_wrong_shape(via, switch):
    with pytest.raises(ValueError, match="expected one \\(6,\\) via-point and a switch, or m via-points"):
        walk(np.zeros(6), via, np.zeros(6), switch, STEP, 0.1, 150, 3)


def test_polish_swaps_only_for_a_faster_clear_path_that_the_env_then_runs():
    env, pol = DragonFruitPickV1Env(), make_policy("proposal_ppo8+refine")
    proposal = pol.via
    seen = {"swaps": 0}
    history: list[Plan] = []

    def watch(p):
        plan = proposal.plan
        if plan is None:
            return
        snap = Plan(list(plan.vias), list(plan.switches), plan.steps, plan.t0, plan.zones, plan.polished)
        if history and snap.polished > history[-1].polished:
            seen["swaps"] += 1
            k = proposal._step - 1  # the round ran before this step's action
            before = history[-1]
            assert snap.steps < before.steps
            c, start, goal = proposal.checker, proposal.start, proposal.goal
            samples, steps = c.motion.predict(start, np.array(snap.vias), goal, np.array(snap.switches))
            old, _ = c.motion.predict(start, np.array(before.vias), goal, np.array(before.switches))
            assert steps == snap.steps and c.clear(samples[k * SAMPLES_PER_STEP :], snap.zones)
            # the periods already run keep their setpoints
            assert np.array_equal(samples[: k * SAMPLES_PER_STEP], old[: k * SAMPLES_PER_STEP])
        history.append(snap)

    checked = 0
    for seed in range(12):
        stats, info, setpoints = _run(pol, env, seed, watch=watch)
        history.clear()
        if stats["via"] and not stats["rescued"]:
            plan = proposal.plan
            samples, steps = proposal.checker.motion.predict(
                proposal.start, np.array(plan.vias), proposal.goal, np.array(plan.switches)
            )
            assert abs(stats["predicted_time"] - steps * env.control_dt) < 1e-9
            n = min(len(setpoints), steps)  # the episode ends once the cut pose is reached
            np.testing.assert_allclose(setpoints[:n], samples[SAMPLES_PER_STEP - 1 :: SAMPLES_PER_STEP][:n], atol=1e-12)
            checked += 1
            assert info["is_success"] or info["contact_unseen"], (seed, stats)
    assert seen["swaps"] >= 5 and checked >= 6


def test_refined_paths_are_faster_than_the_first_decisions():
    env = DragonFruitPickV1Env()
    plain, refined = make_policy("proposal_ppo8"), make_policy("proposal_ppo8+refine")
    faster = 0
    for seed in range(20, 30):
        a, _, _ = _run(plain, env, seed)
        b, _, _ = _run(refined, env, seed)
        if a["via"] and not a["no_clear_candidate"]:
            assert b["predicted_time"] <= a["predicted_time"] + 1e-9
            faster += b["predicted_time"] < a["predicted_time"] - 0.25
    assert faster >= 4


def test_rescue_starts_from_rest_after_holding():
    env, pol = DragonFruitPickV1Env(), make_policy("blend_random8+refine")
    rescued = 0
    for seed in range(60):
        obs, _ = env.reset(seed=seed, options={"bucket": "heavy"})
        seed_episode(pol, seed)
        pol.reset(env)
        start = env.q_cmd.copy()
        held, setpoints, done = 0, [], False
        while not done:
            a = pol.act(obs)
            if pol.decision is not None and not pol.decision.clear:
                held += 1
                assert np.array_equal(a, np.zeros(6)) and np.array_equal(env.q_cmd, start)
            obs, _, te, tr, info = env.step(a)
            setpoints.append(env.controller.setpoint())
            done = te or tr
        s = pol.stats()
        assert s["hold_steps"] == held
        if s["rescued"]:
            rescued += 1
            assert 1 <= held <= len(REFINE.rescue) and pol.plan.t0 == held
            assert s["via"] and not s["no_clear_candidate"] and s["unreachable"] == (not s["ik_exact"])
            q, v = setpoints[held - 1]
            assert np.array_equal(q, start) and not np.any(v)  # at rest on the start when the plan begins
            plan = pol.plan
            samples, steps = pol.checker.motion.predict(start, np.array(plan.vias), pol.goal, np.array(plan.switches))
            assert abs(s["predicted_time"] - (held + steps) * env.control_dt) < 1e-9
            ran = np.array([q for q, _ in setpoints[held:]])[:steps]  # past `steps` it rests on the goal
            np.testing.assert_allclose(ran, samples[SAMPLES_PER_STEP - 1 :: SAMPLES_PER_STEP][: len(ran)], atol=1e-12)
        elif s["no_clear_candidate"]:
            assert held == env.steps and s["unreachable"]  # held the whole episode, and gave up
    assert rescued >= 1


def test_refined_episodes_repeat_with_their_seed_and_the_plain_spec_is_unchanged():
    env, pol = DragonFruitPickV1Env(), make_policy("proposal_ppo8+refine")
    a, other, b = (_run(pol, env, seed) for seed in (4, 5, 4))
    assert a[0]["polished"] > 0 and a[0] == {
        **b[0],
        "decision_time": a[0]["decision_time"],
        "refine_time": a[0]["refine_time"],
    }
    assert np.array_equal(a[2], b[2]) and not np.array_equal(a[2][: len(other[2])], other[2][: len(a[2])])
    plain = make_policy("proposal_ppo8")
    assert plain.via.refine == Refinement() and "refine_time" not in _run(plain, env, 4)[0]
    assert policy_label("proposal_ppo8+refine") == "proposal_ppo8_refine"
    assert (
        policy_label("proposal_ppo8+refine+push")
        == policy_label("proposal_ppo8+push+refine")
        == "proposal_ppo8_push_refine"
    )
    assert make_policy("proposal_ppo8+refine+push").name == "proposal_ppo8_push_refine"


def test_bad_refinements_and_specs():
    assert Refinement(polish=((np.int64(8), np.float32(0.1)),)).validate().rounds == 1
    with pytest.raises(ValueError, match=r"polish round \(0, 0.1\), expected"):
        Refinement(polish=((0, 0.1),)).validate()
    with pytest.raises(ValueError, match=r"rescue round \(8, -1.0\), expected"):
        Refinement(rescue=((8, -1.0),)).validate()
    with pytest.raises(ValueError, match=r"polish round \(True, 0.1\), expected"):
        Refinement(polish=((True, 0.1),)).validate()
    with pytest.raises(ValueError, match="refine = .*expected a policies.via_refine.Refinement or None"):
        ProposalPolicy(uniform_proposals, 8, "x", refine=((8, 0.1),))
    with pytest.raises(ValueError, match="repeats '\\+refine'"):
        make_policy("proposal_ppo8+refine+refine")
    with pytest.raises(ValueError, match="needs a planner-free proposal policy"):
        make_policy("scripted+refine")
