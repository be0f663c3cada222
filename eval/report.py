"""Writing evaluation results: results.json / compare.json, their Markdown summaries, the success vs
occlusion plot, and a one-line summary on the console."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TextIO

import numpy as np

from envs.jsonable import jsonable
from eval.aggregate import OCCLUSION_BINS
from eval.episodes import FAILURE_REASONS, SETTLE_S, STAGES


def _ms(seconds: float) -> str:
    """Seconds as milliseconds, 2 decimals."""
    return f"{seconds * 1e3:.2f}"


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def _ci(ci: list[float]) -> str:
    return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}] %"


def _rate_ci(rate: float | None, ci: list[float]) -> str:
    """A rate with its 95 % interval in brackets, the unit once: 84.0 % [79.4, 87.7]."""
    return f"{_pct(rate)} [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def _fmt(v: list[float], d: int = 2) -> str:
    return " / ".join(f"{x:.{d}f}" for x in v)


def world_line(world: dict) -> str:
    """The world of a run in one sentence: its name and the fields it sets (eval.episodes.world_record)."""

    def flat(fields: dict, prefix: str = "") -> list[str]:
        out = []
        for k, v in fields.items():
            out += flat(v, f"{prefix}{k}.") if isinstance(v, dict) and k != "mix" else [f"`{prefix}{k}={v}`"]
        return out

    parts = flat(world["fields"])
    return f"World `{world['name']}`: " + (", ".join(parts) if parts else "the default config") + "."


def _gentle_markdown(g: dict) -> list[str]:
    share = "n/a" if g["share_below_bruise"] is None else _pct(g["share_below_bruise"])
    peak = g["branch_force_peak_success"]
    L = [
        "",
        f"## Gentle contact (pushes on a cladode up to bruise_force = {g['bruise_force']:g} N allowed)",
        "",
        "| metric | value |",
        "|---|---|",
        f"| successes with branch_force_peak below bruise_force | {share} ({g['successes_below_bruise']}/"
        f"{g['successes']}; goal >= {_pct(g['goal_share_below_bruise'])}) |",
        f"| successes that pushed a cladode | {g['successes_pushing']} |",
    ]
    if peak:
        L.append(f"| branch_force_peak of successes, mean / p95 / max | {peak['mean']:.2f} / {peak['p95']:.2f} / "
                 f"{peak['max']:.2f} N |")  # fmt: skip
    L.append(f"| episodes that touched the fruit | {g['fruit_contact_episodes']} |")
    return L


def summary_markdown(res: dict) -> str:
    """summary.md of one policy's results."""
    L = [
        f"# Evaluation: {res['policy']}",
        "",
        f"{res['episodes']} episodes, mix `{res['mix']}`, seed {res['seed']} ({res['seed_rule']}).",
        "",
    ]
    if "world" in res:
        L += [world_line(res["world"]), ""]
    L += [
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
    for key, what in (("decision_time", "decision time"), ("refine_time", "slowest later round per episode,")):
        if res.get(key):
            p = res[key]
            L.append(f"| {what} mean / p95 / max | {_ms(p['mean'])} / {_ms(p['p95'])} / {_ms(p['max'])} ms |")
    if "gentle" in res:
        L += _gentle_markdown(res["gentle"])
    L += [
        "",
        "## By occlusion bucket",
        "",
        "| bucket | episodes | success | 95 % CI | collision |",
        "|---|---|---|---|---|",
    ]
    for b, v in res["by_bucket"].items():
        L.append(
            f"| {b} | {v['episodes']} | {_pct(v['success_rate'])} | {_ci(v['ci95'])} | {_pct(v['collision_rate'])} |"
        )
    L += ["", "## Failures", "", "| reason | episodes |", "|---|---|"]
    for reason, c in res["failures"].items():
        unseen = ""
        if reason == "collision":
            unseen = f" ({res['collision_failures_unseen']} touched a branch the camera did not detect)"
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
        f"{c['episodes']} cycles after a successful approach. "
        f"Times are arm motion only (trapezoid plus {SETTLE_S} s settle per move);",
        "the paper's time per fruit also includes detection, claw closing and chassis positioning.",
        "",
        "| | this run | paper (Sec. 6.3 / 6.5) |",
        "|---|---|---|",
        f"| mean cycle time | {c['mean_cycle_time_s']:.1f} s | {p['time_per_fruit_s']} s per fruit |",
        f"| success [95 % CI] | {_rate_ci(res['success_rate'], res['success_ci95'])} "
        f"| {_pct(p['field_success'])} (53/80, field) |",
        "",
        "| stage | mean time [s] | J3 / J4 / J5 / J6 peak torque, mean [N m] | contact-free mean [N m] | max [N m] "
        "| J3-J6 energy, mean [J] | contact | paper J4 peak [N m] / time [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in STAGES:
        v = c["stages"][s]
        clean = _fmt(v["peak_torque_j3_j6_mean_contact_free"]) if v["peak_torque_j3_j6_mean_contact_free"] else "-"
        planned = p["j4_peak_torque_planned"]
        ref = f"{planned[s]} / {p['j4_stage_time_planned_s'][s]}" if s in planned else "-"
        L.append(
            f"| {s} | {v['mean_time_s']:.2f} | {_fmt(v['peak_torque_j3_j6_mean'])} | {clean} "
            f"| {_fmt(v['peak_torque_j3_j6_max'])} | {_fmt(v['energy_j3_j6_mean'])} | {_pct(v['contact_rate'])} "
            f"| {ref} |"
        )
    return L


def compare_markdown(cmp: dict) -> str:
    """compare.md of several policies side by side."""
    labs = cmp["policies"]
    head = "| | " + " | ".join(labs) + " |"
    sep = "|---|" + "---|" * len(labs)
    ov = cmp["overall"]

    def line(name: str, cells: list[str]) -> str:
        return f"| {name} | " + " | ".join(cells) + " |"

    L = [
        "# Policies side by side",
        "",
        f"{cmp['episodes']} episodes each on the same seeds (seed {cmp['seed']}), mix `{cmp['mix']}`"
        + ("." if cmp["same_scenes"] else " -- WARNING: the policies did not see the same scenes."),
        "",
        *([world_line(cmp["world"]), ""] if "world" in cmp else []),
        head,
        sep,
        line("success [95 % CI]", [_rate_ci(ov[lab]["success_rate"], ov[lab]["success_ci95"]) for lab in labs]),
        line("contact rate", [_pct(ov[lab]["collision_rate"]) for lab in labs]),
        line("mean time", [f"{ov[lab]['mean_time_s']:.2f} s" for lab in labs]),
        line("mean energy", [f"{ov[lab]['mean_energy']:.2f} J" for lab in labs]),
    ]
    if any("planning_time" in ov[lab] for lab in labs):
        pt = "planning_time"
        L.append(line("planning time mean", [f"{ov[lab][pt]['mean']:.3f} s" if pt in ov[lab] else "-" for lab in labs]))
    for key, what in (("decision_time", "decision time"), ("refine_time", "slowest later round")):
        if any(key in ov[lab] for lab in labs):
            L.append(
                line(
                    f"{what} mean / p95",
                    [
                        f"{_ms(ov[lab][key]['mean'])} / {_ms(ov[lab][key]['p95'])} ms" if key in ov[lab] else "-"
                        for lab in labs
                    ],
                )
            )
    if any("gentle" in ov[lab] for lab in labs):

        def below(g: dict | None) -> str:
            if g is None or g["share_below_bruise"] is None:
                return "-"
            return f"{_pct(g['share_below_bruise'])} ({g['successes_below_bruise']}/{g['successes']})"

        bruise = next(ov[lab]["gentle"]["bruise_force"] for lab in labs if "gentle" in ov[lab])
        L.append(line(f"successes below bruise_force ({bruise:g} N)", [below(ov[lab].get("gentle")) for lab in labs]))
    if any("mean_cycle_time_s" in ov[lab] for lab in labs):
        ct = "mean_cycle_time_s"
        L.append(line("mean cycle time", [f"{ov[lab][ct]:.1f} s" if ct in ov[lab] else "-" for lab in labs]))
    for reason in FAILURE_REASONS:
        if any(ov[lab]["failures"].get(reason) for lab in labs):
            L.append(line(f"failures: {reason}", [str(ov[lab]["failures"].get(reason, 0)) for lab in labs]))
            if reason == "collision":
                L.append(
                    line("of them: branch not detected", [str(ov[lab]["collision_failures_unseen"]) for lab in labs])
                )
    L += [
        "",
        "Success: the rate and its 95 % Wilson interval. Contact rate: episodes in which the arm touched the "
        "world at all, successful ones included. Failures: why the others failed; a `collision` failure "
        "touched the world (a hard contact ends the episode at once), `of them: branch not detected` "
        "touched a branch the camera missed.",
    ]
    if cmp.get("world", {}).get("fields", {}).get("contact") == "gentle":
        L[-1] += (
            " Under this world's gentle contact rule a `collision` failure had a contact that blocks success (a "
            "bruise: a cladode pushed above bruise_force; the fruit touched or a contact over hard_contact_force, "
            "which end the episode; or the trellis or the ground touched); the allowed pushes count in the contact "
            "rate only."
        )
    L += ["", "## Success by occlusion bucket", "", head, sep]
    for b, per in cmp["by_bucket"].items():
        cells = [
            f"{_rate_ci(v['success_rate'], v['ci95'])} (n={v['episodes']})" if (v := per.get(lab)) else "-"
            for lab in labs
        ]
        L.append(line(b, cells))
    L += ["", "## Contact rate by occlusion bucket", "", head, sep]
    for b, per in cmp["by_bucket"].items():
        L.append(line(b, [_pct(per[lab]["collision_rate"]) if lab in per else "-" for lab in labs]))
    L += ["", "![success vs occlusion](success_vs_occlusion.png)", ""]
    return "\n".join(L)


def plot_success(curves: dict[str, list[dict]], path: Path, title: str) -> None:
    """success_vs_occlusion.png: each policy's success rate per occlusion bin with its interval."""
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
        yerr = [np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)]
        ax.errorbar(x, y, yerr=yerr, marker="o", capsize=3, label=name)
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


