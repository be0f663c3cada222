"""A raw host for the deploy tests: frames written by hand over a real pty, replies and telemetry kept
(imported by name: pytest puts this folder on sys.path)."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import serial
from cobs import cobs

from policies.deploy import protocol as p

from waiting import wait_for

CONFIG = p.Config.from_params()
#: A direction away from the joint limits at the pre-picking pose (J4 starts at its +90 deg limit).
AWAY = np.array([1.0, 0.2, 1.0, -1.0, 1.0, 1.0])


def raw_frame(mtype: int, seq: int, payload: bytes) -> bytes:
    """A frame with a correct CRC around any payload (to reach the receiver's value checks)."""
    body = p.HEADER.pack(p.PROTOCOL_VERSION, mtype, seq, len(payload), 0) + payload
    return cobs.encode(body + p.CRC.pack(p.crc32_mpeg2(body))) + b"\x00"


def segment_payload(q1, start_mode: int = 0, n: int = 6) -> bytes:
    """SEGMENT payload bytes for any values (no validation: NaN and friends allowed)."""
    return struct.pack("<BBH", n, start_mode, 0) + np.asarray(q1, "<f4").tobytes()


class RawHost:
    """A host without the Link's machinery: explicit frames, optional heartbeat, all replies kept."""

    def __init__(self, port: str) -> None:
        self.ser = serial.serial_for_url(port, baudrate=921600, timeout=0.01)
        self.decoder = p.Decoder()
        self.seq = 0
        self.frames: list[tuple[float, p.Frame]] = []
        self.last_sent = time.monotonic()
        self._halt = threading.Event()
        self.beating = threading.Event()
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._beater = threading.Thread(target=self._beat, daemon=True)
        self._reader.start()
        self._beater.start()

    def close(self) -> None:
        self._halt.set()
        self._reader.join(1)
        self._beater.join(1)
        self.ser.close()

    def _read(self) -> None:
        while not self._halt.is_set():
            try:
                data = self.ser.read(4096)
            except (serial.SerialException, OSError, TypeError):
                return
            now = time.monotonic()
            for f in self.decoder.feed(data):
                self.frames.append((now, f))

    def _beat(self) -> None:
        while not self._halt.wait(0.05):
            if self.beating.is_set():
                self.send(p.Heartbeat(host_time_ms=int(time.monotonic() * 1000) & 0xFFFFFFFF))

    def write(self, data: bytes) -> None:
        with self._lock:
            self.ser.write(data)
            self.last_sent = time.monotonic()

    def send(self, msg: p.Message, seq: int | None = None) -> int:
        with self._lock:
            if seq is None:
                self.seq = p.seq_next(self.seq)
                seq = self.seq
        self.write(p.encode(msg, seq))
        return seq

    def reply(self, seq: int, timeout: float = 5.0, since: float | None = None) -> p.Message | None:
        """The first answer to seq received after `since` (default: when the last frame was sent)."""
        found: list[p.Message] = []
        since = self.last_sent if since is None else since

        def got() -> bool:
            for t, f in list(self.frames):
                m = f.msg
                if t >= since and isinstance(m, (p.Ack, p.Nack, p.HandshakeAck)) and m.ack_seq == seq:
                    found.append(m)
                    return True
            return False

        wait_for(got, timeout)
        return found[0] if found else None

    def telemetry(self, since: float = 0.0) -> list[tuple[float, p.Telemetry]]:
        return [(t, f.msg) for t, f in list(self.frames) if isinstance(f.msg, p.Telemetry) and t >= since]

    def latest(self) -> p.Telemetry:
        assert wait_for(lambda: bool(self.telemetry())), "no telemetry"
        return self.telemetry()[-1][1]

    def open_session(self, heartbeat_period: float = 0.05) -> None:
        seq = self.send(p.Handshake(heartbeat_period=heartbeat_period))
        assert isinstance(self.reply(seq), p.HandshakeAck)
        self.beating.set()
        seq = self.send(CONFIG)
        assert isinstance(self.reply(seq), p.Ack)


def emulator_cli(out: Path, args: list[str], session: Callable[[RawHost], None]) -> tuple[dict, str, list[str]]:
    """Run `python -m policies.deploy.emulator ARGS --out OUT`, open one session with a RawHost and run
    `session(host)`, leave the line quiet past the watchdog (0.4 s, over 3 heartbeat periods), then
    SIGTERM; (the run report, the rest of stdout, its PORT and TARGET lines)."""
    cmd = [sys.executable, "-m", "policies.deploy.emulator", *args, "--out", str(out)]
    root = Path(__file__).resolve().parents[3]
    proc = subprocess.Popen(cmd, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        head = [proc.stdout.readline(), proc.stdout.readline()]  # PORT /dev/pts/N, TARGET path
        host = RawHost(head[0].split()[1])
        try:
            host.open_session()
            assert wait_for(lambda: len(host.telemetry()) > 3)
            session(host)
        finally:
            host.close()
        time.sleep(0.4)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    return json.loads(out.read_text()), proc.stdout.read(), head
