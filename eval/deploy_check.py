"""Deployment check: a policy's success in the simulation and through the deployment stack, scene by scene.

    python -m eval.deploy_check --policy SPEC --scenes 50 [--seed 0] [--mix default] [--world NAME]
                                [--time-scale 2] [--firmware python|c]

Scene i is the environment's `reset(seed=episode_seed(seed, i))` (eval.episodes' seeds). Each scene runs

  env:       DragonFruitPickEnv + the policy, as eval.episodes runs it (success as the env counts it);
  deployed:  the STM32 emulator (policies.deploy.emulator) holding that very scene and camera report,
             the policy behind the host adapter (policies.deploy.host), the serial link over a real
             pty in between. Success is the environment's test, made by the emulator on the
             environment's control grid from the first segment on: the true V-cut pose within the
             tolerances, no contact in the last control period, no hard contact before, within the
             env's max_steps * control_dt. The run ends there (or at the time limit).

`--world NAME` (a preset such as `living`, or a YAML of PickConfig fields, as `python -m eval --world`)
runs the living orchard: the env made with that world (DragonFruitPick-v1 for every policy), and a
living twin (EmulatorConfig.world) whose wind, fruit and camera start with its first segment and run
on the env's control grid; its camera makes the env's report each period (emulator.camera), which
the host reads before each control step (host.live.LiveTarget, handed over in memory), so that
camera_target, seen_layout() and the observation follow the live camera as in the env.

`--firmware c` puts the C firmware core (policies/deploy/firmware/core, the code the STM32 runs) in the
emulator's place of its Python state machine; the pty, the arm and the verdict stay the same.

The emulator runs `--time-scale` times faster than the wall clock (the physics is the same); the host
keeps step with the controller's clock. Faults can be injected (--corrupt, --drop, --latency), and
`--noisy N` adds a second run of the first N scenes on a noisy line (NOISY: 1 % of bytes corrupted,
5 % of frames lost, 20 ms more latency per frame and direction), reported beside the first.
Emulator and host share one process; on a loaded machine the host can stall long enough for the
controller's watchdog (150 ms) or the link's staleness guard to stop the arm, which the environment
never does. Such a run is flagged "disturbed" and rerun (--retries, not with injected faults); the
report lists the reruns and what stayed disturbed. A camera report the host refused, or a target it
could not use, is an error of the run (listed under errors, never rerun). The emulator's scene must
be the env's (its scene bucket is checked scene by scene): a mismatch is an error of the check
(scene_mismatches, exit status 1), not a disagreement.

Writes runs/deploy_check.json and .md (or --out PREFIX.{json,md}; `make report` writes the committed
docs/reports/deploy_check) with both success rates
(Wilson 95 % intervals), their agreement and the per-scene results, and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from envs.jsonable import jsonable
from eval.episodes import episode_seed
from eval.stats import rate
from policies.base import seed_episode

DEFAULT_OUT = Path("runs/deploy_check")  # the committed report is make report's --out
#: The noisy line of `--noisy` (issue 12): per byte, per frame, s per frame and direction.
NOISY = {"corrupt": 0.01, "drop": 0.05, "latency": 0.02}


def run_deployed(spec: str, mix: str | None, seed: int, *, world: str | None = None, time_scale: float = 2.0,
                 corrupt: float = 0.0, drop: float = 0.0, latency: float = 0.0, policy: Any = None,
                 firmware: str = "python") -> dict[str, Any]:  # fmt: skip
    """One scene through emulator + adapter over a pty; the emulator's verdict and the run's facts.
    `mix` None: "default", or the world's own mix with a `world` (eval.episodes.env_config); the
    emulator is handed the env config's very mix, so that both sides hold the same scene."""
    from eval.episodes import env_config, world_env_version
    from policies.deploy.emulator import Emulator, EmulatorConfig
    from policies.deploy.host import (
        Adapter,
        AdapterConfig,
        AdapterError,
        CameraRefused,
        DictTarget,
        LiveTarget,
        TargetError,
    )
    from policies.deploy.link import Link, LinkError
    from policies.registry import make_policy

    pick = env_config(mix, world)
    limit = pick.max_steps * pick.control_dt
    policy = make_policy(spec) if policy is None else policy
    em = Emulator(
        EmulatorConfig(
            scene_seed=seed,
            mix=pick.mix,  # the env's own: the world's unless `mix` names another ("default" too)
            world=world,
            time_scale=time_scale,
            corrupt=corrupt,
            drop=drop,
            latency=latency,
            fault_seed=seed,
            env_version=world_env_version(policy, pick),  # the twin's camera is the policy's env's
            firmware=firmware,
        )
    )
    error = None
    refused = False  # a camera report or target the host refused: an error of the run, never a stall
    summary: dict[str, Any] = {}
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # emulator and host share this process's GIL
    t0 = time.perf_counter()
    try:
        em.start()
        seed_episode(policy, seed)  # the planner seeded as eval.episodes seeds it: both sides plan alike
        link = Link(em.port)
        try:
            cfg = AdapterConfig(pick=pick, max_time=limit + 2.0, settle=False)
            # a living twin's camera reports each control period (in memory); a still one's once
            source = (
                LiveTarget(em.reports, "emulator twin camera", world=world)
                if world
                else DictTarget(em.twin(), "emulator twin")
            )
            adapter = Adapter(link, policy, source, cfg)

            def done() -> bool:
                el = em.elapsed
                return em.reached_at is not None or em.hard_contact_at is not None or (el is not None and el > limit)

            summary = adapter.run(until=done)
        except (TargetError, CameraRefused) as e:
            error, refused = str(e), True
        except (LinkError, AdapterError) as e:
            error = str(e)
        finally:
            link.close()
    finally:
        em.stop()
        sys.setswitchinterval(old_switch)
    rep = em.report()
    t = rep["target"]
    c = summary.get("counters", {})
    ev = summary.get("events", {})
    starts = [a.t for a in em.applied]
    gap = max((b - a for a, b in zip(starts, starts[1:])), default=0.0)
    watchdog = rep["faults"]["seen"].get("WATCHDOG", 0)
    # A host that stalled (this machine's load, not the stack) shows as a watchdog trip, a STOP of the
    # link's staleness guard or a long gap between segments; such a run is flagged "disturbed".
    disturbed = bool(watchdog or ev.get("link_stop", 0) or gap > 3 * pick.control_dt or (error and not refused))
    return {
        "success": bool(em.success(limit)),
        "reached_at": t["reached_at"],
        "contact": t["contact"],
        "hard_contact": t["hard_contact_at"] is not None,
        "final_position_error": t["final_errors"]["position"],
        "segments_sent": c.get("segments_sent", 0),
        "segments_applied": rep["segments"]["applied"],
        "rejected": rep["segments"]["rejected_by_reason"],
        "segments_unconfirmed": c.get("segments_unconfirmed", 0),
        "stops": c.get("stops", 0),
        "policy_time_ms": (summary.get("policy_time_ms") or {}).get("mean"),
        "bucket": rep["occlusion_bucket"],
        "scene_bucket": em.scene.bucket,  # the env's record's bucket ("enclosed" for an enclosed scene)
        "first_contact_at": t["first_contact_at"],
        "hard_contact_at": t["hard_contact_at"],
        "watchdog_trips": watchdog,
        "link_stops": ev.get("link_stop", 0),
        "camera_frames": em.camera.frame if em.camera is not None else None,
        "camera_late": c.get("camera_late", 0),
        "host_frame": summary.get("camera_frame"),  # the last camera frame the host acted on
        "host_steps": summary.get("steps"),
        "periods_missed": c.get("periods_missed", 0),
        "max_segment_gap_s": gap,
        "disturbed": disturbed,
        "error": error or rep["error"],
        "wall_s": time.perf_counter() - t0,
    }


