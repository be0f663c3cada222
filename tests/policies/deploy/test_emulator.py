"""The STM32 emulator over a real pty: protocol answers and refusals, telemetry, watchdog on link loss,
latched e-stop, a fuzzed frame stream that must never get an invalid command executed, and the CLI.

The emulator runs in-process (a thread) at a time scale above 1 with the real physics; a raw host
(pyserial on the slave end, no heartbeat thread unless asked) drives it frame by frame."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from envs.robot import params as P
from policies.deploy import protocol as p
from policies.deploy.emulator import limit_violation
from policies.deploy.link import Link

from rawhost import AWAY, CONFIG, RawHost, emulator_cli, raw_frame, segment_payload
from waiting import wait_for

ROOT = Path(__file__).resolve().parents[3]
PY = sys.executable
SCALE = 2.0  # the emulator fixture's time scale (conftest.py)


def segment_from(q0: np.ndarray, q1: np.ndarray, mode: p.StartMode = p.StartMode.IMMEDIATE) -> p.SegmentCmd:
    """A segment from q0 (where the arm will be: the MCU plans from its own setpoint) to q1."""
    return p.SegmentCmd.to(q1, mode)


# --- answers and refusals ---------------------------------------------------------------------------
def test_telemetry_stream_and_session(emulator, host_factory) -> None:
    em = emulator()
    host = host_factory(em.port)
    time.sleep(0.1)
    assert not host.telemetry()  # no telemetry before the handshake
    seq = host.send(p.Handshake())
    ack = host.reply(seq)
    assert isinstance(ack, p.HandshakeAck) and ack.n_joints == 6 and ack.tick == np.float32(1e-3)
    assert wait_for(lambda: len(host.telemetry()) >= 6)
    tel = [m for _, m in host.telemetry()]
    assert all(m.fault_bits & p.Fault.NOT_CONFIGURED for m in tel)
    assert set(np.diff([m.tick for m in tel])) == {20}, (
        [m.tick for m in tel],
        host.decoder.stats,
        em.report()["wire"],
    )  # 20 ms, whole ticks
    m = tel[-1]
    assert m.state == p.McuState.IDLE and m.last_applied_seq == 0 and m.queue_depth == 0
    np.testing.assert_allclose(m.q, em.scene.q_start, atol=2e-3)
    np.testing.assert_allclose(m.power, np.float32(np.asarray(m.tau) * np.asarray(m.qd)), rtol=1e-5, atol=1e-7)
    seq = host.send(CONFIG)
    assert isinstance(host.reply(seq), p.Ack)
    t = time.monotonic()
    assert wait_for(lambda: any(not (m.fault_bits & p.Fault.NOT_CONFIGURED) for _, m in host.telemetry(t)))
    # the clock runs SCALE times faster than the wall
    a, b = host.telemetry()[0], host.telemetry()[-1]
    assert (b[1].tick - a[1].tick) * 1e-3 / (b[0] - a[0]) == pytest.approx(
        SCALE, rel=0.5
    )  # a loaded machine stalls the reader; a wrong scale is off by 2x or more


def test_segment_refusals(emulator, host_factory) -> None:
    em = emulator(watchdog_misses=20)  # about refusals, not the watchdog: no trip from a stalled test host
    host = host_factory(em.port)
    q = em.scene.q_start
    good = segment_from(q, q + 0.1 * AWAY)

    def answer(msg: p.Message | bytes, seq: int | None = None) -> p.Message | None:
        t = time.monotonic()
        if isinstance(msg, bytes):
            host.write(msg)
            return host.reply(seq, since=t)  # type: ignore[arg-type]
        return host.reply(host.send(msg, seq), since=t)

    r = answer(CONFIG)
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.NOT_READY  # before HANDSHAKE
    r = answer(p.Handshake(n_joints=5))
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.BAD_JOINT_COUNT
    assert isinstance(answer(p.Handshake()), p.HandshakeAck)
    r = answer(good)
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.NOT_READY  # before CONFIG
    bad_cfg = p.Config(P.V_MAX * 2, P.A_MAX, P.JOINT_LOWER, P.JOINT_UPPER)
    r = answer(bad_cfg)
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.BAD_VALUE  # faster than the drives
    assert isinstance(answer(CONFIG), p.Ack)
    host.beating.set()

    # NaN in a frame with a valid CRC: NACK BAD_VALUE, never executed
    host.seq = p.seq_next(host.seq)
    nan_q1 = np.array(good.q1)
    nan_q1[3] = np.nan
    r = answer(raw_frame(p.MsgType.SEGMENT, host.seq, segment_payload(nan_q1)), host.seq)
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.BAD_VALUE
    # a bad CRC: dropped without an answer
    host.seq = p.seq_next(host.seq)
    frame = bytearray(p.encode(good, host.seq))
    frame[20] ^= 0x40
    assert answer(bytes(frame), host.seq) is None
    assert em.report()["frames"]["crc_error"] + em.report()["frames"]["cobs_error"] >= 1
    # past a joint limit
    over = q.copy()
    over[3] = P.JOINT_UPPER[3] + 0.05
    r = answer(p.SegmentCmd.to(over))
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.LIMIT
    assert not em.applied
    # a good one runs; an older seq after it is stale, a duplicate too
    seq = host.send(good)
    assert wait_for(lambda: host.latest().last_applied_seq == seq)
    assert host.latest().state == p.McuState.MOVING
    r = answer(good, seq)
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.STALE_SEQ
    r = answer(good, seq - 1)
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.STALE_SEQ
    # queue: QUEUED segments continue from the end of the one before, at most queue_size wait
    t = time.monotonic()
    chain, last = [], np.asarray(good.q1, float)
    for _ in range(em.cfg.queue_size + 1):
        nxt = last + 0.01 * AWAY
        chain.append(host.send(segment_from(last, nxt, p.StartMode.QUEUED)))
        last = nxt
    r = host.reply(chain[-1], since=t)
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.QUEUE_FULL
    assert all(host.reply(s, timeout=0.01, since=t) is None for s in chain[:-1])  # accepted silently
    assert wait_for(lambda: host.latest().queue_depth > 0)
    assert wait_for(lambda: host.latest().last_applied_seq == chain[-2], timeout=10), (
        chain,
        list(em.rejections),
        [a.seq for a in em.applied],
    )
    assert [a.seq for a in em.applied][-len(chain) + 1 :] == chain[:-1]
    assert em.error is None and em.running


def test_link_loss_stops_the_arm_within_three_heartbeat_periods(emulator, host_factory) -> None:
    em = emulator()
    host = host_factory(em.port)
    host.open_session(heartbeat_period=0.05)
    q = em.scene.q_start
    seq = host.send(segment_from(q, q + 0.4 * AWAY))
    assert wait_for(lambda: host.latest().last_applied_seq == seq)
    assert wait_for(lambda: np.max(np.abs(host.latest().qd)) > 0.1)
    host.beating.clear()  # the host goes quiet
    quiet = host.last_sent
    assert wait_for(lambda: host.latest().fault_bits & p.Fault.WATCHDOG, timeout=2.0)
    first = next((t, m) for t, m in host.telemetry(quiet) if m.fault_bits & p.Fault.WATCHDOG)
    # stop began within 3 heartbeat periods (+ one telemetry period and scheduling slack)
    assert first[0] - quiet <= 3 * 0.05 + 0.02 / SCALE + 0.05
    assert first[1].state == p.McuState.STOPPING
    # it decelerates at a_max to rest and holds, fault latched
    assert wait_for(lambda: host.latest().state == p.McuState.FAULT, timeout=8.0)
    m = host.latest()
    assert np.max(np.abs(m.qd)) < 5e-3 and m.fault_bits & p.Fault.WATCHDOG
    speeds = [np.max(np.abs(t.qd)) for _, t in host.telemetry(first[0])]
    assert speeds[-1] < speeds[0]
    # while latched a segment is refused; CLEAR (or HANDSHAKE) lifts it
    n_applied = len(em.applied)
    r = host.reply(host.send(segment_from(np.asarray(m.q), np.asarray(m.q) + 0.05 * AWAY)))
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.FAULT_ACTIVE
    assert len(em.applied) == n_applied
    host.beating.set()
    assert isinstance(host.reply(host.send(p.Clear())), p.Ack)
    assert wait_for(lambda: host.latest().state == p.McuState.IDLE and not host.latest().fault_bits & p.Fault.WATCHDOG)


def test_estop_latches_until_clear(emulator) -> None:
    em = emulator()
    with Link(em.port, stale_after=1.0) as link:
        link.handshake()
        link.configure()
        s = link.wait_telemetry()
        q = np.asarray(s.msg.q, float)
        seq = link.send_segment(q + 0.3 * AWAY)
        assert wait_for(lambda: link.latest.msg.last_applied_seq == seq and np.max(np.abs(link.latest.msg.qd)) > 0.05)
        link.estop()
        assert wait_for(lambda: link.latest.msg.state == p.McuState.ESTOPPED)
        assert link.latest.msg.fault_bits & p.Fault.ESTOP
        assert wait_for(lambda: np.max(np.abs(link.latest.msg.qd)) < 5e-3, timeout=5)
        n_applied = len(em.applied)
        # segments are ignored while latched, even continuous ones; STOP does not unlatch
        for _ in range(3):
            qh = np.clip(np.asarray(link.latest.msg.q, float), P.JOINT_LOWER, P.JOINT_UPPER)
            link.send_segment(qh + 0.1 * AWAY)
            time.sleep(0.05)
        link.stop(wait=True)
        time.sleep(0.1)
        assert link.latest.msg.state == p.McuState.ESTOPPED
        assert len(em.applied) == n_applied
        nacks = [f.msg for f in link.nacks if f.msg.ack_type == p.MsgType.SEGMENT]
        assert len(nacks) == 3 and all(n.reason == p.NackReason.ESTOP_LATCHED for n in nacks)
        link.clear()
        assert wait_for(lambda: link.latest.msg.state == p.McuState.IDLE and link.latest.msg.fault_bits == 0)
        qh = np.clip(np.asarray(link.latest.msg.q, float), P.JOINT_LOWER, P.JOINT_UPPER)
        seq = link.send_segment(qh + 0.05 * AWAY)
        assert wait_for(lambda: link.latest.msg.last_applied_seq == seq)
        assert len(em.applied) == n_applied + 1
    assert em.report()["faults"]["seen"].get("ESTOP") == 1


# --- fuzz ---------------------------------------------------------------------------------------------
def _valid_segments(rng: np.random.Generator, q: np.ndarray, k: int) -> list[p.SegmentCmd]:
    out = []
    for _ in range(k):
        q1 = np.clip(q + rng.normal(0, 0.15, 6) * np.array([1, 0.2, 1, 1, 1, 1]), P.JOINT_LOWER, P.JOINT_UPPER)
        out.append(segment_from(q, q1, p.StartMode(int(rng.integers(0, 2)))))
    return out


def test_fuzzed_stream_never_executes_an_invalid_command(emulator, host_factory) -> None:
    em = emulator(queue_size=4)
    host = host_factory(em.port)
    host.open_session()
    rng = np.random.default_rng(7)
    q = em.scene.q_start
    sent_valid: dict[int, p.SegmentCmd] = {}
    history: list[bytes] = []
    for i in range(400):
        kind = rng.choice(
            ["valid", "random", "truncated", "corrupt", "duplicate", "reorder", "nan", "limit", "joints", "zero"]
        )
        host.seq = p.seq_next(host.seq)
        seq = host.seq
        cmd = _valid_segments(rng, q, 1)[0]
        if kind == "valid":
            sent_valid[seq] = cmd
            frame = p.encode(cmd, seq)
        elif kind == "random":
            frame = rng.bytes(int(rng.integers(1, 300)))
        elif kind == "truncated":
            full = p.encode(cmd, seq)
            frame = full[: int(rng.integers(1, len(full) - 1))] + (b"\x00" if rng.random() < 0.5 else b"")
        elif kind == "corrupt":
            buf = bytearray(p.encode(cmd, seq))
            for _ in range(int(rng.integers(1, 4))):
                buf[int(rng.integers(0, len(buf) - 1))] ^= int(rng.integers(1, 256))
            frame = bytes(buf)
        elif kind in ("duplicate", "reorder") and history:
            frame = history[-1] if kind == "duplicate" else history[int(rng.integers(0, len(history)))]
        elif kind == "nan":
            q1 = np.array(cmd.q1)
            q1[int(rng.integers(0, 6))] = float(rng.choice([np.nan, np.inf, -np.inf]))
            frame = raw_frame(p.MsgType.SEGMENT, seq, segment_payload(q1))
        elif kind == "limit":
            over = np.array(cmd.q1)
            j = int(rng.integers(0, 6))
            over[j] = (
                P.JOINT_UPPER[j] + rng.uniform(0.01, 0.3)
                if rng.random() < 0.5
                else P.JOINT_LOWER[j] - rng.uniform(0.01, 0.3)
            )
            frame = p.encode(p.SegmentCmd.to(over), seq)
        elif kind == "joints":
            frame = p.encode(p.SegmentCmd(p.StartMode.IMMEDIATE, [0.0] * 5), seq)
        else:  # seq 0
            frame = p.encode(cmd, 0)
        history.append(frame)
        host.write(frame)
        if i % 20 == 0:
            time.sleep(0.01)
    host.write(b"\x00")
    time.sleep(0.5)
    assert em.error is None and em.running, em.error
    assert not em.internal_errors, em.internal_errors
    assert em.applied, "some valid segments should have run"
    lo, hi = P.JOINT_LOWER - 1e-6, P.JOINT_UPPER + 1e-6
    prev = None
    for a in em.applied:
        assert a.seq in sent_valid, f"seq {a.seq} executed but never sent as a valid segment"
        assert a.cmd == sent_valid[a.seq], "an executed command differs from the one sent"
        assert prev is None or p.seq_newer(a.seq, prev), "newest wins violated"
        prev = a.seq
        assert limit_violation(a.segment, CONFIG) is None
        qs = a.segment.sample(np.linspace(0, a.segment.duration, 200))[0]
        assert np.all((qs >= lo) & (qs <= hi))
        np.testing.assert_allclose(a.segment.q1, np.asarray(a.cmd.q1, float), atol=1e-6)  # clipped into the range
    rep = em.report()
    assert rep["segments"]["rejected"] > 0 and rep["frames"]["crc_error"] + rep["frames"]["cobs_error"] > 0
    # still serving
    host.beating.set()
    assert isinstance(host.reply(host.send(p.Handshake())), p.HandshakeAck)


# --- fault injection and line rate -------------------------------------------------------------------
def test_fault_injection_counts(emulator, host_factory) -> None:
    em = emulator(corrupt=0.02, drop=0.1, latency=0.02, fault_seed=3)
    host = host_factory(em.port)
    t_sent = {}
    for _ in range(60):
        seq = host.send(p.Handshake())
        t_sent[seq] = time.monotonic()
        time.sleep(0.005)
    time.sleep(0.4)
    w = em.report()["wire"]
    assert w["rx_frames_dropped"] > 0 and w["rx_bytes_corrupted"] > 0
    assert w["tx_frames_dropped"] + w["tx_bytes_corrupted"] > 0
    answered = [(t, f.msg) for t, f in host.frames if isinstance(f.msg, p.HandshakeAck)]
    assert 3 <= len(answered) <= 45  # about a quarter of the round trips survive
    delays = [t - t_sent[m.ack_seq] for t, m in answered if m.ack_seq in t_sent]
    assert min(delays) >= 2 * 0.02  # latency each way


def test_line_rate_follows_the_port_baud(emulator) -> None:
    em = emulator()
    ser = serial.serial_for_url(em.port, baudrate=115200, timeout=0.01)
    try:
        assert em.report()["baud"] == 115200
        frame = p.encode(p.Handshake(), 1)
        t0 = time.monotonic()
        ser.write(frame * 100)  # 3000 bytes: 0.26 s at 115200 baud
        assert wait_for(lambda: em.events["handshake"] >= 100, timeout=3)
        assert time.monotonic() - t0 >= 0.8 * 10 * len(frame) * 100 / 115200
    finally:
        ser.close()


# --- CLI ----------------------------------------------------------------------------------------------
def test_cli_serves_until_sigterm_and_reports(tmp_path: Path) -> None:
    out = tmp_path / "run.json"
    args = ["--scene-seed", "2", "--mix", "clear", "--time-scale", "2"]
    rep, last, (port_line, target_line) = emulator_cli(out, args, lambda host: None)
    assert port_line.startswith("PORT /dev/"), port_line
    twin = json.loads(Path(target_line.split()[1]).read_text())
    assert set(twin["target"]) == {"point", "approach", "roll_ref", "q"} and "branches" in twin["layout"]
    assert rep["scene_seed"] == 2 and rep["sessions"] == 1
    assert rep["faults"]["seen"].get("WATCHDOG") == 1  # the host left without a word
    assert rep["target"]["reached"] is False and rep["segments"]["applied"] == 0
    # a host that leaves the arm at rest is the normal end of a run, not a fault of it
    assert "emulator:" in last and "faults seen none; the host went quiet with the arm at rest" in last, last


def test_cli_first_segment_trips_no_watchdog(tmp_path: Path) -> None:
    """A fresh emulator process loaded the motion law's compiled code on the first SEGMENT (0.3 s):
    the loop stalled past the watchdog, and every normal run ended with faults seen {'WATCHDOG': 2}."""

    def one_segment(host: RawHost) -> None:
        host.send(p.SegmentCmd.to(np.asarray(host.latest().q, float) + 0.02 * AWAY))
        assert wait_for(lambda: host.latest().last_applied_seq > 0, timeout=5)
        assert wait_for(lambda: host.latest().state != p.McuState.MOVING, timeout=10)

    rep, last, _ = emulator_cli(tmp_path / "run.json", ["--scene-seed", "2", "--mix", "clear"], one_segment)
    assert rep["segments"]["applied"] == 1 and rep["faults"]["seen"] == {"WATCHDOG": 1}, rep["events"]
    assert rep["events"]["watchdog_at_rest"] == 1, rep["events"]  # the one at the end, none on the move
    assert "faults seen none" in last


def test_cli_rejects_bad_options() -> None:
    r = subprocess.run([PY, "-m", "policies.deploy.emulator", "--scene-seed", "0", "--corrupt", "2"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and "corrupt" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_v1_twin_reports_v1s_camera() -> None:
    from envs.config import PickConfig
    from envs.picking import DragonFruitPickV1Env
    from policies.deploy.emulator import Emulator, EmulatorConfig

    em = Emulator(EmulatorConfig(scene_seed=5, mix="heavy", env_version="v1"))
    try:
        twin = em.twin()
    finally:
        em.stop()
    env = DragonFruitPickV1Env(PickConfig(mix="heavy"))
    env.reset(seed=5)
    np.testing.assert_array_equal(twin["target"]["q"], env.camera_target.q)
    with pytest.raises(ValueError, match="env_version = 'v2'"):
        EmulatorConfig(env_version="v2").validate()


def test_scene_is_the_environments(emulator) -> None:
    from envs.config import PickConfig
    from envs.picking import DragonFruitPickEnv

    em = emulator(scene_seed=5, mix="default")
    env = DragonFruitPickEnv(PickConfig(mix="default"))
    env.reset(seed=5)
    np.testing.assert_array_equal(em.scene.q_goal, env.scene.q_goal)
    np.testing.assert_array_equal(em.camera_target.point, env.camera_target.point)
    assert len(em.seen_layout.branches) == len(env.seen_layout().branches)


def test_stop_right_after_a_moving_start_at_a_limit(emulator, host_factory) -> None:
    """q_start has J4 at its +90 deg limit. A STOP landing on the first step of a segment that leaves
    from there with a velocity must still decelerate (the stop clips the setpoint into the range
    before braking)."""
    from envs.robot.trapezoid import plan

    em = emulator()
    host = host_factory(em.port)
    host.open_session()
    q0 = em.scene.q_start.copy()
    q0[3] = P.JOINT_UPPER[3] + 1e-7  # float32 round-off past the limit
    v0 = np.zeros(6)
    v0[3] = -0.2
    wide = (P.JOINT_LOWER - 1, P.JOINT_UPPER + 1)
    with em._lock:
        em.ctrl.queue.clear()
        em.ctrl.segment, em.ctrl.t_seg = plan(q0, q0 - 0.1 * np.abs(AWAY), v0=v0, limits=wide), 0.0
        em._stop(decel=1.0)
        assert em.state() == p.McuState.STOPPING
    assert wait_for(lambda: em.ctrl.idle and host.latest().state == p.McuState.IDLE, timeout=5)
    assert em.running and em.error is None and not em.internal_errors


def test_cli_writes_under_runs_and_the_readme_deploy_command_reads_it() -> None:
    """The emulator wrote emulator_run.json and emulator_target.json into the current folder, and the
    README's deploy command named a twin.json that nothing wrote."""
    from policies.deploy.emulator.__main__ import DEFAULT_OUT, DEFAULT_TARGET, _parser

    args = _parser().parse_args(["--scene-seed", "1"])
    assert args.out == DEFAULT_OUT and DEFAULT_OUT.parts[0] == DEFAULT_TARGET.parts[0] == "runs"
    readme = (ROOT / "README.md").read_text()
    assert f"--target-json {DEFAULT_TARGET.as_posix()}" in readme
    assert "runs/" in (ROOT / ".gitignore").read_text().split()
