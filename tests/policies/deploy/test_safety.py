"""The controller side fails safe (issue 12): each defect an outside adversarial run found, replayed
against the emulator over a real pty, and a noisy line that still picks."""

from __future__ import annotations

import gc
import struct
import threading
import time

import numpy as np
import pytest

from envs.robot import params as P
from envs.robot.trapezoid import Segment
from policies.deploy import protocol as p
from policies.deploy.emulator import limit_violation

from rawhost import AWAY, CONFIG, raw_frame
from waiting import wait_for


def j1_toward(q: np.ndarray, j1: float) -> np.ndarray:
    out = q.copy()
    out[0] = j1
    return out


def stalled(em, host) -> str:
    """Why the arm did not get there: the MCU's state and faults, its watchdog trips, how late the
    emulator's loop ran, the collector (a full collection stops host and emulator alike)."""
    r, m = em.report(), host.latest()
    ev = r["events"]
    return (
        f"q {np.round(m.q, 3).tolist()}, qd {np.round(m.qd, 3).tolist()}, state {p.McuState(m.state).name}, "
        f"faults {r['faults']}, watchdog trips {ev.get('watchdog', 0)}, heartbeats {ev.get('heartbeat', 0)}, "
        f"loop lag max {r['lag_max_s']:.3f} s, sim time {r['sim_time']:.2f} s, gc counts {gc.get_count()}, "
        f"frozen {gc.get_freeze_count()}"
    )


def at_rest(host) -> bool:
    m = host.latest()
    return m.state in (p.McuState.IDLE, p.McuState.FAULT) and float(np.max(np.abs(m.qd))) < 5e-3


# --- 1. a stop is never refused by the motion law ----------------------------------------------------
@pytest.mark.parametrize("how", ["stop", "estop", "watchdog"])
def test_stop_after_config_mid_motion_is_obeyed(emulator, host_factory, how: str) -> None:
    """CONFIG lowering v_max while J1 cruises, then STOP / ESTOP / host silence: the stop is answered
    and the arm comes to rest (the emulator used to raise in the stop re-plan and fall silent)."""
    em = emulator()
    host = host_factory(em.port)
    host.open_session()
    q = em.scene.q_start
    host.send(p.SegmentCmd.to(j1_toward(q, 2.0)))
    assert wait_for(lambda: abs(host.latest().qd[0]) > 0.9 * P.V_MAX[0], timeout=8), stalled(em, host)
    slow = p.Config(P.V_MAX * 0.5, P.A_MAX, P.JOINT_LOWER, P.JOINT_UPPER)
    r_config = host.reply(host.send(slow))
    if how == "watchdog":
        host.beating.clear()
    else:
        r = host.reply(host.send(p.Stop() if how == "stop" else p.EStop()))
        assert isinstance(r, p.Ack)
    assert wait_for(
        lambda: at_rest(host) or host.latest().state == p.McuState.ESTOPPED and at_rest_estop(host), timeout=8
    )
    assert em.running and em.error is None
    assert em.report()["faults"]["seen"].get("INTERNAL", 0) == 0
    assert isinstance(r_config, p.Nack) and r_config.reason == p.NackReason.NOT_AT_REST


def at_rest_estop(host) -> bool:
    return float(np.max(np.abs(host.latest().qd))) < 5e-3


