"""Evaluate picking policies on DragonFruitPick-v0: success under occlusion, failure reasons, time,
energy and torques, optionally the paper's whole picking cycle; baselines side by side.

Seeds. Episode i of a run with seed S resets the environment with seed `S * 100003 + i`
(`episode_seed`). The scene, the camera's noise and dropouts all come from that seed and do not depend
on what the policy does, so every policy sees the same scenes on the same seeds, and a run gives the
same per-episode results whether it runs in one process or in many.

Per episode (`episodes_detail` in results.json): seed, success, bucket (measured occlusion bucket),
occlusion value (and its view / path parts), collision (any arm contact during the episode),
hard_collision, contact_unseen (the arm touched a branch the camera did not detect), time_s (env
steps * control_dt until the episode ended), energy [J], peak torques (J1..J6), the final pose
errors, the failure reason and the policy's own stats (planning_time, path_time, ...).

A randomized policy is reproducible per episode only if it draws from a generator seeded per episode:
the runner calls `policy.set_episode_seed(seed)` (the episode's env seed) before `reset` where a
policy has that method.

Failure reasons of an episode that did not succeed, first match wins:
  1. "collision"    a hard collision ended it, or the arm touched the world at any step;
  2. "unreachable"  the policy's stats say `unreachable` (no IK solution / no plan);
  3. "target_lost"  the stem was hidden (where the env exposes a `stem_hidden` flag), or the camera
                    had no valid detection at the end (info camera_valid False);
  4. "timeout"      the episode was truncated at max_steps;
  5. "other"        it ended otherwise (terminated without success or hard collision).
Collision comes first because it is what physically happened; unreachable before the others because
a policy that gave up explains the timeout that follows. Note that camera dropouts are random per
step (VisionConfig.dropout, more under occlusion), so some timeouts end on a dropped frame and count
as target_lost.

The picking cycle (`cycle=True`, the paper's Sec. 2.3 / 5.2.2): after a successful approach (p1, by
the policy under test, which ends once the arm has come to rest at the pick pose) the environment's
lower controller runs the rest with the trapezoid law: the cut (J6 +90 deg and back; -90 deg where +90
would pass the J6 limit), p2 to the placement pose params.Q_PLACE, p3 back to params.Q_PRE_PICK. Each stage reports its time (trapezoid duration plus a
SETTLE_S settle), J3-J6 peak torque and energy; the cycle time is their sum (arm motion only: no
detection, claw closing or chassis time, which the paper's 42.4 s per fruit includes).

Timing fields (wall clock, not reproducible): `wall` in results.json, per-episode `wall_s`, and the
policy stats' `planning_time`; `strip_timing` removes them.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from envs.jsonable import jsonable as _jsonable
from eval.stats import describe, rate, wilson
from policies.base import seed_episode

SEED_STRIDE = 100003
FAILURE_REASONS = ("collision", "unreachable", "target_lost", "timeout", "other")
BUCKETS = ("none", "partial", "heavy")
#: Bin edges of the occlusion value for the success curve; 0 (nothing in the way) is its own bin.
OCCLUSION_BINS = (0.0, 0.1, 0.25, 0.5, 1.0)
SETTLE_S = 0.1  # s of hold after each cycle stage's trapezoid, counted in the stage time
CUT_ANGLE = math.pi / 2  # J6 turn of the cut (Sec. 2.3: "Joint 6 is actuated to rotate and cut")
TIMING_KEYS = frozenset({"wall", "wall_s", "planning_time"})
STAGES = ("p1", "cut", "p2", "p3")


def episode_seed(seed: int, index: int) -> int:
    """Environment seed of episode `index` in a run with seed `seed`."""
    return int(seed) * SEED_STRIDE + int(index)


def strip_timing(obj: Any) -> Any:
    """A copy of a results structure without its wall-clock fields (TIMING_KEYS)."""
    if isinstance(obj, dict):
        return {k: strip_timing(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [strip_timing(v) for v in obj]
    return obj


def failure_reason(success: bool, hard: bool, contact: bool, unreachable: bool, target_lost: bool, truncated: bool) -> str | None:
    """The failure reason of an episode (module docstring for the precedence); None on success."""
    if success:
        return None
    if hard or contact:
        return "collision"
    if unreachable:
        return "unreachable"
    if target_lost:
        return "target_lost"
    if truncated:
        return "timeout"
    return "other"


# -- one process: an environment and a policy, built once -----------------------------------------
class EpisodeRunner:
    """Runs episodes of one policy in one environment (both built once, reused for every episode)."""

    def __init__(self, spec: str, mix: str = "default", cycle: bool = False):
        import envs  # noqa: F401  (registers the id)
        from envs.config import PickConfig
        from envs.picking import DragonFruitPickEnv
        from policies.registry import make_policy

        self.env = DragonFruitPickEnv(PickConfig(mix=mix))
        self.policy = make_policy(spec)
        self.cycle = cycle

    def run(self, index: int, seed: int, options: dict | None = None, policy_seed: int | None = None) -> dict:
        """One episode on env seed `seed`. options: the env's reset options; policy_seed: seed the
        policy with this instead of `seed` (failure analysis replays a scene with other planner draws)."""
        env, policy = self.env, self.policy
        t0 = time.perf_counter()
        env.controller.recording = self.cycle  # per-joint energy of p1 for the cycle report
        obs, info = env.reset(seed=seed, options=options)
        scene = env.scene
        seed_episode(policy, seed if policy_seed is None else policy_seed)
        policy.reset(env)
        terminated = truncated = hard = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            hard |= bool(info["hard_collision"])
        env.controller.recording = False
        stats = _jsonable(dict(policy.stats() or {}))
        success = bool(info["is_success"])
        contact = int(info["contact_steps"]) > 0
        stem_hidden = bool(getattr(env, "stem_hidden", getattr(scene, "stem_hidden", False)))
        target_lost = stem_hidden or not bool(info["camera_valid"])
        reason = failure_reason(success, hard, contact, bool(stats.get("unreachable", False)), target_lost, truncated)
        rec = {
            "index": int(index),
            "seed": int(seed),
            "success": success,
            "bucket": info["occlusion_bucket"],
            "requested_bucket": scene.requested,
            "occlusion": float(info["occlusion"]),
            "occlusion_view": float(info["occlusion_view"]),
            "occlusion_path": float(info["occlusion_path"]),
            "collision": contact,
            "hard_collision": hard,
            "contact_unseen": bool(info["contact_unseen"]),
            "contact_steps": int(info["contact_steps"]),
            "steps": int(env.steps),
            "time_s": float(env.steps * env.config.control_dt),
            "energy": float(info["energy"]),
            "peak_torque": _jsonable(info["peak_torque"]),
            "position_error": float(info["position_error"]),
            "axis_error": float(info["axis_error"]),
            "roll_error": float(info["roll_error"]),
            "camera_valid": bool(info["camera_valid"]),
            "terminated": bool(terminated),
            "truncated": bool(truncated),
            "failure": reason,
            "policy_stats": stats,
        }
        if self.cycle:
            rec["cycle"] = self._cycle(rec) if success else None
        rec["wall_s"] = time.perf_counter() - t0
        return rec

    # -- the rest of the picking cycle ------------------------------------------------------------
    def _cycle(self, rec: dict) -> dict:
        from envs.robot import params as P

        env = self.env
        ctrl = env.controller
        arr = ctrl.record.arrays()
        p1_energy, p1_peak = np.abs(arr["power"]).sum(0) * ctrl.dt, np.abs(arr["tau"]).max(0)
        ctrl.record = type(ctrl.record)()
        arm = env.handles.is_arm_geom
        data = env.data

        def touching() -> bool:
            for i in range(data.ncon):
                c = data.contact[i]
                if arm[c.geom1] != arm[c.geom2]:
                    return True
            return False

        def move(targets: list[np.ndarray]) -> dict:
            motion = total = 0.0
            energy, peak, hit = np.zeros(6), np.zeros(6), False
            for q in targets:
                seg = ctrl.command(np.clip(q, P.JOINT_LOWER, P.JOINT_UPPER))
                dur = math.ceil(seg.duration / ctrl.dt - 1e-9) * ctrl.dt + SETTLE_S
                st = ctrl.advance(dur, touching)
                motion += seg.duration
                total += dur
                energy += st.energy
                np.maximum(peak, st.peak_torque, out=peak)
                hit |= st.flagged
            return _stage(total, motion, energy, peak, hit)

        # p1 ends when the arm has stopped at the pick pose (the claws close at rest): the env's
        # success test fires once the TCP is within tolerance, possibly while still moving.
        q_pick = np.asarray(env.q_cmd, float).copy()
        p1_time, p1_contact = float(rec["time_s"]), rec["contact_steps"] > 0
        if ctrl.segment is not None:
            rest = max(0.0, ctrl.segment.duration - ctrl.t_seg)
            dur = math.ceil(rest / ctrl.dt - 1e-9) * ctrl.dt + SETTLE_S
            st = ctrl.advance(dur, touching)
            p1_time += dur
            p1_energy = p1_energy + st.energy
            p1_peak = np.maximum(p1_peak, st.peak_torque)
            p1_contact |= st.flagged
        stages = {"p1": _stage(p1_time, p1_time, p1_energy, p1_peak, p1_contact)}
        turn = CUT_ANGLE if q_pick[5] + CUT_ANGLE <= P.JOINT_UPPER[5] else -CUT_ANGLE
        q_cut = q_pick.copy()
        q_cut[5] += turn
        stages["cut"] = move([q_cut, q_pick])
        stages["p2"] = move([P.Q_PLACE])
        stages["p3"] = move([P.Q_PRE_PICK])
        return {"stages": stages, "cycle_time_s": sum(s["time_s"] for s in stages.values()), "cut_turn_deg": math.degrees(turn)}


def _stage(time_s: float, motion_s: float, energy: np.ndarray, peak: np.ndarray, contact: bool) -> dict:
    return {
        "time_s": float(time_s),
        "motion_s": float(motion_s),
        "energy_j3_j6": _jsonable(np.asarray(energy)[2:6]),
        "energy_total": float(np.sum(energy)),
        "peak_torque_j3_j6": _jsonable(np.asarray(peak)[2:6]),
        "contact": bool(contact),
    }


_WORKER: EpisodeRunner | BaseException | None = None


def _init_worker(spec: str, mix: str, cycle: bool) -> None:
    """Pool initializer: build this process's env and policy once. An error is kept and raised by the
    first task (an initializer that raises makes the Pool respawn workers forever)."""
    global _WORKER
    try:
        _WORKER = EpisodeRunner(spec, mix, cycle)
    except BaseException as e:  # noqa: BLE001
        _WORKER = e


def _work(task: tuple) -> dict:
    if isinstance(_WORKER, BaseException):
        raise RuntimeError(f"worker could not build its environment and policy: {_WORKER!r}") from _WORKER
    return _WORKER.run(*task)


@contextlib.contextmanager
def _single_threaded_children():
    """Spawned workers start with one BLAS / OpenMP thread each (they are already one per core)."""
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in keys}
    for k in keys:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_episodes(
    spec: str,
    episodes: int,
    seed: int = 0,
    mix: str = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    desc: str | None = None,
) -> list[dict]:
    """Run `episodes` episodes of policy `spec`; records in episode order. workers=None: all cores;
    1: in this process; more: a 'spawn' Pool whose workers each build one env and policy."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    tasks = [(i, episode_seed(seed, i)) for i in range(episodes)]
    out = run_tasks(spec, tasks, mix, workers, cycle, progress, desc)
    out.sort(key=lambda r: r["index"])
    return out


