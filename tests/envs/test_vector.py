"""The batched DragonFruitPickVectorEnv: Gymnasium 1.x semantics, and each sub-environment gives
exactly the single environment's episodes for the same seed."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import envs  # noqa: F401  (registers the ids)
from envs.picking import DragonFruitPickEnv
from envs.vector import DragonFruitPickVectorEnv

N, STEPS, SEED = 3, 170, 40


def _actions(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (STEPS, N, 6))


def _single(i: int, actions: np.ndarray, same_step: bool):
    """Sub-environment i's (obs, reward, terminated, truncated) replayed on the single env with the
    vector env's autoreset rule."""
    env = DragonFruitPickEnv()
    obs, _ = env.reset(seed=SEED + i)
    out, finals, pending = [], [], False
    for a in actions[:, i]:
        if pending and not same_step:
            obs, _ = env.reset()
            out.append((obs, 0.0, False, False))
            pending = False
            continue
        obs, r, te, tr, _ = env.step(a)
        if same_step and (te or tr):
            finals.append(obs)
            obs, _ = env.reset()
        out.append((obs, r, te, tr))
        pending = te or tr
    return out, finals


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("threads", [1, 2])
def test_sub_envs_give_the_single_env_episodes(mode, threads):
    actions = _actions()
    vec = DragonFruitPickVectorEnv(N, num_threads=threads, autoreset_mode=mode)
    obs, info = vec.reset(seed=SEED)
    assert obs.shape == (N, 55) and info["_occlusion_bucket"].all()
    got = [[] for _ in range(N)]
    finals = [[] for _ in range(N)]
    for a in actions:
        obs, r, te, tr, info = vec.step(a)
        for i in range(N):
            got[i].append((obs[i], r[i], te[i], tr[i]))
        if "final_obs" in info:
            for i in np.flatnonzero(info["_final_obs"]):
                finals[i].append(info["final_obs"][i])
                assert info["final_info"]["_is_success"][i]
    vec.close()
    ended = 0
    for i in range(N):
        want, want_finals = _single(i, actions, mode == AutoresetMode.SAME_STEP)
        assert len(want) == len(got[i])
        for (o1, r1, te1, tr1), (o2, r2, te2, tr2) in zip(want, got[i]):
            assert np.array_equal(o1, o2) and r1 == r2 and te1 == te2 and tr1 == tr2
        assert all(np.array_equal(x, y) for x, y in zip(want_finals, finals[i])) and len(want_finals) == len(finals[i])
        ended += sum(te or tr for _, _, te, tr in want)
    assert ended >= N  # every sub-environment ended an episode: autoreset was exercised


def test_make_vec_builds_the_batched_env():
    vec = gym.make_vec("DragonFruitPick-v0", num_envs=2, vectorization_mode="vector_entry_point", num_threads=2)
    assert isinstance(vec, DragonFruitPickVectorEnv)
    assert vec.action_space.shape == (2, 6) and vec.observation_space.shape == (2, 55)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, _ = vec.reset(seed=1)
    assert vec.observation_space.contains(obs)
    vec.close()


def test_bad_actions_step_no_sub_env():
    vec = DragonFruitPickVectorEnv(2, num_threads=1)
    vec.reset(seed=0)
    before = [env.q_cmd.copy() for env in vec.envs]
    bad = np.zeros((2, 6))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"actions\[1, 3\] \(sub-environment 1, j4\) is nan"):
        vec.step(bad)
    with pytest.raises(ValueError, match=r"shape \(3, 6\), expected \(2, 6\)"):
        vec.step(np.zeros((3, 6)))
    assert all(np.array_equal(b, env.q_cmd) and env.steps == 0 for b, env in zip(before, vec.envs))
    vec.close()
    with pytest.raises(RuntimeError, match="closed"):
        vec.step(np.zeros((2, 6)))


def test_reset_mask_and_disabled_autoreset():
    vec = DragonFruitPickVectorEnv(2, num_threads=1, autoreset_mode="Disabled")
    vec.reset(seed=5)
    for _ in range(3):
        vec.step(np.zeros((2, 6)))
    obs, info = vec.reset(seed=[None, 9], options={"reset_mask": np.array([False, True])})
    assert vec.envs[0].steps == 3 and vec.envs[1].steps == 0
    assert list(info["_occlusion"]) == [False, True]
    single = DragonFruitPickEnv()
    assert np.array_equal(obs[1], single.reset(seed=9)[0])
    vec.envs[0]._steps = vec.envs[0].config.max_steps - 1  # the next step truncates sub-env 0
    _, _, _, tr, _ = vec.step(np.zeros((2, 6)))
    assert tr[0]
    with pytest.raises(RuntimeError, match="sub-environment 0 ended"):
        vec.step(np.zeros((2, 6)))
    vec.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_envs": 0}, "num_envs = 0"),
        ({"num_envs": 2, "num_threads": 0}, "num_threads = 0"),
        ({"num_envs": 2, "autoreset_mode": "later"}, "autoreset_mode = 'later'"),
        ({"num_envs": 2, "config": {"max_steps": -1}}, "max_steps"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DragonFruitPickVectorEnv(**kwargs)


def test_step_before_reset_and_wrong_seed_count():
    vec = DragonFruitPickVectorEnv(2, num_threads=1)
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((2, 6)))
    with pytest.raises(ValueError, match="3 seeds for 2"):
        vec.reset(seed=[1, 2, 3])
    vec.close()


def test_step_envs_refuses_repeated_or_unknown_indices_and_unreset_envs():
    vec = DragonFruitPickVectorEnv(3, num_threads=2, autoreset_mode="Disabled")
    with pytest.raises(RuntimeError, match=r"sub-environments \[0\] were never reset"):
        vec.step_envs([0], np.zeros((1, 6)))
    vec.reset(seed=0, options={"reset_mask": np.array([True, True, False])})
    for bad in ([0, 0], [0, -3], [3]):
        with pytest.raises(ValueError, match="distinct sub-environments in 0..2"):
            vec.step_envs(bad, np.zeros((len(bad), 6)))
    with pytest.raises(RuntimeError, match=r"sub-environments \[2\] were never reset"):
        vec.step_envs([0, 2], np.zeros((2, 6)))
    assert all(env.controller.time == 0.0 for env in vec.envs[:2])  # nothing moved
    out = vec.step_envs([1, 0], np.zeros((2, 6)))
    single = DragonFruitPickEnv()
    single.reset(seed=1)
    assert np.array_equal(out[0][0], single.step(np.zeros(6))[0])
    vec.close()