def test_stop_from_above_v_max_brakes_instead_of_raising() -> None:
    """The stop plans from whatever state the arm is in: a velocity past v_max (float32 round-off, or a
    lowered limit) is braked at the acceleration limit, not refused."""
    import mujoco

    from envs.robot.controller import LowerController
    from envs.robot.model import load_model

    m = load_model()
    ctrl = LowerController(m, mujoco.MjData(m))
    q0 = P.Q_PRE_PICK.copy()
    q0[0] = 0.5
    for over in (1.00005, 1.5):
        ctrl.reset(q0)
        v0 = np.zeros(6)
        v0[0] = over * P.V_MAX[0]
        z, T = np.zeros(6), np.full(6, 10.0)
        ctrl.segment = Segment(q0, v0, q0 + 10 * v0, 10.0, z, T, z, v0, z)  # cruising at v0
        ctrl.t_seg = 0.5
        q_set, v_set = ctrl.setpoint()
        assert v_set[0] > P.V_MAX[0]
        ctrl.stop()
        seg = ctrl.segment
        assert seg is not None
        np.testing.assert_allclose(seg.q0, q_set)
        np.testing.assert_allclose(seg.v0, v_set)
        ts = np.linspace(0, seg.duration, 400)
        _, qd, qdd = seg.sample(ts)
        assert np.all(np.abs(qdd) <= P.A_MAX * (1 + 1e-9))  # brakes at a_max ...
        assert np.all(np.abs(qd[1:]) <= np.abs(qd[:-1]) + 1e-12)  # ... never speeding up
        assert np.all(seg.q1 >= P.JOINT_LOWER) and np.all(seg.q1 <= P.JOINT_UPPER)


def test_an_exception_in_the_mcu_loop_ends_in_a_stop_and_a_fault(emulator, host_factory) -> None:
    em = emulator()
    host = host_factory(em.port)
    host.open_session()
    q = em.scene.q_start
    seq = host.send(p.SegmentCmd.to(q + 0.4 * AWAY))
    assert wait_for(lambda: host.latest().last_applied_seq == seq and np.max(np.abs(host.latest().qd)) > 0.05)

    def broken(*a, **k):
        raise RuntimeError("firmware bug")

    em._segment = broken  # the next SEGMENT handler raises
    host.send(p.SegmentCmd.to(q + 0.2 * AWAY))
    assert wait_for(lambda: host.latest().fault_bits & p.Fault.INTERNAL, timeout=3)
    assert wait_for(lambda: at_rest(host) and host.latest().state == p.McuState.FAULT, timeout=8)
    assert em.running
    r = host.reply(host.send(p.Stop()))
    assert isinstance(r, p.Ack)  # still serving stops
    assert "firmware bug" in em.report()["internal_errors"][0] and em.events["internal_error"] >= 1


# --- 2. CONFIG only at rest; a stop stays inside the joint range -------------------------------------------
def test_config_mid_motion_is_refused_and_the_stop_stays_in_range(emulator, host_factory) -> None:
    em = emulator()
    host = host_factory(em.port)
    host.open_session()
    q = em.scene.q_start
    host.send(p.SegmentCmd.to(j1_toward(q, 3.10)))
    assert wait_for(lambda: host.latest().q[0] > 2.5, timeout=12), stalled(em, host)
    quarter = np.array(P.A_MAX)
    quarter[0] /= 4
    r_slow = host.reply(host.send(p.Config(P.V_MAX, quarter, P.JOINT_LOWER, P.JOINT_UPPER)))
    narrow_lo, narrow_hi = np.array(P.JOINT_LOWER), np.array(P.JOINT_UPPER)
    narrow_lo[0], narrow_hi[0] = -0.5, 0.5
    r_narrow = host.reply(host.send(p.Config(P.V_MAX, P.A_MAX, narrow_lo, narrow_hi)))
    assert isinstance(host.reply(host.send(p.Stop())), p.Ack)
    assert wait_for(lambda: at_rest(host), timeout=8)
    m = host.latest()
    assert m.q[0] <= P.JOINT_UPPER[0] and not m.fault_bits & (p.Fault.TRACKING | p.Fault.POSITION_LIMIT), (
        m.q,
        m.fault_bits,
    )
    for r in (r_slow, r_narrow):
        assert isinstance(r, p.Nack) and r.reason == p.NackReason.NOT_AT_REST
    # at rest, a CONFIG whose range leaves the arm outside it would trap it: refused too
    r = host.reply(host.send(p.Config(P.V_MAX, P.A_MAX, narrow_lo, narrow_hi)))
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.LIMIT
    assert isinstance(host.reply(host.send(p.Config(P.V_MAX, quarter, P.JOINT_LOWER, P.JOINT_UPPER))), p.Ack)


