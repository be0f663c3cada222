"""Seeded frame streams for the firmware core's differential test, and the harness that feeds one to
the Python MCU (the emulator, physics at 1 ms: its loop on every controller tick) and to the C core
(fed the emulator's measured arm), tick by tick (imported by name: pytest puts this folder on sys.path).

Every tick the same bytes reach both; the harness records what each sends and its setpoint."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
from cobs import cobs

from envs.robot import params as P
from policies.deploy import protocol as p
from policies.deploy.emulator import Emulator, EmulatorConfig
from policies.deploy.emulator.c_core import CCore

SPAN = P.JOINT_UPPER - P.JOINT_LOWER


def raw_frame(mtype: int, seq: int, payload: bytes, version: int = 2, reserved: int = 0, length: int | None = None):
    """A frame with a correct CRC around any header and payload."""
    n = len(payload) if length is None else length
    body = p.HEADER.pack(version, mtype, seq, n, reserved) + payload
    return cobs.encode(body + p.CRC.pack(p.crc32_mpeg2(body))) + b"\x00"


@dataclass
class Harness:
    """The Python MCU and the C core side by side on one clock (tick k = k ms)."""

    scene_seed: int = 1
    emulator: Emulator = field(init=False)
    core: CCore = field(init=False)
    k: int = 0
    py_out: list[bytes] = field(default_factory=list)

    def __post_init__(self) -> None:
        em = self.emulator = Emulator(
            EmulatorConfig(scene_seed=self.scene_seed, mix="clear", line_rate=False, physics_dt=0.001)
        )
        em.begin(0.0)
        send = em._wire.send

        def record(frame: bytes, now: float, droppable: bool = False) -> None:
            self.py_out.append(frame)
            send(frame, now, droppable)

        em._wire.send = record  # type: ignore[method-assign]
        self.core = CCore()
        self.core.set_hold(em.ctrl.hold)

    def close(self) -> None:
        self.emulator.stop()

    def step(self, data: bytes) -> tuple[bytes, bytes]:
        """One tick: `data` arrives; (Python's output, the core's output) of this tick."""
        self.k += 1
        now = self.k * 1e-3
        em = self.emulator
        if data:
            em._wire.received(data, now)
        self.py_out.clear()
        em.poll(now)
        py = b"".join(self.py_out)
        self.core.feedback(em.ctrl.q, em.ctrl.qd, em.ctrl.torque)
        self.core.rx(data)
        self.core.tick()
        return py, self.core.tx()

    def setpoints(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q_py, qd_py, q_c, qd_c) now."""
        with self.emulator._lock:
            q, qd = self.emulator.ctrl.setpoint()
        qc, qdc = self.core.setpoint()
        return q, qd, qc, qdc


KINDS = ["segment", "queued", "handshake", "config", "stop", "estop", "clear", "bad", "corrupt", "truncated",
         "garbage", "flood", "stale", "replay", "silence", "burst", "chain", "jolt"]  # fmt: skip
WEIGHTS = np.array([25, 10, 3, 4, 3, 1.5, 3, 5, 4, 3, 3, 1.5, 3, 2, 1, 3, 3, 0.5], float)
WEIGHTS /= WEIGHTS.sum()


