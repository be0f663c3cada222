"""The SB3 adapter over the batched env (training.sb3_vec): DummyVecEnv's semantics, the residual
composed as ResidualWrapper composes it, and PPO trained on it the same as on DummyVecEnv."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from envs.picking import DragonFruitPickEnv
from policies.learned import load_policy
from policies.residual import ResidualSpec
from training.config import TrainConfig
from training.sb3_vec import BatchedVecEnv
from training.train import main, make_vec_env, train
from training.wrappers import make_env

CONFIGS = Path(__file__).resolve().parents[2] / "training" / "configs"
#: hard contacts end episodes early (terminated), the others run to max_steps (truncated)
QUICK = {"mix": "heavy", "max_steps": 20, "hard_contact_force": 0.01}


def _greedy(obs: np.ndarray) -> np.ndarray:
    """Env 0 runs straight at the camera's IK goal (into branches: terminations), the others hold
    still (truncations)."""
    a = np.zeros((len(obs), 6), np.float32)
    a[0] = np.clip(obs[0, 18:24] * 10, -1, 1)
    return a


def test_steps_like_dummy_vec_env_of_the_single_env():
    seeds = [7, 8]
    vec = BatchedVecEnv(2, QUICK, num_threads=2, seeds=seeds)
    singles = [DragonFruitPickEnv(QUICK) for _ in seeds]
    for env, s in zip(singles, seeds):  # the construction's seeded reset, as make_env does
        env.reset(seed=s)
    vec.seed(3)
    obs = vec.reset()
    want = np.stack([env.reset(seed=3 + i)[0] for i, env in enumerate(singles)])
    assert obs.dtype == np.float32 and np.array_equal(obs, want)
    assert [info["occlusion_bucket"] for info in vec.reset_infos] == ["heavy", "heavy"]
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(60):
        actions = _greedy(obs)
        obs, rewards, dones, infos = vec.step(actions)
        assert rewards.dtype == np.float32 and dones.dtype == bool
        for i, env in enumerate(singles):
            o, r, te, tr, info = env.step(actions[i])
            assert rewards[i] == np.float32(r) and dones[i] == (te or tr)
            assert infos[i]["TimeLimit.truncated"] == (tr and not te)
            assert infos[i]["is_success"] == info["is_success"] and infos[i]["collision"] == info["collision"]
            if te or tr:
                ends["terminated" if te else "truncated"] += 1
                assert np.array_equal(infos[i]["terminal_observation"], o)
                o, _ = env.reset()  # the obs after done is the next episode's first
            else:
                assert "terminal_observation" not in infos[i]
            assert np.array_equal(obs[i], o)
    assert ends["terminated"] >= 1 and ends["truncated"] >= 1
    vec.close()


def test_attributes_methods_and_full_infos():
    vec = BatchedVecEnv(2, {"max_steps": 5}, num_threads=1, info_keys=None)
    assert vec.get_attr("render_mode") == [None, None] and vec.env_is_wrapped(DummyVecEnv) == [False, False]
    vec.env_method("set_mix", "heavy")  # the curriculum's call
    vec.set_attr("render_mode", None, indices=[1])
    vec.seed(0)
    vec.reset()
    assert [info["occlusion_bucket"] for info in vec.reset_infos] == ["heavy", "heavy"]
    _, _, _, infos = vec.step(np.zeros((2, 6), np.float32))
    single = DragonFruitPickEnv({"max_steps": 5, "mix": "heavy"})
    single.reset(seed=0)
    _, _, _, _, info = single.step(np.zeros(6, np.float32))
    assert infos[0].keys() - {"TimeLimit.truncated"} == info.keys()
    assert infos[0]["reward_terms"] == info["reward_terms"] and np.array_equal(
        infos[0]["peak_torque"], info["peak_torque"]
    )
    vec.close()


def _run(vec, steps: int):
    """(obs, rewards, dones, terminal observations) of `steps` seeded-random steps after reset."""
    vec.seed(11)
    out = [vec.reset()]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, r, d, infos = vec.step(rng.uniform(-1, 1, (vec.num_envs, 6)).astype(np.float32))
        out += [obs, r, d] + [info["terminal_observation"] for info in infos if "terminal_observation" in info]
    return out


def test_residual_composes_like_dummy_vec_env_of_residual_wrappers():
    # OMPL's generator is process-wide: each vec env runs its whole episode stream in turn, from
    # the same seeded state (the constructions' seeded resets), as each training run does
    spec = ResidualSpec.with_corners("checked", 0.3, 0.006, True, 0.03, 1)
    cfg, kw, seeds = {**QUICK, "max_steps": 25}, {"path_shaping": True, "penalty": 0.05}, [4, 5]
    dummy = DummyVecEnv([lambda s=s: make_env(cfg, spec, s, monitor=False, **kw) for s in seeds])
    want = _run(dummy, 60)
    vec = BatchedVecEnv(2, cfg, num_threads=2, residual=spec, seeds=seeds, **kw)
    assert vec.observation_space == dummy.observation_space
    plans = [0, 0]
    for i, r in enumerate(vec.residual):  # count the follower's planning calls
        reset = r.composer.planner.reset

        def counted(view, i=i, reset=reset):
            plans[i] += 1
            return reset(view)

        r.composer.planner.reset = counted
    got = _run(vec, 60)
    assert len(got) == len(want) and all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(got, want))
    ends = np.sum([x for x in got if x.dtype == bool], axis=0)  # episodes ended per sub-env
    assert ends.min() >= 2 and plans == list(1 + ends)  # planning once per episode: the reset and one per end
    vec.close()


def _same_info(a: dict, b: dict) -> bool:
    """Equal infos but VecMonitor's episode wall time."""
    a, b = dict(a), dict(b)
    for info in (a, b):
        if "episode" in info:
            info["episode"] = {k: v for k, v in info["episode"].items() if k != "t"}
    return a.keys() == b.keys() and all(
        np.array_equal(a[k], b[k]) if isinstance(a[k], np.ndarray) else a[k] == b[k] for k in a
    )


