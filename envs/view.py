"""Render an episode headless: `python -m envs.view --seed S [--bucket heavy] --out DIR`.

Saves DIR/scene.png (the start, with the fruit in view) and DIR/episode.mp4. The arm is driven
straight toward the camera's IK goal (the paper's approach, no branch knowledge), which is all this
ground-floor module can do without the policies package above it; `python -m eval.view --policy NAME`
renders a policy's episode the same way.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

import envs  # noqa: F401  (MUJOCO_GL default)
from envs.config import PickConfig
from envs.picking import DragonFruitPickEnv

BUCKETS = ("none", "partial", "heavy")


def straight(env: DragonFruitPickEnv) -> np.ndarray:
    """The scripted pipeline's action: straight toward the camera's IK joints at the largest step."""
    delta = env.camera_target.q - env.q_cmd
    scale = np.max(np.abs(delta) / env.step_size)
    return delta / env.step_size / max(scale, 1.0)


def view_arguments(prog: str, description: str) -> argparse.ArgumentParser:
    """The options both renderers take (seed, bucket, out, fps), with their help."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--seed", type=int, default=0, help="episode seed, as env.reset(seed=S) (default 0)")
    ap.add_argument("--bucket", choices=BUCKETS, help="force an occlusion bucket (default: the mix draws one)")
    ap.add_argument("--out", type=Path, default=Path("runs/view"), help="folder for scene.png and episode.mp4")
    ap.add_argument("--fps", type=int, default=10, help="frames per second of the MP4 (default 10: real time)")
    return ap


def check_view_arguments(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """argparse errors (exit 2) for a negative seed or a frame rate below 1."""
    if args.seed < 0:
        ap.error(f"--seed {args.seed}: expected an integer >= 0")
    if args.fps < 1:
        ap.error(f"--fps {args.fps}: expected an integer >= 1")


def make_out(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Create --out (once the rest of the input is known good); an argparse error (exit 2) if it cannot be."""
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        ap.error(f"--out {args.out}: cannot create the folder ({e.strerror})")


def render_episode(
    env: DragonFruitPickEnv,
    begin: Callable[[], np.ndarray],
    act: Callable[[np.ndarray], np.ndarray],
    out: Path,
    fps: int,
) -> tuple[dict, int]:
    """Run one episode (`begin()` resets and returns the first observation, `act(obs)` gives each
    action) with `env` in rgb_array mode; write out/scene.png and out/episode.mp4; (last info, steps)."""
    import imageio.v2 as imageio

    obs = begin()
    out.mkdir(parents=True, exist_ok=True)
    frames = [env.render()]
    imageio.imwrite(out / "scene.png", frames[0])
    done, info = False, {}
    while not done:
        obs, _, term, trunc, info = env.step(act(obs))
        frames.append(env.render())
        done = term or trunc
    imageio.mimwrite(out / "episode.mp4", frames, fps=fps, macro_block_size=1)
    return info, len(frames) - 1


def imageio_missing(prog: str) -> bool:
    """True (after one line on stderr) when imageio is not installed."""
    try:
        import imageio  # noqa: F401
    except ImportError:
        print(f"{prog}: error: imageio is needed (pip install imageio imageio-ffmpeg)", file=sys.stderr)
        return True
    return False


def summary_line(seed: int, info: dict, steps: int, out: Path) -> str:
    """What the renderers print: the scene's occlusion, the outcome and where the files are."""
    return (
        f"seed {seed}: occlusion {info['occlusion']:.2f} ({info['occlusion_bucket']}), "
        f"success {info['is_success']}, collision {info['collision']}, {steps} steps -> "
        f"{out}/scene.png, episode.mp4"
    )


def main(argv: list[str] | None = None) -> int:
    """Render one episode to PNG frames and an MP4 under --out; exit status 2 for bad input."""
    prog = "python -m envs.view"
    ap = view_arguments(prog, __doc__.splitlines()[0])
    ap.add_argument("--policy", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.policy is not None:
        ap.error(
            f"--policy {args.policy}: a policy's episode is rendered by python -m eval.view --policy {args.policy} "
            "(envs imports no policies)"
        )
    check_view_arguments(ap, args)
    if imageio_missing(prog):
        return 2
    make_out(ap, args)
    env = DragonFruitPickEnv(PickConfig(), render_mode="rgb_array")
    options = {"bucket": args.bucket} if args.bucket else None
    info, steps = render_episode(
        env, lambda: env.reset(seed=args.seed, options=options)[0], lambda _: straight(env), args.out, args.fps
    )
    env.close()
    print(summary_line(args.seed, info, steps, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
