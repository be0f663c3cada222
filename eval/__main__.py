"""python -m eval: evaluate a picking policy (or several side by side) on DragonFruitPick-v0.

    python -m eval --policy scripted --episodes 200 --seed 0 --out runs/eval/scripted
    python -m eval --compare scripted,rrt_connect,policies/zoo/ppo_best4/policy.npz --episodes 200 --out runs/eval/cmp
    python -m eval --policy scripted --episodes 40 --cycle --out runs/eval/cycle
    python -m eval --policy rrt_connect --episodes 2000 --ray auto --out runs/eval/rrt   # on a Ray cluster
    python -m eval --compare scripted,rrt_connect --world living --episodes 100 --out runs/eval/living

Writes DIR/results.json, DIR/summary.md and DIR/success_vs_occlusion.png (with --compare: one such
directory per policy, DIR/<policy>/, plus DIR/compare.json, compare.md and one plot). Episode i uses
the environment seed S * 100003 + i, so every policy sees the same scenes (eval/episodes.py).
With --ray each episode is a task on a Ray actor (the `ray` extra), with the same results as a local
run of the same seeds. --world NAME runs on another env config: a preset of envs.config.PRESETS
(living: the living orchard of docs/living.md, at its own mix) or a YAML file of PickConfig fields,
with --mix on top where given; a world with living-orchard options is DragonFruitPick-v1 for every
policy (the baselines act there as in v0; a learned policy must have been trained on that observation),
and the results record the world's name and fields. Bad input (unknown policy, missing or corrupt
policy file, episodes < 1, unknown mix, unknown world, unreadable or invalid world file, a policy the
world does not fit, --ray without Ray installed) exits with status 2 and a one-line message on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

PROG = "python -m eval"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, argparse's status 2
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _int_at_least(what: str, lo: int):
    """argparse type: an integer >= lo, with an error that names `what`."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{what} must be >= {lo}, got {v}")
        return v

    return parse


def _positive_int(what: str):
    return _int_at_least(what, 1)


_seed = _int_at_least("seed", 0)


