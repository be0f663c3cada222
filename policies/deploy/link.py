"""Host end of the serial link to the lower controller, over any pyserial URL (device, pty, loop://, socket://).

Runs the reader and heartbeat threads, acknowledged handshake/config with bounded retries, newest-wins
segments, and the fail-safes of docs/protocol.md: STOP on stale telemetry, on close and on link loss.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import serial
from numpy.typing import ArrayLike

from policies.deploy import protocol as p


class LinkError(RuntimeError):
    """The link cannot do what was asked: port missing, no answer, refused, stale or lost."""


@dataclass(frozen=True)
class TelemetrySample:
    """A telemetry message and the host's time.monotonic() when it was decoded."""

    msg: p.Telemetry
    t: float


_SERIAL_ERRORS = (serial.SerialException, OSError, TypeError, AttributeError, ValueError)


class Link:
    """One host session with the MCU. Use as a context manager; close() sends STOP first."""

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = p.DEFAULT_BAUDRATE,
        n_joints: int = 6,
        tick: float = p.DEFAULT_TICK,
        heartbeat_period: float = p.HEARTBEAT_PERIOD,
        telemetry_period: float = p.TELEMETRY_PERIOD,
        stale_after: float = p.STALE_AFTER,
        ack_timeout: float = p.ACK_TIMEOUT,
        retries: int = p.ACK_RETRIES,
        on_telemetry: Callable[[TelemetrySample], None] | None = None,
        on_frame: Callable[[p.Frame, float], None] | None = None,
        history: int = 1000,
        read_timeout: float = 0.02,
        write_timeout: float = 0.5,
    ) -> None:
        if retries < 1:
            raise ValueError(f"retries = {retries!r}: must be >= 1")
        self.url = url
        self.n_joints = n_joints
        self.tick = tick
        self.heartbeat_period = heartbeat_period
        self.telemetry_period = telemetry_period
        self.stale_after = stale_after
        self.ack_timeout = ack_timeout
        self.retries = retries
        self.on_telemetry = on_telemetry
        self.on_frame = on_frame
        self.history: deque[TelemetrySample] = deque(maxlen=history)
        self.nacks: deque[p.Frame] = deque(maxlen=100)
        self.decoder = p.Decoder()
        self.stats = {"unexpected": 0, "wrong_joint_count": 0, "callback_errors": 0, "stop_sent": 0}
        self.mcu: p.HandshakeAck | None = None
        self.stale = False
        self._ser = _open(url, baudrate, read_timeout, write_timeout)
        self._seq = 0
        self._cond = threading.Condition()
        self._write_lock = threading.Lock()
        self._pending: set[int] = set()
        self._replies: dict[int, p.Message] = {}
        self._latest: TelemetrySample | None = None
        self._session_start: float | None = None
        self._error: LinkError | None = None
        self._closed = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, name=f"link-reader {url}", daemon=True)
        self._beater = threading.Thread(target=self._beat_loop, name=f"link-heartbeat {url}", daemon=True)
        self._reader.start()
        self._beater.start()

    # --- context manager ------------------------------------------------------------------------
    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Send STOP (when the port still works), stop the threads and close the port."""
        if self._closed.is_set():
            return
        if self._error is None:
            try:
                self._send(p.Stop())
                self.stats["stop_sent"] += 1
            except LinkError:
                pass
        self._closed.set()
        with self._cond:
            self._cond.notify_all()
        for thread in (self._beater, self._reader):
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        try:
            self._ser.close()
        except _SERIAL_ERRORS:
            pass

    # --- state ---------------------------------------------------------------------------------
    @property
    def error(self) -> LinkError | None:
        """The failure that ended this link, if any (raised again by every command)."""
        return self._error

    @property
    def latest(self) -> TelemetrySample | None:
        """The newest telemetry sample (None before the first)."""
        return self._latest

    def telemetry_age(self) -> float:
        """Seconds since the newest telemetry (since the handshake if none yet; inf before it)."""
        if self._latest is not None:
            return time.monotonic() - self._latest.t
        if self._session_start is not None:
            return time.monotonic() - self._session_start
        return float("inf")

    def wait_telemetry(self, timeout: float = 1.0) -> TelemetrySample:
        """Block until a telemetry newer than the call arrives; LinkError after timeout."""
        start = time.monotonic()
        deadline = start + timeout
        with self._cond:
            while self._latest is None or self._latest.t < start:
                self._check()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise LinkError(f"no telemetry within {timeout} s on {self.url!r}")
                self._cond.wait(remaining)
            return self._latest

    # --- commands ------------------------------------------------------------------------------
    def handshake(self) -> p.HandshakeAck:
        """Open the session: HANDSHAKE until HANDSHAKE_ACK (bounded retries); check what the MCU runs."""
        msg = p.Handshake(
            n_joints=self.n_joints,
            tick=self.tick,
            heartbeat_period=self.heartbeat_period,
            telemetry_period=self.telemetry_period,
        )
        reply = self._request(msg)
        if not isinstance(reply, p.HandshakeAck):
            raise LinkError(f"MCU refused HANDSHAKE on {self.url!r}: {_reason(reply)}")
        if reply.version != p.PROTOCOL_VERSION:
            raise LinkError(f"MCU speaks protocol {reply.version}, host {p.PROTOCOL_VERSION}")
        if reply.n_joints != self.n_joints:
            raise LinkError(f"MCU has {reply.n_joints} joints, host expects {self.n_joints}")
        if reply.tick != msg.tick:
            raise LinkError(f"MCU runs a {reply.tick} s tick, host plans with {msg.tick} s")
        self.mcu = reply
        with self._cond:
            self._latest = None  # staleness counts from this session's start
            self._session_start = time.monotonic()
        self.stale = False
        return reply

    def configure(self, config: p.Config | None = None, settle_timeout: float = 10.0) -> None:
        """Send the joint limits (default: envs.robot.params) until ACK; LinkError on NACK or silence.
        The MCU takes limits only at rest: while it answers NOT_AT_REST (braking after the
        handshake's stop) the request is repeated for up to settle_timeout seconds."""
        config = p.Config.from_params() if config is None else config
        if config.joint_count != self.n_joints:
            raise ValueError(f"Config has {config.joint_count} joints, link has {self.n_joints}")
        deadline = time.monotonic() + settle_timeout
        while True:
            reply = self._request(config)
            if isinstance(reply, p.Ack):
                return
            busy = isinstance(reply, p.Nack) and reply.reason == p.NackReason.NOT_AT_REST
            if not busy or time.monotonic() > deadline:
                raise LinkError(f"MCU refused CONFIG on {self.url!r}: {_reason(reply)}")
            self._closed.wait(self.telemetry_period)

    def send_segment(self, seg: p.SegmentCmd | ArrayLike, start_mode: p.StartMode = p.StartMode.IMMEDIATE) -> int:
        """Send one segment: a SegmentCmd, or the joint target q1 the MCU plans to (newest wins,
        never retried); returns its sequence number."""
        self._check()
        if self._session_start is None:
            raise LinkError("send_segment before handshake()")
        if self.stale:
            raise LinkError(f"telemetry stale ({self.telemetry_age():.3f} s > {self.stale_after} s): arm stopped")
        cmd = seg if isinstance(seg, p.SegmentCmd) else p.SegmentCmd.to(seg, start_mode)
        if cmd.joint_count != self.n_joints:
            raise ValueError(f"segment has {cmd.joint_count} joints, link has {self.n_joints}")
        return self._send(cmd)

    def stop(self, wait: bool = False) -> None:
        """Controlled stop. With wait, retried until the MCU acknowledges it."""
        self._command(p.Stop(), wait)

    def estop(self, wait: bool = True) -> None:
        """Latched emergency stop; tried even on a failed link, then the failure is raised."""
        if self._error is not None:
            self._best_effort(p.EStop())
            raise self._error
        self._command(p.EStop(), wait)

    def clear(self) -> None:
        """Clear the e-stop latch and faults (acknowledged)."""
        self._command(p.Clear(), wait=True)

    # --- internals: sending --------------------------------------------------------------------
    def _command(self, msg: p.Message, wait: bool) -> None:
        if not wait:
            self._send(msg)
            return
        reply = self._request(msg)
        if not isinstance(reply, p.Ack):
            raise LinkError(f"MCU refused {msg.TYPE.name} on {self.url!r}: {_reason(reply)}")

    def _request(self, msg: p.Message) -> p.Message:
        """Send until an answer to one of the tries arrives; each try waits ack_timeout."""
        sent: list[int] = []
        try:
            for _ in range(self.retries):
                sent.append(self._send(msg, pending=True))
                reply = self._wait_reply(sent, time.monotonic() + self.ack_timeout)
                if reply is not None:
                    return self._matching(msg, reply)
        finally:
            with self._cond:
                self._pending.difference_update(sent)
                for seq in sent:
                    self._replies.pop(seq, None)
        raise LinkError(
            f"no answer to {msg.TYPE.name} after {self.retries} tries of {self.ack_timeout} s on {self.url!r}"
        )

    def _matching(self, msg: p.Message, reply: p.Message) -> p.Message:
        if isinstance(reply, (p.Ack, p.Nack)) and reply.ack_type != msg.TYPE:
            raise LinkError(f"MCU answered {msg.TYPE.name} with a {type(reply).__name__} for {reply.ack_type.name}")
        return reply

    def _wait_reply(self, seqs: list[int], deadline: float) -> p.Message | None:
        with self._cond:
            while True:
                for seq in seqs:
                    if seq in self._replies:
                        return self._replies.pop(seq)
                self._check()
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closed.is_set():
                    return None
                self._cond.wait(remaining)

    def _send(self, msg: p.Message, pending: bool = False) -> int:
        data, seq = self._frame(msg, pending)
        self._write(data)
        return seq

    def _frame(self, msg: p.Message, pending: bool) -> tuple[bytes, int]:
        with self._cond:
            self._seq = p.seq_next(self._seq)
            seq = self._seq
            if pending:
                self._pending.add(seq)
        return p.encode(msg, seq), seq

    def _write(self, data: bytes) -> None:
        self._check()
        try:
            with self._write_lock:
                self._ser.write(data)
        except _SERIAL_ERRORS as e:
            self._fail(f"serial write failed on {self.url!r}: {e}")
            raise self._error from e  # type: ignore[misc]

    def _best_effort(self, msg: p.Message) -> None:
        """Write msg ignoring every failure (the port may be gone)."""
        try:
            data, _ = self._frame(msg, pending=False)
            with self._write_lock:
                self._ser.write(data)
            if isinstance(msg, p.Stop):
                self.stats["stop_sent"] += 1
        except Exception:  # noqa: BLE001 - best effort on a failing port
            pass

    def _fail(self, text: str) -> None:
        with self._cond:
            if self._error is None:
                self._error = LinkError(text)
            self._cond.notify_all()
        self._best_effort(p.Stop())

    def _check(self) -> None:
        if self._error is not None:
            raise self._error
        if self._closed.is_set():
            raise LinkError(f"link to {self.url!r} is closed")

    # --- internals: threads --------------------------------------------------------------------
    def _read_loop(self) -> None:
        while not self._closed.is_set():
            try:
                data = self._ser.read(max(1, self._ser.in_waiting))
            except _SERIAL_ERRORS as e:
                if not self._closed.is_set():
                    self._fail(f"serial read failed on {self.url!r}: {e}")
                return
            for frame in self.decoder.feed(data) if data else ():
                self._dispatch(frame, time.monotonic())

    def _dispatch(self, frame: p.Frame, now: float) -> None:
        msg = frame.msg
        self._call(self.on_frame, frame, now)
        if isinstance(msg, p.Telemetry):
            self._on_telemetry(msg, now)
        elif isinstance(msg, (p.Ack, p.Nack, p.HandshakeAck)):
            if isinstance(msg, p.Nack):
                self.nacks.append(frame)
            with self._cond:
                if msg.ack_seq in self._pending:
                    self._replies[msg.ack_seq] = msg
                    self._cond.notify_all()
        else:
            self.stats["unexpected"] += 1  # a host message: loop:// echoes, or a crossed wire

    def _on_telemetry(self, msg: p.Telemetry, now: float) -> None:
        if msg.joint_count != self.n_joints:
            self.stats["wrong_joint_count"] += 1
            return
        sample = TelemetrySample(msg, now)
        with self._cond:
            self._latest = sample
            self.history.append(sample)
            self._cond.notify_all()
        self._call(self.on_telemetry, sample)

    def _call(self, callback: Callable[..., None] | None, *args: Any) -> None:
        if callback is None:
            return
        try:
            callback(*args)
        except Exception:  # noqa: BLE001 - a user callback must not kill the reader
            self.stats["callback_errors"] += 1

    def _beat_loop(self) -> None:
        next_t = time.monotonic()
        while not self._closed.wait(max(0.0, next_t - time.monotonic())):
            next_t = max(next_t + self.heartbeat_period, time.monotonic())
            try:
                self._send(p.Heartbeat(host_time_ms=int(time.monotonic() * 1000) & 0xFFFFFFFF))
                self._guard()
            except LinkError:
                return

    def _guard(self) -> None:
        """Staleness guard: while telemetry is older than stale_after, send STOP every period."""
        if self._session_start is None:
            return
        if self.telemetry_age() > self.stale_after:
            self.stale = True
            self._send(p.Stop())
            self.stats["stop_sent"] += 1
        elif self.stale:
            self.stale = False


def _open(url: str, baudrate: int, read_timeout: float, write_timeout: float) -> serial.SerialBase:
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=read_timeout, write_timeout=write_timeout)
    except (serial.SerialException, OSError, ValueError) as e:
        raise LinkError(f"cannot open serial port {url!r}: {e}") from e


def _reason(reply: p.Message) -> str:
    if isinstance(reply, p.Nack):
        return f"NACK {reply.reason.name}"
    return f"unexpected {type(reply).__name__}"