def test_workers_give_the_same_steps_as_in_process():
    # both through training's make_vec_env (VecMonitor over BatchedVecEnv): the config's workers reach it
    vecs = [
        make_vec_env(TrainConfig(n_envs=3, residual=False, threads=1, workers=w, seed=2, env=QUICK)) for w in (1, 2)
    ]
    assert vecs[1].venv.vec.workers == 2 and vecs[0].venv.vec.workers == 1
    assert vecs[1].get_attr("render_mode") == [None] * 3
    runs = []
    for vec in vecs:
        vec.seed(5)
        out = [(vec.reset(), [dict(info) for info in vec.reset_infos])]
        rng = np.random.default_rng(1)
        for t in range(300):
            if t == 100:
                vec.env_method("set_mix", "clear")  # the curriculum's call
            out.append(vec.step(rng.uniform(-1, 1, (3, 6)).astype(np.float32)))
        runs.append(out)
        vec.close()
    (obs1, rinfos1), (obs2, rinfos2) = runs[0][0], runs[1][0]
    assert np.array_equal(obs1, obs2) and all(_same_info(a, b) for a, b in zip(rinfos1, rinfos2))
    ends = 0
    for (o1, r1, d1, i1), (o2, r2, d2, i2) in zip(runs[0][1:], runs[1][1:]):
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and r2.dtype == np.float32
        assert np.array_equal(d1, d2) and all(_same_info(a, b) for a, b in zip(i1, i2))
        ends += d1.sum()
    assert ends >= 10 and {"is_success", "collision", "episode"} <= set().union(*(i.keys() for i in i2))


def test_residual_and_bad_workers_are_refused():
    spec = ResidualSpec.with_corners("checked", 0.3, 0.006, True, 0.03, 1)
    with pytest.raises(ValueError, match=r"residual with workers = 2: the residual's planner reads the env objects"):
        BatchedVecEnv(2, QUICK, residual=spec, workers=2)
    vec = BatchedVecEnv(2, QUICK, workers=2)
    with pytest.raises(RuntimeError, match="workers=2"):  # no env objects here for code that needs them
        vec.envs
    vec.close()
    for kw, match in [
        ({"residual": True, "workers": 2}, "'workers' = 2: the residual's planner"),
        ({"vec_env": "dummy", "workers": 2}, "'workers' = 2: worker processes are the batched env's"),
        ({"n_envs": 2, "workers": 3}, "'workers' = 3: expected at most n_envs = 2"),
        ({"threads": 2, "workers": 2}, "'workers' = 2: each worker steps its chunk on 1 thread"),
        ({"workers": 0}, r"'workers' = 0, expected an integer in \[1, 64\]"),
        ({"workers": True}, "'workers' = True"),
    ]:
        with pytest.raises(ValueError, match=match):
            TrainConfig(**{"residual": False, **kw}).validate()


