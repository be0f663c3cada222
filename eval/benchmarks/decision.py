"""Cost of a planner-free decision (policies/proposals.py) on heavy DragonFruitPick-v1 scenes: the
exact IK, the proposal network's forward pass with the numpy loader, and the whole decision (IK,
network, predictions, checks) with the shipped network and with uniform proposals at the same K, and
the slowest of the later rounds of its `+refine` spec (policies.via_refine) per scene; each beside one
env step measured in the same run, so that the ratios compare across machines.

    .venv/bin/python -m eval.benchmarks.decision [--scenes 100] [--policy proposal_ppo8] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from envs.config import PickConfig
from envs.picking import DragonFruitPickV1Env
from eval.stats import describe
from policies.proposals import ProposalPolicy, uniform_proposals
from policies.registry import make_policy


def _time(f, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Measure, print and return the costs [s] (mean, p95) and their ratios to one env step."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=100, help="heavy scenes (default 100)")
    ap.add_argument("--policy", default="proposal_ppo8", help="the proposal policy (zoo name or .npz)")
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    if args.scenes < 1:
        ap.error(f"--scenes {args.scenes}, expected >= 1")
    net_policy = make_policy(args.policy)
    k = net_policy.via.k
    policies = {"network": net_policy, "uniform": ProposalPolicy(uniform_proposals, k, f"uniform{k}")}
    env = DragonFruitPickV1Env(PickConfig(mix="heavy"))
    for pol in policies.values():  # warm-up: the compiled code's cache is loaded on first use
        obs, _ = env.reset(seed=args.scenes)
        pol.reset(env)
        pol.act(obs)
    refined = make_policy(args.policy + "+refine")
    rounds = 1 + max(len(refined.via.refine.polish), len(refined.via.refine.rescue))
    times: dict[str, list[float]] = {
        "ik": [],
        "network": [],
        "decision_network": [],
        "decision_uniform": [],
        "refine_round_network": [],
    }
    steps = []
    for seed in range(args.scenes):
        for name, pol in policies.items():
            obs, _ = env.reset(seed=seed)
            pol.set_episode_seed(seed)
            pol.reset(env)
            pol.act(obs)
            times[f"decision_{name}"].append(pol.stats()["decision_time"])
        obs, _ = env.reset(seed=seed)
        refined.set_episode_seed(seed)
        refined.reset(env)
        for _ in range(rounds):  # the first decision, then one later round per step
            obs, _, term, trunc, _ = env.step(refined.act(obs))
            if term or trunc:
                break
        times["refine_round_network"].append(refined.stats().get("refine_time", 0.0))
        obs, _ = env.reset(seed=seed)
        via, cam = net_policy.via, env.camera_target
        times["ik"].append(_time(lambda: via.ik.solve_target(cam), 5))
        times["network"].append(_time(lambda: net_policy.mlp(obs), 20))
        steps.append(_time(lambda: env.step(np.zeros(6)), 5))  # the arm holds: 5 steady steps
    step = float(np.mean(steps))
    res: dict[str, float] = {"env_step_s": step}
    print(f"{args.scenes} heavy scenes, K = {k}; an env step (the arm at rest) {step * 1e3:.3f} ms in this run")
    for name, ts in times.items():
        d = describe(ts)
        res[f"{name}_mean_s"], res[f"{name}_p95_s"] = d["mean"], d["p95"]
        print(
            f"  {name:20s} mean {d['mean'] * 1e3:7.3f} ms  p95 {d['p95'] * 1e3:7.3f} ms  "
            f"(x{d['mean'] / step:.2f} / x{d['p95'] / step:.2f} of an env step)"
        )
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()
