"""Environment benchmark: steps/s, resets/s, and the env-step / (mj_step x substeps) overhead ratio of
DragonFruitPick-v0 beside gymnasium's Reacher-v5, measured in the same run.

`python -m eval.benchmarks.env [--steps N] [--json]`
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import mujoco

import envs  # noqa: F401
from envs.picking import DragonFruitPickEnv


def _best(fn, repeat: int = 3) -> float:
    return min(fn() for _ in range(repeat))


def _env_step_time(env: gym.Env, steps: int, seed: int = 0) -> float:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return (time.perf_counter() - t) / steps


def _mj_step_time(model: mujoco.MjModel, data: mujoco.MjData, steps: int) -> float:
    t = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return (time.perf_counter() - t) / steps


def measure(steps: int = 2000) -> dict[str, float]:
    """Env steps/s of DragonFruitPick-v0 and of Reacher-v5, each beside its own raw mj_step time so
    the env overhead is a ratio on the same machine; and reset times per occlusion bucket [ms]."""
    ours = DragonFruitPickEnv()
    reacher = gym.make("Reacher-v5")
    out: dict[str, float] = {}
    for name, env, substeps in (("ours", ours, ours.n_sub), ("reacher", reacher, reacher.unwrapped.frame_skip)):
        m, d = env.unwrapped.model, env.unwrapped.data
        step = _best(lambda: _env_step_time(env, steps))
        env.reset(seed=1)
        raw = _best(lambda: _mj_step_time(m, d, steps * substeps // 4))
        out[f"{name}_steps_per_s"] = 1.0 / step
        out[f"{name}_mj_step_us"] = raw * 1e6
        out[f"{name}_substeps"] = substeps
        out[f"{name}_ratio"] = step / (raw * substeps)
    n = 300
    t = time.perf_counter()
    for i in range(n):
        ours.reset(seed=10_000 + i)
    out["ours_reset_ms"] = (time.perf_counter() - t) / n * 1e3
    out["ours_resets_per_s"] = 1e3 / out["ours_reset_ms"]
    for bucket in ("none", "partial", "heavy"):
        t = time.perf_counter()
        for i in range(100):
            ours.reset(seed=20_000 + i, options={"bucket": bucket})
        out[f"ours_reset_ms_{bucket}"] = (time.perf_counter() - t) / 100 * 1e3
    out["ratio_ours_over_reacher"] = out["ours_ratio"] / out["reacher_ratio"]
    return out


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Print measure()'s numbers (as JSON with --json) and return them."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    r = measure(args.steps)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print("environment (best of 3, same run)")
        for name in ("ours", "reacher"):
            print(
                f"  {name:8s} {r[f'{name}_steps_per_s']:8.0f} env steps/s   "
                f"mj_step {r[f'{name}_mj_step_us']:6.1f} us x "
                f"{r[f'{name}_substeps']:.0f} substeps   env/physics ratio {r[f'{name}_ratio']:.2f}"
            )
        print(f"  ratio ours / Reacher-v5: {r['ratio_ours_over_reacher']:.2f}")
        print(
            f"  reset: {r['ours_reset_ms']:.2f} ms at the default mix ({r['ours_resets_per_s']:.0f}/s); "
            f"none {r['ours_reset_ms_none']:.2f}, partial {r['ours_reset_ms_partial']:.2f}, "
            f"heavy {r['ours_reset_ms_heavy']:.2f} ms"
        )
    return r


if __name__ == "__main__":
    main()
