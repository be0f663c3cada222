"""PPO throughput with DummyVecEnv against SubprocVecEnv on this machine (same run), for the
training setup (residual over the planner). `python -m eval.benchmarks.vecenv [--steps N]`"""

from __future__ import annotations

import argparse
import time

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from envs.config import PickConfig
from policies.residual import ResidualSpec
from training.wrappers import make_env


def _fn(rank: int):
    def f():
        torch.set_num_threads(1)
        return make_env(PickConfig(), ResidualSpec(scale=0.3), seed=rank)

    return f


def measure(steps: int = 4096, n_envs: int = 2) -> dict[str, float]:
    """PPO throughput [env steps/s] with DummyVecEnv and with SubprocVecEnv after a 1024-step warm-up,
    and their ratio (the basis of training's vec_env default)."""
    torch.set_num_threads(1)
    out = {}
    for name, cls in (("dummy", DummyVecEnv), ("subproc", SubprocVecEnv)):
        vec = VecNormalize(cls([_fn(i) for i in range(n_envs)]), norm_reward=False)
        model = PPO(
            "MlpPolicy",
            vec,
            n_steps=1024,
            batch_size=256,
            n_epochs=5,
            policy_kwargs={"net_arch": [256, 256]},
            device="cpu",
            seed=0,
        )
        model.learn(1024)  # warm up (imports, first planning)
        t = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        out[f"{name}_steps_per_s"] = steps / (time.perf_counter() - t)
        vec.close()
    out["subproc_over_dummy"] = out["subproc_steps_per_s"] / out["dummy_steps_per_s"]
    return out


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Print measure()'s steps/s for both vector envs and return them."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4096)
    ap.add_argument("--envs", type=int, default=2)
    args = ap.parse_args(argv)
    r = measure(args.steps, args.envs)
    print(
        f"PPO with {args.envs} envs: DummyVecEnv {r['dummy_steps_per_s']:.0f} steps/s, "
        f"SubprocVecEnv {r['subproc_steps_per_s']:.0f} steps/s, ratio subproc/dummy {r['subproc_over_dummy']:.2f}"
    )
    return r


if __name__ == "__main__":
    main()
