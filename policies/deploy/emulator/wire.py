"""The emulator's wire: the pty master with per-frame faults (loss, corruption, latency), line-rate
pacing at the port's baud, and the MCU's fixed receive buffer (oldest bytes dropped, never a STOP or ESTOP)."""

from __future__ import annotations

import math
import os
import termios
from collections import Counter, deque

import numpy as np

from policies.deploy import protocol as p
from policies.deploy.emulator.config import URGENT, EmulatorConfig

_BAUDS = {getattr(termios, n): int(n[1:]) for n in dir(termios) if n.startswith("B") and n[1:].isdigit()}


def termios_baud(fd: int) -> int | None:
    """The output baud rate set on a tty (what pyserial set when the host opened the port)."""
    try:
        return _BAUDS.get(termios.tcgetattr(fd)[5]) or None
    except (termios.error, OSError):
        return None


class Wire:
    """The master end of the pty, with per-frame faults, latency and line pacing, both directions."""

    def __init__(self, master: int, slave: int, cfg: EmulatorConfig) -> None:
        self.master, self.slave, self.cfg = master, slave, cfg
        self.rng = np.random.default_rng(cfg.fault_seed)
        self._partial = bytearray()
        #: the receive buffer, oldest first: (wall time the frame reached the line, bytes)
        self.rx: deque[tuple[float, bytes]] = deque()
        self.tx: deque[tuple[float, bytes]] = deque()  # (wall time it is written, bytes)
        self._rx_bytes = 0
        self._rx_line_free = 0.0  # wall time the line has carried the frames already delivered
        self._tx_free = 0.0
        self._tx_pending = b""
        self.stats = Counter()

    def baud(self) -> int | None:
        """The line's baud rate: the configured one, else what the host set on the pty (the last one
        read if it cannot be read now); None if unknown."""
        if self.cfg.baud:
            return self.cfg.baud
        b = termios_baud(self.slave)
        if b is not None:
            self._baud = b
        return b if b is not None else getattr(self, "_baud", None)

    def _line_time(self, n: int) -> float:
        baud = self.baud() if self.cfg.line_rate else None
        return 10.0 * n / baud if baud else 0.0

    def _faults(self, frame: bytes, direction: str) -> bytes | None:
        cfg = self.cfg
        if cfg.drop and self.rng.random() < cfg.drop:
            self.stats[f"{direction}_frames_dropped"] += 1
            return None
        if cfg.corrupt:
            hit = self.rng.random(len(frame)) < cfg.corrupt
            if hit.any():
                buf = np.frombuffer(frame, np.uint8).copy()
                buf[hit] ^= self.rng.integers(1, 256, int(hit.sum()), dtype=np.uint8)
                self.stats[f"{direction}_bytes_corrupted"] += int(hit.sum())
                frame = buf.tobytes()
        return frame

    def received(self, data: bytes, now: float) -> None:
        """Bytes read from the master: split into frames (up to each delimiter), fault, schedule."""
        self.stats["rx_bytes"] += len(data)
        self._partial += data
        while (i := self._partial.find(0)) >= 0:
            frame = bytes(self._partial[: i + 1])
            del self._partial[: i + 1]
            self._schedule_rx(frame, now)
        if len(self._partial) > 4 * p.MAX_ENCODED:  # garbage without delimiters: pass it on
            frame, self._partial = bytes(self._partial), bytearray()
            self._schedule_rx(frame, now)

    def _schedule_rx(self, frame: bytes, now: float) -> None:
        self.stats["rx_frames"] += 1
        out = self._faults(frame, "rx")
        if out is None:
            return
        self.rx.append((now, out))
        self._rx_bytes += len(out)
        if self._rx_bytes > self.cfg.rx_buffer:
            self._evict()
        self.stats["rx_backlog_peak_bytes"] = max(self.stats["rx_backlog_peak_bytes"], self._rx_bytes)

    def _evict(self) -> None:
        """A fixed buffer: the oldest bytes go, except a STOP or ESTOP (the newest of each is kept in
        its place, as a receive interrupt that latches a stop request would): a flood behind a stop
        must not erase it."""
        keep: dict[int, tuple[float, bytes]] = {}
        while self._rx_bytes > self.cfg.rx_buffer and self.rx:
            item = self.rx.popleft()
            self._rx_bytes -= len(item[1])
            kind = urgent_type(item[1])
            if kind is not None:
                keep[kind] = item  # an older one of the same kind is a duplicate: idempotent
            else:
                self.stats["rx_overflow_bytes"] += len(item[1])
        for item in sorted(keep.values(), key=lambda it: it[0], reverse=True):
            self.rx.appendleft(item)
            self._rx_bytes += len(item[1])

    def _rx_end(self) -> float:
        """Wall time the line has carried the frame at the head of the buffer (latency not added)."""
        t_in, data = self.rx[0]
        return max(t_in, self._rx_line_free) + self._line_time(len(data))

    def pop_due(self, now: float) -> list[tuple[float, bytes]]:
        """The received frames due by `now`, oldest first, each with the wall time it became due."""
        out = []
        while self.rx and (end := self._rx_end()) + self.cfg.latency <= now:
            data = self.rx.popleft()[1]
            self._rx_bytes -= len(data)
            self._rx_line_free = end
            out.append((end + self.cfg.latency, data))
        return out

    def send(self, frame: bytes, now: float, droppable: bool = False) -> None:
        """Queue one encoded frame for the host."""
        if droppable and self.cfg.line_rate and self._tx_free - now > self.cfg.max_tx_backlog:
            self.stats["tx_skipped_busy"] += 1
            return
        self.stats["tx_frames"] += 1
        self._tx_free = max(self._tx_free, now) + self._line_time(len(frame))
        out = self._faults(frame, "tx")
        if out is not None:
            self.tx.append((self._tx_free + self.cfg.latency, out))

    def flush(self, now: float) -> None:
        """Write what is due; a host that does not read loses bytes (a UART does not wait)."""
        data = self._tx_pending
        while self.tx and self.tx[0][0] <= now:
            data += self.tx.popleft()[1]
        if not data:
            return
        try:
            n = os.write(self.master, data)
        except BlockingIOError:
            n = 0
        except OSError:
            self.stats["tx_errors"] += 1
            n = len(data)
        self.stats["tx_bytes"] += n
        rest = data[n:]
        if len(rest) > 65536:
            self.stats["tx_overrun_bytes"] += len(rest)
            rest = b""
        self._tx_pending = rest

    def next_due(self) -> float:
        """Wall time of the next delivery or write (0 with bytes pending, inf when nothing is queued):
        how long the loop may sleep."""
        times = [self.tx[0][0]] if self.tx else []
        if self.rx:
            times.append(self._rx_end() + self.cfg.latency)
        if self._tx_pending:
            times.append(0.0)
        return min(times) if times else math.inf


_URGENT_TYPES = tuple(int(cls.TYPE) for cls in URGENT)


def urgent_type(frame: bytes) -> int | None:
    """The message type of a well-formed STOP or ESTOP frame (None for anything else)."""
    try:
        _, msg = p.decode_frame(frame)
    except ValueError:
        return None
    return int(msg.TYPE) if int(msg.TYPE) in _URGENT_TYPES else None
