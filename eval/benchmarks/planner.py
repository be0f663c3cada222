"""Cost and gain of planner attempts (policies/planner.py `plans`): planning time and the planned
path's run time with 1, 2 and 4 attempts on the same heavy scenes, as ratios to one attempt measured
in the same run, so that numbers compare across machines.

    .venv/bin/python -m eval.benchmarks.planner [--scenes 40] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from envs.config import PickConfig
from envs.picking import DragonFruitPickEnv
from policies.planner import RRTConnectPolicy

ATTEMPTS = (1, 2, 4)


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Measure, print and return mean planning time [s] and path time [s] per number of attempts."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=40, help="heavy scenes (default 40)")
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    if args.scenes < 1:
        ap.error(f"--scenes {args.scenes}, expected >= 1")
    env = DragonFruitPickEnv(PickConfig(mix="heavy"))
    planners = {k: RRTConnectPolicy(plans=k) for k in ATTEMPTS}
    plan_s = {k: [] for k in ATTEMPTS}
    path_s = {k: [] for k in ATTEMPTS}
    for seed in range(args.scenes):
        for k, p in planners.items():
            env.reset(seed=seed)
            p.set_episode_seed(seed)
            t0 = time.perf_counter()
            p.reset(env)
            plan_s[k].append(time.perf_counter() - t0)
            if p.stats()["planned"]:
                path_s[k].append(p.stats()["path_time"])
    res: dict[str, float] = {}
    print(f"{args.scenes} heavy scenes; ratios to 1 attempt, same scenes and run")
    for k in ATTEMPTS:
        res[f"plan_s_{k}"] = float(np.mean(plan_s[k]))
        res[f"path_s_{k}"] = float(np.mean(path_s[k]))
        print(
            f"  {k} attempt(s): planning {res[f'plan_s_{k}'] * 1e3:7.1f} ms "
            f"(x{res[f'plan_s_{k}'] / res['plan_s_1']:.2f}), "
            f"path time {res[f'path_s_{k}']:5.2f} s (x{res[f'path_s_{k}'] / res['path_s_1']:.2f}), "
            f"planned {len(path_s[k])}/{args.scenes}"
        )
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()
