"""The push fallback of the planner-free proposal policy (registry spec NAME+push): where none of its
candidates keeps clear of the seen cladodes it drives straight to the goal, pushing them aside under
the living orchard's gentle rule, instead of holding (under the strict rule it holds). Real env, the
shipped proposal_ppo8."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401 - registers the ids
from policies.registry import make_policy, policy_label


def living_reset_camera():
    # the observation proposal_ppo8 was trained on (171 elements): the camera detects at reset
    return gym.make("DragonFruitPick-v1", preset="living", detection="reset", wind="calm").unwrapped


def episode(env, policy, seed, options):
    obs, _ = env.reset(seed=seed, options=options)
    policy.set_episode_seed(seed)
    policy.reset(env)
    actions = []
    for _ in range(env.config.max_steps):
        a = policy.act(obs)
        actions.append(a)
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    return actions, info, policy.stats()


def test_enclosed_holds_without_the_fallback_and_pushes_through_with_it() -> None:
    env = living_reset_camera()
    held, info, stats = episode(env, make_policy("proposal_ppo8"), 2, {"bucket": "enclosed"})
    assert stats["no_clear_candidate"] and stats["unreachable"] and not info["is_success"]
    assert all(not np.any(a) for a in held)
    pushed, info, stats = episode(env, make_policy("proposal_ppo8+push"), 2, {"bucket": "enclosed"})
    assert stats["no_clear_candidate"] and stats["pushed"] and not stats["unreachable"]
    assert info["is_success"] and info["contact_steps"] > 0 and info["branch_force_peak"] > 0


@pytest.mark.parametrize("seed", [0, 1])
def test_with_a_clear_candidate_the_fallback_changes_nothing(seed: int) -> None:
    env = living_reset_camera()
    a, info_a, sa = episode(env, make_policy("proposal_ppo8"), seed, {"bucket": "heavy"})
    b, info_b, sb = episode(env, make_policy("proposal_ppo8+push"), seed, {"bucket": "heavy"})
    assert not sa["no_clear_candidate"] and not sb["pushed"]
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert info_a["is_success"] == info_b["is_success"]


def test_under_the_strict_rule_the_fallback_holds() -> None:
    """In the still orchard (contact="strict": nothing may be touched) the fallback does not push: on
    push_still_default's episode 88, where none of the 8 candidates keeps clear, +push holds as the
    plain policy does; the same scene under the gentle rule it pushes."""
    still = gym.make("DragonFruitPick-v1").unwrapped
    held, info, stats = episode(still, make_policy("proposal_ppo8+push"), 100091, None)
    assert still.contact_rule == "strict" and stats["no_clear_candidate"] and stats["unreachable"]
    assert not stats["pushed"] and all(not np.any(a) for a in held) and info["contact_steps"] == 0
    gentle = gym.make("DragonFruitPick-v1", contact="gentle").unwrapped
    pushed, _, stats = episode(gentle, make_policy("proposal_ppo8+push"), 100091, None)
    assert stats["no_clear_candidate"] and stats["pushed"] and any(np.any(a) for a in pushed)


def test_the_spec_names_and_errors() -> None:
    assert policy_label("proposal_ppo8+push") == "proposal_ppo8_push"
    assert make_policy("blend_random8+push").name == "blend_random8_push"
    with pytest.raises(ValueError, match=r"\+push needs a planner-free proposal policy, 'scripted'"):
        make_policy("scripted+push")
