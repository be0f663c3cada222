"""`make bench`: every benchmark, each printing ratios against a reference measured in the same run.

Run as::

    .venv/bin/python -m eval.bench [--quick] [--only robot,trapezoid,env,deploy,vecenv,planner,decision,firmware]
"""

from __future__ import annotations

import argparse
import importlib

BENCHES = ("robot", "trapezoid", "env", "deploy", "vecenv", "planner", "decision", "firmware")


def main(argv: list[str] | None = None) -> int:
    """Run the chosen benchmarks one after another (`--quick`: their short variants); 0 when all ran."""
    ap = argparse.ArgumentParser(prog="python -m eval.bench", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions where a benchmark supports it")
    ap.add_argument("--only", help="comma-separated subset of " + ",".join(BENCHES))
    args = ap.parse_args(argv)
    names = args.only.split(",") if args.only else list(BENCHES)
    for name in names:
        if name not in BENCHES:
            ap.error(f"unknown benchmark {name!r}, expected one of {BENCHES}")
        print(f"\n== {name} ==", flush=True)
        try:
            mod = importlib.import_module(f"eval.benchmarks.{name}")
        except ImportError as e:  # vecenv trains PPO: it needs the train extra, a robot host has none
            print(f"skipped: {e} (install the train extra: pip install -e '.[train]')", flush=True)
            continue
        quick = {
            "robot": ["--quick"],
            "trapezoid": ["--quick"],
            "env": ["--steps", "500"],
            "vecenv": ["--steps", "2048"],
            "planner": ["--scenes", "10"],
            "decision": ["--scenes", "20"],
            "firmware": ["--repeats", "2"],
        }
        mod.main(quick.get(name, []) if args.quick else [])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
