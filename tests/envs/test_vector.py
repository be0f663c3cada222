"""The batched DragonFruitPickVectorEnv: Gymnasium 1.x semantics, and each sub-environment gives
exactly the single environment's episodes for the same seed."""

import gc
import os
import signal

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import envs  # noqa: F401  (registers the ids)
from envs.picking import DragonFruitPickEnv
from envs.vector import DragonFruitPickVectorEnv, WorkerError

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
@pytest.mark.parametrize("threads, workers", [(1, 1), (2, 1), (None, 2)])  # workers 2: chunks [0, 1], [2]
def test_sub_envs_give_the_single_env_episodes(mode, threads, workers):
    actions = _actions()
    vec = DragonFruitPickVectorEnv(N, num_threads=threads, autoreset_mode=mode, workers=workers)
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


def _same_vector_info(a: dict, b: dict) -> bool:
    """Equal Gymnasium vector infos: the same keys in the same order, each array of the same dtype and values."""
    if list(a) != list(b):
        return False
    for k in a:
        if isinstance(a[k], dict):
            if not (isinstance(b[k], dict) and _same_vector_info(a[k], b[k])):
                return False
        elif a[k].dtype != b[k].dtype or a[k].shape != b[k].shape or not (a[k] == b[k]).all():
            return False
    return True


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_workers_give_the_same_vector_infos(mode):
    """With workers each chunk stacks its own infos (and finals) and this process merges them: the same
    infos, key for key and dtype for dtype, as stacking them all in one process."""
    actions = _actions(1)
    runs, dones = [], []
    for workers in (1, 2):
        vec = DragonFruitPickVectorEnv(N, num_threads=1, autoreset_mode=mode, workers=workers)
        out = [vec.reset(seed=SEED)[1]]
        for a in actions:
            _, _, te, tr, info = vec.step(a)
            out.append(info)
            dones.append(te | tr)
        vec.close()
        runs.append(out)
    assert all(_same_vector_info(a, b) for a, b in zip(*runs))
    # some step ended (SAME_STEP) or reset (NEXT_STEP, the step after) one chunk's episode and not the
    # other's ([0, 1] here, [2] in the worker): the merge met a key missing from one chunk
    assert any(d[:2].any() != d[2:].any() for d in dones)
    assert any("final_info" in i for i in runs[1]) == (mode == AutoresetMode.SAME_STEP)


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
        ({"num_envs": 2, "workers": 0}, r"workers = 0, expected an integer from 1 .* to num_envs = 2"),
        ({"num_envs": 2, "workers": -1}, "workers = -1, expected an integer"),
        ({"num_envs": 2, "workers": True}, "workers = True, expected an integer"),
        ({"num_envs": 2, "workers": 1.5}, "workers = 1.5, expected an integer"),
        ({"num_envs": 2, "workers": "2"}, "workers = '2', expected an integer"),
        ({"num_envs": 2, "workers": 3}, "workers = 3, expected an integer from 1 .* to num_envs = 2"),
        ({"num_envs": 2, "workers": 2, "num_threads": 2}, "num_threads = 2 with workers = 2: each chunk"),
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


def _alive(procs) -> list[int]:
    return [p.pid for p in procs if p.is_alive()]


def test_workers_through_make_vec_step_envs_attributes_and_close():
    vec = gym.make_vec("DragonFruitPick-v0", num_envs=3, vectorization_mode="vector_entry_point", workers=2)
    assert isinstance(vec, DragonFruitPickVectorEnv) and vec.workers == 2 and vec.num_threads == 1
    procs = list(vec._workers.procs)  # chunk [0, 1] in this process, [2] in worker process 1
    assert len(procs) == 1 and len(_alive(procs)) == 1 and all(p.pid != os.getpid() for p in procs)
    with pytest.raises(RuntimeError, match=r"workers=2.*1 worker process\(es\) and this one.*workers=1"):
        vec.envs
    with pytest.raises(RuntimeError, match=r"sub-environments \[2\] were never reset"):
        vec.step_envs([2], np.zeros((1, 6)))
    vec.reset(seed=0, options={"reset_mask": np.array([True, False, True])})
    rng = np.random.default_rng(3)
    a = rng.uniform(-1, 1, (2, 6))
    out = vec.step_envs([2, 0], a, info_keys=("is_success", "reward_terms"))  # across both workers
    for (obs, r, te, tr, info), i, ai in zip(out, [2, 0], a):
        single = DragonFruitPickEnv()
        single.reset(seed=i)
        o, r1, te1, tr1, info1 = single.step(ai)
        assert np.array_equal(obs, o) and (r, te, tr) == (r1, te1, tr1) and type(r) is float and type(te) is bool
        assert info == {"is_success": info1["is_success"], "reward_terms": info1["reward_terms"]}
    assert vec.get_attr("steps", indices=[0, 2]) == (1, 1) and vec.get_attr("steps", indices=[2]) == (1,)
    vec.set_mix("heavy")
    with pytest.raises(ValueError, match="mix"):  # checked here: the workers stay usable
        vec.set_mix("sideways")
    vec.set_attr("render_mode", None, indices=[1])
    with pytest.raises(AttributeError, match="no_such_thing"):  # the caller's error, nothing broken
        vec.get_attr("no_such_thing")
    with pytest.raises(AttributeError, match="no_such_method"):  # a method looked up before any is called
        vec.call("no_such_method", indices=[0, 2])
    with pytest.raises(RuntimeError, match=r"call reset\(\) before reading steps"):  # sub-env 1 was not reset
        vec.get_attr("steps")
    vec.call("reset", seed=3, indices=[1])  # reset through call: step_envs may step it
    assert vec.step_envs([1], np.zeros((1, 6)))[0][0].shape == (55,)
    _, info = vec.reset(seed=5)
    assert list(info["occlusion_bucket"]) == ["heavy"] * 3
    vec.close()
    assert _alive(procs) == []
    with pytest.raises(RuntimeError, match="closed"):
        vec.reset()


