"""Deployment benchmark: SEGMENT and TELEMETRY rates achieved over the emulator's pty at 115 200 and
921 600 baud beside the line-rate limit (baud / bits per frame), and the policy's inference time per
control step beside the control period.

    .venv/bin/python -m eval.benchmarks.deploy [--policy scripted] [--seconds 2] [--json out.json]

Link rates. The emulator (policies.deploy.emulator) paces its pty at the baud rate the host set (10
bits per byte, 8N1) in both directions, as the STM32's UART would; the host (policies.deploy.link)
streams hold segments (IMMEDIATE to where the arm rests, all executed) at 1.25 times what the line can carry
and asks for TELEMETRY every physics step, with the emulator's clock running `TIME_SCALE` times the
wall clock so that telemetry is offered faster than the line carries too. The ratio achieved / limit
says how close the stack gets to the wire (1.0: the line is the only bottleneck). A second run per
baud without the pacing ("raw pty") shows the ceiling of the Python stack itself (host and emulator
share this process and its GIL), with the host sending as fast as it can.

Policy time: `policy.act(obs)` per step on DragonFruitPick-v0 episodes, and the adapter's observation
build (Observer with mj_kinematics), beside control_dt (ratio = time / control period).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

BAUDS = (115_200, 921_600)
TIME_SCALE = 5.0
BITS_PER_BYTE = 10  # start + 8 data + stop


def _frame_sizes() -> dict[str, int]:
    from policies.deploy import protocol as p

    z = [0.0] * 6
    seg = p.SegmentCmd.to(z)
    tel = p.Telemetry(0, 0, 0, 0, p.McuState.IDLE, z, z, z)
    return {
        "segment": len(p.encode(seg, 1)),
        "telemetry": len(p.encode(tel, 1)),
        "heartbeat": len(p.encode(p.Heartbeat(), 1)),
    }


def link_rates(baud: int, line_rate: bool, seconds: float) -> dict[str, Any]:
    """Segments applied and telemetry received per second over one emulator session."""
    from envs.robot import params as P
    from policies.deploy import protocol as p
    from policies.deploy.emulator import Emulator, EmulatorConfig
    from policies.deploy.link import Link

    sizes = _frame_sizes()
    seg_limit = baud / (BITS_PER_BYTE * sizes["segment"])
    send_rate = 1.25 * seg_limit if line_rate else None
    count = {"tel": 0}

    def on_tel(_s: Any) -> None:
        count["tel"] += 1

    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    em = Emulator(EmulatorConfig(scene_seed=0, mix="clear", time_scale=TIME_SCALE, line_rate=line_rate)).start()
    try:
        with Link(
            em.port, baudrate=baud, telemetry_period=0.001, stale_after=2.0, ack_timeout=0.5, on_telemetry=on_tel
        ) as link:
            link.handshake()
            link.configure()
            s = link.wait_telemetry(timeout=2.0)
            q = np.clip(np.asarray(s.msg.q, float), P.JOINT_LOWER, P.JOINT_UPPER)
            cmd = p.SegmentCmd.to(q)
            sent = 0

            def pump(until: float) -> None:
                nonlocal sent
                nxt = time.monotonic()
                while (now := time.monotonic()) < until:
                    if send_rate is None or now >= nxt:
                        link.send_segment(cmd)
                        sent += 1
                        nxt += 0 if send_rate is None else 1.0 / send_rate
                    else:
                        time.sleep(min(nxt - now, 0.002))

            pump(time.monotonic() + 0.3)  # warm-up: queues fill, rates settle
            t0, a0, tel0, sent0 = time.monotonic(), em.applied_count, count["tel"], sent
            pump(t0 + seconds)
            t1, a1, tel1, sent1 = time.monotonic(), em.applied_count, count["tel"], sent
    finally:
        em.stop()
        sys.setswitchinterval(old)
    rep = em.report()
    dt = t1 - t0
    tel_limit = baud / (BITS_PER_BYTE * sizes["telemetry"])
    out = {
        "baud": baud,
        "line_rate": line_rate,
        "seconds": dt,
        "segments_sent_per_s": (sent1 - sent0) / dt,
        "segments_applied_per_s": (a1 - a0) / dt,
        "segment_limit_per_s": seg_limit,
        "segment_ratio": (a1 - a0) / dt / seg_limit,
        "telemetry_per_s": (tel1 - tel0) / dt,
        "telemetry_offered_per_s": TIME_SCALE / em.dt,
        "telemetry_limit_per_s": tel_limit,
        "telemetry_ratio": (tel1 - tel0) / dt / tel_limit,
        "telemetry_skipped_busy": rep["wire"].get("tx_skipped_busy", 0),
        "rejected": rep["segments"]["rejected_by_reason"],
        "host_decode_errors": sum(v for k, v in link.decoder.stats.items() if k != "frames"),
    }
    return out


def nominal_load(baud: int) -> dict[str, float]:
    """Line load of the protocol's nominal streams (docs/protocol.md Section 1) at a baud rate."""
    from policies.deploy import protocol as p

    s = _frame_sizes()
    cap = baud / BITS_PER_BYTE
    up = (s["heartbeat"] / p.HEARTBEAT_PERIOD + s["segment"] * 50) / cap  # segments at up to 50 Hz
    down = s["telemetry"] / p.TELEMETRY_PERIOD / cap
    return {"host_to_mcu": up, "mcu_to_host": down}


