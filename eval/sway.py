"""How far each wind preset sways the cladodes and the fruit (issue 16's preset table): the arm holds
still at its start in DragonFruitPick-v1 with compliant cladodes, and every control step records
each cladode's tip and the cut point's distance from where the scene put them.

    .venv/bin/python -m eval.sway [--episodes 20] [--seed 0] [--out docs/reports/sway]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from envs.config import PickConfig
from envs.picking import DragonFruitPickV1Env
from envs.scene.compliance import WIND_LEVER, WIND_PRESETS


def measure(wind: str, episodes: int, seed: int) -> dict[str, float]:
    """Tip and cut-point displacement statistics [m] of `wind` over `episodes` scenes from `seed`."""
    env = DragonFruitPickV1Env(PickConfig(branches="compliant", wind=wind))
    tips: list[float] = []
    cut: list[float] = []
    for k in range(episodes):
        env.reset(seed=seed + k)
        rest = env.scene.layout
        for _ in range(env.config.max_steps):
            env.step(np.zeros(6))
            now = env.handles.current_layout(env.data)
            tips.extend(float(np.linalg.norm(a.end() - b.end())) for a, b in zip(now.branches, rest.branches))
            cut.append(float(np.linalg.norm(now.fruit.cut_point - rest.fruit.cut_point)))
    t, c = np.array(tips), np.array(cut)
    p = WIND_PRESETS[wind]
    return {
        "tip_std_at_lever": p.tip_std,
        "gust_time": p.gust_time,
        "common": p.common,
        "tip_rms": float(np.sqrt(np.mean(t**2))),
        "tip_p95": float(np.percentile(t, 95)),
        "tip_max": float(t.max()),
        "cut_rms": float(np.sqrt(np.mean(c**2))),
        "cut_p95": float(np.percentile(c, 95)),
        "cut_max": float(c.max()),
    }


def markdown(rows: dict[str, dict[str, float]], episodes: int, seed: int) -> str:
    """The preset table in mm."""
    lines = [
        "# Wind presets: how far the cladodes and the fruit sway",
        "",
        f"DragonFruitPick-v1, branches=compliant, the arm still at its start; {episodes} scenes from seed {seed}, "
        "every control step of the 15 s episode. Distances from the pose the scene put them in, mm "
        f"(`python -m eval.sway --episodes {episodes} --seed {seed}`).",
        "",
        f"| wind | rest-angle std at {WIND_LEVER} m (mm) | gust time (s) | common part | tip rms | tip p95 | tip max "
        "| cut point rms | cut point p95 | cut point max |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for wind, r in rows.items():
        lines.append(
            f"| {wind} | {r['tip_std_at_lever'] * 1e3:.1f} | {r['gust_time']:g} | {r['common']:g} | "
            f"{r['tip_rms'] * 1e3:.1f} | {r['tip_p95'] * 1e3:.1f} | {r['tip_max'] * 1e3:.1f} | "
            f"{r['cut_rms'] * 1e3:.1f} | {r['cut_p95'] * 1e3:.1f} | {r['cut_max'] * 1e3:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    """Measure every preset, print the table, write sway.json and sway.md under --out."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=20, help="scenes per preset (default 20)")
    ap.add_argument("--seed", type=int, default=0, help="first scene seed (default 0)")
    ap.add_argument("--out", type=Path, default=Path("runs/sway"), help="output folder (default runs/sway)")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes {args.episodes}, expected >= 1")
    rows = {w: measure(w, args.episodes, args.seed) for w in tqdm(WIND_PRESETS, desc="wind presets")}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sway.json").write_text(
        json.dumps({"episodes": args.episodes, "seed": args.seed, "presets": rows}, indent=2)
    )
    md = markdown(rows, args.episodes, args.seed)
    (args.out / "sway.md").write_text(md)
    print(md)
    return rows


if __name__ == "__main__":
    main()
