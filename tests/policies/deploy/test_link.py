"""Link over a real pty pair (with an in-test MCU stand-in) and over loop://: acks, retries, heartbeat,
staleness guard and link loss. Timing bounds are generous: they check behaviour, not speed."""

from __future__ import annotations

import os
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from policies.deploy import protocol as p
from policies.deploy.link import Link, LinkError, TelemetrySample

from waiting import wait_for

CONFIG = p.Config(v_max=[0.5] * 6, a_max=[0.3] * 6, q_min=[-3.0] * 6, q_max=[3.0] * 6)


def segment(q1: float) -> np.ndarray:
    """A joint target (the MCU plans the segment to it)."""
    return np.full(6, q1)


class FakeMcu(threading.Thread):
    """A tiny STM32 stand-in on the pty master: answers like docs/protocol.md, sends telemetry."""

    def __init__(self, fd: int, *, drop_handshakes: int = 0, n_joints: int = 6,
                 config_reply: p.NackReason | None = None, period: float = 0.02,
                 busy_configs: int = 0) -> None:  # fmt: skip
        super().__init__(daemon=True)
        self.fd, self.drop_handshakes, self.n_joints = fd, drop_handshakes, n_joints
        self.config_reply, self.period = config_reply, period
        self.busy_configs = busy_configs  # CONFIGs answered NOT_AT_REST (the arm still braking)
        self.received: list[tuple[float, p.Frame]] = []
        self.telemetry_on = threading.Event()
        self.telemetry_on.set()
        self.halt = threading.Event()
        self.rule = p.NewestWins()
        self.decoder = p.Decoder()
        self.session = False
        self.last_applied = 0
        self.seq = 0

    def of_type(self, cls: type[p.Message]) -> list[p.Frame]:
        return [f for _, f in list(self.received) if isinstance(f.msg, cls)]

    def send(self, msg: p.Message) -> None:
        self.seq = p.seq_next(self.seq)
        os.write(self.fd, p.encode(msg, self.seq))

    def run(self) -> None:
        next_tel = time.monotonic()
        while not self.halt.is_set():
            try:
                ready, _, _ = select.select([self.fd], [], [], 0.005)
                if ready:
                    data = os.read(self.fd, 4096)
                    if not data:  # a socket peer closed
                        return
                    for frame in self.decoder.feed(data):
                        self.received.append((time.monotonic(), frame))
                        self.handle(frame)
                if self.session and self.telemetry_on.is_set() and time.monotonic() >= next_tel:
                    next_tel = time.monotonic() + self.period
                    self.send(self.telemetry())
            except OSError:
                return

    def telemetry(self) -> p.Telemetry:
        z = [0.0] * self.n_joints
        return p.Telemetry(1, self.last_applied, 0, 0, p.McuState.IDLE, z, z, z)

    def handle(self, frame: p.Frame) -> None:
        msg, seq = frame.msg, frame.seq
        if isinstance(msg, p.Handshake):
            if self.drop_handshakes > 0:
                self.drop_handshakes -= 1
                return
            self.rule.reset()
            self.session = True
            self.send(p.HandshakeAck(ack_seq=seq, n_joints=self.n_joints, tick=msg.tick, firmware=7))
        elif isinstance(msg, p.Config) and self.busy_configs > 0:
            self.busy_configs -= 1
            self.send(p.Nack(seq, msg.TYPE, p.NackReason.NOT_AT_REST))
        elif isinstance(msg, p.Config) and self.config_reply is not None:
            self.send(p.Nack(seq, msg.TYPE, self.config_reply))
        elif isinstance(msg, p.SegmentCmd):
            if self.rule.accept(seq):
                self.last_applied = seq
            else:
                self.send(p.Nack(seq, msg.TYPE, p.NackReason.STALE_SEQ))
        elif isinstance(msg, (p.Config, p.Stop, p.EStop, p.Clear)):
            self.send(p.Ack(seq, msg.TYPE))