class Stream:
    """A seeded random host: frames of every kind, valid and not, decided tick by tick from what the
    arm does (the Python MCU's setpoint: zero-length moves, targets at the limits)."""

    def __init__(self, seed: int, harness: Harness) -> None:
        self.rng = np.random.default_rng(seed)
        self.h = harness
        self.seq = 0
        self.history: list[bytes] = []
        self.silent_until = 0
        self.next_beat = 0
        self.cfg = p.Config.from_params()
        self.log: list[tuple[int, str]] = []
        self.last_target: np.ndarray | None = None

    def next_seq(self) -> int:
        self.seq = p.seq_next(self.seq)
        return self.seq

    def enc(self, msg: p.Message, seq: int | None = None) -> bytes:
        f = p.encode(msg, self.next_seq() if seq is None else seq)
        self.history.append(f)
        return f

    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.clip(np.asarray(self.cfg.q_min, float), P.JOINT_LOWER, P.JOINT_UPPER)
        return lo, np.clip(np.asarray(self.cfg.q_max, float), lo, P.JOINT_UPPER)

    def target(self) -> np.ndarray:
        r = self.rng
        lo, hi = self.limits()
        q, _, _, _ = self.h.setpoints()
        kind = r.choice(["uniform", "near", "near", "edge", "past", "hair", "zero"])
        if kind == "uniform":
            self.last_target = np.asarray(lo + r.random(6) * (hi - lo), np.float32).astype(float)
            return self.last_target
        q1 = np.clip(q + r.normal(0, 0.05, 6) * SPAN, lo, hi)
        j = int(r.integers(0, 6))
        if kind == "edge":
            q1[j] = hi[j] if r.random() < 0.5 else lo[j]
        elif kind == "past":
            q1[j] = hi[j] + r.uniform(1e-5, 0.2) if r.random() < 0.5 else lo[j] - r.uniform(1e-5, 0.2)
        elif kind == "hair":  # within float32 round-off of a limit: held at it
            q1[j] = hi[j] + 2e-7 if r.random() < 0.5 else lo[j] - 2e-7
        elif kind == "zero" and self.last_target is not None:
            q1 = self.last_target.copy()  # the same target again (exactly: a move of zero, or along the line)
        self.last_target = np.asarray(q1, np.float32).astype(float)
        return q1

    def config(self) -> p.Message:
        r = self.rng
        q, _, _, _ = self.h.setpoints()
        v = P.V_MAX * r.uniform(0.3, 1.0, 6)
        a = P.A_MAX * r.uniform(0.3, 1.0, 6)
        lo = P.JOINT_LOWER + r.uniform(0, 0.5, 6) * (q - P.JOINT_LOWER)
        hi = P.JOINT_UPPER - r.uniform(0, 0.5, 6) * (P.JOINT_UPPER - q)
        kind = r.choice(["arm", "random", "random", "fast", "trap"])
        if kind == "arm":
            return p.Config.from_params()
        if kind == "fast":
            v = P.V_MAX * 1.5
        if kind == "trap":
            lo = np.minimum(q + 0.05, P.JOINT_UPPER)
            hi = np.maximum(hi, lo)
        return p.Config(v, a, lo, hi)

    def frames(self) -> bytes:
        """This tick's bytes."""
        r, h = self.rng, self.h
        k = h.k + 1
        out = b""
        if k >= self.next_beat and k >= self.silent_until:
            out += self.enc(p.Heartbeat(host_time_ms=k))
            self.next_beat = k + 50
        em = h.emulator
        if k == 2:
            kind = "handshake"
        elif k == 6:
            kind = "config"
        elif r.random() < 0.01 and em.faults & p.LATCHED_FAULTS:
            kind = "clear"  # the host reads the fault in telemetry and clears it
        elif r.random() < 0.01 and em.session and em.config is None:
            kind = "config"
        elif r.random() < 0.03:
            kind = str(r.choice(KINDS, p=WEIGHTS))
        else:
            return out
        self.log.append((k, str(kind)))
        if kind == "handshake":
            hb = float(r.choice([0.05, 0.05, 0.03, 0.1]))
            tel = float(r.choice([0.02, 0.02, 0.01, 0.035, 0.003]))
            out += self.enc(p.Handshake(heartbeat_period=hb, telemetry_period=tel))
        elif kind == "config":
            msg = self.config()
            try:
                out += self.enc(msg)
                if isinstance(msg, p.Config):
                    self.cfg = msg  # the host's guess: what limits the MCU may hold
            except ValueError:
                pass
        elif kind in ("segment", "queued"):
            mode = p.StartMode.QUEUED if kind == "queued" else p.StartMode.IMMEDIATE
            out += self.enc(p.SegmentCmd.to(self.target(), mode))
        elif kind == "stop":
            out += self.enc(p.Stop())
        elif kind == "estop":
            out += self.enc(p.EStop())
        elif kind == "clear":
            out += self.enc(p.Clear())
        elif kind == "stale":
            s = r.choice([0, self.seq, (self.seq - 3) & 0xFFFF])
            out += self.enc(p.SegmentCmd.to(self.target()), int(s))
        elif kind == "replay" and self.history:
            out += self.history[int(r.integers(0, len(self.history)))]
        elif kind == "bad":
            out += self.bad_frame()
        elif kind == "corrupt":
            buf = bytearray(self.enc(p.SegmentCmd.to(self.target())))
            for _ in range(int(r.integers(1, 4))):
                buf[int(r.integers(0, len(buf) - 1))] ^= int(r.integers(1, 256))
            out += bytes(buf)
        elif kind == "truncated":
            full = self.enc(p.SegmentCmd.to(self.target()))
            out += full[: int(r.integers(1, len(full) - 1))] + (b"\x00" if r.random() < 0.5 else b"")
        elif kind == "garbage":
            n = int(r.choice([3, 40, 300, 1500, 5000]))
            g = bytes(r.integers(0, 256, n, dtype=np.uint8))
            if r.random() < 0.5:
                g = g.replace(b"\x00", b"\x01")  # no delimiter at all
            out += g + (b"\x00\x00" if r.random() < 0.3 else b"")
        elif kind == "flood":
            burst = [self.enc(p.SegmentCmd.to(self.target())) for _ in range(int(r.integers(50, 200)))]
            stop = self.enc(p.Stop() if r.random() < 0.7 else p.EStop())
            at = int(r.integers(0, len(burst) + 1))
            out += b"".join(burst[:at]) + stop + b"".join(burst[at:])
        elif kind == "burst":  # several frames in one pass: a SEGMENT before a STOP is dropped
            parts = [self.enc(p.SegmentCmd.to(self.target())), self.enc(p.Heartbeat(host_time_ms=1))]
            if r.random() < 0.5:
                parts.append(self.enc(p.Stop()))
            parts.append(self.enc(p.SegmentCmd.to(self.target(), p.StartMode.QUEUED)))
            out += b"".join(parts)
        elif kind == "chain":  # QUEUED ones back to back: the queue fills (QUEUE_FULL)
            n = int(r.integers(2, 8))
            out += b"".join(self.enc(p.SegmentCmd.to(self.target(), p.StartMode.QUEUED)) for _ in range(n))
        elif kind == "jolt":  # the arm knocked off its setpoint: the drives' tracking fault
            j = int(r.integers(0, 6))
            em.data.qpos[em.ctrl.qadr[j]] += (0.4 if j != 1 else 0.06) * (1 if r.random() < 0.5 else -1)
        elif kind == "silence":
            self.silent_until = k + int(r.choice([120, 200, 400]))
        return out

    def bad_frame(self) -> bytes:
        r = self.rng
        seq = self.next_seq()
        q1 = np.asarray(self.target(), "<f4")
        seg = struct.pack("<BBH", 6, 0, 0) + q1.tobytes()
        kind = r.choice(["nan", "inf", "mode", "resv", "n5", "n0", "n17", "len", "ver", "hdr", "type", "mcu",
                         "hs_hb", "hs_ver", "hs_n", "cfg16", "cfg_neg", "tel", "nack", "stop_len"])  # fmt: skip
        if kind in ("nan", "inf"):
            bad = q1.copy()
            bad[int(r.integers(0, 6))] = np.nan if kind == "nan" else -np.inf
            return raw_frame(0x10, seq, struct.pack("<BBH", 6, 0, 0) + bad.tobytes())
        if kind == "mode":
            return raw_frame(0x10, seq, struct.pack("<BBH", 6, 2, 0) + q1.tobytes())
        if kind == "resv":
            return raw_frame(0x10, seq, struct.pack("<BBH", 6, 0, 1) + q1.tobytes())
        if kind == "n5":
            return raw_frame(0x10, seq, struct.pack("<BBH", 5, 0, 0) + q1[:5].tobytes())
        if kind == "n0":
            return raw_frame(0x10, seq, struct.pack("<BBH", 0, 0, 0) + q1.tobytes())
        if kind == "n17":
            return raw_frame(0x10, seq, struct.pack("<BBH", 17, 0, 0) + np.zeros(17, "<f4").tobytes())
        if kind == "len":
            return raw_frame(0x10, seq, seg, length=len(seg) + 4)
        if kind == "ver":
            return raw_frame(0x10, seq, seg, version=1)
        if kind == "hdr":
            return raw_frame(0x10, seq, seg, reserved=5)
        if kind == "type":
            return raw_frame(0x44, seq, seg)
        if kind == "mcu":
            return p.encode(p.Ack(seq, p.MsgType.CONFIG), seq)
        if kind == "hs_hb":
            return raw_frame(0x01, seq, struct.pack("<BBHfff", 2, 6, 0, 1e-3, 2.0, 0.02))
        if kind == "hs_ver":
            return raw_frame(0x01, seq, struct.pack("<BBHfff", 3, 6, 0, 1e-3, 0.05, 0.02))
        if kind == "hs_n":
            return p.encode(p.Handshake(n_joints=int(r.choice([5, 16]))), seq)
        if kind == "cfg16":
            n = 16
            pl = (
                struct.pack("<BBH", n, 0, 0)
                + np.concatenate([np.ones(2 * n), -np.ones(n), np.ones(n)]).astype("<f4").tobytes()
            )
            return raw_frame(0x03, seq, pl)
        if kind == "cfg_neg":
            v = np.asarray(self.cfg.v_max, "<f4").copy()
            v[2] = -1
            arrays = np.concatenate([v, self.cfg.a_max, self.cfg.q_min, self.cfg.q_max]).astype("<f4")
            return raw_frame(0x03, seq, struct.pack("<BBH", 6, 0, 0) + arrays.tobytes())
        if kind == "tel":
            z = np.zeros(6)
            return p.encode(p.Telemetry(1, 2, 0, 0, p.McuState.IDLE, z, z, z), seq)
        if kind == "nack":
            return raw_frame(0x31, seq, struct.pack("<HBB", 1, 0x10, 10))
        return raw_frame(0x11, seq, b"\x00\x00\x00\x00")
