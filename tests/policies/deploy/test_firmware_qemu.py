"""The cross-built firmware (policies/deploy/firmware: the C core on the STM32F407 board layer) booted in
QEMU's netduinoplus2 with USART1 on a pty, driven by the project's own host link: handshake and config,
segments whose telemetry setpoints move toward their targets, queue, STOP, ESTOP, and the watchdog
stop when the host falls silent (the relay drops host -> MCU bytes, the cable stays in)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from envs.robot import params as P
from policies.deploy import protocol as p
from policies.deploy.firmware import qemu
from policies.deploy.link import Link

from waiting import wait_for

HOME = np.array([0.0, 0.30, 0.0, 0.0, 0.0, 0.0], dtype=np.float32)  # board/motors.c: the ideal servo at power-on
V_MAX = np.float32(P.V_MAX)
TOL = 1e-4  # docs/protocol.md: the planned speeds hold v_max within a relative 1e-4
#: Sessions that test motion, not the watchdog: a 1.5 s watchdog (3 x 0.5 s heartbeat periods) and a
#: 2 s staleness guard, so that a loaded machine stalling QEMU or this process for a second trips neither.
CALM = {"heartbeat_period": 0.5, "stale_after": 2.0}


@pytest.fixture(scope="module")
def elf():
    """The image, built through the firmware Makefile (arm-none-eabi-gcc: the top-level Makefile installs it)."""
    qemu.build("target")
    return qemu.ELF


@pytest.fixture
def board(elf):
    with qemu.QemuBoard(elf) as b:
        yield b
        assert b.running, "QEMU died during the test"


def msgs(link: Link, since: float = 0.0) -> list[p.Telemetry]:
    return [s.msg for s in list(link.history) if s.t >= since]


def holds(link: Link, pred):
    """A wait_for condition on the newest telemetry (None right after a handshake)."""
    return lambda: (s := link.latest) is not None and bool(pred(s.msg))


def ctx(link: Link) -> str:
    """What a failed wait saw: the newest telemetry, the NACKs, the link's counters."""
    return f"latest {link.latest}, nacks {[f.msg for f in link.nacks]}, stats {link.stats}, error {link.error}"


def seen(link: Link, since: float, pred, timeout: float) -> bool:
    """Whether a telemetry decoded after `since` satisfies pred within timeout (transient states: the
    newest sample may already be past them on a loaded machine)."""
    return wait_for(lambda: any(pred(m) for m in msgs(link, since)), timeout=timeout)


def at_rest(m: p.Telemetry) -> bool:
    return m.state == p.McuState.IDLE and float(np.max(np.abs(m.qd))) == 0.0


def test_handshake_config_segments_and_telemetry(board) -> None:
    with Link(board.port, **CALM) as link:
        ack = link.handshake()
        assert (ack.version, ack.n_joints, ack.tick) == (p.PROTOCOL_VERSION, 6, np.float32(p.DEFAULT_TICK))
        link.configure()
        m0 = link.wait_telemetry().msg
        assert at_rest(m0) and m0.last_applied_seq == 0 and m0.fault_bits == 0
        np.testing.assert_array_equal(np.float32(m0.q), HOME)

        # From rest: the straight-line synchronized trapezoid, every joint the same fraction of its way.
        q0 = HOME.astype(np.float64)
        target = q0 + np.array([0.10, 0.05, -0.10, 0.10, -0.10, 0.15])
        t_sent = time.monotonic()
        seq = link.send_segment(target)
        assert wait_for(holds(link, lambda m: m.last_applied_seq == seq), timeout=3.0), ctx(link)
        assert wait_for(holds(link, lambda m: m.last_applied_seq == seq and at_rest(m)), timeout=10.0), ctx(link)
        run = [m for m in msgs(link, t_sent) if m.last_applied_seq == seq]
        assert any(m.state == p.McuState.MOVING for m in run)
        frac = (np.asarray([m.q for m in run]) - q0) / (target - q0)
        assert np.ptp(frac, axis=1).max() < 1e-4  # on the line from q0 to the target
        assert np.all(np.diff(frac[:, 0]) >= -1e-6) and frac[0, 0] < 0.5 and frac[-1, 0] == pytest.approx(1.0)
        np.testing.assert_array_equal(np.float32(run[-1].q), np.float32(target))  # exactly q1 at T
        assert np.all(np.abs([m.qd for m in run]) <= V_MAX * (1 + TOL))

        # Re-planned mid-motion (IMMEDIATE), then a QUEUED one behind it: both run to their targets.
        far = q0 + np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
        seq_far = link.send_segment(far)
        assert wait_for(holds(link, lambda m: abs(m.qd[0]) > 0.05), timeout=3.0), ctx(link)
        back = q0 + np.array([0.05, 0.02, 0.0, 0.0, 0.05, 0.0])
        t_back = time.monotonic()
        seq_back = link.send_segment(back)
        last = q0 + np.array([0.0, 0.0, 0.0, 0.05, 0.0, 0.0])
        seq_last = link.send_segment(last, p.StartMode.QUEUED)
        assert seen(link, t_back, lambda m: m.last_applied_seq == seq_back and m.queue_depth == 1, timeout=3.0), ctx(
            link
        )
        assert wait_for(holds(link, lambda m: m.last_applied_seq == seq_last and at_rest(m)), timeout=15.0), ctx(link)
        np.testing.assert_array_equal(np.float32(link.latest.msg.q), np.float32(last))
        order = [m.last_applied_seq for m in msgs(link, t_back)]
        k = order.index(seq_back)  # seq_far until seq_back replaced it, then seq_back and seq_last in turn
        assert set(order[:k]) <= {seq_far} and set(order[k:]) == {seq_back, seq_last}
        assert k < order.index(seq_last)
        # the queued one starts from rest where the re-planned one ended: J1 runs from back[0] to last[0]
        queued = [m for m in msgs(link, t_back) if m.last_applied_seq == seq_last]
        j1 = np.array([m.q[0] for m in queued])
        assert np.all((j1 >= np.float32(last[0])) & (j1 <= np.float32(back[0]))) and np.all(np.diff(j1) <= 0)

        # STOP mid-motion: braked to rest short of the target, no fault.
        seq = link.send_segment(far)
        assert wait_for(holds(link, lambda m: abs(m.qd[0]) > 0.05), timeout=3.0), ctx(link)
        link.stop(wait=True)
        assert wait_for(holds(link, at_rest), timeout=3.0), ctx(link)
        m = link.latest.msg
        assert m.fault_bits == 0 and m.last_applied_seq == seq and m.q[0] < np.float32(far[0])

        # Telemetry every 20 ticks of the MCU's clock, none lost on the way.
        ticks = np.array([m.tick for m in msgs(link)])
        assert np.all(np.diff(ticks) % 20 == 0) and np.mean(np.diff(ticks) == 20) > 0.95
        assert link.nacks.maxlen and not link.nacks, [f.msg for f in link.nacks]

    # The board's diagnostic line (USART2, once a second): nothing lost between the USART and the core,
    # the stack far from its 16 KB, and QEMU recognised (no RCC, no CRC unit: the software table runs).
    assert wait_for(lambda: board.diag_values().get("rx") == board.to_mcu, timeout=2.5)  # every byte arrived
    d = board.diag_values()
    assert d["rx_dropped"] == 0 and d["crc_errors"] == 0 and d["tx_frames_dropped"] == 0
    assert 0 < d["stack_used"] < 8192 and d["crc"] == "sw" and d["emulated"] == "1" and d["hclk_mhz"] == 168


