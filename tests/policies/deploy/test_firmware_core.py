"""The firmware core in C (policies/deploy/firmware/core), built on this machine and driven through
ctypes: docs/protocol.md's test vectors, a differential test against the Python MCU (the emulator),
float32 sampling against the float64 motion law over the longest segment, and the safety rules
(DESIGN.md, controller safety) for random valid frame sequences."""

from __future__ import annotations

import re
import struct

import numpy as np
import pytest
from cobs import cobs
from core_streams import Harness, Stream
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_protocol import DOC, _bad_frames, _crc_bitwise, _doc_vectors

from envs.robot import params as P
from envs.robot.trapezoid import plan
from policies.deploy import protocol as p
from policies.deploy.emulator import c_core
from policies.deploy.emulator.c_core import CCore

CONFIG = p.Config.from_params()
POS_ATOL = 1e-6  # docs/protocol.md: a position within 1e-6 of a limit is float32 round-off
RTOL = 1e-4  # docs/protocol.md: speeds and accelerations against their limits


def replies(data: bytes) -> list[p.Frame]:
    return p.Decoder().feed(data)


def session(core: CCore, config: p.Config = CONFIG, hold: np.ndarray | None = None) -> None:
    """HANDSHAKE and CONFIG, answered."""
    if hold is not None:
        core.set_hold(hold)
    core.rx(p.encode(p.Handshake(), 1) + p.encode(config, 2))
    core.tick()
    got = replies(core.tx())
    assert isinstance(got[0].msg, p.HandshakeAck) and isinstance(got[1].msg, p.Ack), got


# --- the build, COBS, CRC and the shared vectors -------------------------------------------------------
def test_the_library_builds_with_every_warning_an_error_and_is_reused() -> None:
    lib = c_core.build()
    assert lib.exists() and lib.parent == c_core.BUILD_DIR
    mtime = lib.stat().st_mtime_ns
    assert c_core.build() == lib and lib.stat().st_mtime_ns == mtime  # up to date: not rebuilt
    assert "-Werror" in c_core.CFLAGS and "-pedantic" in c_core.CFLAGS and "-std=c99" in c_core.CFLAGS


def test_crc_check_values_from_doc() -> None:
    checks = re.findall(r'check: crc32_mpeg2\("([^"]*)"\) = (0x[0-9A-Fa-f]{8})', DOC.read_text())
    assert len(checks) >= 3
    for text, value in checks:
        assert c_core.crc32_mpeg2(text.encode()) == int(value, 16)
    rng = np.random.default_rng(0)
    for n in range(0, 300, 7):
        data = rng.bytes(n)
        assert c_core.crc32_mpeg2(data) == p.crc32_mpeg2(data) == _crc_bitwise(data)


@pytest.mark.parametrize("name", sorted(_doc_vectors()))
def test_doc_vectors_in_the_core(name: str) -> None:
    """The bodies' CRC and the frames' COBS, the core's own code."""
    fields = _doc_vectors()[name]
    body, frame, crc = bytes.fromhex(fields["body"]), bytes.fromhex(fields["frame"]), int(fields["crc"], 16)
    assert c_core.crc32_mpeg2(body) == crc
    assert c_core.cobs_encode(body + struct.pack("<I", crc)) + b"\x00" == frame
    assert c_core.cobs_decode(frame[:-1]) == body + struct.pack("<I", crc)