def test_workers_refuse_bad_actions_before_any_worker_steps():
    vec = DragonFruitPickVectorEnv(3, workers=2)
    vec.reset(seed=0)
    before = vec.get_attr("q_cmd")
    bad = np.zeros((3, 6))
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"actions\[2, 3\] \(sub-environment 2, j4\) is nan.*no sub-environment"):
        vec.step(bad)
    with pytest.raises(ValueError, match="finite values"):
        vec.step_envs([0, 2], bad[1:])
    assert vec.get_attr("steps") == (0, 0, 0)  # no worker stepped
    assert all(np.array_equal(b, q) for b, q in zip(before, vec.get_attr("q_cmd")))
    vec.step(np.zeros((3, 6)))
    assert vec.get_attr("steps") == (1, 1, 1)
    vec.close()


@pytest.mark.parametrize("bad, where", [(2, "worker process 1"), (1, "this process")])  # chunks [0, 1], [2]
def test_worker_error_names_the_sub_env_and_leaves_the_vec_env_unusable(bad, where):
    vec = DragonFruitPickVectorEnv(3, workers=2, autoreset_mode="Disabled")
    procs = list(vec._workers.procs)
    vec.reset(seed=0)
    mask = np.arange(3) == bad
    with pytest.raises(WorkerError, match=rf"sub-environment {bad} raised ValueError: reset option 'detect_all' = "
                       rf"'yes'.*in {where}.*unusable") as err:  # fmt: skip
        vec.reset(options={"detect_all": "yes", "reset_mask": mask})
    assert err.value.index == bad and "Traceback" in err.value.remote_traceback
    assert isinstance(err.value.__cause__, ValueError)  # the env's own exception, chained
    for call in (lambda: vec.step(np.zeros((3, 6))), lambda: vec.get_attr("steps"), lambda: vec.set_mix("heavy")):
        with pytest.raises(RuntimeError, match=rf"unusable after an error in one of its chunks: sub-environment {bad}"):
            call()
    vec.close()
    assert _alive(procs) == []


def test_a_dead_worker_is_an_error_and_the_constructor_error_comes_back():
    vec = DragonFruitPickVectorEnv(4, workers=2)
    procs = list(vec._workers.procs)
    vec.reset(seed=0)
    os.kill(procs[0].pid, signal.SIGKILL)  # worker process 1, holding chunk 1
    procs[0].join(10)
    with pytest.raises(WorkerError, match=r"worker process 1 \(sub-environments \[2, 3\]\) ended without a reply"):
        vec.step(np.zeros((4, 6)))
    vec.close()
    assert _alive(procs) == []
    # the env's own construction error, as in-process (v0 refuses living-orchard options); no worker left
    with pytest.raises(ValueError, match="living-orchard options") as err:
        DragonFruitPickVectorEnv(2, workers=2, branches="compliant")
    assert err.value.__cause__ is None  # raised here by chunk 0, before any worker started
    import multiprocessing

    assert [p for p in multiprocessing.active_children() if p.name.startswith("dragonpick-worker")] == []


def test_garbage_collection_stops_the_workers():
    vec = DragonFruitPickVectorEnv(2, workers=2)
    procs = list(vec._workers.procs)
    assert len(_alive(procs)) == 1
    del vec
    gc.collect()
    assert _alive(procs) == []
