"""The emulator on a pty from the command line: `python -m policies.deploy.emulator --scene-seed S`
prints `PORT <path>` and `TARGET <file>`, serves until SIGINT/SIGTERM, then writes its run report.
With --world the target file is the living twin's live camera report, rewritten atomically each
control period (the host reads it with `python -m policies.deploy --live`)."""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
import threading
from pathlib import Path

from envs.scene.sampler import MIXES
from policies.deploy.emulator.config import EmulatorConfig
from policies.deploy.emulator.mcu import Emulator

#: Where the CLI writes by default: under runs/ (git-ignored), not into the current folder.
DEFAULT_OUT = Path("runs/emulator/run.json")
DEFAULT_TARGET = DEFAULT_OUT.with_name("target.json")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m policies.deploy.emulator",
        description="STM32 lower-controller emulator on a pty: runs the protocol's segments on the MuJoCo arm. "
        "Prints 'PORT <path>' and 'TARGET <file>', serves until SIGINT/SIGTERM, then writes --out.",
    )
    ap.add_argument("--scene-seed", type=int, required=True, help="scene of DragonFruitPickEnv.reset(seed=S)")
    ap.add_argument(
        "--mix",
        default=None,
        choices=sorted(MIXES),
        help="occlusion mix of the scene sampler (default: the world's, else default)",
    )
    ap.add_argument(
        "--world",
        default=None,
        metavar="PRESET|YAML",
        help="the living orchard (issue 16): a preset (living) or a YAML of PickConfig fields; needs --env-version v1. "
        "The twin's cladodes sway as DragonFruitPick-v1's do for the same seed",
    )
    ap.add_argument(
        "--vision",
        default="env",
        choices=("env", "perfect"),
        help="camera report: the env's noisy detection or the truth",
    )
    ap.add_argument(
        "--env-version",
        default="v0",
        choices=("v0", "v1"),
        help="whose camera the twin reports: v0's (first-order IK) or v1's (exact IK); a v1 policy needs v1",
    )
    ap.add_argument("--corrupt", type=float, default=0.0, help="per-byte corruption probability (both directions)")
    ap.add_argument("--drop", type=float, default=0.0, help="per-frame loss probability (both directions)")
    ap.add_argument("--latency", type=float, default=0.0, help="added latency per frame and direction [s]")
    ap.add_argument(
        "--time-scale", type=float, default=1.0, help="simulated seconds per wall second (physics stays real)"
    )
    ap.add_argument(
        "--baud", type=int, default=None, help="line rate to emulate (default: what the host sets on the port)"
    )
    ap.add_argument("--no-line-rate", action="store_true", help="do not pace bytes at the baud rate")
    ap.add_argument("--fault-seed", type=int, default=0, help="seed of the fault injection")
    ap.add_argument(
        "--firmware",
        default="python",
        choices=("python", "c"),
        help="the MCU's brain: this package's Python state machine, or the C firmware core "
        "(policies/deploy/firmware/core, compiled on first use)",
    )
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"run report written on exit (default {DEFAULT_OUT})")
    ap.add_argument(
        "--target-out",
        type=Path,
        default=None,
        help=f"camera report for the host (default {DEFAULT_TARGET.name} next to --out); with --world rewritten "
        "each control period (the live camera)",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    """`python -m policies.deploy.emulator`: the controller on a new pty until the host is done; 2 on
    bad options, 1 if the firmware stopped with an error."""
    args = _parser().parse_args(argv)
    try:
        cfg = EmulatorConfig(
            scene_seed=args.scene_seed, mix=args.mix, world=args.world, vision=args.vision,
            env_version=args.env_version,
            time_scale=args.time_scale,
            corrupt=args.corrupt, drop=args.drop, latency=args.latency, line_rate=not args.no_line_rate,
            baud=args.baud, fault_seed=args.fault_seed, firmware=args.firmware,
        ).validate()  # fmt: skip
        em = Emulator(cfg)
    except (ValueError, RuntimeError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    target_out = args.target_out or args.out.with_name(DEFAULT_TARGET.name)
    em.write_target(target_out)
    if cfg.world is not None:
        em.report_file = target_out  # the live camera: a report each control period
    done = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        done.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # the scene, the model and the firmware core, kept out of the garbage collector: a collection over
    # them stops the loop (60 ms here); one past 3 heartbeat periods would read as a silent host
    gc.freeze()
    em.start()
    print(f"PORT {em.port}", flush=True)
    print(f"TARGET {target_out}", flush=True)
    while not done.wait(0.2):
        if not em.running:
            break
    em.stop()
    rep = em.report()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rep, indent=1))
    t = rep["target"]
    seen = dict(rep["faults"]["seen"])
    quiet = rep["events"].get("watchdog_at_rest", 0)
    if quiet and seen.get("WATCHDOG", 0) <= quiet:  # not a fault of the run: the host left with the arm at rest
        seen.pop("WATCHDOG")
    left = "; the host went quiet with the arm at rest (watchdog)" if quiet else ""
    print(
        f"emulator: {rep['segments']['applied']} segments applied, {rep['segments']['rejected']} rejected, "
        f"faults seen {seen or 'none'}{left}, V-cut pose {'reached' if t['reached'] else 'not reached'} "
        f"(position {t['final_errors']['position'] * 1000:.1f} mm); report {args.out}",
        flush=True,
    )
    return 1 if em.error is not None else 0


if __name__ == "__main__":
    sys.exit(main())
