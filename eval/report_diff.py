"""Per-seed outcomes of the committed reports against regenerated ones: did a change alter behaviour?

    python -m eval.report_diff [--rev REV] [--reports docs/reports]

For every results.json under --reports, each episode's outcome fields (OUTCOME) in the working tree
are compared with git REV's (default HEAD); failures.json verdicts too. Timing fields may differ.
Prints one line per file and exits 1 when any outcome differs, 0 when none does.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

#: What an episode's outcome is: what happened, not how long it took to compute.
OUTCOME = (
    "seed", "success", "failure", "steps", "bucket", "collision", "hard_collision", "contact_unseen",
    "terminated", "truncated", "cycle",
)  # fmt: skip


def outcome_mismatches(old: dict[str, Any], new: dict[str, Any]) -> list[int]:
    """Indices of the episodes whose outcome differs between two results.json objects (a different
    episode count counts every missing or extra episode)."""
    eo, en = old.get("episodes_detail", []), new.get("episodes_detail", [])
    bad = [i for i, (a, b) in enumerate(zip(eo, en)) if any(a.get(k) != b.get(k) for k in OUTCOME)]
    return bad + list(range(min(len(eo), len(en)), max(len(eo), len(en))))


def _committed(rev: str, path: Path) -> dict[str, Any] | None:
    """The file's JSON at git revision rev, None if it did not exist there."""
    out = subprocess.run(["git", "show", f"{rev}:{path.as_posix()}"], capture_output=True, text=True)
    return json.loads(out.stdout) if out.returncode == 0 else None


def main(argv: list[str] | None = None) -> int:
    """Compare every report under --reports with git --rev; exit 1 if an outcome differs."""
    ap = argparse.ArgumentParser(prog="python -m eval.report_diff", description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="HEAD", help="git revision of the committed reports (default HEAD)")
    ap.add_argument("--reports", type=Path, default=Path("docs/reports"), help="folder of the reports")
    args = ap.parse_args(argv)
    if not args.reports.is_dir():
        print(f"error: --reports {args.reports} is not a folder", file=sys.stderr)
        return 2
    differing = 0
    for path in sorted(args.reports.rglob("results.json")) + sorted(args.reports.rglob("failures.json")):
        old, new = _committed(args.rev, path), json.loads(path.read_text())
        if old is None:
            print(f"{path}: new (not in {args.rev})")
            continue
        if path.name == "failures.json":
            same = old.get("verdicts") == new.get("verdicts") and old.get("failures") == new.get("failures")
            print(f"{path}: verdicts {'unchanged' if same else 'DIFFER'} {new.get('verdicts')}")
            differing += not same
            continue
        bad = outcome_mismatches(old, new)
        n = len(new.get("episodes_detail", []))
        print(f"{path}: {n} episodes, {len(bad)} with another outcome{' ' + str(bad[:10]) if bad else ''}")
        differing += len(bad)
    print(f"report_diff against {args.rev}: {differing} differing")
    return 1 if differing else 0


if __name__ == "__main__":
    sys.exit(main())
