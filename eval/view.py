"""Render a policy's episode to MP4: `python -m eval.view --policy NAME --seed S [--bucket heavy] --out DIR`.

The episode is the one `python -m eval` runs on that env seed (the same runner, the policy seeded
the same way, in the env version the policy was trained on), drawn from the env's camera into
DIR/scene.png and DIR/episode.mp4 (envs.view renders the straight approach without a policy).
"""

from __future__ import annotations

import sys

from envs.view import check_view_arguments, imageio_missing, make_out, render_episode, summary_line, view_arguments
from eval.episodes import EpisodeRunner, env_version
from policies.registry import PolicyUnavailableError, make_policy


def main(argv: list[str] | None = None) -> int:
    """Render one policy episode under --out; exit status 2 for bad input."""
    prog = "python -m eval.view"
    ap = view_arguments(prog, __doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a policy name (a wrong one lists them) or a .npz file")
    ap.add_argument("--mix", default="default", help="occlusion mix the scene is drawn from (default: default)")
    args = ap.parse_args(argv)
    check_view_arguments(ap, args)
    if imageio_missing(prog):
        return 2
    from envs.config import PickConfig
    from envs.picking import ENV_CLASSES

    try:
        policy = make_policy(args.policy)
        env = ENV_CLASSES[env_version(policy)](PickConfig(mix=args.mix), render_mode="rgb_array")
    except (ValueError, FileNotFoundError, PolicyUnavailableError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    make_out(ap, args)
    runner = EpisodeRunner(args.policy, args.mix, env=env, policy=policy)
    options = {"bucket": args.bucket} if args.bucket else None
    info, steps = render_episode(env, lambda: runner.begin(0, args.seed, options), runner.act, args.out, args.fps)
    env.close()
    print(f"{policy.name}, " + summary_line(args.seed, info, steps, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
