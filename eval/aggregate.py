"""From episode records to results: success with Wilson intervals overall, per occlusion bucket and bin,
failure counts, the picking cycle's stages against the paper, and several policies side by side."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from envs.jsonable import jsonable
from eval.episodes import FAILURE_REASONS, SEED_STRIDE, STAGES
from eval.records import EpisodeRecord
from eval.stats import describe, rate, wilson

#: The occlusion buckets of the per-bucket tables, each a row only where records have it ("enclosed":
#: the living mixes' scenes with no clear path, envs.scene.sampler).
BUCKETS = ("none", "partial", "heavy", "enclosed")
#: Bin edges of the occlusion value for the success curve; 0 (nothing in the way) is its own bin.
OCCLUSION_BINS = (0.0, 0.1, 0.25, 0.5, 1.0)
#: Issue 16's goal for the gentle contact rule: this share of the successes below bruise_force.
GENTLE_GOAL = 0.95
#: The overall figures of one policy that the side-by-side comparison carries.
COMPARED_KEYS = (
    "success_rate",
    "success_ci95",
    "collision_rate",
    "hard_collision_rate",
    "mean_time_s",
    "mean_energy",
    "failures",
    "collision_failures_unseen",
)


def occlusion_curve(records: list[EpisodeRecord]) -> list[dict]:
    """Success rate per occlusion bin: [{lo, hi, label, x (mean occlusion), episodes, successes,
    success_rate, ci95}]."""
    occ = np.array([r.occlusion for r in records])
    ok = np.array([r.success for r in records], bool)
    edges = zip(OCCLUSION_BINS[:-1], OCCLUSION_BINS[1:])
    bins = [(0.0, 0.0, "0")] + [(lo, hi, f"({lo:g}, {hi:g}]") for lo, hi in edges]
    out = []
    for lo, hi, label in bins:
        m = (occ == 0) if hi == 0 else (occ > lo) & (occ <= hi)
        n = int(m.sum())
        if n == 0:
            continue
        out.append({"lo": lo, "hi": hi, "label": label, "x": float(occ[m].mean()), **rate(int(ok[m].sum()), n)})
    return out


def cycle_summary(records: list[EpisodeRecord]) -> dict:
    """The picking cycle over the successful approaches: times, J3-J6 torques and energy per stage,
    beside the paper's figures."""
    from envs.robot import params as P

    cyc = [r.cycle for r in records if r.cycle]
    paper = {
        "time_per_fruit_s": P.PAPER_FIELD_TIME_PER_FRUIT,
        "field_success": P.PAPER_FIELD_SUCCESS,
        "j4_peak_torque_planned": dict(zip(("p1", "p2", "p3"), P.PAPER_J4_PEAK_TORQUE_PLANNED)),
        "j4_stage_time_planned_s": dict(zip(("p1", "p2", "p3"), P.PAPER_STAGE_TIME_PLANNED)),
    }
    out: dict[str, Any] = {"episodes": len(cyc), "paper": paper}
    if not cyc:
        return out
    times = [c.cycle_time_s for c in cyc]
    out["cycle_time_s"] = describe(times)
    out["mean_cycle_time_s"] = float(np.mean(times))
    out["time_ratio_to_paper"] = float(np.mean(times)) / P.PAPER_FIELD_TIME_PER_FRUIT
    stages = {}
    for s in STAGES:
        rows = [c.stages[s] for c in cyc]
        peak = np.array([r.peak_torque_j3_j6 for r in rows])
        energy = np.array([r.energy_j3_j6 for r in rows])
        contact = np.array([r.contact for r in rows], bool)
        stages[s] = {
            "mean_time_s": float(np.mean([r.time_s for r in rows])),
            "mean_motion_s": float(np.mean([r.motion_s for r in rows])),
            "peak_torque_j3_j6_mean": jsonable(peak.mean(0)),
            "peak_torque_j3_j6_max": jsonable(peak.max(0)),
            # contact can push a joint to its torque limit: the paper's arm moved in free space
            "peak_torque_j3_j6_mean_contact_free": jsonable(peak[~contact].mean(0)) if (~contact).any() else None,
            "energy_j3_j6_mean": jsonable(energy.mean(0)),
            "energy_total_mean": float(np.mean([r.energy_total for r in rows])),
            "contact_rate": float(np.mean([r.contact for r in rows])),
        }
    out["stages"] = stages
    return out


