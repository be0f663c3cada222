"""gym.make / gym.make_vec keyword arguments are config fields; spec.max_episode_steps is the horizon."""

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs.config import PickConfig


@pytest.mark.parametrize("env_id", ["DragonFruitPick-v0", "DragonFruitPick-v1"])
def test_make_kwargs_are_config_fields_and_spec_has_the_horizon(env_id):
    env = gym.make(env_id, mix="heavy", vision={"dropout": 0.2}, reward={"time": -0.02})
    cfg = env.unwrapped.config
    assert cfg.mix == "heavy"
    assert cfg.vision.dropout == 0.2 and cfg.vision.jitter == PickConfig().vision.jitter  # nested: only that key
    assert cfg.reward.time == -0.02
    assert env.spec.max_episode_steps == cfg.max_steps == 150
    _, info = env.reset(seed=4)
    assert info["occlusion_bucket"] == "heavy"
    env.close()


def test_make_kwargs_equal_the_same_config_given_whole():
    a = gym.make("DragonFruitPick-v0", mix="heavy", position_tolerance=0.02)
    b = gym.make("DragonFruitPick-v0", config={"mix": "heavy", "position_tolerance": 0.02})
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    np.testing.assert_array_equal(oa, ob)
    act = np.full(6, 0.3, np.float32)
    np.testing.assert_array_equal(a.step(act)[0], b.step(act)[0])


def test_keyword_fields_update_a_given_config():
    env = gym.make("DragonFruitPick-v0", config=PickConfig(mix="clear"), max_steps=40)
    assert env.unwrapped.config.mix == "clear" and env.unwrapped.config.max_steps == 40


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mix": "nope"}, "config field 'mix' = 'nope'"),
        ({"nosuch": 1}, "unknown config field 'nosuch'"),
        ({"vision": {"dropout": 2}}, "config field 'vision.dropout' = 2"),
        ({"vision": {"nosuch": 2}}, "unknown config field 'vision.nosuch'"),
        ({"max_steps": 0}, "config field 'max_steps' = 0"),
    ],
)
def test_make_kwargs_are_validated_as_the_config_is(kwargs, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(".", r"\.")):
        gym.make("DragonFruitPick-v0", **kwargs)


def test_max_episode_steps_truncates_where_asked():
    env = gym.make("DragonFruitPick-v0", max_episode_steps=7, mix="clear")
    assert env.spec.max_episode_steps == 7
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, term, trunc, _ = env.step(np.zeros(6, np.float32))
        steps += 1
        done = term or trunc
    assert (steps, trunc) == (7, True)


def test_make_vec_maps_max_episode_steps_and_fields():
    vec = gym.make_vec(
        "DragonFruitPick-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        num_threads=1,
        max_episode_steps=9,
        mix="heavy",
    )
    assert [e.config.max_steps for e in vec.envs] == [9, 9]
    assert [e.config.mix for e in vec.envs] == ["heavy", "heavy"]
    vec.reset(seed=0)
    for _ in range(9):
        _, _, term, trunc, _ = vec.step(np.zeros((2, 6), np.float32))
    assert np.all(trunc | term)
    vec.close()
    # the spec's max_episode_steps (gym.make_vec passes it when none is given) leaves max_steps alone
    kw = {"num_envs": 1, "vectorization_mode": "vector_entry_point", "num_threads": 1}
    assert gym.make_vec("DragonFruitPick-v0", **kw, max_steps=200).envs[0].config.max_steps == 200
    with pytest.raises(ValueError, match="max_episode_steps = 90 and config field 'max_steps' = 200 disagree"):
        gym.make_vec("DragonFruitPick-v0", **kw, max_episode_steps=90, config={"max_steps": 200})


def _length(env) -> int:
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, term, trunc, _ = env.step(np.zeros(6, np.float32))
        steps, done = steps + 1, term or trunc
    return steps


def test_a_longer_episode_needs_both_horizons():
    assert _length(gym.make("DragonFruitPick-v0", mix="clear", max_steps=160)) == 150  # TimeLimit: the spec's
    assert _length(gym.make("DragonFruitPick-v0", mix="clear", max_steps=160, max_episode_steps=160)) == 160


def test_nested_configs_may_be_given_whole():
    from envs.config import VisionConfig

    env = gym.make("DragonFruitPick-v0", vision=VisionConfig.perfect())
    assert env.unwrapped.config.vision == VisionConfig.perfect()
