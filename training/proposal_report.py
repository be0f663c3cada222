"""Ship a finished proposal run (training.proposal_train) into the zoo: the PPO policy and, as its
ablation, the network before PPO (`<name>_pretrain`), each with its model card, the learning curve
and the evaluations named (`python -m training.proposal_report --run DIR --eval DIR...`)."""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
from pathlib import Path

import yaml

from envs.scene.occlusion import BUCKETS
from training.report import _eval_rows, curve_table, plot_curve, plt, read_curve

#: The Makefile's (training, reports) targets of the shipped proposal runs, by run name.
MAKE_TARGETS = {
    "proposal_ppo8": ("train-proposal", "report-proposal"),
    "proposal_living8": ("train-proposal-living", "report-living-trained"),
}


def _machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.python_version()}"


def model_card(summary: dict, config: dict, curve: list[dict], eval_dirs: list[Path], note: str = "") -> str:
    """The proposal policy's model card in Markdown."""
    name, k = summary["name"], summary["k"]
    lab, ppo = config["labels"], config["ppo"]
    # the epoch the regression kept; a run from before that was recorded kept its last
    pre = summary.get("pretrain_kept") or (summary["pretrain"][-1] if summary["pretrain"] else {})
    roll = summary["ppo"]
    src = f"training/configs/{name}.yaml"
    run = f"runs/{name}"
    world = config.get("world")
    targets = MAKE_TARGETS.get(name)
    trained_in = (
        [
            f"Trained in the world `{world}` (envs.config.world_fields), with the camera that world has; "
            + (
                "where none of its candidates keeps clear it drives straight to the goal and pushes the cladodes in "
                "the way aside where the world's contact rule allows it (gentle; under the strict rule it holds): "
                "the push fallback, the analytic base under the network."
                if config.get("push")
                else "where none of its candidates keeps clear the arm holds."
            ),
            "",
        ]
        if world
        else []
    )
    L = [
        f"# {name}",
        "",
        f"A planner-free picking policy on DragonFruitPick-v1 (policies/proposals.py). At the first step its "
        f"network maps the observation (the arm, the camera's cut pose and its exact IK, the detected fruit and "
        f"cladodes) to {k} (via-point, switch) candidates. The decision checks the straight joint line to the goal, "
        f"then the candidates, fastest first, against the branches the camera sees (12 mm margin, then 6 mm); "
        f"the joint target walks toward the chosen via-point for `switch` control steps, then toward the goal, and "
        f"the lower controller's trapezoids blend through it. No planner, no search tree, no OMPL: one network pass, "
        f"at most {k} motion predictions and two checks per candidate.",
        "",
        *trained_in,
        *([note, ""] if note else []),
        "| item | value |",
        "| --- | --- |",
        "| file | policy.npz (weights + observation normalization, pickle-free; policies/learned.py, kind `via`) |",
        f"| candidates K | {k} |",
        f"| demonstrations | {summary['scenes_labelled']:,} blocked scenes labelled ({summary['scenes_blocked']:,} "
        f"blocked of {summary['seeds_tried']:,} tried, mix {json.dumps(lab['mix'])}): the fastest clear of "
        f"{lab['uniform']} uniform candidates and {lab['refine']} local steps, up to {lab['labels']} distinct "
        f"labels per scene |",
        f"| regression | {config['pretrain_epochs']} epochs, set loss (each label to its nearest output + "
        f"{config['precision_weight']} x each output to its nearest label)"
        + (f", AdamW weight decay {config['pretrain_weight_decay']}" if config.get("pretrain_weight_decay") else "")
        + (
            f", held-out loss {pre.get('val_loss', float('nan')):.3f} at the kept epoch {pre.get('epoch')} (its least)"
            if config.get("pretrain_best")
            else f", final held-out loss {pre.get('val_loss', float('nan')):.3f}"
        )
        + " |",
        f"| PPO | {summary['ppo_decisions']:,} one-step decisions, n_steps {ppo['n_steps']} x {config['workers']}, "
        f"batch {ppo['batch_size']}, epochs {ppo['n_epochs']}, lr {ppo['learning_rate']}, log_std_init "
        f"{ppo['log_std_init']}; reward 0 without a clear candidate, else 1 + {config['time_weight']} x "
        f"(10 s - t) / 10 s for the chosen path's predicted time t, halved at the fallback margin |",
        f"| network | {ppo['net_arch']} tanh |",
        f"| wall time | {summary['wall_s'] / 60:.1f} min (demonstrations {summary['labels_s'] / 60:.1f}, "
        f"regression {summary['pretrain_s'] / 60:.1f}, PPO and the curve the rest) on {_machine()} |",
        f"| seed | {config['seed']} |",
        "",
        (
            f"Reproduce: `make {targets[0]}` (`python -m training.proposal_train --config {src} --out {run}`), "
            f"then `make {targets[1]}` (its evaluations, then this card)."
            if targets
            else f"Reproduce: `python -m training.proposal_train --config {src} --out {run}`, then this module."
        ),
        "",
        "## Learning curve",
        "",
        f"Real DragonFruitPick-v1 episodes of the policy as it stood ({config['curve_episodes']} per bucket, fixed "
        "seeds). Steps: PPO's one-step decisions; the row at 0 is the regression onto the demonstrations alone.",
        "",
        *curve_table(curve, "decisions"),
    ]
    if roll:
        a, b = roll[0], roll[-1]
        L += [
            f"PPO's rollouts (blocked scenes only, stochastic actions): a clear candidate in {a['clear_rate']:.1%} of "
            f"decisions at the first update, {b['clear_rate']:.1%} at the last; the chosen path's predicted time "
            f"{a['mean_predicted_time']:.2f} s -> {b['mean_predicted_time']:.2f} s.",
            "",
        ]
    ev = _eval_rows(eval_dirs)
    if ev:
        L += ["## Evaluation (python -m eval, same seeds for every policy)", "", *ev]
    return "\n".join(L) + "\n"