def test_estop_latches_until_clear(board) -> None:
    with Link(board.port, **CALM) as link:
        link.handshake()
        link.configure()
        link.send_segment(HOME + np.array([0.3, 0, 0, 0, 0, 0], dtype=np.float32))
        assert wait_for(holds(link, lambda m: abs(m.qd[0]) > 0.02), timeout=3.0), ctx(link)
        link.estop()
        assert wait_for(holds(link, lambda m: m.state == p.McuState.ESTOPPED), timeout=3.0), ctx(link)
        assert link.latest.msg.fault_bits & p.Fault.ESTOP
        assert wait_for(holds(link, lambda m: float(np.max(np.abs(m.qd))) == 0.0), timeout=3.0), ctx(link)
        link.send_segment(HOME)
        assert wait_for(lambda: any(f.msg.reason == p.NackReason.ESTOP_LATCHED for f in link.nacks), timeout=3.0)
        link.clear()
        assert wait_for(holds(link, lambda m: at_rest(m) and m.fault_bits == 0), timeout=3.0), ctx(link)


HEARTBEAT = 0.2  # s: the watchdog trips after 3 periods of silence


def test_watchdog_stops_the_arm_when_the_host_falls_silent(board) -> None:
    with Link(board.port, heartbeat_period=HEARTBEAT, stale_after=2.0) as link:
        link.handshake()
        link.configure()
        seq = link.send_segment(HOME + np.array([0.4, 0, 0, 0, 0, 0], dtype=np.float32))
        assert wait_for(holds(link, lambda m: abs(m.qd[0]) > 0.05), timeout=3.0), ctx(link)
        board.cut.set()  # the host's bytes no longer reach the MCU: heartbeats included
        t_cut = time.monotonic()
        assert wait_for(holds(link, lambda m: m.fault_bits & p.Fault.WATCHDOG), timeout=3.0), ctx(link)
        first = next(s for s in list(link.history) if s.t >= t_cut and s.msg.fault_bits & p.Fault.WATCHDOG)
        # 3 heartbeat periods from the last frame that arrived (up to one period before the cut), + one
        # telemetry period + QEMU's and this machine's scheduling (up to a second on a loaded machine)
        assert 2 * HEARTBEAT - 0.05 <= first.t - t_cut <= 3 * HEARTBEAT + 0.02 + 1.0
        assert first.msg.state == p.McuState.STOPPING and first.msg.last_applied_seq == seq
        # at rest, fault latched (the servo's feedback lags its setpoint by one tick: wait for both)
        assert wait_for(holds(link, lambda m: m.state == p.McuState.FAULT and not np.any(m.qd)), timeout=5.0), ctx(link)
        m = link.latest.msg
        assert m.fault_bits & p.Fault.WATCHDOG
        speeds = [abs(s.msg.qd[0]) for s in list(link.history) if s.t >= first.t]
        assert all(b <= a + 1e-6 for a, b in zip(speeds, speeds[1:]))  # braking only

        board.cut.clear()  # the host is back: refused while latched, a new HANDSHAKE clears it
        link.send_segment(np.float32(m.q))
        assert wait_for(lambda: any(f.msg.reason == p.NackReason.FAULT_ACTIVE for f in link.nacks), timeout=3.0)
        link.handshake()
        unconfigured = int(p.Fault.NOT_CONFIGURED)  # a new session until its CONFIG
        assert wait_for(holds(link, lambda m: at_rest(m) and m.fault_bits == unconfigured), timeout=3.0), ctx(link)