def policy_time(spec: str, steps: int) -> dict[str, Any]:
    """Inference time per control step of a policy, and the adapter's observation build."""
    import mujoco

    from envs.picking import DragonFruitPickEnv
    from policies.registry import make_policy

    env = DragonFruitPickEnv()
    policy = make_policy(spec)
    act, obs_t, resets = [], [], []
    seed = 0
    obs, _ = env.reset(seed=seed)
    t = time.perf_counter()
    policy.reset(env)
    resets.append(time.perf_counter() - t)
    for _ in range(steps):
        t = time.perf_counter()
        a = policy.act(obs)
        act.append(time.perf_counter() - t)
        # what the adapter does per step to build the observation (Observer over the seen scene)
        t = time.perf_counter()
        mujoco.mj_kinematics(env.model, env.data)
        env._obs()
        obs_t.append(time.perf_counter() - t)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            seed += 1
            obs, _ = env.reset(seed=seed)
            t = time.perf_counter()
            policy.reset(env)
            resets.append(time.perf_counter() - t)
    act_a, obs_a = np.array(act), np.array(obs_t)
    dt = env.config.control_dt
    return {
        "policy": spec,
        "steps": steps,
        "act_us_mean": float(act_a.mean() * 1e6),
        "act_us_p95": float(np.percentile(act_a, 95) * 1e6),
        "observation_us_mean": float(obs_a.mean() * 1e6),
        "reset_ms_mean": float(np.mean(resets) * 1e3),
        "control_dt_s": dt,
        "act_ratio_to_period": float(act_a.mean() / dt),
        "step_ratio_to_period": float((act_a.mean() + obs_a.mean()) / dt),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Segment and telemetry rates over the link per baud (paced and raw pty), the nominal line load
    and the policy's time per step; printed, and returned as the results dict."""
    ap = argparse.ArgumentParser(prog="python -m eval.benchmarks.deploy", description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="scripted", help="policy spec for the inference timing (policies.registry)")
    ap.add_argument("--seconds", type=float, default=2.0, help="measuring window per link run")
    ap.add_argument("--steps", type=int, default=300, help="policy steps timed")
    ap.add_argument("--no-raw", action="store_true", help="skip the unpaced (raw pty) runs")
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    res: dict[str, Any] = {"frame_bytes": _frame_sizes(), "links": [], "nominal_load": {}}
    for baud in BAUDS:
        res["nominal_load"][str(baud)] = nominal_load(baud)
        for paced in (True,) if args.no_raw else (True, False):
            res["links"].append(link_rates(baud, paced, args.seconds))
    res["policy"] = policy_time(args.policy, args.steps)

    fb = res["frame_bytes"]
    print(
        f"deploy link (frames on the wire: SEGMENT {fb['segment']} B, TELEMETRY {fb['telemetry']} B, "
        f"HEARTBEAT {fb['heartbeat']} B; {BITS_PER_BYTE} bits/byte)"
    )
    print(
        f"  {'baud':>7s} {'wire':9s} {'seg applied/s':>14s} {'limit':>7s} {'ratio':>6s}   "
        f"{'telemetry/s':>11s} {'limit':>7s} {'ratio':>6s}"
    )
    for r in res["links"]:
        print(
            f"  {r['baud']:7d} {'paced' if r['line_rate'] else 'raw pty':9s} "
            f"{r['segments_applied_per_s']:14.0f} {r['segment_limit_per_s']:7.0f} {r['segment_ratio']:6.2f}   "
            f"{r['telemetry_per_s']:11.0f} {r['telemetry_limit_per_s']:7.0f} {r['telemetry_ratio']:6.2f}"
        )
    for baud, load in res["nominal_load"].items():
        print(
            f"  nominal streams at {baud} baud (50 Hz segments + 20 Hz heartbeat / 50 Hz telemetry): "
            f"host->MCU {100 * load['host_to_mcu']:.0f} %, MCU->host {100 * load['mcu_to_host']:.0f} % of the line"
        )
    pt = res["policy"]
    print(
        f"policy {pt['policy']}: act {pt['act_us_mean']:.1f} us/step (p95 {pt['act_us_p95']:.1f}), "
        f"observation {pt['observation_us_mean']:.0f} us, "
        f"reset {pt['reset_ms_mean']:.1f} ms; step / control period {pt['step_ratio_to_period']:.4f}"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(res, indent=1, default=lambda x: None if isinstance(x, float) and not math.isfinite(x) else x)
        )
    return res


if __name__ == "__main__":
    main()