def check(
    spec: str,
    scenes: int,
    seed: int = 0,
    mix: str | None = None,
    time_scale: float = 2.0,
    corrupt: float = 0.0,
    drop: float = 0.0,
    latency: float = 0.0,
    progress: bool = True,
    retries: int = 2,
    firmware: str = "python",
    world: str | None = None,
) -> dict[str, Any]:
    """Run both sides on `scenes` scenes; the results structure that main() writes. `mix` None:
    "default", or the world's own mix with a `world`."""
    from envs import ENV_IDS
    from eval.episodes import EpisodeRunner, env_config, world_env_version
    from policies.registry import make_policy, policy_label

    config = env_config(mix, world)  # a bad world fails here
    version = world_env_version(make_policy(spec), config)  # fail early on a bad spec
    runner = EpisodeRunner(spec, mix, world=world)
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=scenes, desc="deploy_check", unit="scene")
        except ImportError:
            pass
    rows = []
    t0 = time.perf_counter()
    for i in range(scenes):
        s = episode_seed(seed, i)
        env_rec = runner.run(i, s)
        reruns = 0
        while True:
            dep = run_deployed(spec, mix, s, world=world, time_scale=time_scale, corrupt=corrupt, drop=drop,
                               latency=latency, firmware=firmware)  # fmt: skip
            # with injected faults, stalls are part of the test; otherwise a disturbed run is rerun
            if not dep["disturbed"] or reruns >= retries or corrupt or drop or latency:
                break
            reruns += 1
        dep["reruns"] = reruns
        if dep["scene_bucket"] != env_rec.bucket:  # not the env's scene: an error of the check, not a disagreement
            dep["scene_mismatch"] = True
            dep["error"] = (
                f"scene mismatch: the emulator's scene is {dep['scene_bucket']!r}, the env's {env_rec.bucket!r} "
                f"(seed {s}, mix {config.mix!r})"
            )
        rows.append({
            "index": i,
            "seed": s,
            "bucket": env_rec.bucket,
            "env_success": env_rec.success,
            "env_time_s": env_rec.time_s if env_rec.success else None,
            "env_failure": env_rec.failure,
            "deployed_success": dep["success"],
            "deployed_time_s": dep["reached_at"],
            "deployed": dep,
        })  # fmt: skip
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    n = len(rows)
    k_env = sum(r["env_success"] for r in rows)
    k_dep = sum(r["deployed_success"] for r in rows)
    same = sum(r["env_success"] == r["deployed_success"] for r in rows)
    both = [r for r in rows if r["env_success"] and r["deployed_success"]]
    dt = [r["deployed_time_s"] - r["env_time_s"] for r in both]
    return jsonable({
        "policy": spec,
        "label": policy_label(spec),
        "env_id": ENV_IDS[version],
        "scenes": n,
        "seed": seed,
        "mix": config.mix,
        "world": world,
        "time_scale": time_scale,
        "firmware": firmware,
        "faults": {"corrupt": corrupt, "drop": drop, "latency": latency},
        "env": rate(k_env, n),
        "deployed": rate(k_dep, n),
        "agreement": same / n if n else None,
        "only_env": [r["index"] for r in rows if r["env_success"] and not r["deployed_success"]],
        "only_deployed": [r["index"] for r in rows if r["deployed_success"] and not r["env_success"]],
        "time_to_success_diff_s": {"mean": sum(dt) / len(dt), "max_abs": max(abs(x) for x in dt)} if dt else None,
        "nacks": sum(sum(r["deployed"]["rejected"].values()) for r in rows),
        "reruns": sum(r["deployed"]["reruns"] for r in rows),
        "disturbed": [r["index"] for r in rows if r["deployed"]["disturbed"]],
        "segments_sent": sum(r["deployed"]["segments_sent"] for r in rows),
        "errors": [{"index": r["index"], "error": r["deployed"]["error"]} for r in rows if r["deployed"]["error"]],
        "scene_mismatches": [r["index"] for r in rows if r["deployed"].get("scene_mismatch")],
        "per_scene": rows,
        "wall": time.perf_counter() - t0,
    })  # fmt: skip


