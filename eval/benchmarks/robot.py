"""Speed of the arm's own kinematics and dynamics, each beside MuJoCo's mj_kinematics / mj_inverse
measured in the same run (ratio = ours / MuJoCo's), so that numbers compare across machines.

    .venv/bin/python -m eval.benchmarks.robot [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np

from envs.robot import dynamics, kinematics, load_model, workspace
from envs.robot import params as P


def _rate(fn: Callable[[int], None], n: int, repeat: int = 3) -> float:
    """Best calls/s over `repeat` runs of fn(k) for k in range(n)."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for k in range(n):
            fn(k)
        best = min(best, time.perf_counter() - t0)
    return n / best


def run(quick: bool = False) -> list[dict]:
    """Measure every row; returns [{name, ours, unit, reference, reference_rate, ratio}]."""
    m = load_model()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    n = 500 if quick else 3000
    Q = rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER, (n, 6))
    QD = rng.uniform(-2, 2, (n, 6))
    QDD = rng.uniform(-5, 5, (n, 6))

    def mj_kin(k: int) -> None:
        d.qpos[:] = Q[k]
        mujoco.mj_kinematics(m, d)

    def mj_inv(k: int) -> None:
        d.qpos[:] = Q[k]
        d.qvel[:] = QD[k]
        d.qacc[:] = QDD[k]
        mujoco.mj_inverse(m, d)

    ref_kin = _rate(mj_kin, n)
    ref_inv = _rate(mj_inv, n)
    rows = []

    def row(name: str, ours: float, unit: str, ref_name: str, ref: float) -> None:
        rows.append(dict(name=name, ours=ours, unit=unit, reference=ref_name, reference_rate=ref, ratio=ours / ref))

    n_ws = 100_000 if quick else 1_000_000
    t0 = time.perf_counter()
    workspace.sample_workspace(n_ws, seed=0)
    row(
        f"workspace Monte Carlo (n = {n_ws:.0e})",
        n_ws / (time.perf_counter() - t0),
        "samples/s",
        "mj_kinematics",
        ref_kin,
    )
    row("FK fk(q), single", _rate(lambda k: kinematics.fk(Q[k]), n), "calls/s", "mj_kinematics", ref_kin)

    n_ik = 10 if quick else 40
    targets = kinematics.fk(Q[:n_ik])
    row(
        "IK solve_ik(p, R), single",
        _rate(lambda k: kinematics.solve_ik(targets[k, :3, 3], targets[k, :3, :3]), n_ik, repeat=1),
        "calls/s",
        "mj_kinematics",
        ref_kin,
    )
    row(
        "inverse dynamics, single",
        _rate(lambda k: dynamics.inverse_dynamics(Q[k], QD[k], QDD[k]), n),
        "calls/s",
        "mj_inverse",
        ref_inv,
    )
    t = min(_timed(lambda: dynamics.inverse_dynamics(Q, QD, QDD)) for _ in range(3))
    row(f"inverse dynamics, batch of {n}", n / t, "samples/s", "mj_inverse", ref_inv)
    row("mass matrix, single", _rate(lambda k: dynamics.mass_matrix(Q[k]), n), "calls/s", "mj_inverse", ref_inv)
    return rows


def _timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def format_table(rows: list[dict]) -> str:
    """The rows as a fixed-width table: our rate and unit beside the reference, its calls/s and the ratio."""
    lines = [f"{'what':<38} {'ours':>12} {'unit':<10} {'reference':<14} {'ref calls/s':>12} {'ratio':>8}"]
    for r in rows:
        lines.append(
            f"{r['name']:<38} {r['ours']:>12,.0f} {r['unit']:<10} "
            f"{r['reference']:<14} {r['reference_rate']:>12,.0f} {r['ratio']:>8.4f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    """Run the robot benchmarks, print the table (and write the rows to --json); returns the rows."""
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="fewer samples (workspace at 10^5), for a smoke run")
    ap.add_argument("--json", type=Path, help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    rows = run(quick=args.quick)
    print(f"mujoco {mujoco.__version__}, numpy {np.__version__}")
    print(format_table(rows))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