def gentle_summary(records: list[EpisodeRecord], bruise_force: float) -> dict:
    """The gentle contact rule's figures: how many successes pushed no cladode as hard as
    `bruise_force` (issue 16's goal: at least 95 % of them), the peak push of the successes, and the
    episodes that touched the fruit."""
    ok = [r for r in records if r.success]
    peaks = [r.branch_force_peak for r in ok if r.branch_force_peak is not None]
    below = sum(p < bruise_force for p in peaks)
    return {
        "bruise_force": float(bruise_force),
        "successes": len(ok),
        "successes_below_bruise": int(below),
        "share_below_bruise": below / len(peaks) if peaks else None,
        "goal_share_below_bruise": GENTLE_GOAL,
        "successes_pushing": int(sum(p > 0 for p in peaks)),
        "branch_force_peak_success": describe(peaks),
        "fruit_contact_episodes": int(sum(bool(r.fruit_contact) for r in records)),
    }


def summarize(
    records: list[EpisodeRecord],
    *,
    policy: str,
    spec: str,
    seed: int,
    mix: str,
    workers: int,
    wall_s: float,
    cycle: bool,
    world: dict | None = None,
) -> dict:
    """results.json's content from the per-episode records; `world` (eval.episodes.world_record) is
    recorded after the mix, and with contact="gentle" its `gentle` figures (gentle_summary)."""
    n = len(records)
    k = sum(r.success for r in records)
    lo, hi = wilson(k, n)
    by_bucket = {}
    for b in BUCKETS:
        rows = [r for r in records if r.bucket == b]
        if rows:
            by_bucket[b] = rate(sum(r.success for r in rows), len(rows))
            by_bucket[b]["collision_rate"] = float(np.mean([r.collision for r in rows]))
    fails = Counter(r.failure for r in records if r.failure)
    res: dict[str, Any] = {
        "policy": policy,
        "policy_spec": spec,
        "episodes": n,
        "seed": int(seed),
        "seed_rule": f"episode i resets the env with seed {seed} * {SEED_STRIDE} + i",
        "mix": mix,
        **({"world": world} if world is not None else {}),
        "success_rate": k / n,
        "successes": k,
        "success_ci95": [lo, hi],
        "by_bucket": by_bucket,
        "collision_rate": float(np.mean([r.collision for r in records])),
        "hard_collision_rate": float(np.mean([r.hard_collision for r in records])),
        "mean_time_s": float(np.mean([r.time_s for r in records])),
        "mean_time_success_s": float(np.mean([r.time_s for r in records if r.success])) if k else None,
        "mean_energy": float(np.mean([r.energy for r in records])),
        "failures": {reason: int(fails.get(reason, 0)) for reason in FAILURE_REASONS if fails.get(reason, 0)},
        "collision_failures_unseen": sum(r.failure == "collision" and r.contact_unseen for r in records),
        "success_vs_occlusion": occlusion_curve(records),
    }
    # a planner's search, a planner-free decision, the slowest of its later rounds (policies.via_refine) [s]
    for key in ("planning_time", "decision_time", "refine_time"):
        ts = [t for r in records if isinstance(t := r.policy_stats.get(key), (int, float))]
        if ts:
            res[key] = describe(ts)
    if world is not None and world["fields"].get("contact") == "gentle":
        from envs.config import PickConfig

        res["gentle"] = gentle_summary(records, world["fields"].get("bruise_force", PickConfig.bruise_force))
    if cycle:
        res["cycle"] = cycle_summary(records)
    res["wall"] = {"seconds": wall_s, "workers": workers, "episodes_per_s": n / wall_s if wall_s > 0 else None}
    res["episodes_detail"] = [r.to_json() for r in records]
    return res


def compare_summary(
    results: dict[str, dict], specs: list[str], episodes: int, seed: int, mix: str, world: dict | None = None
) -> dict:
    """compare.json's content from each policy's results (keyed by label, in the order of `specs`);
    `world` as in summarize."""
    labels = list(results)
    first = results[labels[0]]["episodes_detail"]

    def scenes(detail: list[dict]) -> list[tuple]:
        return [(r["seed"], r["occlusion"], r["bucket"]) for r in detail]

    same = all(scenes(res["episodes_detail"]) == scenes(first) for res in results.values())

    def row(res: dict) -> dict:
        d = {k: res[k] for k in COMPARED_KEYS}
        for key in ("planning_time", "decision_time", "refine_time"):
            if key in res:
                d[key] = res[key]
        if "cycle" in res and res["cycle"].get("episodes"):
            d["mean_cycle_time_s"] = res["cycle"]["mean_cycle_time_s"]
        if "gentle" in res:
            d["gentle"] = res["gentle"]
        return d

    return {
        "policies": labels,
        "specs": specs,
        "episodes": episodes,
        "seed": seed,
        "mix": mix,
        **({"world": world} if world is not None else {}),
        "same_scenes": same,
        "overall": {lab: row(r) for lab, r in results.items()},
        "by_bucket": {
            b: {lab: r["by_bucket"][b] for lab, r in results.items() if b in r["by_bucket"]}
            for b in BUCKETS
            if any(b in r["by_bucket"] for r in results.values())
        },
    }