def run_tasks(
    spec: str,
    tasks: list[tuple],
    mix: str = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    desc: str | None = None,
) -> list[dict]:
    """Run each task, the arguments of `EpisodeRunner.run`, and return the records in the order they
    finished (workers as in `run_episodes`)."""
    from tqdm import tqdm

    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if not tasks:
        return []
    workers = min(workers, len(tasks))
    bar = tqdm(total=len(tasks), desc=desc or spec, unit="ep", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    out: list[dict] = []
    try:
        if workers == 1:
            runner = EpisodeRunner(spec, mix, cycle)
            for t in tasks:
                out.append(runner.run(*t))
                bar.update()
        else:
            ctx = mp.get_context("spawn")
            chunk = max(1, min(8, len(tasks) // (workers * 8)))
            with _single_threaded_children():
                pool = ctx.Pool(workers, initializer=_init_worker, initargs=(spec, mix, cycle))
            with pool:
                for rec in pool.imap_unordered(_work, tasks, chunksize=chunk):
                    out.append(rec)
                    bar.update()
    finally:
        bar.close()
    return out


# -- aggregation --------------------------------------------------------------------------------
def _occlusion_curve(records: list[dict]) -> list[dict]:
    """Success rate per occlusion bin: [{lo, hi, label, x (mean occlusion), episodes, successes, success_rate, ci95}]."""
    occ = np.array([r["occlusion"] for r in records])
    ok = np.array([r["success"] for r in records], bool)
    bins = [(0.0, 0.0, "0")] + [(lo, hi, f"({lo:g}, {hi:g}]") for lo, hi in zip(OCCLUSION_BINS[:-1], OCCLUSION_BINS[1:])]
    out = []
    for lo, hi, label in bins:
        m = (occ == 0) if hi == 0 else (occ > lo) & (occ <= hi)
        n = int(m.sum())
        if n == 0:
            continue
        out.append({"lo": lo, "hi": hi, "label": label, "x": float(occ[m].mean()), **rate(int(ok[m].sum()), n)})
    return out


def _cycle_summary(records: list[dict]) -> dict:
    from envs.robot import params as P

    cyc = [r["cycle"] for r in records if r.get("cycle")]
    paper = {
        "time_per_fruit_s": P.PAPER_FIELD_TIME_PER_FRUIT,
        "field_success": P.PAPER_FIELD_SUCCESS,
        "j4_peak_torque_planned": dict(zip(("p1", "p2", "p3"), P.PAPER_J4_PEAK_TORQUE_PLANNED)),
        "j4_stage_time_planned_s": dict(zip(("p1", "p2", "p3"), P.PAPER_STAGE_TIME_PLANNED)),
    }
    out: dict[str, Any] = {"episodes": len(cyc), "paper": paper}
    if not cyc:
        return out
    times = [c["cycle_time_s"] for c in cyc]
    out["cycle_time_s"] = describe(times)
    out["mean_cycle_time_s"] = float(np.mean(times))
    out["time_ratio_to_paper"] = float(np.mean(times)) / P.PAPER_FIELD_TIME_PER_FRUIT
    stages = {}
    for s in STAGES:
        rows = [c["stages"][s] for c in cyc]
        peak = np.array([r["peak_torque_j3_j6"] for r in rows])
        energy = np.array([r["energy_j3_j6"] for r in rows])
        contact = np.array([r["contact"] for r in rows], bool)
        stages[s] = {
            "mean_time_s": float(np.mean([r["time_s"] for r in rows])),
            "mean_motion_s": float(np.mean([r["motion_s"] for r in rows])),
            "peak_torque_j3_j6_mean": _jsonable(peak.mean(0)),
            "peak_torque_j3_j6_max": _jsonable(peak.max(0)),
            # contact can push a joint to its torque limit: the paper's arm moved in free space
            "peak_torque_j3_j6_mean_contact_free": _jsonable(peak[~contact].mean(0)) if (~contact).any() else None,
            "energy_j3_j6_mean": _jsonable(energy.mean(0)),
            "energy_total_mean": float(np.mean([r["energy_total"] for r in rows])),
            "contact_rate": float(np.mean([r["contact"] for r in rows])),
        }
    out["stages"] = stages
    return out


def summarize(records: list[dict], *, policy: str, spec: str, seed: int, mix: str, workers: int, wall_s: float, cycle: bool) -> dict:
    """results.json's content from the per-episode records."""
    n = len(records)
    k = sum(r["success"] for r in records)
    lo, hi = wilson(k, n)
    by_bucket = {}
    for b in BUCKETS:
        rows = [r for r in records if r["bucket"] == b]
        if rows:
            by_bucket[b] = rate(sum(r["success"] for r in rows), len(rows))
            by_bucket[b]["collision_rate"] = float(np.mean([r["collision"] for r in rows]))
    fails = Counter(r["failure"] for r in records if r["failure"])
    res: dict[str, Any] = {
        "policy": policy,
        "policy_spec": spec,
        "episodes": n,
        "seed": int(seed),
        "seed_rule": f"episode i resets the env with seed {seed} * {SEED_STRIDE} + i",
        "mix": mix,
        "success_rate": k / n,
        "successes": k,
        "success_ci95": [lo, hi],
        "by_bucket": by_bucket,
        "collision_rate": float(np.mean([r["collision"] for r in records])),
        "hard_collision_rate": float(np.mean([r["hard_collision"] for r in records])),
        "mean_time_s": float(np.mean([r["time_s"] for r in records])),
        "mean_time_success_s": float(np.mean([r["time_s"] for r in records if r["success"]])) if k else None,
        "mean_energy": float(np.mean([r["energy"] for r in records])),
        "failures": {reason: int(fails.get(reason, 0)) for reason in FAILURE_REASONS if fails.get(reason, 0)},
        "collision_failures_unseen": sum(r["failure"] == "collision" and r["contact_unseen"] for r in records),
        "success_vs_occlusion": _occlusion_curve(records),
    }
    pt = [r["policy_stats"]["planning_time"] for r in records if isinstance(r["policy_stats"].get("planning_time"), (int, float))]
    if pt:
        res["planning_time"] = describe(pt)
    if cycle:
        res["cycle"] = _cycle_summary(records)
    res["wall"] = {"seconds": wall_s, "workers": workers, "episodes_per_s": n / wall_s if wall_s > 0 else None}
    res["episodes_detail"] = records
    return res


# -- reports ------------------------------------------------------------------------------------
def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def _ci(ci: list[float]) -> str:
    return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}] %"


def _fmt(v: list[float], d: int = 2) -> str:
    return " / ".join(f"{x:.{d}f}" for x in v)


def summary_markdown(res: dict) -> str:
    L = [
        f"# Evaluation: {res['policy']}",
        "",
        f"{res['episodes']} episodes, mix `{res['mix']}`, seed {res['seed']} ({res['seed_rule']}).",
        "",
        "| metric | value |",
        "|---|---|",
        f"| success rate | {_pct(res['success_rate'])} ({res['successes']}/{res['episodes']}) |",
        f"| 95 % Wilson interval | {_ci(res['success_ci95'])} |",
        f"| collision rate (any contact) | {_pct(res['collision_rate'])} |",
        f"| hard collision rate | {_pct(res['hard_collision_rate'])} |",
        f"| mean episode time | {res['mean_time_s']:.2f} s |",
        f"| mean energy | {res['mean_energy']:.2f} J |",
    ]
    if res.get("planning_time"):
        p = res["planning_time"]
        L.append(f"| planning time mean / p95 / max | {p['mean']:.3f} / {p['p95']:.3f} / {p['max']:.3f} s |")
    L += ["", "## By occlusion bucket", "", "| bucket | episodes | success | 95 % CI | collision |", "|---|---|---|---|---|"]
    for b, v in res["by_bucket"].items():
        L.append(f"| {b} | {v['episodes']} | {_pct(v['success_rate'])} | {_ci(v['ci95'])} | {_pct(v['collision_rate'])} |")
    L += ["", "## Failures", "", "| reason | episodes |", "|---|---|"]
    for reason, c in res["failures"].items():
        unseen = f" ({res['collision_failures_unseen']} touched a branch the camera did not detect)" if reason == "collision" else ""
        L.append(f"| {reason} | {c}{unseen} |")
    if not res["failures"]:
        L.append("| (none) | 0 |")
    if "cycle" in res:
        L += _cycle_markdown(res)
    L += ["", "![success vs occlusion](success_vs_occlusion.png)", ""]
    return "\n".join(L)


def _cycle_markdown(res: dict) -> list[str]:
    c = res["cycle"]
    p = c["paper"]
    L = ["", "## Picking cycle (approach p1, cut, p2 place, p3 reset)", ""]
    if not c["episodes"]:
        return L + ["No successful approach, so no cycle was run.", ""]
    L += [
        f"{c['episodes']} cycles after a successful approach. Times are arm motion only (trapezoid plus {SETTLE_S} s settle per move);",
        "the paper's time per fruit also includes detection, claw closing and chassis positioning.",
        "",
        "| | this run | paper (Sec. 6.3 / 6.5) |",
        "|---|---|---|",
        f"| mean cycle time | {c['mean_cycle_time_s']:.1f} s | {p['time_per_fruit_s']} s per fruit |",
        f"| success | {_pct(res['success_rate'])} {_ci(res['success_ci95'])} | {_pct(p['field_success'])} (53/80, field) |",
        "",
        "| stage | mean time [s] | J3 / J4 / J5 / J6 peak torque, mean [N m] | contact-free mean [N m] | max [N m] | J3-J6 energy, mean [J] | contact | paper J4 peak [N m] / time [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in STAGES:
        v = c["stages"][s]
        clean = _fmt(v["peak_torque_j3_j6_mean_contact_free"]) if v["peak_torque_j3_j6_mean_contact_free"] else "-"
        ref = f"{p['j4_peak_torque_planned'][s]} / {p['j4_stage_time_planned_s'][s]}" if s in p["j4_peak_torque_planned"] else "-"
        L.append(
            f"| {s} | {v['mean_time_s']:.2f} | {_fmt(v['peak_torque_j3_j6_mean'])} | {clean} | {_fmt(v['peak_torque_j3_j6_max'])} "
            f"| {_fmt(v['energy_j3_j6_mean'])} | {_pct(v['contact_rate'])} | {ref} |"
        )
    return L


def _plot(curves: dict[str, list[dict]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, pts in curves.items():
        if not pts:
            continue
        x = np.array([p["x"] for p in pts])
        y = np.array([p["success_rate"] for p in pts])
        lo = np.array([p["ci95"][0] for p in pts])
        hi = np.array([p["ci95"][1] for p in pts])
        ax.errorbar(x, y, yerr=[np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)], marker="o", capsize=3, label=name)
    for edge in OCCLUSION_BINS[1:-1]:
        ax.axvline(edge, color="0.85", lw=0.8, zorder=0)
    ax.set_xlim(-0.03, 1.03)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel("occlusion (max of view and path fraction), binned: mean of bin")
    ax.set_ylabel("success rate (95 % Wilson interval)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_results(res: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(_jsonable(res), indent=2) + "\n")
    (out / "summary.md").write_text(summary_markdown(res))
    _plot({res["policy"]: res["success_vs_occlusion"]}, out / "success_vs_occlusion.png", f"{res['policy']}: success vs occlusion ({res['episodes']} episodes)")


def evaluate(
    spec: str,
    episodes: int,
    seed: int,
    out: Path | str,
    mix: str = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    label: str | None = None,
) -> dict:
    """Run one policy, write DIR/results.json, summary.md and success_vs_occlusion.png; return the results."""
    from policies.registry import policy_label

    label = label or policy_label(spec)
    n_workers = min((os.cpu_count() or 1) if workers is None else int(workers), episodes)
    t0 = time.perf_counter()
    records = run_episodes(spec, episodes, seed, mix, n_workers, cycle, progress, desc=label)
    res = summarize(records, policy=label, spec=spec, seed=seed, mix=mix, workers=n_workers, wall_s=time.perf_counter() - t0, cycle=cycle)
    write_results(res, Path(out))
    return res


def _unique_labels(specs: list[str]) -> list[str]:
    from policies.registry import policy_label

    seen: Counter = Counter()
    out = []
    for s in specs:
        base = policy_label(s)
        seen[base] += 1
        out.append(base if seen[base] == 1 else f"{base}-{seen[base]}")
    return out


def compare(
    specs: list[str],
    episodes: int,
    seed: int,
    out: Path | str,
    mix: str = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
) -> dict:
    """Each policy on the same seeds into DIR/<policy>/, then DIR/compare.json, compare.md and
    success_vs_occlusion.png with every policy's curve."""
    out = Path(out)
    labels = _unique_labels(specs)
    results = {lab: evaluate(s, episodes, seed, out / lab, mix, workers, cycle, progress, label=lab) for s, lab in zip(specs, labels)}
    first = results[labels[0]]["episodes_detail"]
    same = all(
        [(r["seed"], r["occlusion"], r["bucket"]) for r in res["episodes_detail"]] == [(r["seed"], r["occlusion"], r["bucket"]) for r in first]
        for res in results.values()
    )

    def row(res: dict) -> dict:
        d = {k: res[k] for k in ("success_rate", "success_ci95", "collision_rate", "hard_collision_rate", "mean_time_s", "mean_energy", "failures", "collision_failures_unseen")}
        if "planning_time" in res:
            d["planning_time"] = res["planning_time"]
        if "cycle" in res and res["cycle"].get("episodes"):
            d["mean_cycle_time_s"] = res["cycle"]["mean_cycle_time_s"]
        return d

    cmp = {
        "policies": labels,
        "specs": specs,
        "episodes": episodes,
        "seed": seed,
        "mix": mix,
        "same_scenes": same,
        "overall": {lab: row(r) for lab, r in results.items()},
        "by_bucket": {b: {lab: r["by_bucket"][b] for lab, r in results.items() if b in r["by_bucket"]} for b in BUCKETS if any(b in r["by_bucket"] for r in results.values())},
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps(_jsonable(cmp), indent=2) + "\n")
    (out / "compare.md").write_text(compare_markdown(cmp))
    _plot({lab: r["success_vs_occlusion"] for lab, r in results.items()}, out / "success_vs_occlusion.png", f"success vs occlusion ({episodes} episodes each, same seeds)")
    return cmp


def compare_markdown(cmp: dict) -> str:
    labs = cmp["policies"]
    head = "| | " + " | ".join(labs) + " |"
    sep = "|---|" + "---|" * len(labs)
    ov = cmp["overall"]
    L = [
        "# Policies side by side",
        "",
        f"{cmp['episodes']} episodes each on the same seeds (seed {cmp['seed']}), mix `{cmp['mix']}`"
        + ("." if cmp["same_scenes"] else " -- WARNING: the policies did not see the same scenes."),
        "",
        head,
        sep,
        "| success | " + " | ".join(f"{_pct(ov[lab]['success_rate'])} {_ci(ov[lab]['success_ci95'])}" for lab in labs) + " |",
        "| collision rate | " + " | ".join(_pct(ov[lab]["collision_rate"]) for lab in labs) + " |",
        "| mean time | " + " | ".join(f"{ov[lab]['mean_time_s']:.2f} s" for lab in labs) + " |",
        "| mean energy | " + " | ".join(f"{ov[lab]['mean_energy']:.2f} J" for lab in labs) + " |",
    ]
    if any("planning_time" in ov[lab] for lab in labs):
        L.append("| planning time mean | " + " | ".join(f"{ov[lab]['planning_time']['mean']:.3f} s" if "planning_time" in ov[lab] else "-" for lab in labs) + " |")
    if any("mean_cycle_time_s" in ov[lab] for lab in labs):
        L.append("| mean cycle time | " + " | ".join(f"{ov[lab]['mean_cycle_time_s']:.1f} s" if "mean_cycle_time_s" in ov[lab] else "-" for lab in labs) + " |")
    for reason in FAILURE_REASONS:
        if any(ov[lab]["failures"].get(reason) for lab in labs):
            L.append(f"| failures: {reason} | " + " | ".join(str(ov[lab]["failures"].get(reason, 0)) for lab in labs) + " |")
            if reason == "collision":
                L.append("| of them: branch not detected | " + " | ".join(str(ov[lab]["collision_failures_unseen"]) for lab in labs) + " |")
    L += ["", "## Success by occlusion bucket", "", head, sep]
    for b, per in cmp["by_bucket"].items():
        cells = []
        for lab in labs:
            v = per.get(lab)
            cells.append(f"{_pct(v['success_rate'])} {_ci(v['ci95'])} (n={v['episodes']})" if v else "-")
        L.append(f"| {b} | " + " | ".join(cells) + " |")
    L += ["", "## Collision rate by occlusion bucket", "", head, sep]
    for b, per in cmp["by_bucket"].items():
        L.append(f"| {b} | " + " | ".join(_pct(per[lab]["collision_rate"]) if lab in per else "-" for lab in labs) + " |")
    L += ["", "![success vs occlusion](success_vs_occlusion.png)", ""]
    return "\n".join(L)


def print_summary(res: dict, file=sys.stdout) -> None:
    lo, hi = res["success_ci95"]
    parts = [
        f"{res['policy']}: success {100 * res['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] over {res['episodes']} episodes",
        "by bucket " + ", ".join(f"{b} {100 * v['success_rate']:.0f} % (n={v['episodes']})" for b, v in res["by_bucket"].items()),
        f"collision {100 * res['collision_rate']:.1f} %, mean time {res['mean_time_s']:.2f} s",
        "failures " + (", ".join(f"{k} {v}" for k, v in res["failures"].items()) or "none"),
    ]
    if res.get("planning_time"):
        parts.append(f"planning {res['planning_time']['mean']:.3f} s mean")
    if res.get("cycle", {}).get("episodes"):
        parts.append(f"cycle {res['cycle']['mean_cycle_time_s']:.1f} s (paper {res['cycle']['paper']['time_per_fruit_s']} s per fruit)")
    print("; ".join(parts), file=file)
