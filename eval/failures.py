"""Why episodes failed: replays each failed episode of an evaluation on its seed and asks what would
have saved it. An oracle camera (every branch detected, `detect_all`) tells perception failures
apart; other draws of the policy's random planner (OMPL's seed, where the policy has one) tell an
unlucky path from a scene with no path that fits the time limit. Each failure gets one verdict:

- "target out of reach": the camera's estimate of the cut pose has no IK solution;
- "no clear proposal": a planner-free policy (policies.proposals) found none of its K candidates clear
  of the branches it sees, held and gave up, and does not succeed with the oracle camera either;
- "perception": it fails as evaluated, and succeeds when the camera sees every branch;
- "planner draw": it succeeds with another planner seed (and the camera as evaluated);
- "not fixed": neither helps (the policy's own limit, or no path that fits the episode);
- "not reproduced": the replay did not fail (a nondeterminism bug; expected never).

    python -m eval.failures docs/reports/eval_default/rrt_connect --draws 8

Writes DIR/failures.json and DIR/failures.md next to DIR/results.json. An evaluation on a world
(`python -m eval --world`) replays on the config its results recorded (`world`: the fields that differ
from the defaults).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from envs.jsonable import jsonable
from eval.episodes import results_world
from eval.pool import run_tasks
from eval.records import EpisodeRecord, load_results
from eval.report import world_line
from policies.base import seed_episode

#: Planner seed of draw k (1..) of an episode with env seed s: s + k * DRAW_STRIDE.
DRAW_STRIDE = 7_777_777
VERDICTS = ("target out of reach", "perception", "no clear proposal", "planner draw", "not fixed", "not reproduced")


def _draw_seed(seed: int, k: int) -> int:
    return int(seed) + k * DRAW_STRIDE


def _has_draws(spec: str) -> bool:
    """The policy draws random numbers per episode (it has `set_episode_seed`)."""
    from policies.registry import make_policy

    return seed_episode(make_policy(spec), 0)


def analyze(results: dict, draws: int = 8, workers: int | None = None, progress: bool = True) -> dict:
    """The failure analysis of one evaluation (results.json's content)."""
    if draws < 0:
        raise ValueError(f"draws must be >= 0, got {draws}")
    spec, mix = results["policy_spec"], results["mix"]
    world = results_world(results)
    failed = [r for r in map(EpisodeRecord.from_json, results["episodes_detail"]) if not r.success]
    draws = draws if _has_draws(spec) else 0
    tasks, what = [], []
    for r in failed:
        tasks += [(len(tasks), r.seed), (len(tasks) + 1, r.seed, {"detect_all": True})]
        what += [(r.index, "replay"), (r.index, "oracle camera")]
        for k in range(1, draws + 1):
            tasks.append((len(tasks), r.seed, None, _draw_seed(r.seed, k)))
            what.append((r.index, "draw"))
    done = run_tasks(spec, tasks, mix, workers, progress=progress, desc=f"{results['policy']} failures", world=world)
    recs = {rec.index: rec for rec in done}
    rows = {r.index: {"replay": None, "oracle camera": None, "draw": []} for r in failed}
    for tid, (index, kind) in enumerate(what):
        if kind == "draw":
            rows[index]["draw"].append(recs[tid])
        else:
            rows[index][kind] = recs[tid]
    episodes = [_verdict(r, rows[r.index]) for r in failed]
    return {
        "policy": results["policy"],
        "policy_spec": spec,
        "mix": mix,
        **({"world": results["world"]} if world is not None else {}),
        "seed": results["seed"],
        "episodes": results["episodes"],
        "failures": len(failed),
        "draws": draws,
        "draw_rule": f"draw k seeds the policy with the episode's env seed + k * {DRAW_STRIDE}",
        "verdicts": {v: n for v in VERDICTS if (n := sum(e["verdict"] == v for e in episodes))},
        "episodes_detail": episodes,
    }


def _path_time(rec: EpisodeRecord) -> float | None:
    t = rec.policy_stats.get("path_time")
    return float(t) if t and rec.policy_stats.get("planned") else None


def _verdict(r: EpisodeRecord, got: dict[str, Any]) -> dict:
    replay, oracle, draws = got["replay"], got["oracle camera"], got["draw"]
    drawn_times = [t for d in draws if (t := _path_time(d)) is not None]
    if replay.success or replay.failure != r.failure:
        verdict = "not reproduced"
    elif r.failure == "unreachable" and (
        not r.policy_stats.get("no_clear_candidate") or not r.policy_stats.get("ik_exact", True)
    ):
        verdict = "target out of reach"
    elif oracle.success:
        verdict = "perception"
    elif r.policy_stats.get("no_clear_candidate"):
        verdict = "no clear proposal"
    elif any(d.success for d in draws):
        verdict = "planner draw"
    else:
        verdict = "not fixed"
    return {
        "index": r.index,
        "seed": r.seed,
        "bucket": r.bucket,
        "failure": r.failure,
        "contact_unseen": replay.contact_unseen,
        "path_time": _path_time(replay),
        "oracle_camera": {"success": oracle.success, "failure": oracle.failure, "path_time": _path_time(oracle)},
        "draw_successes": sum(d.success for d in draws),
        "draw_path_time_min": min(drawn_times) if drawn_times else None,
        "verdict": verdict,
    }


def _s(t: float | None) -> str:
    return "-" if t is None else f"{t:.1f} s"


def failures_markdown(a: dict) -> str:
    """The Markdown report of analyze(): the verdict counts and one row per failed episode."""
    L = [
        f"# Why {a['policy']} failed",
        "",
        f"{a['failures']} failures in {a['episodes']} episodes (mix `{a['mix']}`, seed {a['seed']}), each replayed"
        f" on its seed, with an oracle camera and with {a['draws']} other planner draws ({a['draw_rule']}).",
        "Path time: the planned path run corner to corner at rest at the joint limits; the episode ends at 15 s.",
        "",
        *([world_line(a["world"]), ""] if "world" in a else []),
        "| verdict | failures |",
        "|---|---|",
    ]
    L += [f"| {v} | {n} |" for v, n in a["verdicts"].items()]
    L += [
        "",
        "| episode | bucket | failure | unseen branch hit | path time | oracle camera | draws that succeed "
        "| shortest drawn path | verdict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for e in a["episodes_detail"]:
        o = e["oracle_camera"]
        oracle = "success" if o["success"] else o["failure"]
        L.append(
            f"| {e['index']} | {e['bucket']} | {e['failure']} | {'yes' if e['contact_unseen'] else 'no'} "
            f"| {_s(e['path_time'])}"
            f" | {oracle} | {e['draw_successes']}/{a['draws']} | {_s(e['draw_path_time_min'])} | {e['verdict']} |"
        )
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    """`python -m eval.failures DIR`: replay the failures of DIR/results.json, write failures.json and
    failures.md beside it; 2 if the results file is missing or not python -m eval's."""
    p = argparse.ArgumentParser(
        prog="python -m eval.failures", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("dir", type=Path, help="an evaluation directory holding results.json (python -m eval --out)")
    p.add_argument("--draws", type=int, default=8, help="other planner seeds per failed episode (default 8)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    try:
        results = load_results(args.dir)
        if args.draws < 0:
            raise ValueError(f"--draws must be >= 0, got {args.draws}")
    except (OSError, ValueError) as e:  # json.JSONDecodeError is a ValueError
        print(f"python -m eval.failures: error: {e}", file=sys.stderr)
        return 2
    a = analyze(results, args.draws, args.workers, progress=not args.no_progress)
    (args.dir / "failures.json").write_text(json.dumps(jsonable(a), indent=2) + "\n")
    (args.dir / "failures.md").write_text(failures_markdown(a))
    print(" ".join(f"{v}: {n}," for v, n in a["verdicts"].items()).rstrip(",") or "no failures")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
