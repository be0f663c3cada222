"""Speed of the motion law (envs/robot/trapezoid.py) beside ruckig's offline calculation of the same
segments, measured in the same run (ratio = ours / ruckig's), so that numbers compare across machines.

    .venv/bin/python -m eval.benchmarks.trapezoid [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from envs.robot import params as P
from envs.robot.trapezoid import plan, plan_batch

N_SAMPLES = 100  # points sampled per segment


def _best(fn: Callable[[], None], repeat: int) -> float:
    """Best wall time in seconds of `repeat` calls of fn()."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _ruckig_inputs(q0: np.ndarray, q1: np.ndarray) -> list[InputParameter]:
    inputs = []
    for a, b in zip(q0, q1):
        inp = InputParameter(6)
        inp.current_position = a.tolist()
        inp.current_velocity = [0.0] * 6
        inp.current_acceleration = [0.0] * 6
        inp.target_position = b.tolist()
        inp.target_velocity = [0.0] * 6
        inp.target_acceleration = [0.0] * 6
        inp.max_velocity = P.V_MAX.tolist()
        inp.max_acceleration = P.A_MAX.tolist()
        inp.max_jerk = [math.inf] * 6  # acceleration-limited (second-order) profiles
        inp.synchronization = Synchronization.Phase
        inputs.append(inp)
    return inputs


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Measure, print and return the timings (µs per segment) and their ratios to ruckig."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer segments and repeats")
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    m = 1_000 if args.quick else 10_000
    m_single = 200 if args.quick else 2_000
    repeat = 3 if args.quick else 5

    rng = np.random.default_rng(0)
    q0 = rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER, (m, 6))
    q1 = rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER, (m, 6))
    frac = np.linspace(0.0, 1.0, N_SAMPLES)

    def single_plan() -> None:
        for i in range(m_single):
            plan(q0[i], q1[i])

    def single_plan_sample() -> None:
        for i in range(m_single):
            seg = plan(q0[i], q1[i])
            seg.sample(frac * seg.duration)

    # Re-planning from a moving state: the state halfway along each segment, to the next target.
    mids = []
    for i in range(m_single):
        seg = plan(q0[i], q1[i])
        mids.append(seg.sample(0.5 * seg.duration)[:2])

    def single_replan() -> None:
        for i in range(m_single):
            plan(mids[i][0], q0[i], v0=mids[i][1])

    def batch_plan() -> None:
        plan_batch(q0, q1)

    def batch_plan_sample() -> None:
        b = plan_batch(q0, q1)
        b.sample(b.duration[:, None] * frac)

    otg = Ruckig(6, 0.001)
    inputs = _ruckig_inputs(q0, q1)
    trajs = [Trajectory(6) for _ in range(m)]

    def ruckig_calc() -> None:
        for inp, traj in zip(inputs, trajs):
            otg.calculate(inp, traj)

    us = 1e6
    res = {
        "plan_us": _best(single_plan, repeat) / m_single * us,
        "plan_sample_us": _best(single_plan_sample, repeat) / m_single * us,
        "replan_moving_us": _best(single_replan, repeat) / m_single * us,
        "batch_plan_us": _best(batch_plan, repeat) / m * us,
        "batch_plan_sample_us": _best(batch_plan_sample, repeat) / m * us,
        "ruckig_calculate_us": _best(ruckig_calc, repeat) / m * us,
    }
    ref = res["ruckig_calculate_us"]
    for k in ("plan_us", "plan_sample_us", "replan_moving_us", "batch_plan_us", "batch_plan_sample_us"):
        res[k.removesuffix("_us") + "_ratio"] = res[k] / ref

    # The same segments' durations: ours (tick 0) against ruckig's phase-synchronized ones.
    assert all(otg.calculate(inp, traj) == Result.Working for inp, traj in zip(inputs, trajs))
    ours = plan_batch(q0, q1, tick=0.0).duration
    theirs = np.array([t.duration for t in trajs])
    excess = ours - theirs
    res["duration_equal_fraction"] = float(np.mean(np.abs(excess) <= 1e-9 * theirs))
    res["duration_excess_max_s"] = float(excess.max())
    res["duration_shortfall_max_s"] = float(max(-excess.min(), 0.0))

    print(f"motion law, 6 joints, {N_SAMPLES} samples per segment; reference: ruckig calculate")
    rows = [
        ("plan (single, from Python)", "plan"),
        (f"plan + sample {N_SAMPLES} points (single)", "plan_sample"),
        ("re-plan from a moving state (single)", "replan_moving"),
        (f"plan_batch ({m} segments)", "batch_plan"),
        (f"plan_batch + sample {N_SAMPLES} points", "batch_plan_sample"),
    ]
    for label, key in rows:
        print(f"  {label:40s} {res[key + '_us']:9.3f} us/segment  ours/ruckig {res[key + '_ratio']:7.2f}")
    print(f"  {'ruckig Ruckig(6, 0.001).calculate':40s} {ref:9.3f} us/segment")
    print(
        f"  durations (tick 0) equal to ruckig's phase-synchronized ones in "
        f"{100 * res['duration_equal_fraction']:.1f} % of segments;\n"
        f"  longest excess {res['duration_excess_max_s']:.4f} s (straight line kept), "
        f"largest shortfall {res['duration_shortfall_max_s']:.2e} s"
    )
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()
