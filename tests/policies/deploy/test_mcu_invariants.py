"""Standing property test of the MCU's invariants (docs/protocol.md; DESIGN.md, controller safety).

For arbitrary sequences of valid-CRC frames (every host message type in any order, CONFIG mid-motion,
targets at and past the limits, zero-length moves, stale and zero sequence numbers, STOP, ESTOP and
host silence at any moment) the emulator, driven by hand on its own clock (no thread, no pacing):

- keeps its setpoint inside the joint range in force and its speed within the v_max in force;
- runs only segments (planned ones and stops) whose speeds keep v_max and whose accelerations keep
  a_max (4 x a_max for an ESTOP's braking), with the protocol's relative 1e-4;
- moves the setpoint continuously (between two samples no more than those limits allow);
- answers every STOP and ESTOP with ACK;
- never raises (no INTERNAL fault, no crash).
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from envs.robot import params as P
from envs.robot.trapezoid import Segment
from policies.deploy import protocol as p
from policies.deploy.emulator import Emulator, EmulatorConfig, limit_violation

RTOL = 1e-4
SPAN = P.JOINT_UPPER - P.JOINT_LOWER

unit = st.floats(0.0, 1.0)
joint_fracs = st.lists(unit, min_size=6, max_size=6)
seq_kind = st.sampled_from(["next", "next", "next", "zero", "stale"])
ops = st.one_of(
    st.tuples(st.just("handshake"), st.floats(0.01, 1.0), st.floats(0.001, 0.1)),
    st.tuples(st.just("config"), st.floats(0.2, 1.0), st.floats(0.2, 1.0), unit, unit),
    st.tuples(st.just("segment"), joint_fracs, st.sampled_from(list(p.StartMode)), seq_kind),
    st.tuples(st.just("nudge"), st.integers(0, 5), st.floats(-0.02, 0.02), st.sampled_from(list(p.StartMode))),
    st.tuples(st.just("edge"), st.integers(0, 5), st.booleans()),
    st.tuples(st.just("past"), st.integers(0, 5), st.booleans(), st.floats(1e-6, 0.2)),
    st.tuples(st.just("silence"), st.sampled_from([0.1, 0.2, 0.5, 1.5])),
    st.tuples(
        st.just("zero_length"),
    ),
    st.tuples(
        st.just("stop"),
    ),
    st.tuples(
        st.just("estop"),
    ),
    st.tuples(
        st.just("clear"),
    ),
    st.tuples(
        st.just("heartbeat"),
    ),
)
step = st.tuples(ops, st.sampled_from([0.0, 0.002, 0.01, 0.05, 0.1, 0.2, 0.6]))


class Driver:
    """Feeds frames to an emulator and runs its loop tick by tick on a simulated wall clock."""

    def __init__(self) -> None:
        self.em = Emulator(EmulatorConfig(scene_seed=1, mix="clear", line_rate=False, watchdog_misses=3))
        self.em.begin(0.0)
        self.now = 0.0
        self.seq = 0
        self.sent_stops: list[int] = []
        self.replies: list[p.Message] = []
        em = self.em
        original = em._send

        def record(msg: p.Message, droppable: bool = False) -> None:
            self.replies.append(msg)
            original(msg, droppable)

        em._send = record  # type: ignore[method-assign]
        self.prev: tuple[np.ndarray, np.ndarray] | None = None
        self.segment = None  # the controller's running segment when last checked
        self.beating = True  # a heartbeat every 50 ms while run() waits, unless the host falls silent
        self._next_beat = 0.0

    def __enter__(self) -> Driver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.em.stop()  # closes the pty: hundreds of examples must not leak descriptors

    def next_seq(self, kind: str = "next") -> int:
        if kind == "zero":
            return 0
        if kind == "stale" and self.seq > 2:
            return self.seq - 1
        self.seq = p.seq_next(self.seq)
        return self.seq

    def send(self, msg: p.Message, seq: int | None = None) -> int:
        seq = self.next_seq() if seq is None else seq
        self.em._wire.received(p.encode(msg, seq), self.now)
        return seq

    def setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        with self.em._lock:
            return self.em.ctrl.setpoint()

    def run(self, seconds: float) -> None:
        """Poll the MCU every 1 ms of wall (= controller) time, checking the invariants."""
        end = self.now + seconds
        while True:
            if self.beating and self.now >= self._next_beat:
                self.send(p.Heartbeat(host_time_ms=int(self.now * 1000)))
                self._next_beat = self.now + p.HEARTBEAT_PERIOD
            self.em.poll(self.now)
            self.check()
            if self.now >= end:
                return
            self.now = min(end, self.now + 1e-3)

    def check(self) -> None:
        em = self.em
        assert em.error is None and not em.internal_errors, em.internal_errors
        q, v = self.setpoint()
        lo, hi = em._limits()
        tol = 1e-6 + 1e-9 * np.abs(hi)
        assert np.all(q >= lo - tol) and np.all(q <= hi + tol), (q, lo, hi)
        assert np.all(q >= P.JOINT_LOWER - tol) and np.all(q <= P.JOINT_UPPER + tol)
        v_max = em.ctrl.v_max * (1 + RTOL)  # the limits the running motion was planned under
        a_lim = em.ctrl.a_max * (em.cfg.estop_decel if em.faults & p.Fault.ESTOP else 1.0) * (1 + RTOL)
        assert np.all(np.abs(v) <= v_max), (v, v_max)
        seg = em.ctrl.segment
        if seg is not None and seg is not self.segment:  # a new segment: its law keeps the limits exactly
            for name in ("v0", "v_cruise"):
                assert np.all(np.abs(getattr(seg, name)) <= v_max), (name, getattr(seg, name))
            for name in ("a_acc", "a_dec"):
                assert np.all(np.abs(getattr(seg, name)) <= a_lim), (name, getattr(seg, name), a_lim)
        self.segment = seg
        if self.prev is not None:
            q0, v0, t0 = self.prev
            # a segment starts at the tick its frame arrived, up to one physics step ahead of the
            # physics time at which the setpoint is sampled: allow the motion of that step too
            dt = em.sim_time - t0 + em.dt
            assert np.all(np.abs(q - q0) <= v_max * dt + 1e-9), (q - q0, dt)
            assert np.all(np.abs(v - v0) <= a_lim * dt + 1e-9), ((v - v0) / max(dt, 1e-12), a_lim)
        self.prev = (q, v, em.sim_time)

    def do(self, op: tuple) -> None:
        kind = op[0]
        em = self.em
        q_now, _ = self.setpoint()
        lo, hi = em._limits()
        if kind == "handshake":
            self.send(p.Handshake(heartbeat_period=op[1], telemetry_period=op[2]))
        elif kind == "config":
            _, v_scale, a_scale, lo_f, hi_f = op
            q_min = P.JOINT_LOWER + 0.5 * lo_f * (q_now - P.JOINT_LOWER)  # around the arm, or not
            q_max = P.JOINT_UPPER - 0.5 * hi_f * (P.JOINT_UPPER - q_now)
            if lo_f > 0.9:
                q_min = np.minimum(q_now + 0.05, P.JOINT_UPPER)  # a range that would trap the arm
                q_max = np.maximum(q_max, q_min)
            self.send(p.Config(P.V_MAX * v_scale, P.A_MAX * a_scale, q_min, q_max))
        elif kind == "segment":
            _, fracs, mode, sk = op
            q1 = lo + np.asarray(fracs) * (hi - lo)  # some past the limits
            self.send(p.SegmentCmd.to(q1, mode), self.next_seq(sk))
        elif kind == "nudge":
            _, j, d, mode = op
            q1 = q_now.copy()
            q1[j] += d * SPAN[j]
            self.send(p.SegmentCmd.to(q1, mode))
        elif kind == "edge":
            _, j, upper = op
            q1 = q_now.copy()
            q1[j] = hi[j] if upper else lo[j]  # exactly at the limit (float32 as sent)
            self.send(p.SegmentCmd.to(q1))
        elif kind == "past":
            _, j, upper, by = op
            q1 = q_now.copy()
            q1[j] = hi[j] + by if upper else lo[j] - by
            self.send(p.SegmentCmd.to(q1))
        elif kind == "silence":
            self.beating = False
            self.run(op[1])
            self.beating = True
        elif kind == "zero_length":
            self.send(p.SegmentCmd.to(q_now))
        elif kind in ("stop", "estop"):
            self.sent_stops.append(self.send(p.Stop() if kind == "stop" else p.EStop()))
        elif kind == "clear":
            self.send(p.Clear())
        else:
            self.send(p.Heartbeat(host_time_ms=int(self.now * 1000)))

    def finish(self) -> None:
        acked = {(r.ack_seq, r.ack_type) for r in self.replies if isinstance(r, p.Ack)}
        for seq in self.sent_stops:
            assert any(s == seq and t in (p.MsgType.STOP, p.MsgType.ESTOP) for s, t in acked), (
                f"STOP/ESTOP {seq} unanswered"
            )
        for a in self.em.applied:
            assert limit_violation(a.segment, a.config) is None


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,  # the same sequences on every run: CI is reproducible (raise max_examples to explore)
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(st.sampled_from([True, True, True, False]), st.lists(step, min_size=1, max_size=25))
def test_mcu_invariants_hold_for_any_frame_sequence(open_first: bool, steps: list) -> None:
    with Driver() as d:
        _drive(d, open_first, steps)


def _drive(d: Driver, open_first: bool, steps: list) -> None:
    if open_first:  # most sequences start from a session, so that segments run
        d.send(p.Handshake())
        d.run(0.01)
        d.send(p.Config.from_params())
        d.run(0.01)
        d.send(p.SegmentCmd.to(P.JOINT_LOWER + 0.5 * SPAN))
    for op, wait in steps:
        d.do(op)
        d.run(wait)
    d.send(p.Stop())
    d.sent_stops.append(d.seq)
    d.run(0.01)
    d.finish()
    em = d.em
    event(f"segments run: {min(len(em.applied), 5)}{'+' if len(em.applied) >= 5 else ''}")
    for name in ("watchdog", "estop", "nack_CONFIG_NOT_AT_REST", "nack_SEGMENT_LIMIT", "nack_SEGMENT_BAD_VALUE"):
        if em.events[name]:
            event(name)


def test_a_target_whose_planned_path_leaves_the_range_is_refused() -> None:
    """J1 cruising at v_max 0.1 rad below its upper limit (a state no segment the MCU planned can
    reach: its stopping distance is 0.49 rad), then a target just behind it: braking would carry J1
    past the limit, so the plan is refused (NACK LIMIT) and the running motion is left alone."""
    with Driver() as d:
        _refused_past_the_range(d)


def _refused_past_the_range(d: Driver) -> None:
    d.send(p.Handshake())
    d.run(0.01)
    d.send(p.Config.from_params())
    d.run(0.01)
    em = d.em
    q0 = em.ctrl.hold.copy()
    q0[0] = P.JOINT_UPPER[0] - 0.1
    v0 = np.zeros(6)
    v0[0] = P.V_MAX[0]
    z = np.zeros(6)
    with em._lock:
        em.ctrl.segment, em.ctrl.t_seg = Segment(q0, v0, q0 + 10 * v0, 10.0, z, np.full(6, 10.0), z, v0, z), 0.0
        running = em.ctrl.segment
    q1 = q0.copy()
    q1[0] -= 0.05
    seq = d.send(p.SegmentCmd.to(q1))
    em.poll(d.now)
    nacks = [r for r in d.replies if isinstance(r, p.Nack) and r.ack_seq == seq]
    assert nacks and nacks[0].reason == p.NackReason.LIMIT
    assert "path of joint 1" in em.rejections[-1][2]
    assert em.ctrl.segment is running and not em.applied


def test_a_late_pass_cannot_mask_the_watchdog() -> None:
    """1 s of host silence, then a heartbeat, then a single pass of the loop (a loaded host): the
    watchdog trips at its own deadline, before the late frame is served."""
    with Driver() as d:
        d.send(p.Handshake())
        d.run(0.01)
        d.send(p.Config.from_params())
        d.run(0.01)
        d.send(p.SegmentCmd.to(P.JOINT_LOWER + 0.5 * SPAN))
        d.run(0.2)
        d.beating = False
        d.now += 1.0
        d.send(p.Heartbeat(host_time_ms=1))
        d.em.poll(d.now)
        assert d.em.faults & p.Fault.WATCHDOG and d.em.events["watchdog"] == 1
        assert d.em.state() in (p.McuState.STOPPING, p.McuState.FAULT)
