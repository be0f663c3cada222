"""Residual composition over the RRT-Connect follower, on real scenes: the strict base is the
baseline, the shield keeps every commanded target clear, the spec survives the policy file."""

import numpy as np
import pytest

from envs.config import PickConfig, VisionConfig
from envs.picking import DragonFruitPickEnv
from envs.robot import params as P
from policies.base import toward
from policies.planner import RRTConnectPolicy
from policies.residual import AUG_DIM, CORNER_TOL, ResidualComposer, ResidualSpec

Q_GOAL = np.array([0.15, 0.35, 0.2, 0.7, -0.9, 0.0])


def test_strict_base_with_zero_correction_is_the_baseline():
    env = DragonFruitPickEnv(PickConfig(mix="heavy"))
    for seed in (3, 4):
        runs = []
        for make in (
            lambda: RRTConnectPolicy(),
            lambda: ResidualComposer(ResidualSpec.with_corners("strict", 0.5, 0.01)),
        ):
            pol = make()
            obs, _ = env.reset(seed=seed)
            planner = pol if isinstance(pol, RRTConnectPolicy) else pol.planner
            planner.set_episode_seed(seed)
            pol.reset(env)
            actions = []
            for _ in range(150):
                if isinstance(pol, RRTConnectPolicy):
                    a = pol.act(obs)
                else:
                    pol.augment(obs)
                    a = pol.compose(np.zeros(6))
                actions.append(a)
                obs, _, term, trunc, info = env.step(a)
                if term or trunc:
                    break
            runs.append((np.array(actions), info["is_success"]))
        assert runs[0][0].shape == runs[1][0].shape and np.array_equal(runs[0][0], runs[1][0])
        assert runs[0][1] == runs[1][1]


def _push_straight(env, composer, scene) -> list[bool]:
    """Drive the correction straight at the cut pose (through the branch); whether each commanded
    target kept the shield's margin."""
    obs, _ = env.reset(seed=0, options={"scene": scene})
    composer.reset(env)
    clear = []
    for _ in range(40):
        composer.augment(obs)
        obs, *_ = env.step(composer.compose(toward(scene.q_goal, env.q_cmd, env.step_size)))
        clear.append(composer.planner.keeps_clear(env.q_cmd, 0.01))
    return clear


def test_shield_keeps_every_commanded_target_clear_of_seen_branches():
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect()))
    scene = env.sampler.corridor_scene(P.Q_PRE_PICK, Q_GOAL)
    unshielded = ResidualComposer(ResidualSpec.with_corners("strict", 1.0))
    assert not all(_push_straight(env, unshielded, scene))  # the push alone goes through the branch
    shielded = ResidualComposer(ResidualSpec.with_corners("strict", 1.0, shield_margin=0.01))
    assert all(_push_straight(env, shielded, scene))
    assert shielded.stats()["shielded_steps"] > 0


def test_lookahead_adds_the_waypoint_after_the_next():
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect()))
    scene = env.sampler.corridor_scene(P.Q_PRE_PICK, Q_GOAL)
    spec = ResidualSpec.with_corners("strict", 0.5, lookahead=True)
    c = ResidualComposer(spec)
    obs, _ = env.reset(seed=0, options={"scene": scene})
    c.reset(env)
    x = c.augment(obs)
    assert len(c.planner.path) >= 3 and x.shape == (spec.obs_dim,) == (AUG_DIM + 6,)
    after = x[len(obs) + 6 : len(obs) + 12]
    assert np.allclose(after, c.planner.path[2] - env.q, atol=1e-6)


def test_spec_round_trips_and_old_headers_get_the_old_rule():
    spec = ResidualSpec.with_corners("checked", 0.4, 0.008, True, plans=4)
    assert ResidualSpec.from_meta(spec.to_meta()) == spec and ResidualComposer(spec).planner.plans == 4
    old = ResidualSpec.from_meta({"residual_scale": 0.3})
    assert old.corner_tol == CORNER_TOL and old.shield_margin == 0 and not old.lookahead and old.plans == 1
    with pytest.raises(ValueError, match="residual_plans' = 2.5, expected an integer"):
        ResidualSpec(plans=2.5).validate()
    with pytest.raises(ValueError, match="residual_shield_margin' = -0.1"):
        ResidualSpec(shield_margin=-0.1).validate()
    with pytest.raises(ValueError, match="residual_scale' = nan"):
        ResidualSpec(scale=float("nan")).validate()


def test_a_correction_cannot_hold_the_arm_off_a_corner_it_may_not_cut():
    # A 10 cm check margin forbids every cut, so each corner needs a strict arrival at rest, which a
    # steady correction would prevent; the composer drops it while the planner settles.
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect(), max_steps=200))
    scene = env.sampler.corridor_scene(P.Q_PRE_PICK, Q_GOAL)
    c = ResidualComposer(ResidualSpec(scale=0.3, corner_tol=0.05, corner_speed=0.3, corner_check=0.1))
    obs, _ = env.reset(seed=0, options={"scene": scene})
    c.reset(env)
    settled = False
    for _ in range(200):
        c.augment(obs)
        settled |= c.planner.settling
        obs, *_ = env.step(c.compose(np.array([0.0, 0.0, 0.0, 0.4, 0.0, 0.0])))
        if c.planner._i == len(c.planner.path) - 1:
            break
    assert settled and c.planner._i == len(c.planner.path) - 1


@pytest.mark.parametrize("zone, succeeds", [(0.0, False), (0.05, True)])
def test_goal_zone_lets_the_planner_finish_alone(zone, succeeds):
    # A steady correction c holds the joint target 0.1 * scale * c off the goal (here 3 cm-rad on
    # J4, about 2.5 cm at the tool): outside the cut tolerance unless the planner finishes alone.
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect()))
    c = ResidualComposer(ResidualSpec.with_corners("checked", 0.3, goal_zone=zone))
    obs, _ = env.reset(seed=1, options={"bucket": "none"})
    c.reset(env)
    for _ in range(150):
        c.augment(obs)
        obs, _, term, trunc, info = env.step(c.compose(np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])))
        if term or trunc:
            break
    assert info["is_success"] == succeeds, info["position_error"]
