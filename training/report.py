"""Ship a trained run: copy its policy into policies/zoo/<name>/, draw the learning curve (success
per occlusion bucket against steps and wall time) and write the model card.

    .venv/bin/python -m training.report --run runs/ppo_best4 [--zoo policies/zoo] [--eval DIR ...]
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from envs.scene.occlusion import BUCKETS  # noqa: E402


def curve_buckets(rows: list[dict[str, float]]) -> list[str]:
    """The occlusion buckets a learning curve has columns for (BUCKETS, and enclosed where it was measured)."""
    return [b for b in (*BUCKETS, "enclosed") if rows and f"success_{b}" in rows[0]]


def read_curve(path: Path) -> list[dict[str, float]]:
    """The learning curve CSV (written by BucketEvalCallback) as rows of floats."""
    with open(path) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def plot_curve(rows: list[dict[str, float]], path: Path, title: str) -> None:
    """Success per bucket against environment steps and against wall time, side by side, saved to `path`."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, x, label in ((axes[0], "steps", "environment steps"), (axes[1], "wall_s", "wall time [min]")):
        xs = [r[x] / (60 if x == "wall_s" else 1) for r in rows]
        for b in curve_buckets(rows):
            ax.plot(xs, [r[f"success_{b}"] for r in rows], marker="o", label=b)
        ax.plot(xs, [r["success_all"] for r in rows], "k--", label="all buckets")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success (deterministic eval)")
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].legend(loc="lower right", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def curve_table(curve: list[dict[str, float]], x: str) -> list[str]:
    """The learning curve as Markdown rows (x: the first column's name), and its plot's link."""
    cols = curve_buckets(curve) if curve else list(BUCKETS)
    L = [f"| {x} | wall [min] | {' | '.join(cols)} | all |", "| --- " * (len(cols) + 3) + "|"]
    for r in curve:
        cells = " | ".join(f"{r[f'success_{b}']:.2f}" for b in cols)
        L.append(f"| {int(r['steps']):,} | {r['wall_s'] / 60:.1f} | {cells} | {r['success_all']:.2f} |")
    return L + (["", "![learning curve](learning_curve.png)", ""] if curve else [])


def _eval_rows(eval_dirs: list[Path]) -> list[str]:
    lines = []
    for d in eval_dirs:
        cmp = d / "compare.md"
        if cmp.exists():
            lines += [f"### {d.name}", "", cmp.read_text().strip(), ""]
    return lines


def model_card(summary: dict, curve: list[dict[str, float]], eval_dirs: list[Path], note: str = "") -> str:
    """The model card in Markdown: how the run was set up and reproduced, its learning curve and the
    evaluations in `eval_dirs`."""
    cfg = summary["config"]
    last = curve[-1] if curve else {}
    source = summary.get("config_file") or "training/configs/ppo.yaml"
    run = f"runs/{summary['name']}"
    corners = cfg.get("residual_corners", "loose")
    shield = float(cfg.get("residual_shield", 0.0))
    composition = (
        f"scale {cfg['residual_scale']}, corners {corners}, shield "
        + (f"{shield * 1000:.0f} mm" if shield else "off")
        + f", lookahead {'on' if cfg.get('residual_lookahead') else 'off'}"
        f", goal zone {cfg.get('residual_goal_zone', 0.0)}"
        + f", penalty {cfg.get('residual_penalty', 0.0)}, planner attempts {cfg.get('residual_plans', 1)}"
    )
    L = [
        f"# {summary['name']}",
        "",
        "PPO (stable-baselines3) residual over the RRT-Connect path follower: the network sees the "
        "environment's deployable observation plus the planner's next waypoint and base action, and adds "
        f"a correction of at most {cfg['residual_scale']} of the joint-target step (policies/residual.py).",
        "",
        *([note, ""] if note else []),
        "| item | value |",
        "| --- | --- |",
        "| file | policy.npz (weights + observation normalization, pickle-free; policies/learned.py) |",
        f"| steps | {summary['steps']:,} |",
        f"| wall time | {summary['wall_s'] / 60:.1f} min |",
        f"| machine | {summary['machine']} |",
        f"| seed | {summary['seed']} |",
        f"| envs | {cfg['n_envs']} x {cfg['vec_env']} |",
        f"| network | {cfg['ppo']['net_arch']} tanh, log_std_init {cfg['ppo']['log_std_init']} |",
        f"| PPO | n_steps {cfg['ppo']['n_steps']}, batch {cfg['ppo']['batch_size']}, epochs {cfg['ppo']['n_epochs']}, "
        f"lr {cfg['ppo']['learning_rate']}, gamma {cfg['ppo']['gamma']} |",
        f"| residual | {composition} |",
        f"| shaping | {'progress along the planner path' if cfg.get('path_shaping') else 'straight-line progress'}; "
        f"env overrides {json.dumps(cfg.get('env', {}))} |",
        f"| curriculum | obstructed share {cfg['curriculum']['start']} -> {cfg['curriculum']['end']} "
        f"in steps of {cfg['curriculum']['step']} at {cfg['curriculum']['threshold']:.0%} success |",
        "",
        f"Config: `{source}`. Reproduce: `python -m training --config {source} --out {run}`, "
        f"then `python -m training.report --run {run}`.",
        "",
        "## Learning curve",
        "",
        f"Deterministic evaluation during training ({cfg['eval_episodes']} episodes per bucket on fixed seeds):",
        "",
        *curve_table(curve, "steps"),
    ]
    if last:
        L += [f"Final training-time evaluation: {last['success_all']:.2f} over all buckets.", ""]
    ev = _eval_rows(eval_dirs)
    if ev:
        L += ["## Evaluation (python -m eval, same seeds for every policy)", "", *ev]
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    """`python -m training.report`: ship a finished run into the zoo (policy file, curve, model card);
    2 if the run's files cannot be read."""
    ap = argparse.ArgumentParser(prog="python -m training.report", description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="training run directory")
    ap.add_argument("--zoo", type=Path, default=Path("policies/zoo"))
    ap.add_argument("--eval", type=Path, nargs="*", default=[], help="eval --compare output dirs to include")
    ap.add_argument("--note", default="", help="a paragraph for the card (history, caveats)")
    args = ap.parse_args(argv)
    try:
        summary = json.loads((args.run / "summary.json").read_text())
        curve_csv = args.run / "learning_curve.csv"
        curve = read_curve(curve_csv) if curve_csv.exists() else []
    except (OSError, ValueError) as e:
        print(f"python -m training.report: error: {e}", file=sys.stderr)
        return 2
    dest = args.zoo / summary["name"]
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy2(args.run / "policy.npz", dest / "policy.npz")
    if curve:
        plot_curve(curve, dest / "learning_curve.png", f"{summary['name']}: success per occlusion bucket")
        (dest / "learning_curve.csv").write_text(curve_csv.read_text())
    (dest / "MODEL_CARD.md").write_text(model_card(summary, curve, args.eval, args.note))
    print(f"shipped {summary['name']} -> {dest}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
