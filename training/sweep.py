"""`python -m training.sweep`: one training run per seed of a config, here one after another or as Ray
tasks (the `ray` extra), and a summary of them all.

    python -m training.sweep --config training/configs/ppo.yaml --seeds 0,1,2 --out runs/sweep
    python -m training.sweep --config training/configs/ppo.yaml --seeds 0,1,2,3 --out runs/sweep --ray auto

Seed s trains the config with `seed: s` (python -m training's run, training/train.py) into OUT/seed_<s>/;
OUT/sweep.json lists each run's steps, final evaluation, policy file and a digest of its weights, and
the spread of the final success rate over the seeds. A run is deterministic per seed on CPU (one torch
thread), so a seed gives the same policy here and on Ray. With --ray each seed is a task of one CPU on
whichever node is free; it trains in a temporary directory there, and its run directory comes back
to OUT/seed_<s>/ on this machine, so the nodes need the project installed but no shared disk.
Bad input (bad --seeds, config or --total-steps, OUT holding runs, no Ray for --ray) exits with
status 2 and a one-line message on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import io
import json
import shutil
import statistics
import sys
import tarfile
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from training.config import TrainConfig

PROG = "python -m training.sweep"
#: `--ray` without an address: a local Ray instance (or the cluster RAY_ADDRESS names).
LOCAL = "local"
#: summary.json's fields that name files of the run (rewritten where a run directory moved).
PATH_KEYS = ("learning_curve", "policy")


def parse_seeds(text: str) -> list[int]:
    """`0,1,2` as [0, 1, 2]: distinct integers >= 0; ValueError naming what is wrong."""
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(not p for p in parts):
        raise ValueError(f"--seeds {text!r}: expected comma-separated integers such as 0,1,2")
    seeds = []
    for p in parts:
        try:
            s = int(p)
        except ValueError:
            raise ValueError(f"--seeds {text!r}: {p!r} is not an integer") from None
        if not 0 <= s <= 2**31 - 1:
            raise ValueError(f"--seeds {text!r}: seed {s} is outside [0, 2^31 - 1]")
        seeds.append(s)
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds {text!r}: a seed is repeated")
    return seeds


def seed_config(cfg: TrainConfig, seed: int) -> TrainConfig:
    """`cfg` with `seed` (everything a run draws flows from it)."""
    return dataclasses.replace(cfg, seed=int(seed)).validate()


def policy_digest(path: str | Path) -> str:
    """sha256 of a policy file's arrays (names and contents; not the zip's timestamps)."""
    import numpy as np

    h = hashlib.sha256()
    with np.load(path) as z:
        for k in sorted(z.files):
            a = z[k]
            h.update(k.encode())
            h.update(str(a.dtype).encode() + str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()


def train_seed(cfg: TrainConfig, seed: int, out: Path, total_steps: int | None, config_file: str | None) -> dict:
    """Train seed `seed` of `cfg` into `out` in this process; the run summary (training/train.py)."""
    from training.train import train

    return train(seed_config(cfg, seed), Path(out), total_steps=total_steps, config_file=config_file)


def train_seed_packed(
    cfg: TrainConfig, seed: int, total_steps: int | None, config_file: str | None
) -> tuple[dict, str, bytes]:
    """`train_seed` into a temporary directory (a Ray task's, on whichever node runs it): the
    summary, that directory's path and the run directory as a tar archive."""
    with tempfile.TemporaryDirectory(prefix=f"sweep_seed_{seed}_") as tmp:
        summary = train_seed(cfg, seed, Path(tmp), total_steps, config_file)
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w") as tar:
            for p in sorted(Path(tmp).iterdir()):
                tar.add(p, arcname=p.name)
        return summary, tmp, buf.getvalue()


def unpack(summary: dict, src: str, archive: bytes, out: Path) -> dict:
    """Extract a run directory packed by `train_seed_packed` into `out`; its summary with the file
    paths under `out` (also rewritten in out/summary.json)."""
    out.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(archive), mode="r") as tar:
        # the "data" filter (no links out, no devices) where Python has it (3.11.4 on)
        tar.extractall(out, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
    summary = dict(summary)
    for k in PATH_KEYS:
        if isinstance(summary.get(k), str) and summary[k].startswith(src):
            summary[k] = str(out / Path(summary[k]).relative_to(src))
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def run_entry(seed: int, out: Path, summary: dict) -> dict:
    """One seed's line of sweep.json: its steps, final evaluation, policy and the policy's digest."""
    return {
        "seed": int(seed),
        "dir": str(out),
        "steps": summary["steps"],
        "final_eval": summary["final_eval"],
        "wall_s": summary["wall_s"],
        "policy": summary["policy"],
        "policy_sha256": policy_digest(summary["policy"]),
    }


def spread(values: list[float]) -> dict[str, float] | None:
    """Mean, standard deviation (0 for one value), min and max; None without values."""
    if not values:
        return None
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return {"mean": statistics.fmean(values), "std": sd, "min": min(values), "max": max(values)}


@contextlib.contextmanager
def ray_connected(address: str | None) -> Iterator[Any]:
    """Ray initialized for the block (LOCAL or None: a local instance; otherwise ray.init's address);
    an instance this process already has is used and left running, one started here is shut down."""
    import ray

    if ray.is_initialized():
        yield ray
        return
    ray.init(address=None if address in (None, LOCAL) else address)
    try:
        yield ray
    finally:
        ray.shutdown()


def _train_on_ray(cfg: TrainConfig, seeds: list[int], out: Path, total_steps: int | None, config_file: str | None):
    """Each seed as a Ray task of one CPU; (seed, summary) in seed order, the run directories unpacked."""
    import ray

    task = ray.remote(num_cpus=1)(train_seed_packed)
    refs = [task.remote(cfg, s, total_steps, config_file) for s in seeds]
    for s, ref in zip(seeds, refs):
        summary, src, archive = ray.get(ref)
        yield s, unpack(summary, src, archive, out / f"seed_{s}")


def sweep(
    cfg: TrainConfig,
    seeds: list[int],
    out: Path | str,
    total_steps: int | None = None,
    ray: bool = False,
    config_file: str | None = None,
) -> dict:
    """Train every seed into OUT/seed_<s>/ (here one after another, or as Ray tasks with Ray already
    initialized) and write OUT/sweep.json; returns its content."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if ray:
        done = _train_on_ray(cfg, seeds, out, total_steps, config_file)
    else:
        done = ((s, train_seed(cfg, s, out / f"seed_{s}", total_steps, config_file)) for s in seeds)
    runs = [run_entry(s, out / f"seed_{s}", summary) for s, summary in done]
    finals = [r["final_eval"]["success_all"] for r in runs if "success_all" in r["final_eval"]]
    res = {
        "name": cfg.name,
        "config_file": config_file,
        "total_steps": total_steps or cfg.total_steps,
        "seeds": list(seeds),
        "backend": "ray" if ray else "local",
        "runs": runs,
        "final_success_all": spread(finals),
    }
    (out / "sweep.json").write_text(json.dumps(res, indent=2))
    return res


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, argparse's status 2
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The `python -m training.sweep` command line; the module docstring is its description."""
    ap = _Parser(
        prog=PROG,
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )
    ap.add_argument("--config", required=True, help="YAML training config (see training/configs/ppo.yaml)")
    ap.add_argument("--seeds", required=True, metavar="S,S,...", help="comma-separated seeds, one run each")
    ap.add_argument("--out", type=Path, required=True, help="sweep directory: OUT/seed_<s>/ and OUT/sweep.json")
    ap.add_argument("--total-steps", type=int, help="override the config's total_steps")
    ap.add_argument(
        "--ray",
        nargs="?",
        const=LOCAL,
        default=None,
        metavar="ADDRESS",
        help="train the seeds as Ray tasks: alone, on a local instance; with an address, on that cluster "
        "(auto, ray://head:10001); needs the ray extra",
    )
    ap.add_argument("--force", action="store_true", help="delete runs already in OUT/seed_<s>/ and start over")
    return ap


def main(argv: list[str] | None = None) -> int:
    """`python -m training.sweep`: 0 when every seed trained; 2 on bad input (one line on stderr)."""
    args = build_parser().parse_args(argv)

    def fail(msg: str) -> int:
        print(f"{PROG}: error: {msg}", file=sys.stderr)
        return 2

    try:
        from training.train import RUN_FILES
    except ImportError as e:
        return fail(f"training needs the train extra ({e}): pip install -e '.[train]', as make does")
    try:
        seeds = parse_seeds(args.seeds)
        cfg = TrainConfig.from_yaml(args.config)
        if args.total_steps is not None and args.total_steps < 1:
            raise ValueError(f"--total-steps {args.total_steps}, expected >= 1")
    except ValueError as e:
        return fail(" ".join(str(e).split()))
    if args.ray is not None:
        try:
            import ray  # noqa: F401
        except ImportError as e:
            return fail(f"--ray needs Ray, the ray extra ({e}): pip install -e '.[ray]'")
    held = {s: sorted(n for n in RUN_FILES if (args.out / f"seed_{s}" / n).exists()) for s in seeds}
    held = {s: h for s, h in held.items() if h}
    if held and not args.force:
        names = ", ".join(f"seed_{s}" for s in held)
        return fail(f"{args.out} already holds runs ({names}): --force deletes them and starts over")
    for s in held:
        print(f"--force: deleting the run in {args.out / f'seed_{s}'}", file=sys.stderr)
        shutil.rmtree(args.out / f"seed_{s}")
    with ray_connected(args.ray) if args.ray is not None else contextlib.nullcontext():
        res = sweep(cfg, seeds, args.out, args.total_steps, args.ray is not None, args.config)
    print(json.dumps({k: res[k] for k in ("name", "seeds", "backend", "final_success_all")}, indent=2))
    print(f"wrote {args.out / 'sweep.json'} and {', '.join(f'seed_{s}/' for s in seeds)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