SHORT = {
    "name": "same",
    "total_steps": 384,
    "n_envs": 2,
    "eval_every": 1_000_000,
    "eval_episodes": 0,
    "checkpoint_every": 1_000_000,
    "curriculum": {"enabled": True, "window": 2, "threshold": 0.0},  # set_mix calls during the run
    "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 2},
    "env": {"max_steps": 40},
}


@pytest.mark.parametrize("residual", [False, True])
def test_ppo_trains_the_same_policy_on_batched_and_dummy(tmp_path, residual):
    params = {}
    for vec_env in ("dummy", "batched"):
        cfg = TrainConfig.from_dict({**SHORT, "vec_env": vec_env, "residual": residual, "threads": 2})
        out = tmp_path / vec_env
        summary = train(cfg, out)
        assert summary["steps"] == 384
        model = PPO.load(out / "checkpoints" / "latest.zip", device="cpu")
        norm = VecNormalize.load(str(out / "checkpoints" / "vecnormalize.pkl"), DummyVecEnv([lambda: make_env(
            cfg.env_config(), cfg.residual_spec() if residual else None, 0, monitor=False)]))  # fmt: skip
        params[vec_env] = [p.detach().numpy() for p in model.policy.parameters()] + [
            norm.obs_rms.mean,
            norm.obs_rms.var,
        ]
    assert all(np.array_equal(a, b) for a, b in zip(params["dummy"], params["batched"]))
    assert not np.allclose(params["dummy"][-2], 0)  # the statistics saw observations


def test_ppo_plain_smoke_run_through_the_entry_point(tmp_path):
    raw = yaml.safe_load((CONFIGS / "ppo_plain.yaml").read_text())
    assert raw["vec_env"] == "batched" and raw["residual"] is False
    cfg = tmp_path / "plain.yaml"
    cfg.write_text(yaml.safe_dump({**raw, "eval_every": 4096, "eval_episodes": 1}))
    out = tmp_path / "run"
    assert main(["--config", str(cfg), "--out", str(out), "--total-steps", "4096"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 4096 and summary["kind"] == "direct" and summary["config"]["vec_env"] == "batched"
    assert load_policy(out / "policy.npz").kind == "direct"
    assert (out / "learning_curve.csv").read_text().splitlines()[1].startswith("4096,")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logs = EventAccumulator(str(next((out / "tb").glob("ppo_*")))).Reload()
    for tag in ("train/value_loss", "train/policy_gradient_loss", "train/entropy_loss", "rollout/ep_rew_mean"):
        values = [e.value for e in logs.Scalars(tag)]
        assert values and np.all(np.isfinite(values)), tag


def test_a_v1_run_records_its_env_and_the_residual_refuses_v1(tmp_path):
    from training.config import TrainConfig

    raw = yaml.safe_load((CONFIGS / "ppo_plain.yaml").read_text())
    small = {**raw, "env_version": "v1", "n_envs": 2, "eval_every": 10**6, "eval_episodes": 0}
    small["ppo"] = {**raw["ppo"], "n_steps": 64, "batch_size": 64}
    cfg = tmp_path / "v1.yaml"
    cfg.write_text(yaml.safe_dump(small))
    assert main(["--config", str(cfg), "--out", str(tmp_path / "run"), "--total-steps", "128"]) == 0
    pol = load_policy(tmp_path / "run" / "policy.npz")
    assert (pol.env_id, pol.env_version, pol.obs_dim) == ("DragonFruitPick-v1", "v1", 171)
    with pytest.raises(ValueError, match="env_version' = 'v1' with residual: true"):
        TrainConfig(env_version="v1", residual=True).validate()
    with pytest.raises(ValueError, match="env_version' = 'v2', expected v0 or v1"):
        TrainConfig(env_version="v2").validate()
