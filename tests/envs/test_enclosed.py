"""Enclosed scenes and the living preset (issue 16, item 5): a cladode lies across the cut pose, so
no collision-free path exists, and a gentle push reaches it. Real MuJoCo physics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401 - registers the ids
from envs.config import PRESETS, PickConfig
from envs.robot import kinematics as K
from envs.scene.sampler import BASE, MIXES


def living(**fields):
    return gym.make("DragonFruitPick-v1", preset="living", **fields).unwrapped


def test_the_living_preset_and_its_mix() -> None:
    env = living()
    c = env.config
    assert (c.branches, c.wind, c.detection, c.contact, c.mix) == ("compliant", "windy", "live", "gentle", "living")
    assert MIXES["living"]["enclosed"] > 0 and sum(MIXES["living"].values()) == pytest.approx(1)
    assert living(wind="breeze").config.wind == "breeze"  # a field beside the preset wins
    with pytest.raises(ValueError, match="'preset' = 'lively'"):
        gym.make("DragonFruitPick-v1", preset="lively")
    with pytest.raises(ValueError, match="enclosed scenes, which need"):
        PickConfig(mix="living").validate()
    assert PickConfig.from_dict({"preset": "living"}).branches == "compliant"  # YAML configs too
    assert set(PRESETS["living"]) <= {f for f in PickConfig.__dataclass_fields__}


def test_enclosed_needs_the_pushable_world() -> None:
    env = gym.make("DragonFruitPick-v1").unwrapped
    with pytest.raises(ValueError, match="enclosed scenes need branches='compliant'"):
        env.reset(seed=0, options={"bucket": "enclosed"})


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_an_enclosed_scene_blocks_every_cut_posture_and_yields_to_a_push(seed: int) -> None:
    env = living(wind="calm")
    _, info = env.reset(seed=seed, options={"bucket": "enclosed"})
    sc = env.scene
    assert sc.bucket == "enclosed" and info["occlusion_bucket"] == "enclosed"
    # the straight push reaches the cut pose below the bruise force (the env's own rules judge it)
    peak = 0.0
    for _ in range(env.config.max_steps):
        _, _, term, trunc, info = env.step(np.clip((sc.q_goal - env.q_cmd) / env.step_size, -1, 1))
        peak = max(peak, info["branch_force_peak"])
        if term or trunc:
            break
    assert info["is_success"], info
    assert info["contact_steps"] > 0 and 0 < peak < env.config.bruise_force
    # every arm posture of the cut pose touches a cladode at rest: no collision-free path ends there
    # (arm_hits_branch poses the arm in the env's own data: checked after the episode)
    env.handles.apply(env.data, sc.layout)
    assert not env.sampler.arm_hits_branch(sc.q_start)
    sols = K.solve_ik(sc.cut_point, K.fk_unchecked(sc.q_goal)[:3, :3]).solutions
    assert len(sols) >= 1 and all(env.sampler.arm_hits_branch(q) for q in sols)


def test_enclosed_scenes_are_seeded() -> None:
    a, b = living(), living()
    a.reset(seed=11, options={"bucket": "enclosed"})
    b.reset(seed=11, options={"bucket": "enclosed"})
    np.testing.assert_array_equal(a.scene.q_goal, b.scene.q_goal)
    for x, y in zip(a.scene.layout.branches, b.scene.layout.branches, strict=True):
        np.testing.assert_array_equal(x.start, y.start)
    assert np.linalg.norm(a.scene.layout.fruit.cut_point - BASE - a.scene.cut_point) < 1e-12


def test_the_living_mix_draws_enclosed_scenes_and_keeps_other_mixes_as_they_were() -> None:
    env = living()
    buckets = []
    for seed in range(30):
        _, info = env.reset(seed=seed)
        buckets.append(info["occlusion_bucket"])
    assert "enclosed" in buckets and "none" in buckets
    # the compliant model draws the scenes of the rigid one at the default mix (the bucket is drawn
    # in World.reset now; test_v0_golden holds v0 and v1's defaults to values recorded before)
    still = gym.make("DragonFruitPick-v1").unwrapped
    still.reset(seed=3)
    again = gym.make("DragonFruitPick-v1", branches="compliant").unwrapped
    again.reset(seed=3)
    np.testing.assert_array_equal(still.scene.q_goal, again.scene.q_goal)
