"""Render an episode headless: `python -m envs.view --seed S [--bucket heavy] --out DIR`.

Saves DIR/scene.png (the start, with the fruit in view) and DIR/episode.mp4. The arm is driven
straight toward the camera's IK goal (the paper's approach, no branch knowledge), which is all this
ground-floor module can do without the policies package above it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import envs  # noqa: F401  (MUJOCO_GL default)
from envs.config import PickConfig
from envs.picking import DragonFruitPickEnv


def straight(env: DragonFruitPickEnv) -> np.ndarray:
    """The scripted pipeline's action: straight toward the camera's IK joints at the largest step."""
    delta = env.camera_target.q - env.q_cmd
    scale = np.max(np.abs(delta) / env.step_size)
    return delta / env.step_size / max(scale, 1.0)


def main(argv: list[str] | None = None) -> int:
    """Render one episode to PNG frames and an MP4 under --out; exit status 2 for bad input."""
    ap = argparse.ArgumentParser(prog="python -m envs.view", description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0, help="episode seed, as env.reset(seed=S) (default 0)")
    ap.add_argument("--bucket", choices=("none", "partial", "heavy"), help="force an occlusion bucket")
    ap.add_argument("--out", type=Path, default=Path("runs/view"), help="folder for scene.png and episode.mp4")
    ap.add_argument("--fps", type=int, default=10, help="frames per second of the MP4 (default 10)")
    args = ap.parse_args(argv)
    if args.seed < 0:
        ap.error(f"--seed {args.seed}: expected an integer >= 0")
    if args.fps < 1:
        ap.error(f"--fps {args.fps}: expected an integer >= 1")
    try:
        import imageio.v2 as imageio
    except ImportError:
        print("python -m envs.view: error: imageio is needed (pip install imageio imageio-ffmpeg)", file=sys.stderr)
        return 2
    env = DragonFruitPickEnv(PickConfig(), render_mode="rgb_array")
    _, info = env.reset(seed=args.seed, options={"bucket": args.bucket} if args.bucket else None)
    args.out.mkdir(parents=True, exist_ok=True)
    frames = [env.render()]
    imageio.imwrite(args.out / "scene.png", frames[0])
    done = False
    while not done:
        _, _, term, trunc, info = env.step(straight(env))
        frames.append(env.render())
        done = term or trunc
    imageio.mimwrite(args.out / "episode.mp4", frames, fps=args.fps, macro_block_size=1)
    env.close()
    print(
        f"seed {args.seed}: occlusion {info['occlusion']:.2f} ({info['occlusion_bucket']}), "
        f"success {info['is_success']}, collision {info['collision']}, {len(frames) - 1} steps -> "
        f"{args.out}/scene.png, episode.mp4"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