def plot_beside(runs: dict[str, list[dict]], path: Path) -> None:
    """Success per occlusion bucket against wall time [min] for several runs (one panel per bucket)."""
    buckets = [b for b in BUCKETS if all(f"success_{b}" in rows[0] for rows in runs.values() if rows)]
    fig, axes = plt.subplots(1, len(buckets), figsize=(11, 3.4), sharey=True)
    for ax, b in zip(axes, buckets):
        for label, rows in runs.items():
            ax.plot([r["wall_s"] / 60 for r in rows], [r[f"success_{b}"] for r in rows], marker="o", label=label)
        ax.set_title(b, fontsize=10)
        ax.set_xlabel("wall time [min], 2 CPU cores")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success (deterministic eval)")
    axes[0].set_ylim(-0.02, 1.02)
    axes[-1].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """The command line; 2 if the run's files cannot be read."""
    ap = argparse.ArgumentParser(prog="python -m training.proposal_report", description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="proposal run directory")
    ap.add_argument("--zoo", type=Path, default=Path("policies/zoo"))
    ap.add_argument("--eval", type=Path, nargs="*", default=[], help="eval --compare output dirs to include")
    ap.add_argument("--note", default="", help="a paragraph for the card (results, caveats)")
    ap.add_argument("--note-file", type=Path, help="the paragraph from a file instead")
    ap.add_argument(
        "--beside", type=Path, nargs="*", default=[], help="other runs' learning_curve.csv to draw beside this one"
    )
    ap.add_argument("--beside-out", type=Path, default=Path("docs/reports/curves_v1.png"))
    args = ap.parse_args(argv)
    try:
        note = args.note_file.read_text().strip() if args.note_file else args.note
        summary = json.loads((args.run / "summary.json").read_text())
        config = yaml.safe_load((args.run / "config.yaml").read_text())
        curve = read_curve(args.run / "learning_curve.csv")
    except (OSError, ValueError) as e:
        print(f"python -m training.proposal_report: error: {e}", file=sys.stderr)
        return 2
    name = summary["name"]
    dest, abl = args.zoo / name, args.zoo / f"{name}_pretrain"
    for d in (dest, abl):
        d.mkdir(parents=True, exist_ok=True)
    shutil.copy2(args.run / "policy.npz", dest / "policy.npz")
    shutil.copy2(args.run / "policy_pretrain.npz", abl / "policy.npz")
    plot_curve(curve, dest / "learning_curve.png", f"{name}: success per occlusion bucket (v1 episodes)")
    (dest / "learning_curve.csv").write_text((args.run / "learning_curve.csv").read_text())
    (dest / "MODEL_CARD.md").write_text(model_card(summary, config, curve, args.eval, note))
    (abl / "MODEL_CARD.md").write_text(
        f"# {name}_pretrain\n\nThe ablation of [{name}](../{name}/MODEL_CARD.md): its network after the regression "
        "onto the demonstrations, before PPO (the learning curve's row at 0). Same decision, same K, same check: "
        f"what it scores against {name} is PPO's share.\n"
    )
    if args.beside:
        runs = {name: curve, **{p.parent.name: read_curve(p) for p in args.beside}}
        plot_beside(runs, args.beside_out)
        print(f"wrote {args.beside_out}")
    print(f"shipped {name} -> {dest} (and its ablation {abl})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
