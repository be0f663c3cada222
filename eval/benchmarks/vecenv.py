"""PPO throughput on this machine, in one run beside SB3 PPO on Reacher-v5 as the reference: plain
PPO (training/configs/ppo_plain.yaml) on the batched env (its threads, and workers=2) and on
DummyVecEnv, the residual ppo_best4 on both, and the batched vector env alone with 1 and 2 physics
threads and with workers=2: two chunks, this process and one worker process (the issue's "2 against 1":
2 chunks against 1 thread).
`python -m eval.benchmarks.vecenv [--steps N]`

Every PPO is built as training builds it (training.train.make_vec_env, VecNormalize, the config's
PPO settings; Reacher gets ppo_plain's settings and n_envs on a DummyVecEnv), warmed up for one
rollout, then timed over whole rollouts of at least `--steps` env steps. torch runs on 1 thread, as
in training: on 2 cores a second torch thread gained ~8 % on Reacher-v5 and nothing on ppo_plain
batched (1040-1450 against 1450-1520 steps/s, 8 x 256 steps), whose physics threads want both
cores during a rollout.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from envs.picking import DragonFruitPickEnv
from envs.vector import DragonFruitPickVectorEnv
from training.config import TrainConfig
from training.train import make_ppo, make_vec_env

CONFIGS = Path(__file__).resolve().parents[2] / "training" / "configs"


def _ppo(cfg: TrainConfig, vec: VecEnv) -> PPO:
    return make_ppo(cfg, VecNormalize(vec, norm_obs=True, norm_reward=False, clip_obs=10.0))


def ppo_steps_per_s(cfg: TrainConfig, vec: VecEnv, steps: int) -> float:
    """PPO's env steps per second (collection and updates) over whole rollouts of at least `steps`
    steps, after one rollout of warm-up (imports, first planning)."""
    model = _ppo(cfg, vec)
    try:
        rollout = cfg.ppo.n_steps * cfg.n_envs
        model.learn(rollout)
        start = model.num_timesteps
        t = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        return (model.num_timesteps - start) / (time.perf_counter() - t)
    finally:
        model.env.close()


def vector_steps_per_s(n_envs: int, threads: int | None, actions: np.ndarray, workers: int = 1) -> float:
    """DragonFruitPickVectorEnv alone (same-step autoreset), the same seeded actions: env steps/s
    (the worker processes, if any, are started before the timing)."""
    vec = DragonFruitPickVectorEnv(n_envs, num_threads=threads, autoreset_mode=AutoresetMode.SAME_STEP, workers=workers)
    try:
        vec.reset(seed=0)
        for a in actions[:20]:  # warm-up
            vec.step(a)
        vec.reset(seed=0)
        t = time.perf_counter()
        for a in actions:
            vec.step(a)
        return actions.size // 6 / (time.perf_counter() - t)
    finally:
        vec.close()


def singles_steps_per_s(n_envs: int, actions: np.ndarray) -> float:
    """The same steps on n_envs single DragonFruitPickEnv stepped in turn (what DummyVecEnv runs)."""
    envs = [DragonFruitPickEnv() for _ in range(n_envs)]
    for i, env in enumerate(envs):
        env.reset(seed=i)
    t = time.perf_counter()
    for a in actions:
        for env, ai in zip(envs, a):
            _, _, te, tr, _ = env.step(ai)
            if te or tr:
                env.reset()
    return actions.size // 6 / (time.perf_counter() - t)


def measure(steps: int = 8192, repeats: int = 3) -> dict[str, float]:
    """Every throughput [env steps/s] and the ratios (module docstring); the vector env alone is
    timed `repeats` times alternating 1 thread, 2 threads and 2 workers, the median kept."""
    torch.set_num_threads(1)
    plain = TrainConfig.from_yaml(CONFIGS / "ppo_plain.yaml")
    best4 = TrainConfig.from_yaml(CONFIGS / "ppo_best4.yaml")
    n = plain.n_envs
    out: dict[str, float] = {}
    reacher = DummyVecEnv([lambda: gym.make("Reacher-v5") for _ in range(n)])
    reacher.seed(plain.seed)
    out["reacher"] = ppo_steps_per_s(plain, reacher, steps)
    out["plain_batched"] = ppo_steps_per_s(plain, make_vec_env(plain), steps)
    workers = dataclasses.replace(plain, workers=2, threads=None)
    out["plain_workers"] = ppo_steps_per_s(workers, make_vec_env(workers), steps)
    dummy = dataclasses.replace(plain, vec_env="dummy")
    out["plain_dummy"] = ppo_steps_per_s(dummy, make_vec_env(dummy), steps)
    for vec_env in ("batched", "dummy"):
        cfg = dataclasses.replace(best4, vec_env=vec_env)
        out[f"best4_{vec_env}"] = ppo_steps_per_s(cfg, make_vec_env(cfg), steps)
    actions = np.random.default_rng(0).uniform(-1, 1, (max(steps // n, 50), n, 6))
    setups = {"vector_1_thread": (1, 1), "vector_2_threads": (2, 1), "vector_2_workers": (None, 2)}
    runs: dict[str, list[float]] = {key: [] for key in setups}
    for _ in range(repeats):
        for key, (threads, w) in setups.items():
            runs[key].append(vector_steps_per_s(n, threads, actions, workers=w))
    out.update({key: float(np.median(v)) for key, v in runs.items()})
    out["singles_in_turn"] = singles_steps_per_s(n, actions)
    return out


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Print measure()'s throughputs with their ratios to Reacher (PPO) and 1 thread (vector env)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=8192, help="env steps timed per PPO setup (whole rollouts)")
    args = ap.parse_args(argv)
    r = measure(args.steps)
    plain = TrainConfig.from_yaml(CONFIGS / "ppo_plain.yaml")
    best4 = TrainConfig.from_yaml(CONFIGS / "ppo_best4.yaml")
    ref = r["reacher"]
    rows = [
        ("reacher", f"SB3 PPO, Reacher-v5, DummyVecEnv x{plain.n_envs} (ppo_plain's PPO settings)"),
        ("plain_batched", f"ppo_plain, batched x{plain.n_envs}, {plain.threads} threads"),
        ("plain_workers", f"ppo_plain, batched x{plain.n_envs}, workers=2"),
        ("plain_dummy", f"ppo_plain, DummyVecEnv x{plain.n_envs}"),
        ("best4_batched", f"ppo_best4 (residual), batched x{best4.n_envs}"),
        ("best4_dummy", f"ppo_best4 (residual), DummyVecEnv x{best4.n_envs}"),
    ]
    print(f"PPO env steps/s, {args.steps} steps each, torch 1 thread; ratio to Reacher-v5 in this run")
    for key, label in rows:
        print(f"  {label:<62} {r[key]:7.0f} steps/s  x{r[key] / ref:.2f}")
    print(f"  batched / dummy: ppo_plain x{r['plain_batched'] / r['plain_dummy']:.2f}, "
          f"ppo_best4 x{r['best4_batched'] / r['best4_dummy']:.2f}")  # fmt: skip
    one, two = r["vector_1_thread"], r["vector_2_threads"]
    print(f"DragonFruitPickVectorEnv x{plain.n_envs} alone, same actions (median of 3): 1 thread {one:.0f} "
          f"steps/s, 2 threads {two:.0f} steps/s, ratio 2/1 x{two / one:.2f}; "
          f"{plain.n_envs} single envs in turn {r['singles_in_turn']:.0f} steps/s")  # fmt: skip
    w2 = r["vector_2_workers"]
    print(f"DragonFruitPickVectorEnv x{plain.n_envs} alone, same actions (median of 3): workers=2 "
          f"(2 chunks, 1 thread each) {w2:.0f} steps/s, ratio workers=2 / 1 thread x{w2 / one:.2f}")  # fmt: skip
    return r


if __name__ == "__main__":
    main()