def _pct(r: dict) -> str:
    if r["success_rate"] is None:
        return "-"
    lo, hi = r["ci95"]
    return f"{100 * r['success_rate']:.1f} % ({r['successes']}/{r['episodes']}; 95 % CI {100 * lo:.1f}-{100 * hi:.1f})"


def markdown(res: dict[str, Any]) -> str:
    """The Markdown report of check()'s results: the fault-free section, then the noisy line's if it ran."""
    lines = [f"# Deployment check: {res['label']}", "", *_section(res)]
    if res.get("noisy"):
        n = res["noisy"]
        f = n["faults"]
        lines += [
            "",
            f"## On a noisy line: {100 * f['corrupt']:g} % of bytes corrupted, "
            f"{100 * f['drop']:g} % of frames lost, "
            f"{1000 * f['latency']:g} ms more latency per frame and direction",
            "",
            *_section(n),
        ]
    return "\n".join(lines) + "\n"


def _section(res: dict[str, Any]) -> list[str]:
    lines = [
        f"{res['scenes']} scenes (seed {res['seed']}, mix `{res['mix']}`"
        f"{f', world `{w}`' if (w := res.get('world')) else ''}), each run in "
        f"{res.get('env_id', 'DragonFruitPick-v0')} and through "
        f"the STM32 emulator + host adapter over a pty (time scale {res['time_scale']}, faults {res['faults']}"
        f"{', the C firmware core' if res.get('firmware') == 'c' else ''}).",
        "",
        "| | success |",
        "| --- | --- |",
        f"| environment | {_pct(res['env'])} |",
        f"| deployed (emulator + adapter) | {_pct(res['deployed'])} |",
        "",
        f"Agreement scene by scene: {100 * res['agreement']:.1f} %. "
        f"Succeeded only in the env: {res['only_env'] or 'none'}; only deployed: {res['only_deployed'] or 'none'}. "
        f"Segments sent {res['segments_sent']}, refused {res['nacks']}.",
    ]
    if res["time_to_success_diff_s"]:
        d = res["time_to_success_diff_s"]
        lines.append(f"Time to success, deployed minus env: mean {d['mean']:+.2f} s, largest {d['max_abs']:.2f} s.")
    if any(res["faults"].values()):
        lines.append(
            f"Runs with a watchdog trip, a link STOP or a segment gap over 3 control periods (the injected faults; not "
            f"rerun): {res['disturbed'] or 'none'}. Segments unconfirmed by telemetry (lost, or overtaken within a "
            f"telemetry period): {sum(r['deployed']['segments_unconfirmed'] for r in res['per_scene'])}."
        )
    else:
        lines.append(
            f"Runs rerun because the host stalled (watchdog trip, link STOP or a segment gap over 3 control periods; "
            f"this machine's load, not the stack): {res['reruns']}; "
            f"still disturbed after the reruns: {res['disturbed'] or 'none'}."
        )
    if res["errors"]:
        lines.append(f"Runs that ended with an error: {res['errors']}")
    lines += ["", "| scene | seed | bucket | env | env time [s] | deployed | deployed time [s] | NACKs "
                  "| watchdog trips | link stops |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for r in res["per_scene"]:
        f = lambda x: "-" if x is None else f"{x:.1f}"  # noqa: E731
        d = r["deployed"]
        lines.append(
            f"| {r['index']} | {r['seed']} | {r['bucket']} | {'yes' if r['env_success'] else 'no'} | "
            f"{f(r['env_time_s'])} | "
            f"{'yes' if r['deployed_success'] else 'no'} | {f(r['deployed_time_s'])} | {sum(d['rejected'].values())} | "
            f"{d['watchdog_trips']} | {d['link_stops']} |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    """`python -m eval.deploy_check`: check() fault-free (and again on a noisy line with
    --noisy), the JSON and Markdown reports at --out; 2 on bad arguments or a check that cannot
    run (unknown policy, emulator failure)."""
    ap = argparse.ArgumentParser(prog="python -m eval.deploy_check", description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="scripted | rrt_connect | zoo name | path/to/policy.npz")
    ap.add_argument("--scenes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0, help="run seed (scene i: env seed episode_seed(seed, i))")
    ap.add_argument(
        "--mix", default=None, help="occlusion mix (envs.scene.sampler.MIXES; default: the world's, else default)"
    )
    ap.add_argument(
        "--world", default=None, metavar="PRESET|YAML",
        help="the living orchard: a preset (living) or a YAML of PickConfig fields, as python -m eval --world",
    )  # fmt: skip
    ap.add_argument("--time-scale", type=float, default=2.0, help="emulator seconds per wall second")
    ap.add_argument("--corrupt", type=float, default=0.0, help="per-byte corruption probability on the pty")
    ap.add_argument("--drop", type=float, default=0.0, help="per-frame loss probability on the pty")
    ap.add_argument("--latency", type=float, default=0.0, help="added latency per frame and direction [s]")
    ap.add_argument(
        "--noisy", type=int, default=0, metavar="N", help=f"also run the first N scenes on a noisy line {NOISY}"
    )
    ap.add_argument(
        "--retries", type=int, default=2, help="reruns of a deployed run disturbed by a host stall (no faults injected)"
    )
    ap.add_argument(
        "--firmware",
        default="python",
        choices=("python", "c"),
        help="the emulator's MCU: its Python state machine or the C firmware core (compiled on first use)",
    )
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output prefix (default {DEFAULT_OUT})")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.scenes < 1 or not 0 <= args.noisy <= args.scenes:
        print(
            f"error: need --scenes >= 1 and 0 <= --noisy <= --scenes, got {args.scenes} and {args.noisy}",
            file=sys.stderr,
        )
        return 2
    try:
        res = check(
            args.policy,
            args.scenes,
            args.seed,
            args.mix,
            args.time_scale,
            args.corrupt,
            args.drop,
            args.latency,
            progress=not args.no_progress,
            retries=args.retries,
            firmware=args.firmware,
            world=args.world,
        )
        if args.noisy:
            res["noisy"] = check(
                args.policy, args.noisy, args.seed, args.mix, args.time_scale, **NOISY, progress=not args.no_progress,
                firmware=args.firmware, world=args.world,
            )  # fmt: skip
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    js, md = args.out.with_suffix(".json"), args.out.with_suffix(".md")
    js.write_text(json.dumps(res, indent=1))
    md.write_text(markdown(res))
    print(f"deploy_check {res['label']}: env {_pct(res['env'])}; deployed {_pct(res['deployed'])}; agreement "
          f"{100 * res['agreement']:.0f} %; wrote {js} and {md}")  # fmt: skip
    if args.noisy:
        print(f"deploy_check on the noisy line {NOISY}: deployed {_pct(res['noisy']['deployed'])}")
    bad = res["scene_mismatches"] + (res["noisy"]["scene_mismatches"] if args.noisy else [])
    if bad:
        print(f"error: the emulator held another scene than the env in scenes {bad}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
