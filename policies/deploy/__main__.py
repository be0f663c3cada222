"""Run a policy on the arm's lower controller over a serial port, or plot a telemetry log.

    python -m policies.deploy --policy P --port URL [--target-json F [--live] | --target "x y z ax ay az roll_deg"]
                              [--world NAME] [--baud B] [--log F] [--max-time S]
    python -m policies.deploy replay LOG --out PNG

--policy: "scripted", "rrt_connect", a zoo name or a .npz file (policies.registry). --port: any
pyserial URL (/dev/ttyUSB0, the emulator's pty, socket://host:port). --target-json: a target file
(the emulator's twin file, or written by hand: policies.deploy.host.FileTarget); --target: the cut
pose in the base frame, metres, approach axis and claw roll in degrees. --live: the target file is a
live camera's, rewritten each control period (the emulator's with --world): read before every step,
the arm stopped on a stale or bad one, or one of another world than --world. --world: the environment
config the policy acts in (a preset such as living, or a YAML of PickConfig fields: the living orchard's
observation); a world whose camera is live or whose cladodes sway needs --live, and a file target
without --live must not be a live camera's report (one with a `frame`). --max-time: seconds of control
on the controller's clock (default: the environment's episode, max_steps * control_dt).

Writes the telemetry log (CSV), its events (LOG.events.jsonl) and a summary (LOG.summary.json / .md).
Exit status 0 when the run completed at the cut pose (estimated from telemetry against the camera's
target), 1 when it completed without reaching it; 2 with a one-line error for bad input or a failure (wrong port,
device gone mid-run, bad policy file, unreachable target, a fault of the controller), after commanding
the arm to stop whenever the link was up; 130 when interrupted (the arm is stopped too).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from policies.deploy import protocol as p

DEFAULT_LOG = Path("runs/deploy/telemetry.csv")


def _one_line(e: BaseException) -> str:
    text = str(e).strip() or type(e).__name__
    return text.splitlines()[0]


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr, flush=True)
    return 2


def _run_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m policies.deploy",
        description="Run a picking policy on the lower controller over a serial link "
        "(subcommand 'replay LOG --out PNG' plots a telemetry log).",
    )
    ap.add_argument("--policy", required=True, help="scripted | rrt_connect | zoo name | path/to/policy.npz")
    ap.add_argument("--port", required=True, help="pyserial URL: /dev/ttyUSB0, a pty path, socket://host:port")
    tgt = ap.add_mutually_exclusive_group(required=True)
    tgt.add_argument("--target-json", type=Path, help="target file (the emulator's --target-out, or by hand)")
    tgt.add_argument(
        "--target", help='cut pose "x y z ax ay az roll_deg": base frame, m; approach axis; roll in degrees'
    )
    ap.add_argument(
        "--live", action="store_true", help="--target-json is a live camera's report, rewritten each control period"
    )
    ap.add_argument("--world", default=None, metavar="PRESET|YAML", help="environment config: a preset or YAML")
    ap.add_argument("--baud", type=int, default=p.DEFAULT_BAUDRATE, help=f"baud rate (default {p.DEFAULT_BAUDRATE})")
    ap.add_argument("--log", type=Path, default=DEFAULT_LOG, help=f"telemetry CSV (default {DEFAULT_LOG})")
    ap.add_argument(
        "--max-time",
        type=float,
        default=None,
        help="seconds of control on the controller's clock (default: one episode)",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def _replay(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m policies.deploy replay", description="Plot a telemetry log to PNG.")
    ap.add_argument("log", type=Path, help="telemetry CSV written by a run")
    ap.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = ap.parse_args(argv)
    from policies.deploy.host import replay

    try:
        out = replay(args.log, args.out)
    except (ValueError, OSError) as e:
        return _fail(_one_line(e))
    print(f"wrote {out}")
    return 0


def _summary_md(s: dict) -> str:
    err = s.get("estimated_errors") or {}
    lines = [
        f"# Deployment run: {s['policy']}",
        "",
        f"- ended: {s['ended']} after {s['steps']} steps, {s['run_time_s']:.2f} s on the controller's clock, "
        f"{s['wall_s']:.2f} s wall",
        f"- segments sent: {s['counters'].get('segments_sent', 0)}, NACKed: {s['counters'].get('nacks', 0)}, "
        f"unconfirmed: {s['counters'].get('segments_unconfirmed', 0)}, clamps: {s['counters'].get('clamps', 0)}, "
        f"stops: {s['counters'].get('stops', 0)}",
        f"- policy time per step: {s['policy_time_ms']['mean']:.3f} ms mean, {s['policy_time_ms']['p95']:.3f} ms p95",
    ]
    if err:
        lines.append(
            f"- final TCP vs the camera's target: {err['position'] * 1000:.1f} mm, "
            f"axis {err['axis'] * 57.2958:.1f} deg, "
            f"roll {err['roll'] * 57.2958:.1f} deg ({'within' if s['estimated_reached'] else 'outside'} the tolerances)"
        )
    lines.append(f"- telemetry log: `{s['log']}`")
    return "\n".join(lines) + "\n"


def _run(argv: list[str]) -> int:
    args = _run_parser().parse_args(argv)
    from envs.config import PickConfig, world_fields
    from policies.deploy.host import (
        Adapter,
        AdapterConfig,
        AdapterError,
        FileTarget,
        LiveFileTarget,
        PoseTarget,
        TargetError,
    )
    from policies.deploy.link import Link, LinkError

    # Everything that can be checked before the port opens is checked first: the arm never moves
    # for a run that cannot start.
    if args.max_time is not None and not (args.max_time > 0):
        return _fail(f"--max-time {args.max_time}: expected seconds > 0")
    if args.baud <= 0:
        return _fail(f"--baud {args.baud}: expected a positive rate")
    try:
        from policies.registry import make_policy

        policy = make_policy(args.policy)
    except Exception as e:  # noqa: BLE001 - every loader failure is a bad --policy
        msg = _one_line(e)  # the name once: the loader's message usually names it already
        return _fail(msg if args.policy in msg else f"policy {args.policy!r}: {msg}")
    if args.live and args.target_json is None:
        return _fail("--live needs --target-json: the file the live camera rewrites")
    try:
        if args.target_json is not None:
            source = LiveFileTarget(args.target_json, world=args.world) if args.live else FileTarget(args.target_json)
            if not args.target_json.is_file():
                raise TargetError(f"target file not found: {args.target_json}")
        else:
            source = PoseTarget.parse(args.target)
        pick = PickConfig.from_dict(world_fields(args.world)) if args.world else PickConfig()
        if not args.live and (pick.detection == "live" or pick.branches == "compliant"):
            raise ValueError(
                f"--world {args.world}: its scene moves (detection={pick.detection!r}, branches={pick.branches!r}), "
                "the camera's report each control period is needed: give --live --target-json (the live report file)"
            )
        config = AdapterConfig(
            pick=pick, max_time=args.max_time, log_path=args.log, progress=not args.no_progress
        ).validate()
    except (TargetError, ValueError) as e:
        return _fail(_one_line(e))
    try:
        link = Link(args.port, baudrate=args.baud)
    except LinkError as e:
        return _fail(_one_line(e))
    adapter = Adapter(link, policy, source, config)
    try:
        summary = adapter.run()
    except KeyboardInterrupt:
        adapter._safe_stop()
        link.close()
        print("interrupted: arm stopped", file=sys.stderr)
        return 130
    except (LinkError, AdapterError, TargetError) as e:
        link.close()  # STOP first when the port still works (the adapter stopped the arm already)
        return _fail(_one_line(e))
    except Exception as e:  # noqa: BLE001 - stopped by the adapter; report in one line
        link.close()
        return _fail(f"{type(e).__name__}: {_one_line(e)}")
    link.close()
    base = Path(args.log)
    base.with_suffix(".summary.json").write_text(json.dumps(summary, indent=1))
    base.with_suffix(".summary.md").write_text(_summary_md(summary))
    err = summary["estimated_errors"] or {}
    reached = bool(summary["estimated_reached"])
    print(
        f"deploy: {summary['policy']} {summary['steps']} steps, "
        f"{summary['counters'].get('segments_sent', 0)} segments, {summary['counters'].get('nacks', 0)} NACKs; "
        f"TCP {err.get('position', float('nan')) * 1000:.1f} mm from the camera's "
        f"target; log {args.log}"
    )
    print(
        f"pick: the cut pose {'reached' if reached else 'NOT reached'} "
        "(estimated from telemetry against the camera's target; the host sees no contacts)"
    )
    return 0 if reached else 1


def main(argv: list[str] | None = None) -> int:
    """`python -m policies.deploy`: run a policy over the serial link (`replay LOG`: replay a
    telemetry log); the subcommand's exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "replay":
        return _replay(argv[1:])
    return _run(argv)


if __name__ == "__main__":
    sys.exit(main())