def test_doc_vector_frames_through_the_core() -> None:
    """The host's vector frames are taken (HEARTBEAT, HANDSHAKE, SEGMENT), and the core's own ACK for
    the CONFIG with seq 3 is the `ack` vector, byte for byte, when it is the core's 256th frame."""
    v = {name: bytes.fromhex(f["frame"]) for name, f in _doc_vectors().items()}
    core = CCore()
    core.set_hold(P.Q_PRE_PICK)
    stops = b"".join(p.encode(p.Stop(), 100 + i) for i in range(254))  # 254 ACKs: the core's seqs 2..255
    core.rx(v["heartbeat"] + v["handshake"] + stops + p.encode(CONFIG, 3))
    core.tick()
    out = core.tx()
    frames = out.split(b"\x00")[:-1]
    assert len(frames) == 256 and replies(frames[0] + b"\x00")[0].msg.ack_seq == 2
    assert frames[-1] + b"\x00" == v["ack"]
    core.rx(v["segment"])
    core.tick(2)
    assert core.stats()["rx"]["frames"] == 258 and core.state == p.McuState.MOVING
    assert core.applied()[-1]["seq"] == 4


def test_cobs_matches_the_python_package() -> None:
    rng = np.random.default_rng(1)
    for n in list(range(0, 600, 3)) + [253, 254, 255, 508, 509, 1036]:
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8)) if n % 2 else bytes(rng.integers(1, 256, n, np.uint8))
        assert c_core.cobs_encode(data) == cobs.encode(data)
    for _ in range(2000):  # any chunk between delimiters: the same bytes or the same DecodeError
        chunk = bytes(rng.integers(1, 256, int(rng.integers(0, 40)), dtype=np.uint8))
        try:
            ref = cobs.decode(chunk)
        except cobs.DecodeError:
            ref = None
        assert c_core.cobs_decode(chunk) == ref


@pytest.mark.parametrize("kind", list(_bad_frames()))
def test_each_receiver_check_is_counted_as_the_decoder_counts_it(kind: str) -> None:
    core = CCore()
    good = p.encode(p.Stop(), 5)
    core.rx(good + _bad_frames()[kind] + good)
    core.tick()
    rx = core.stats()["rx"]
    assert rx[kind] == 1 and rx["frames"] == 2
    assert sum(rx.values()) == 3
    got = [f.msg for f in replies(core.tx())]
    if kind == "bad_value":  # its header passed the CRC: answered (docs/protocol.md, check 8)
        assert got[1] == p.Nack(1, p.MsgType.CONFIG, p.NackReason.BAD_VALUE)
        del got[1]
    assert got == [p.Ack(5, p.MsgType.STOP)] * 2


# --- differential: the Python MCU and the core on the same streams ---------------------------------------
#: seeds x ticks of 1 ms; every output byte compared, and every setpoint
STREAMS = [(0, 12_000), (1, 12_000), (2, 12_000), (3, 12_000)]


@pytest.mark.parametrize("seed,ticks", STREAMS)
def test_python_mcu_and_c_core_answer_byte_for_byte(seed: int, ticks: int) -> None:
    """Random host streams (core_streams.Stream: every message type, valid and not, corrupted,
    truncated, garbage, floods past the receive buffer, stale and replayed seqs, silences, queues
    that fill, a knocked arm) fed to the emulator's MCU and to the core: the same frames out, byte
    for byte, every tick; setpoints equal within float32 resolution (1.2e-7 rad at pi)."""
    h = Harness(scene_seed=1 + seed % 3)
    stream = Stream(seed, h)
    worst_q = worst_qd = 0.0
    n_out = 0
    try:
        for _ in range(ticks):
            data = stream.frames()
            py, c = h.step(data)
            if py != c:
                pytest.fail(
                    f"tick {h.k}: the MCU sent {replies(py)}, the core {replies(c)}; last events {stream.log[-5:]}"
                )
            n_out += len(py)
            q, qd, qc, qdc = h.setpoints()
            worst_q = max(worst_q, float(np.max(np.abs(q - qc))))
            worst_qd = max(worst_qd, float(np.max(np.abs(qd - qdc))))
        em, stats = h.emulator, h.core.stats()
        assert stats["rx"] == {k: v for k, v in em._reader.stats.items() if k != "internal_error"}
        assert stats["rx_overflow_bytes"] == em._wire.stats["rx_overflow_bytes"]
        assert stats["applied"] == em.applied_count and stats["faults_seen"] == dict(em.faults_seen)
    finally:
        h.close()
    assert worst_q <= 2e-7 and worst_qd <= 1e-6, (worst_q, worst_qd)
    # the stream did what it is for
    assert n_out > 50_000 and em.applied_count > 50
    for key in ("nack_SEGMENT_LIMIT", "nack_SEGMENT_STALE_SEQ", "segment_superseded_by_stop", "estop", "stop"):
        assert em.events[key] > 0, key
    assert stats["rx_overflow_bytes"] > 0 and stats["rx"]["crc_error"] + stats["rx"]["cobs_error"] > 0


