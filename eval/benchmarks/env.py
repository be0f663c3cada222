"""Environment benchmark: steps/s, resets/s, and the env-step / (mj_step x substeps) overhead ratio of
DragonFruitPick-v0 beside gymnasium's Reacher-v5, measured in the same run on one core.

Both are made with gym.make (what a user steps) and fed the same pre-drawn uniform actions, so the
action sampling is not timed; episodes that end are reset inside the timed loop. Issue 14's goal:
>= 4,500 steps/s, within 1.5 x its own physics.

`python -m eval.benchmarks.env [--steps N] [--json]`
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import mujoco
import numpy as np

import envs  # noqa: F401


def _best(fn, repeat: int = 3) -> float:
    return min(fn() for _ in range(repeat))


def _env_step_time(env: gym.Env, steps: int, seed: int = 0) -> float:
    space = env.action_space
    actions = np.random.default_rng(seed).uniform(space.low, space.high, (steps, *space.shape)).astype(space.dtype)
    env.reset(seed=seed)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return (time.perf_counter() - t) / steps


def _mj_step_time(model: mujoco.MjModel, data: mujoco.MjData, steps: int) -> float:
    t = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return (time.perf_counter() - t) / steps


def _breakdown(env, steps: int, seed: int = 0) -> dict[str, float]:
    """Where a step's time goes [us per step]: the period's rollout (C, physics), resets, the rest (Python)."""
    ctrl, spent = env.controller, {"rollout": 0.0, "reset": 0.0}
    run = ctrl.run

    def timed(period):
        t0 = time.perf_counter()
        run(period)
        spent["rollout"] += time.perf_counter() - t0

    ctrl.run = timed
    try:
        actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 6)).astype(np.float32)
        env.reset(seed=seed)
        t = time.perf_counter()
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                t0 = time.perf_counter()
                env.reset()
                spent["reset"] += time.perf_counter() - t0
        total = time.perf_counter() - t
    finally:
        del ctrl.run
    us = 1e6 / steps
    return {
        "ours_step_us": total * us,
        "ours_rollout_us": spent["rollout"] * us,
        "ours_reset_share_us": spent["reset"] * us,
        "ours_python_us": (total - spent["rollout"] - spent["reset"]) * us,
    }


def measure(steps: int = 2000) -> dict[str, float]:
    """Env steps/s of DragonFruitPick-v0 and of Reacher-v5, each beside its own raw mj_step time so
    the env overhead is a ratio on the same machine; and reset times per occlusion bucket [ms]."""
    ours = gym.make("DragonFruitPick-v0")
    reacher = gym.make("Reacher-v5")
    out: dict[str, float] = {}
    pairs = (("ours", ours, ours.unwrapped.n_sub), ("reacher", reacher, reacher.unwrapped.frame_skip))
    for name, env, substeps in pairs:
        m, d = env.unwrapped.model, env.unwrapped.data
        step = _best(lambda: _env_step_time(env, steps))
        env.reset(seed=1)
        raw = _best(lambda: _mj_step_time(m, d, steps * substeps // 4))
        out[f"{name}_steps_per_s"] = 1.0 / step
        out[f"{name}_mj_step_us"] = raw * 1e6
        out[f"{name}_substeps"] = substeps
        out[f"{name}_ratio"] = step / (raw * substeps)
    v1 = gym.make("DragonFruitPick-v1")
    out["v1_steps_per_s"] = 1.0 / _best(lambda: _env_step_time(v1, steps))
    out["v1_time_over_v0"] = out["ours_steps_per_s"] / out["v1_steps_per_s"]
    out.update(_breakdown(ours.unwrapped, steps))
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
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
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
            f"  goal (issue 14): >= 4500 steps/s ({r['ours_steps_per_s'] / 4500:.2f} of it), "
            f"within 1.5 x physics (now {r['ours_ratio']:.2f} x)"
        )
        print(
            f"  v1 (the camera's detections in the observation): {r['v1_steps_per_s']:.0f} steps/s, "
            f"a step {r['v1_time_over_v0']:.2f} x v0's (issue 15's goal: within 1.3 x)"
        )
        print(
            f"  one step, {r['ours_step_us']:.0f} us: rollout (C) {r['ours_rollout_us']:.0f}, "
            f"Python {r['ours_python_us']:.0f}, resets {r['ours_reset_share_us']:.0f} (per step)"
        )
        print(
            f"  reset: {r['ours_reset_ms']:.2f} ms at the default mix ({r['ours_resets_per_s']:.0f}/s); "
            f"none {r['ours_reset_ms_none']:.2f}, partial {r['ours_reset_ms_partial']:.2f}, "
            f"heavy {r['ours_reset_ms_heavy']:.2f} ms"
        )
    return r


if __name__ == "__main__":
    main()