# --- 3. no way around the speed and acceleration limits ------------------------------------------------------
def test_a_stream_of_small_steps_cannot_exceed_v_max(emulator, host_factory) -> None:
    """60 segments stepping J6 by 0.0095 rad, one every 5 ms (each inside the old continuity
    tolerance) drove J6 to 7.5 x v_max; adding 0.045 rad/s to v0 per segment accelerated it at
    39 x a_max. A SEGMENT now carries only its target: the MCU plans from its own setpoint, so the
    speed and acceleration stay within the limits whatever the stream."""
    em = emulator()
    host = host_factory(em.port)
    host.open_session()
    q = em.scene.q_start.copy()
    t0 = time.monotonic()
    for _ in range(60):
        q[5] += 0.0095
        host.send(p.SegmentCmd.to(q))
        time.sleep(0.005)
    assert wait_for(lambda: at_rest(host), timeout=10)
    speeds = [abs(m.qd[5]) for _, m in host.telemetry(t0)]
    assert max(speeds) <= 1.1 * P.V_MAX[5], max(speeds)
    assert len(em.applied) >= 30
    for a in em.applied:
        assert limit_violation(a.segment, CONFIG) is None
    applied = list(em.applied)
    for first, nxt in zip(applied, applied[1:]):  # each starts where the MCU's setpoint was
        q_then, v_then, _ = first.segment.sample(nxt.t - first.t)
        np.testing.assert_allclose(nxt.segment.q0, np.clip(q_then, P.JOINT_LOWER, P.JOINT_UPPER), atol=1e-9)
        np.testing.assert_allclose(nxt.segment.v0, v_then, atol=1e-9)
    assert float(np.asarray(host.latest().q)[5]) == pytest.approx(q[5], abs=5e-3)


# --- 4. the heartbeat period is bounded ------------------------------------------------------------------------
def test_handshake_heartbeat_period_is_bounded(emulator, host_factory) -> None:
    """heartbeat_period = 1e6 s was accepted, and 3 s of host silence mid-motion tripped no watchdog."""
    em = emulator()
    host = host_factory(em.port)
    for period in (1e6, p.MAX_HEARTBEAT_PERIOD * 1.01):
        host.seq += 1
        t = time.monotonic()
        host.write(
            raw_frame(
                p.MsgType.HANDSHAKE, host.seq, struct.pack("<BBHfff", p.PROTOCOL_VERSION, 6, 0, 1e-3, period, 0.02)
            )
        )
        r = host.reply(host.seq, since=t)
        assert isinstance(r, p.Nack) and r.reason == p.NackReason.BAD_VALUE, period
    with pytest.raises(ValueError, match="heartbeat_period"):
        p.encode(p.Handshake(heartbeat_period=1e6), 1)  # the host cannot send one either
    assert isinstance(host.reply(host.send(p.Handshake(heartbeat_period=p.MAX_HEARTBEAT_PERIOD))), p.HandshakeAck)
    assert isinstance(host.reply(host.send(CONFIG)), p.Ack)
    q = em.scene.q_start
    host.send(p.SegmentCmd.to(q + 0.4 * AWAY))
    assert wait_for(lambda: np.max(np.abs(host.latest().qd)) > 0.05)
    quiet = host.last_sent  # the host falls silent mid-motion: the watchdog trips within 3 periods
    assert wait_for(lambda: host.latest().fault_bits & p.Fault.WATCHDOG, timeout=3 * p.MAX_HEARTBEAT_PERIOD + 1.5)
    first = next(t for t, m in host.telemetry(quiet) if m.fault_bits & p.Fault.WATCHDOG)
    assert first - quiet <= 3 * p.MAX_HEARTBEAT_PERIOD + 0.3


