"""`make demo` (interim): reproduce the paper's results into docs/reports and print the tables.

    .venv/bin/python -m eval.demo [--out docs/reports] [--samples 1000000]

Runs eval.paper with its default settings; policy evaluation will be added here later.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from eval import paper


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.demo", description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("docs/reports"), help="report folder (default docs/reports)")
    ap.add_argument("--samples", type=int, default=1_000_000, help="workspace Monte Carlo samples (default 10^6)")
    args = ap.parse_args(argv)
    args_paper = ["--out", str(args.out), "--samples", str(args.samples)]
    paper.main(args_paper)
    print(f"\nreport: {args.out / 'paper.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