def build_parser() -> argparse.ArgumentParser:
    """The `python -m eval` command line; the module docstring is its description and epilog."""
    from envs.config import PRESETS
    from envs.scene.sampler import MIXES
    from eval.batch import DEFAULT_BATCH

    p = _Parser(
        prog=PROG,
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )
    p.add_argument("--policy", help="policy: scripted, rrt_connect, a zoo name or a path to a .npz policy file")
    p.add_argument("--compare", metavar="A,B,C", help="comma-separated policies to run on the same seeds, side by side")
    p.add_argument("--episodes", type=_positive_int("episodes"), default=100, help="episodes per policy (default 100)")
    p.add_argument("--seed", type=_seed, default=0, help="run seed S; episode i uses env seed S*100003+i (default 0)")
    p.add_argument("--out", type=Path, default=Path("runs/eval"), help="output directory (default runs/eval)")
    p.add_argument(
        "--mix",
        default=None,  # None: not given (a world's own mix, else "default")
        metavar="|".join(MIXES),
        help="occlusion mix of the scenes (default: default, the paper's 75/25 field mix; with --world, the "
        "world's own mix where it has one)",
    )
    p.add_argument(
        "--world",
        metavar="NAME",
        default=None,
        help=f"env config: a preset ({', '.join(sorted(PRESETS))}) or a YAML file of PickConfig fields "
        "(default: DragonFruitPick's defaults)",
    )
    p.add_argument(
        "--workers",
        type=_positive_int("workers"),
        default=None,
        help=f"processes (default: all cores, {os.cpu_count()}); 1 runs in this process; with --ray: actors "
        "(default: one per CPU of the cluster)",
    )
    p.add_argument(
        "--batch",
        type=_positive_int("batch"),
        default=DEFAULT_BATCH,
        help=f"episodes at a time per process on the batched env, its physics on threads (default {DEFAULT_BATCH}; "
        "1: one by one; the records are the same)",
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help="run the episodes on Ray: alone, a local instance; with an address, that cluster's "
        "(auto, ray://head:10001); needs the ray extra",
    )
    p.add_argument(
        "--cycle",
        action="store_true",
        help="after a successful approach run the paper's cut, place (p2) and reset (p3) and report the cycle",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    """`python -m eval`: evaluate one policy or compare several on the same seeds and write the
    reports; 0 when done (bad arguments exit with 2)."""
    from envs.scene.sampler import MIXES
    from eval.episodes import check_policy_world, env_config, resolve_world
    from policies.registry import PolicyUnavailableError, make_policy

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.mix is not None and args.mix not in MIXES:
        parser.error(f"unknown mix {args.mix!r}, expected one of {', '.join(MIXES)}")
    if args.compare and args.policy:
        parser.error("give --policy or --compare, not both")
    if args.compare is not None:
        specs = [s.strip() for s in args.compare.split(",") if s.strip()]
        if not specs:
            parser.error("--compare needs at least one policy")
    elif args.policy:
        specs = [args.policy]
    else:
        parser.error("one of --policy or --compare is required")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out} exists and is not a directory")
    try:  # before any episode runs: a folder that cannot be written is a one-line error, not a traceback
        args.out.mkdir(parents=True, exist_ok=True)
        probe = args.out / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        parser.error(f"--out {args.out}: cannot write there ({e.strerror or e})")
    try:  # the env config (a world's, or the mix alone) is valid before any episode runs
        if args.world is not None:
            args.world = resolve_world(args.world)
        config = env_config(args.mix, args.world).validate()
    except ValueError as e:
        msg = _one_line(e)
        parser.error(msg if args.world is not None else f"--mix {args.mix}: {msg}")
    for spec in specs:  # fail here, in one line, rather than inside the workers
        try:
            policy = make_policy(spec)
        except (ValueError, FileNotFoundError, PolicyUnavailableError) as e:
            msg = _one_line(e)
            parser.error(msg if repr(spec) in msg or spec in msg else f"policy {spec!r}: {msg}")
        if args.world is not None:
            try:
                check_policy_world(policy, spec, config, args.world)
            except ValueError as e:
                parser.error(_one_line(e))

    with contextlib.ExitStack() as stack:
        if args.ray is not None:
            _connect_ray(parser, stack, args.ray)
        _run(args, specs)
    return 0


def _connect_ray(parser: argparse.ArgumentParser, stack: contextlib.ExitStack, address: str) -> None:
    """Initialize Ray for the rest of the run (eval/ray_pool.py), or a one-line error: no Ray
    installed, or no cluster at `address`."""
    from eval import ray_pool

    try:
        ray_pool.require_ray()
    except ray_pool.RayUnavailableError as e:
        parser.error(str(e))
    try:
        stack.enter_context(ray_pool.connected(address))
    except (ConnectionError, ValueError, RuntimeError) as e:
        parser.error(f"--ray {address}: could not connect to Ray ({_one_line(e)})")


def _run(args: argparse.Namespace, specs: list[str]) -> None:
    """The evaluation (or comparison) itself and its summary on stdout."""
    from eval import runner
    from eval.report import print_summary

    progress, ray = not args.no_progress, args.ray is not None
    if args.compare is not None:
        cmp = runner.compare(
            specs, args.episodes, args.seed, args.out, args.mix, args.workers, args.cycle, progress, ray=ray,
            batch=args.batch, world=args.world,
        )  # fmt: skip
        for lab in cmp["policies"]:
            print_summary(json.loads((args.out / lab / "results.json").read_text()))
        print(f"wrote {args.out / 'compare.md'}, {args.out / 'compare.json'} and one directory per policy")
    else:
        res = runner.evaluate(
            specs[0], args.episodes, args.seed, args.out, args.mix, args.workers, args.cycle, progress, ray=ray,
            batch=args.batch, world=args.world,
        )  # fmt: skip
        print_summary(res)
        print(f"wrote {args.out / 'results.json'}, {args.out / 'summary.md'}, {args.out / 'success_vs_occlusion.png'}")


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


if __name__ == "__main__":
    sys.exit(main())
