"""`make demo`: the shipped policy against both baselines on the same scenes, then the paper's
reproductions. Writes everything under runs/demo and prints the tables.

    .venv/bin/python -m eval.demo [--episodes 300] [--out runs/demo] [--workers K]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from eval import paper, runner
from eval.report import compare_markdown
from policies.registry import zoo_entries

SHIPPED = "ppo_best4"


def main(argv: list[str] | None = None) -> int:
    """`make demo`: the shipped policy (if in the zoo) and both baselines on the same episodes, then
    the paper's tables, into --out; 2 on a bad --episodes."""
    ap = argparse.ArgumentParser(prog="python -m eval.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder (default runs/demo)")
    ap.add_argument("--episodes", type=int, default=300, help="episodes per policy (default 300)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    ap.add_argument("--samples", type=int, default=100_000, help="workspace Monte Carlo samples")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        print(f"python -m eval.demo: error: --episodes {args.episodes}, expected >= 1", file=sys.stderr)
        return 2
    specs = ["scripted", "rrt_connect"] + ([SHIPPED] if SHIPPED in zoo_entries() else [])
    cmp = runner.compare(specs, args.episodes, seed=0, mix="default", out=args.out / "compare", workers=args.workers)
    print()
    print("\n".join(line for line in compare_markdown(cmp).splitlines() if not line.startswith("![")))  # no image here
    print()
    paper.main(["--out", str(args.out / "paper"), "--samples", str(args.samples)])
    print(f"\nreports: {args.out / 'compare' / 'compare.md'}, {args.out / 'paper' / 'paper.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