# --- 5. a flood cannot grow memory or delay a STOP ----------------------------------------------------------------
def test_flood_is_dropped_oldest_first_and_stop_is_served(emulator, host_factory) -> None:
    """An unpaced flood grew the emulator's memory from 84 to 791 MB in 10 s and left STOP unanswered
    for 60 s. The receive buffer is fixed: the oldest bytes go (never a STOP), and a STOP sent
    after the flood, or one buried in front of it, is answered at once."""
    em = emulator()
    host = host_factory(em.port)
    host.open_session()
    q = em.scene.q_start
    host.send(p.SegmentCmd.to(q + 0.4 * AWAY))
    assert wait_for(lambda: np.max(np.abs(host.latest().qd)) > 0.05)
    flood = p.encode(p.Heartbeat(host_time_ms=7), 9) * 60_000  # about 1 MB, 11 s of line time
    writer = threading.Thread(target=host.write, args=(flood,))
    writer.start()
    writer.join(30)
    t = time.monotonic()
    r = host.reply(host.send(p.Stop()), timeout=3.0, since=t)
    assert isinstance(r, p.Ack), "STOP unanswered after the flood"
    assert time.monotonic() - t < 1.0
    w = em.report()["wire"]
    assert w["rx_overflow_bytes"] > len(flood) / 2  # most of the flood was dropped, not queued
    assert sum(len(b) for _, b in list(em._wire.rx)) <= em.cfg.rx_buffer + 64
    # a STOP with a flood right behind it, in one write: kept while the flood around it is dropped
    seq = host.send(p.SegmentCmd.to(q + 0.2 * AWAY))
    assert wait_for(lambda: host.latest().last_applied_seq == seq and host.latest().state == p.McuState.MOVING)
    host.seq = p.seq_next(host.seq)
    stop_seq = host.seq
    t = time.monotonic()
    host.write(p.encode(p.Stop(), stop_seq) + flood[: 20 * em.cfg.rx_buffer])
    r = host.reply(stop_seq, timeout=3.0, since=t)
    assert isinstance(r, p.Ack), "a STOP buried by a flood was lost"
    assert wait_for(lambda: host.latest().state in (p.McuState.STOPPING, p.McuState.IDLE))
    assert em.report()["wire"]["rx_overflow_bytes"] > w["rx_overflow_bytes"]


# --- 6. seq 0 names no host frame -------------------------------------------------------------------------------------
def test_segment_with_seq_zero_is_refused(emulator, host_factory) -> None:
    em = emulator()
    host = host_factory(em.port)
    host.open_session()
    q = em.scene.q_start
    t = time.monotonic()
    host.write(p.encode(p.SegmentCmd.to(q + 0.2 * AWAY), 0))
    r = host.reply(0, since=t)
    assert isinstance(r, p.Nack) and r.reason == p.NackReason.BAD_VALUE
    time.sleep(0.2)
    assert not em.applied and host.latest().state == p.McuState.IDLE


# --- 7. a noisy line still picks --------------------------------------------------------------------------------------
def test_noisy_line_still_picks() -> None:
    """1 % byte corruption, 5 % frame loss, 20 ms latency per frame and direction: three clear scenes
    (the 20-scene measurement is docs/reports/deploy_check.md, `make report`)."""
    from eval.deploy_check import run_deployed

    results = [
        run_deployed("scripted", "clear", s, time_scale=2.0, corrupt=0.01, drop=0.05, latency=0.02) for s in (0, 1, 2)
    ]
    ok = [r["success"] for r in results]
    # before the fix: 0 of 3, every scene with 8-20 segments refused DISCONTINUOUS
    assert sum(ok) >= 2, [(r["success"], r["error"], r["rejected"]) for r in results]
    # nothing refused as discontinuous, out of range or stale; FAULT_ACTIVE only while a watchdog trip
    # (the noise can silence the host for 3 heartbeat periods) waits for the host's CLEAR
    assert all(set(r["rejected"]) <= {"FAULT_ACTIVE"} for r in results), [r["rejected"] for r in results]