# --- float32 sampling against the float64 law -------------------------------------------------------------
@pytest.mark.parametrize("slow", [1.0, 0.1])
def test_float32_sampling_of_the_longest_segment_stays_within_tolerance(slow: float) -> None:
    """Every joint across its whole range, at the drives' limits (13.9 s) and at a tenth of them
    (122 s): the core's float32 setpoint at every tick within 1e-6 of trapezoid.plan's float64 one."""
    cfg = p.Config(P.V_MAX * slow, P.A_MAX * slow, P.JOINT_LOWER, P.JOINT_UPPER)
    core = CCore()
    session(core, cfg, hold=P.JOINT_LOWER)
    core.rx(p.encode(p.SegmentCmd.to(P.JOINT_UPPER), 3))
    core.tick()
    seg = plan(P.JOINT_LOWER, np.clip(np.asarray(p.SegmentCmd.to(P.JOINT_UPPER).q1), P.JOINT_LOWER, P.JOINT_UPPER),
               np.asarray(cfg.v_max), np.asarray(cfg.a_max), tick=1e-3)  # fmt: skip
    applied = core.applied()[0]["segment"]
    assert applied["n_ticks"] == round(seg.duration / 1e-3) > 12_000 / slow
    n = applied["n_ticks"] + 3
    got_q, got_qd = np.empty((n, 6)), np.empty((n, 6))
    for k in range(n):
        got_q[k], got_qd[k] = core.setpoint()
        if k % 50 == 0:
            core.rx(p.encode(p.Heartbeat(k), 4 + k // 50))
        core.tick()
    assert core.state == p.McuState.IDLE and not core.faults
    ref_q, ref_qd, _ = seg.sample(np.arange(n) * 1e-3)
    err_q, err_qd = np.abs(got_q - ref_q).max(), np.abs(got_qd - ref_qd).max()
    assert err_q <= POS_ATOL, err_q
    assert err_qd <= 1e-6, err_qd
    # at T exactly q1: the float32 next to it on the inside of the range
    assert np.all(got_q[-1] <= P.JOINT_UPPER) and np.all(P.JOINT_UPPER - got_q[-1] < 2.4e-7) and not got_qd[-1].any()


# --- safety ---------------------------------------------------------------------------------------------------
unit = st.floats(0.0, 1.0)
ops = st.one_of(
    st.tuples(st.just("handshake"), st.floats(0.01, 1.0), st.floats(0.001, 0.1)),
    st.tuples(st.just("config"), st.floats(0.2, 1.0), st.floats(0.2, 1.0), unit, unit),
    st.tuples(st.just("segment"), st.lists(unit, min_size=6, max_size=6), st.sampled_from(list(p.StartMode))),
    st.tuples(st.just("edge"), st.integers(0, 5), st.booleans()),
    st.tuples(st.just("past"), st.integers(0, 5), st.booleans(), st.floats(1e-6, 0.2)),
    st.tuples(st.just("silence"), st.sampled_from([100, 200, 500])),
    st.tuples(st.sampled_from(["stop", "estop", "clear", "zero"])),
)


class Checked:
    """The core with an ideal servo (it measures its setpoint), each tick checked against the rules."""

    def __init__(self) -> None:
        self.core = CCore()
        self.seq = 0
        self.stops: list[int] = []
        self.out = b""
        self.prev: tuple[np.ndarray, np.ndarray] | None = None
        self.v_max, self.a_max = P.V_MAX.copy(), P.A_MAX.copy()  # what the motion runs under
        self.lo, self.hi = P.JOINT_LOWER.copy(), P.JOINT_UPPER.copy()
        self.pending: p.Config | None = None
        self.beat = True

    def send(self, msg: p.Message) -> int:
        self.seq = p.seq_next(self.seq)
        self.core.rx(p.encode(msg, self.seq))
        if isinstance(msg, p.Config):
            self.pending = msg
        if isinstance(msg, (p.Stop, p.EStop)):
            self.stops.append(self.seq)
        return self.seq

    def run(self, ticks: int) -> None:
        core = self.core
        for k in range(ticks):
            if self.beat and k % 50 == 0:
                self.send(p.Heartbeat(host_time_ms=k))
            q, qd = core.setpoint()
            core.feedback(q, qd, np.zeros(6))
            core.tick()
            out = core.tx()
            self.out += out
            for f in replies(out):
                if isinstance(f.msg, p.Ack) and f.msg.ack_type == p.MsgType.CONFIG and self.pending is not None:
                    c = self.pending
                    self.v_max, self.a_max = np.asarray(c.v_max, float), np.asarray(c.a_max, float)
                    self.lo = np.clip(np.asarray(c.q_min, float), P.JOINT_LOWER, P.JOINT_UPPER)
                    self.hi = np.clip(np.asarray(c.q_max, float), self.lo, P.JOINT_UPPER)
            self.check()

    def check(self) -> None:
        q, qd = self.core.setpoint()
        assert np.all(q >= P.JOINT_LOWER) and np.all(q <= P.JOINT_UPPER), q  # the arm's range, strictly
        assert np.all(q >= self.lo - POS_ATOL) and np.all(q <= self.hi + POS_ATOL), (q, self.lo, self.hi)
        v_lim = self.v_max * (1 + RTOL)
        estop = bool(self.core.faults & p.Fault.ESTOP)
        a_lim = self.a_max * (4.0 if estop else 1.0) * (1 + RTOL)
        assert np.all(np.abs(qd) <= v_lim), (qd, v_lim)
        if self.prev is not None:  # continuous; a re-plan starts at its arrival tick: one tick's allowance
            q0, qd0 = self.prev
            assert np.all(np.abs(q - q0) <= v_lim * 2e-3 + 1e-9), q - q0
            assert np.all(np.abs(qd - qd0) <= a_lim * 2e-3 + 1e-9), (qd - qd0, a_lim)
        self.prev = (q, qd)
        assert self.core.faults & p.Fault.INTERNAL == 0

    def do(self, op: tuple) -> None:
        kind = op[0]
        q, _ = self.core.setpoint()
        lo, hi = self.lo, self.hi
        if kind == "handshake":
            self.send(p.Handshake(heartbeat_period=op[1], telemetry_period=op[2]))
        elif kind == "config":
            _, vs, as_, lf, hf = op
            q_min = P.JOINT_LOWER + 0.5 * lf * (q - P.JOINT_LOWER)
            q_max = P.JOINT_UPPER - 0.5 * hf * (P.JOINT_UPPER - q)
            self.send(p.Config(P.V_MAX * vs, P.A_MAX * as_, q_min, q_max))
        elif kind == "segment":
            self.send(p.SegmentCmd.to(lo + np.asarray(op[1]) * (hi - lo), op[2]))
        elif kind in ("edge", "past"):
            q1 = q.copy()
            by = op[3] if kind == "past" else 0.0
            q1[op[1]] = hi[op[1]] + by if op[2] else lo[op[1]] - by
            self.send(p.SegmentCmd.to(q1))
        elif kind == "silence":
            self.beat = False
            self.run(op[1])
            self.beat = True
        elif kind == "zero":
            self.send(p.SegmentCmd.to(q))
        else:
            self.send({"stop": p.Stop, "estop": p.EStop, "clear": p.Clear}[kind]())

    def finish(self) -> None:
        acked = {(f.msg.ack_seq, f.msg.ack_type) for f in replies(self.out) if isinstance(f.msg, p.Ack)}
        for s in self.stops:
            assert (s, p.MsgType.STOP) in acked or (s, p.MsgType.ESTOP) in acked, f"STOP/ESTOP {s} unanswered"


@settings(max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(ops, st.sampled_from([0, 2, 10, 50, 200, 600])), min_size=1, max_size=20))
def test_core_keeps_range_and_limits_and_answers_every_stop(steps: list) -> None:
    c = Checked()
    c.send(p.Handshake())
    c.run(5)
    c.send(CONFIG)
    c.run(5)
    c.send(p.SegmentCmd.to(P.JOINT_LOWER + 0.5 * (P.JOINT_UPPER - P.JOINT_LOWER)))
    for op, wait in steps:
        c.do(op)
        c.run(wait)
    c.send(p.Stop())
    c.run(3)
    c.finish()


def test_a_flood_cannot_push_out_a_stop() -> None:
    """200 SEGMENTs (8 KB, twice the receive buffer) around a STOP in one pass, then 1 MB of garbage
    without a delimiter and an ESTOP: each stop is answered on the next tick, no segment from before
    it runs (the oldest bytes went, the stop stayed), and the buffers stay bounded (the core's struct
    has a fixed size)."""
    core = CCore()
    session(core, hold=P.Q_PRE_PICK)
    size = core.lib.dp_core_sizeof(0)
    rng = np.random.default_rng(3)
    seq = 10
    segs = []
    for _ in range(200):
        seq += 1
        q1 = P.Q_PRE_PICK + rng.uniform(-0.2, 0.2, 6) * np.array([1, 0.1, 1, 1, 1, 1])
        segs.append(p.encode(p.SegmentCmd.to(np.clip(q1, P.JOINT_LOWER, P.JOINT_UPPER)), seq))
    core.rx(b"".join(segs[:120]) + p.encode(p.Stop(), 500) + b"".join(segs[120:]))
    core.tick()
    acks = [f.msg for f in replies(core.tx()) if isinstance(f.msg, p.Ack)]
    assert [(a.ack_seq, a.ack_type) for a in acks] == [(500, p.MsgType.STOP)]
    assert core.stats()["rx_overflow_bytes"] > 4000
    ran = [a["seq"] for a in core.applied()]
    assert ran and min(ran) > 130 and ran[-1] == 210  # only the tail behind the stop, newest last
    core.rx(bytes(rng.integers(1, 256, 1 << 20, dtype=np.uint8)) + b"\x00" + p.encode(p.EStop(), 501))
    core.tick()
    acks = [f.msg for f in replies(core.tx()) if isinstance(f.msg, p.Ack)]
    assert [(a.ack_seq, a.ack_type) for a in acks] == [(501, p.MsgType.ESTOP)]
    assert core.state == p.McuState.ESTOPPED and core.lib.dp_core_sizeof(0) == size


def test_watchdog_trips_on_the_tick_after_three_heartbeat_periods() -> None:
    core = CCore()
    session(core, hold=P.Q_PRE_PICK)
    core.rx(p.encode(p.SegmentCmd.to(P.Q_PRE_PICK - 0.3 * np.array([1, 0.1, 1, 1, 1, 1])), 3))
    core.tick()  # the last valid frame: this tick
    core.tick(149)
    assert not core.faults & p.Fault.WATCHDOG and core.state == p.McuState.MOVING
    core.tick()  # 150 ms after it, the deadline (3 x float32(0.05) = 150.000002 ms) is not yet past
    assert not core.faults & p.Fault.WATCHDOG
    core.tick()
    assert core.faults & p.Fault.WATCHDOG and core.state == p.McuState.STOPPING
    core.tx()
    core.rx(p.encode(p.SegmentCmd.to(P.Q_PRE_PICK), 4))
    core.tick()
    (nack,) = [f.msg for f in replies(core.tx()) if isinstance(f.msg, p.Nack)]
    assert nack.reason == p.NackReason.FAULT_ACTIVE


def test_drive_faults_latch_until_the_drive_is_healthy() -> None:
    core = CCore()
    session(core, hold=P.Q_PRE_PICK)
    core.feedback(P.Q_PRE_PICK, np.zeros(6), np.zeros(6))
    core.drive_faults(int(p.Fault.MOTOR))
    core.tick()
    assert core.faults & p.Fault.MOTOR and core.state == p.McuState.FAULT
    core.rx(p.encode(p.Clear(), 7))
    core.tick()
    assert replies(core.tx())[-1].msg.reason == p.NackReason.FAULT_ACTIVE
    core.drive_faults(0)
    core.rx(p.encode(p.Clear(), 8))
    core.tick()
    assert isinstance(replies(core.tx())[-1].msg, p.Ack) and core.state == p.McuState.IDLE


def test_over_torque_after_its_time_at_the_limit() -> None:
    """A drive at its torque limit for over_torque_time (0.1 s: 100 ticks), as the emulator counts it."""
    core = CCore()
    session(core, hold=P.Q_PRE_PICK)
    tau = np.zeros(6)
    tau[3] = -P.TORQUE_LIMIT[3]
    for _ in range(99):
        core.feedback(P.Q_PRE_PICK, np.zeros(6), tau)
        core.tick()
    assert not core.faults & p.Fault.OVER_TORQUE
    core.feedback(P.Q_PRE_PICK, np.zeros(6), np.zeros(6))  # one tick off the limit starts the count again
    core.tick()
    for _ in range(100):
        core.feedback(P.Q_PRE_PICK, np.zeros(6), tau)
        core.tick()
    assert core.faults & p.Fault.OVER_TORQUE and core.state == p.McuState.FAULT
    assert core.stats()["faults_seen"]["OVER_TORQUE"] == 1


@pytest.mark.parametrize("where", ["q", "qd", "tau"])
def test_a_non_finite_drive_reading_never_reaches_the_setpoint(where: str) -> None:
    """A NaN or an infinity from the drives is kept out (it would pass every comparison and clip): the
    setpoint holds where it was, fault MOTOR latches and stays until the drives read finite again."""
    core = CCore()
    session(core, hold=P.Q_PRE_PICK)
    core.feedback(P.Q_PRE_PICK, np.zeros(6), np.zeros(6))
    core.tick()
    before = core.setpoint()[0].copy()
    for bad in (np.nan, np.inf):
        reading = {"q": np.array(P.Q_PRE_PICK, float), "qd": np.zeros(6), "tau": np.zeros(6)}
        reading[where][2] = bad
        core.feedback(reading["q"], reading["qd"], reading["tau"])
        core.tick()
        assert core.faults & p.Fault.MOTOR and core.state == p.McuState.FAULT
        np.testing.assert_array_equal(core.setpoint()[0], before)
        core.rx(p.encode(p.Clear(), 9))
        core.tick()
        assert replies(core.tx())[-1].msg.reason == p.NackReason.FAULT_ACTIVE
    core.feedback(P.Q_PRE_PICK, np.zeros(6), np.zeros(6))
    core.rx(p.encode(p.Clear(), 10))
    core.tick()
    assert isinstance(replies(core.tx())[-1].msg, p.Ack) and core.state == p.McuState.IDLE


def test_a_bad_first_reading_sets_no_hold() -> None:
    core = CCore()
    core.feedback(np.full(6, np.nan), np.zeros(6), np.zeros(6))
    core.tick()
    assert np.all(np.isfinite(core.setpoint()[0])) and core.faults & p.Fault.MOTOR