class Pty:
    """A pty pair: the stand-in MCU owns the master, the Link opens the slave by its path."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)
        self._open = {self.master, self.slave}

    def close(self, fd: int) -> None:
        if fd in self._open:
            self._open.discard(fd)
            os.close(fd)


@pytest.fixture
def pty() -> Iterator[Pty]:
    pair = Pty()
    yield pair
    pair.close(pair.master)
    pair.close(pair.slave)


@pytest.fixture
def mcu_factory(pty: Pty) -> Iterator[Callable[..., FakeMcu]]:
    started: list[FakeMcu] = []

    def make(**kw: object) -> FakeMcu:
        mcu = FakeMcu(pty.master, **kw)  # type: ignore[arg-type]
        mcu.start()
        started.append(mcu)
        return mcu

    yield make
    for mcu in started:
        mcu.halt.set()
        mcu.join(timeout=2.0)


FAST = dict(ack_timeout=0.1, retries=5, stale_after=0.3)


# --- opening ------------------------------------------------------------------------------------
def test_wrong_port_raises_link_error_naming_it() -> None:
    with pytest.raises(LinkError, match="/dev/no-such-dragonpick-port"):
        Link("/dev/no-such-dragonpick-port")
    with pytest.raises(LinkError, match="nosuchscheme://x"):
        Link("nosuchscheme://x")


# --- loop:// ------------------------------------------------------------------------------------
def test_loop_handshake_without_mcu_retries_then_fails() -> None:
    seen: list[p.Frame] = []
    with Link("loop://", ack_timeout=0.05, retries=3, on_frame=lambda f, t: seen.append(f)) as link:
        with pytest.raises(LinkError, match="no answer to HANDSHAKE after 3 tries"):
            link.handshake()
        assert wait_for(lambda: len([f for f in seen if isinstance(f.msg, p.Handshake)]) == 3)
        tries = [f.seq for f in seen if isinstance(f.msg, p.Handshake)]
        assert len(set(tries)) == 3  # each try a new seq
        assert link.stats["unexpected"] >= 3  # host frames echoed back are not taken as answers


def test_loop_heartbeat_frames_arrive_at_the_period() -> None:
    times: list[float] = []
    beats: list[p.Heartbeat] = []

    def on_frame(frame: p.Frame, t: float) -> None:
        if isinstance(frame.msg, p.Heartbeat):
            times.append(t)
            beats.append(frame.msg)

    with Link("loop://", heartbeat_period=0.05, on_frame=on_frame):
        assert wait_for(lambda: len(times) >= 8, timeout=5.0)
    gaps = np.diff(times)
    assert 0.025 <= float(np.median(gaps)) <= 0.15
    stamps = [b.host_time_ms for b in beats]
    assert stamps == sorted(stamps)


def test_loop_segment_before_handshake_is_refused() -> None:
    with Link("loop://") as link, pytest.raises(LinkError, match="before handshake"):
        link.send_segment(segment(0.5))


# --- pty with the MCU stand-in ------------------------------------------------------------------
def test_pty_handshake_configure_and_telemetry(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu = mcu_factory()
    samples: list[TelemetrySample] = []
    with Link(pty.path, on_telemetry=samples.append, **FAST) as link:
        assert link.telemetry_age() == float("inf")
        ack = link.handshake()
        assert ack.firmware == 7 and ack.n_joints == 6
        link.configure(CONFIG)
        sample = link.wait_telemetry(timeout=3.0)
        assert sample.msg.joint_count == 6 and link.latest is not None
        assert link.telemetry_age() < 2.0 and not link.stale
        assert wait_for(lambda: len(samples) >= 3 and len(link.history) >= 3)
        assert [f.msg for f in mcu.of_type(p.Config)] == [CONFIG]
        link.estop()
        link.clear()
        assert mcu.of_type(p.EStop) and mcu.of_type(p.Clear)
    assert link.decoder.stats["crc_error"] == 0


def test_pty_handshake_retries_until_answered(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu = mcu_factory(drop_handshakes=2)
    with Link(pty.path, **FAST) as link:
        ack = link.handshake()
        assert len(mcu.of_type(p.Handshake)) == 3
        assert ack.ack_seq == mcu.of_type(p.Handshake)[-1].seq


def test_pty_handshake_gives_up_after_bounded_retries(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu = mcu_factory(drop_handshakes=100)
    with Link(pty.path, ack_timeout=0.05, retries=4) as link:
        with pytest.raises(LinkError, match="after 4 tries"):
            link.handshake()
        assert wait_for(lambda: len(mcu.of_type(p.Handshake)) == 4)


def test_pty_handshake_joint_count_mismatch(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu_factory(n_joints=5)
    with Link(pty.path, **FAST) as link, pytest.raises(LinkError, match="5 joints"):
        link.handshake()


def test_pty_config_nack_names_reason(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu_factory(config_reply=p.NackReason.BAD_VALUE)
    with Link(pty.path, **FAST) as link:
        link.handshake()
        with pytest.raises(LinkError, match="CONFIG.*BAD_VALUE"):
            link.configure(CONFIG)
        with pytest.raises(ValueError, match="3 joints"):
            link.configure(p.Config([1] * 3, [1] * 3, [-1] * 3, [1] * 3))


def test_pty_config_waits_while_the_arm_is_not_at_rest(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu = mcu_factory(busy_configs=3)
    with Link(pty.path, **FAST) as link:
        link.handshake()
        link.configure(CONFIG)  # NOT_AT_REST three times, then ACK
        assert len(mcu.of_type(p.Config)) == 4
        mcu.busy_configs = 1000  # an arm that never comes to rest: bounded, then refused
        with pytest.raises(LinkError, match="NOT_AT_REST"):
            link.configure(CONFIG, settle_timeout=0.3)


def test_pty_segments_newest_wins(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu = mcu_factory()
    with Link(pty.path, **FAST) as link:
        link.handshake()
        link.configure(CONFIG)
        first = link.send_segment(segment(0.5))
        second = link.send_segment(segment(0.25), p.StartMode.QUEUED)
        assert p.seq_newer(second, first)
        assert wait_for(lambda: len(mcu.of_type(p.SegmentCmd)) == 2)
        got = mcu.of_type(p.SegmentCmd)
        assert got[0].msg == p.SegmentCmd.to(segment(0.5))
        assert got[1].msg.start_mode == p.StartMode.QUEUED
        assert wait_for(lambda: link.latest is not None and link.latest.msg.last_applied_seq == second)
        # a late duplicate of the first segment (written into the host's side of the pty) is
        # ignored by the MCU's newest-wins rule and answered NACK STALE_SEQ
        os.write(pty.slave, p.encode(got[0].msg, first))
        assert wait_for(lambda: any(f.msg.ack_seq == first for f in link.nacks))
        assert link.nacks[-1].msg.reason == p.NackReason.STALE_SEQ and mcu.last_applied == second
        with pytest.raises(ValueError, match="5 joints"):
            link.send_segment(p.SegmentCmd(p.StartMode.IMMEDIATE, [0.0] * 5))


def test_pty_stale_telemetry_sends_stop(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu = mcu_factory()
    with Link(pty.path, ack_timeout=0.1, stale_after=0.15, heartbeat_period=0.03) as link:
        link.handshake()
        link.wait_telemetry(timeout=3.0)
        assert not mcu.of_type(p.Stop)
        mcu.telemetry_on.clear()
        assert wait_for(lambda: link.stale)
        assert wait_for(lambda: len(mcu.of_type(p.Stop)) >= 1)
        with pytest.raises(LinkError, match="stale"):
            link.send_segment(segment(0.5))
        mcu.telemetry_on.set()
        assert wait_for(lambda: not link.stale)
        link.send_segment(segment(0.5))


def test_pty_close_sends_stop(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu = mcu_factory()
    link = Link(pty.path, **FAST)
    link.handshake()
    link.close()
    assert wait_for(lambda: len(mcu.of_type(p.Stop)) == 1)
    with pytest.raises(LinkError, match="closed"):
        link.send_segment(segment(0.5))


def test_pty_device_vanishing_surfaces_link_error(pty: Pty, mcu_factory: Callable[..., FakeMcu]) -> None:
    mcu = mcu_factory()
    with Link(pty.path, **FAST) as link:
        link.handshake()
        link.wait_telemetry(timeout=3.0)
        mcu.halt.set()
        mcu.join(timeout=2.0)
        pty.close(pty.master)  # the device is gone
        assert wait_for(lambda: link.error is not None, timeout=5.0)
        with pytest.raises(LinkError, match="serial"):
            link.send_segment(segment(0.5))
        with pytest.raises(LinkError):
            link.handshake()
        with pytest.raises(LinkError):
            link.estop()


def test_socket_url_handshake_and_telemetry() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    accepted: list[socket.socket] = []
    mcus: list[FakeMcu] = []

    def serve() -> None:
        conn, _ = server.accept()
        accepted.append(conn)
        mcus.append(FakeMcu(conn.fileno()))
        mcus[0].start()

    acceptor = threading.Thread(target=serve, daemon=True)
    acceptor.start()
    try:
        with Link(f"socket://127.0.0.1:{port}", **FAST) as link:
            acceptor.join(timeout=3.0)
            link.handshake()
            link.configure(CONFIG)
            assert link.wait_telemetry(timeout=3.0).msg.joint_count == 6
        assert wait_for(lambda: len(mcus[0].of_type(p.Stop)) == 1)
    finally:
        for mcu in mcus:
            mcu.halt.set()
            mcu.join(timeout=2.0)
        for sock in [*accepted, server]:
            sock.close()