def _write_json(obj: dict, path: Path) -> None:
    path.write_text(json.dumps(jsonable(obj), indent=2) + "\n")


def write_results(res: dict, out: Path) -> None:
    """DIR/results.json, summary.md and success_vs_occlusion.png of one policy."""
    out.mkdir(parents=True, exist_ok=True)
    _write_json(res, out / "results.json")
    (out / "summary.md").write_text(summary_markdown(res))
    title = f"{res['policy']}: success vs occlusion ({res['episodes']} episodes)"
    plot_success({res["policy"]: res["success_vs_occlusion"]}, out / "success_vs_occlusion.png", title)


def write_compare(cmp: dict, results: dict[str, dict], out: Path) -> None:
    """DIR/compare.json, compare.md and success_vs_occlusion.png with every policy's curve."""
    out.mkdir(parents=True, exist_ok=True)
    _write_json(cmp, out / "compare.json")
    (out / "compare.md").write_text(compare_markdown(cmp))
    curves = {lab: r["success_vs_occlusion"] for lab, r in results.items()}
    title = f"success vs occlusion ({cmp['episodes']} episodes each, same seeds)"
    plot_success(curves, out / "success_vs_occlusion.png", title)


def print_summary(res: dict, file: TextIO = sys.stdout) -> None:
    """One line per policy: success with its interval, by bucket, the contact rate (any contact,
    successes included: not the `collision` failures), failures, cycle."""
    lo, hi = res["success_ci95"]
    buckets = ", ".join(f"{b} {100 * v['success_rate']:.0f} % (n={v['episodes']})" for b, v in res["by_bucket"].items())
    parts = [
        f"{res['policy']}: success {100 * res['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] "
        f"over {res['episodes']} episodes",
        "by bucket " + buckets,
        f"contact rate {100 * res['collision_rate']:.1f} %, mean time {res['mean_time_s']:.2f} s",
        "failures " + (", ".join(f"{k} {v}" for k, v in res["failures"].items()) or "none"),
    ]
    if res.get("planning_time"):
        parts.append(f"planning {res['planning_time']['mean']:.3f} s mean")
    if res.get("gentle", {}).get("share_below_bruise") is not None:
        g = res["gentle"]
        parts.append(f"{100 * g['share_below_bruise']:.0f} % of successes below bruise_force {g['bruise_force']:g} N")
    if res.get("cycle", {}).get("episodes"):
        cyc = res["cycle"]
        parts.append(f"cycle {cyc['mean_cycle_time_s']:.1f} s (paper {cyc['paper']['time_per_fruit_s']} s per fruit)")
    print("; ".join(parts), file=file)
