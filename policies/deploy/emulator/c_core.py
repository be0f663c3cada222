"""The firmware core (policies/deploy/firmware/core, C99) on this machine: built into a shared library
with the system C compiler when it is missing or its sources changed, and driven through ctypes.

    core = CCore()                      # build/firmware/libdpcore.so, compiled on first use
    core.set_hold(q)                    # where the drives stand
    core.rx(frame_bytes); core.tick()   # one 1 ms tick: the frames, the segment, watchdog, telemetry
    q, qd = core.setpoint(); out = core.tx()

The library is built from core/*.c alone (what `make -C policies/deploy/firmware host` builds), with
the warnings of the cross build as errors. The struct layouts below mirror core/dp_core.h; their sizes
are checked against the library's own sizeof on load.
"""

from __future__ import annotations

import ctypes as C
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from policies.deploy import protocol as p

ROOT = Path(__file__).resolve().parents[3]
CORE_DIR = ROOT / "policies" / "deploy" / "firmware" / "core"
BUILD_DIR = ROOT / "build" / "firmware"
LIB = BUILD_DIR / "libdpcore.so"
CFLAGS = (
    "-std=c99",
    "-O2",
    "-fPIC",
    "-ffp-contract=off",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-pedantic",
    "-Wshadow",
    "-Wdouble-promotion",
)
N = 6
MAX_JOINTS = 16

RX_KEYS = ("frames", "cobs_error", "too_short", "crc_error", "bad_version", "bad_header", "unknown_type",
           "bad_length", "bad_value", "overflow")  # fmt: skip
EVENT_KEYS = ("handshake", "stop", "estop", "clear", "heartbeat", "unexpected", "watchdog", "watchdog_at_rest",
              "segment_superseded_by_stop", "internal_error")  # fmt: skip
HOST_ROWS = ("HANDSHAKE", "CONFIG", "SEGMENT", "STOP", "ESTOP", "CLEAR", "HEARTBEAT")


class CoreBuildError(RuntimeError):
    """The C compiler is missing or refused the core."""


def _compiler() -> str:
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return name
    raise CoreBuildError("no C compiler (cc or gcc) on PATH: the firmware core cannot be built")


def _digest(cc: str) -> str:
    h = hashlib.sha256()
    h.update(" ".join((cc, *CFLAGS)).encode())
    for f in sorted(CORE_DIR.glob("*.[ch]")):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def build(force: bool = False) -> Path:
    """build/firmware/libdpcore.so from core/*.c, compiled again when the sources (or flags) changed;
    its path. Safe with several processes at once (a lock, an atomic rename)."""
    cc = _compiler()
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    stamp = LIB.with_suffix(".so.sha256")
    with open(BUILD_DIR / ".libdpcore.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        digest = _digest(cc)
        if not force and LIB.exists() and stamp.exists() and stamp.read_text().strip() == digest:
            return LIB
        sources = [str(f) for f in sorted(CORE_DIR.glob("*.c"))]
        fd, tmp = tempfile.mkstemp(dir=BUILD_DIR, suffix=".so")
        os.close(fd)
        try:
            r = subprocess.run([cc, *CFLAGS, "-shared", "-o", tmp, *sources, "-lm"], capture_output=True, text=True)
            if r.returncode != 0:
                raise CoreBuildError(f"{cc} failed on {CORE_DIR}:\n{r.stderr.strip()}")
            os.replace(tmp, LIB)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        stamp.write_text(digest + "\n")
    return LIB


# --- struct layouts (core/dp_core.h) ----------------------------------------------------------------
F6 = C.c_float * N


class Options(C.Structure):
    """dp_options_t."""

    _fields_ = [
        ("firmware", C.c_uint32),
        ("rx_buffer", C.c_uint32),
        ("queue_size", C.c_uint32),
        ("estop_decel", C.c_float),
        ("watchdog_misses", C.c_float),
        ("tracking_limit", F6),
        ("limit_margin", F6),
        ("over_torque_time", C.c_float),
    ]


class Stats(C.Structure):
    """dp_stats_t."""

    _fields_ = [
        ("rx", C.c_uint32 * len(RX_KEYS)),
        ("rx_overflow_bytes", C.c_uint32),
        ("rx_bytes", C.c_uint32),
        ("events", C.c_uint32 * len(EVENT_KEYS)),
        ("nacks", (C.c_uint32 * 12) * len(HOST_ROWS)),
        ("faults_seen", C.c_uint32 * 9),
        ("telemetry_sent", C.c_uint32),
        ("tx_frames", C.c_uint32),
        ("tx_dropped", C.c_uint32),
        ("applied", C.c_uint32),
        ("applied_dropped", C.c_uint32),
    ]


SEG_FLOATS = ("q0", "v0", "q1", "t_acc", "t_dec", "a_acc", "v_cruise", "a_dec", "qa", "qd", "fa", "fd")
SEG_FF = ("x_q0", "x_v0", "x_q1", "x_ta", "x_td", "x_aa", "x_vc", "x_ad")
FF6 = (C.c_float * 2) * N  # float-float pairs (hi, lo)


class SegmentStruct(C.Structure):
    """dp_segment_t."""

    _fields_ = (
        [(name, FF6) for name in SEG_FF]
        + [(name, F6) for name in SEG_FLOATS]
        + [
            ("ka", C.c_int32 * N),
            ("kd", C.c_int32 * N),
            ("target", F6),
            ("n_ticks", C.c_uint32),
            ("seq", C.c_uint16),
            ("mode", C.c_uint8),
            ("is_stop", C.c_uint8),
        ]
    )


class Applied(C.Structure):
    """dp_applied_t."""

    _fields_ = [
        ("tick", C.c_uint32),
        ("seq", C.c_uint16),
        ("mode", C.c_uint8),
        ("_pad", C.c_uint8),
        ("seg", SegmentStruct),
    ]


_LIB: C.CDLL | None = None


def load() -> C.CDLL:
    """The library (built if needed), its functions typed; loaded once per process."""
    global _LIB
    if _LIB is not None:
        return _LIB
    lib = C.CDLL(str(build()))
    vp, fp, u8p = C.c_void_p, C.POINTER(C.c_float), C.POINTER(C.c_uint8)
    sigs: dict[str, tuple[Any, list[Any]]] = {
        "dp_core_init": (None, [vp, vp]),
        "dp_core_rx": (None, [vp, u8p, C.c_size_t]),
        "dp_core_tick": (None, [vp]),
        "dp_core_tx": (C.c_size_t, [vp, u8p, C.c_size_t]),
        "dp_core_feedback": (None, [vp, fp, fp, fp]),
        "dp_core_setpoint": (None, [vp, fp, fp]),
        "dp_core_default_options": (None, [C.POINTER(Options)]),
        "dp_core_set_options": (C.c_int, [vp, C.POINTER(Options)]),
        "dp_core_set_hold": (C.c_int, [vp, fp]),
        "dp_core_set_hold_ff": (C.c_int, [vp, fp, fp]),
        "dp_core_drive_faults": (None, [vp, C.c_uint16]),
        "dp_core_state": (C.c_uint8, [vp]),
        "dp_core_faults": (C.c_uint16, [vp]),
        "dp_core_ticks": (C.c_uint32, [vp]),
        "dp_core_next_due": (C.c_uint32, [vp]),
        "dp_core_config": (C.c_int, [vp, fp, fp, fp, fp]),
        "dp_core_sizeof": (C.c_size_t, [C.c_int]),
        "dp_core_stats": (C.POINTER(Stats), [vp]),
        "dp_core_applied_pop": (C.c_int, [vp, C.POINTER(Applied)]),
        "dp_crc32_mpeg2": (C.c_uint32, [u8p, C.c_size_t]),
        "dp_cobs_encode": (C.c_size_t, [u8p, C.c_size_t, u8p]),
        "dp_cobs_decode": (C.c_long, [u8p, C.c_size_t, u8p]),
    }
    for name, (res, args) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    for what, struct in ((1, Options), (2, Stats), (3, Applied)):
        if lib.dp_core_sizeof(what) != C.sizeof(struct):
            raise CoreBuildError(f"{struct.__name__}: {C.sizeof(struct)} bytes here, {lib.dp_core_sizeof(what)} in C")
    _LIB = lib
    return lib


def _bytes_in(data: bytes) -> Any:
    return (C.c_uint8 * max(len(data), 1)).from_buffer_copy(data or b"\0")


def crc32_mpeg2(data: bytes) -> int:
    """The core's software CRC-32/MPEG-2."""
    return int(load().dp_crc32_mpeg2(_bytes_in(data), len(data)))


def cobs_encode(data: bytes) -> bytes:
    """The core's COBS encoding (no delimiter)."""
    out = (C.c_uint8 * (len(data) + len(data) // 254 + 2))()
    n = load().dp_cobs_encode(_bytes_in(data), len(data), out)
    return bytes(out[:n])


def cobs_decode(data: bytes) -> bytes | None:
    """The core's COBS decoding; None where python-cobs raises DecodeError."""
    out = (C.c_uint8 * max(len(data), 1))()
    n = load().dp_cobs_decode(_bytes_in(data), len(data), out)
    return None if n < 0 else bytes(out[:n])


def segment_dict(s: SegmentStruct) -> dict[str, Any]:
    """A stored float32 segment's fields as float64 arrays, and its duration [s]."""
    out: dict[str, Any] = {name: np.array(getattr(s, name)[:], float) for name in (*SEG_FLOATS, "target")}
    for name in SEG_FF:  # the float-float plan, as float64
        pairs = np.array([list(x) for x in getattr(s, name)], np.float32).astype(float)
        out[name] = pairs[:, 0] + pairs[:, 1]
    out.update(n_ticks=int(s.n_ticks), duration=int(s.n_ticks) * 1e-3, seq=int(s.seq), mode=int(s.mode))
    out["is_stop"] = bool(s.is_stop)
    return out


class CCore:
    """One firmware core (dp_core_t in a ctypes buffer) and its API."""

    def __init__(self, options: dict[str, Any] | None = None, crc: Any = None) -> None:
        self.lib = lib = load()
        self._buf = (C.c_uint8 * lib.dp_core_sizeof(0))()
        self.ptr = C.cast(self._buf, C.c_void_p)
        self._crc = crc  # a ctypes CFUNCTYPE kept alive while the core uses it
        lib.dp_core_init(self.ptr, C.cast(crc, C.c_void_p) if crc is not None else None)
        self._q = np.zeros(N, np.float32)
        self._qd = np.zeros(N, np.float32)
        self._tau = np.zeros(N, np.float32)
        self._fp = [a.ctypes.data_as(C.POINTER(C.c_float)) for a in (self._q, self._qd, self._tau)]
        self._out = (C.c_uint8 * 65536)()
        self._applied = Applied()
        if options:
            self.set_options(**options)

    # --- the API of core/dp_core.h ------------------------------------------------------------------
    def rx(self, data: bytes) -> None:
        """Bytes from the UART."""
        if data:
            self.lib.dp_core_rx(self.ptr, _bytes_in(data), len(data))

    def tick(self, n: int = 1) -> None:
        """n ticks of 1 ms."""
        for _ in range(n):
            self.lib.dp_core_tick(self.ptr)

    def tx(self) -> bytes:
        """Everything the core has to send now."""
        out = b""
        while n := self.lib.dp_core_tx(self.ptr, self._out, len(self._out)):
            out += bytes(self._out[:n])
        return out

    def feedback(self, q: Any, qd: Any, tau: Any) -> None:
        """The drives' measured state (float32 on the way in, as the motor bus delivers it)."""
        self._q[:], self._qd[:], self._tau[:] = q, qd, tau
        self.lib.dp_core_feedback(self.ptr, *self._fp)

    def setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd) the servos follow now, as float64 arrays of the float32 values."""
        q, qd = np.zeros(N, np.float32), np.zeros(N, np.float32)
        self.lib.dp_core_setpoint(
            self.ptr, q.ctypes.data_as(C.POINTER(C.c_float)), qd.ctypes.data_as(C.POINTER(C.c_float))
        )
        return q.astype(float), qd.astype(float)

    def set_hold(self, q: Any) -> None:
        """The resting setpoint (where the drives stand), float64 positions held to about 1e-14 (as a
        float-float hi + lo); only at rest."""
        q = np.asarray(q, float)
        hi = np.ascontiguousarray(q, np.float32)
        lo = np.ascontiguousarray(q - hi.astype(float), np.float32)
        fp = C.POINTER(C.c_float)
        if self.lib.dp_core_set_hold_ff(self.ptr, hi.ctypes.data_as(fp), lo.ctypes.data_as(fp)) != 0:
            raise RuntimeError("dp_core_set_hold: a segment runs")

    def set_options(self, **kw: Any) -> None:
        """Change options (dp_options_t's fields); ValueError if the core refuses them."""
        o = Options()
        self.lib.dp_core_default_options(C.byref(o))
        cur = self.options()
        for name, _ in Options._fields_:
            v = kw.get(name, cur[name])
            if isinstance(getattr(o, name), C.Array):
                getattr(o, name)[:] = [float(x) for x in v]
            else:
                setattr(o, name, v)
        unknown = set(kw) - {n for n, _ in Options._fields_}
        if unknown or self.lib.dp_core_set_options(self.ptr, C.byref(o)) != 0:
            raise ValueError(f"firmware core options refused: {kw}")

    def options(self) -> dict[str, Any]:
        """The options in force (read from the core's struct: its first fields are crc then opt)."""
        o = Options.from_buffer(self._buf, C.sizeof(C.c_void_p))
        return {name: (list(getattr(o, name)) if isinstance(getattr(o, name), C.Array) else getattr(o, name))
                for name, _ in Options._fields_}  # fmt: skip

    def config(self) -> p.Config | None:
        """The CONFIG in force, None before one in this session."""
        arrs = [np.zeros(N, np.float32) for _ in range(4)]
        if not self.lib.dp_core_config(self.ptr, *(a.ctypes.data_as(C.POINTER(C.c_float)) for a in arrs)):
            return None
        return p.Config(*arrs)

    def drive_faults(self, active: int) -> None:
        """The faults the drives report now (MOTOR, UNDERVOLTAGE bits)."""
        self.lib.dp_core_drive_faults(self.ptr, active)

    @property
    def state(self) -> p.McuState:
        """TELEMETRY's state now."""
        return p.McuState(self.lib.dp_core_state(self.ptr))

    @property
    def faults(self) -> p.Fault:
        """The fault word TELEMETRY carries now (NOT_CONFIGURED included)."""
        return p.Fault(self.lib.dp_core_faults(self.ptr))

    @property
    def next_due(self) -> int:
        """The next tick on which the core sends or stops by itself (telemetry, watchdog)."""
        return int(self.lib.dp_core_next_due(self.ptr))

    @property
    def ticks(self) -> int:
        """Ticks since init."""
        return int(self.lib.dp_core_ticks(self.ptr))

    def stats(self) -> dict[str, Any]:
        """The core's counters: rx (Decoder.stats' keys), events, nacks {TYPE_REASON: n}, faults_seen, ..."""
        s = self.lib.dp_core_stats(self.ptr).contents
        nacks = {}
        for i, row in enumerate(HOST_ROWS):
            for r in range(12):
                if s.nacks[i][r]:
                    nacks[f"{row}_{p.NackReason(r).name}"] = int(s.nacks[i][r])
        return {
            "rx": dict(zip(RX_KEYS, (int(x) for x in s.rx))),
            "rx_overflow_bytes": int(s.rx_overflow_bytes),
            "rx_bytes": int(s.rx_bytes),
            "events": {k: int(v) for k, v in zip(EVENT_KEYS, s.events) if v},
            "nacks": nacks,
            "faults_seen": {f.name: int(s.faults_seen[i]) for i, f in enumerate(p.Fault) if s.faults_seen[i]},
            "telemetry_sent": int(s.telemetry_sent),
            "tx_frames": int(s.tx_frames),
            "tx_dropped": int(s.tx_dropped),
            "applied": int(s.applied),
            "applied_dropped": int(s.applied_dropped),
        }

    def applied(self) -> list[dict[str, Any]]:
        """The segments started since the last call (oldest first): tick, seq, mode and the segment."""
        out = []
        while self.lib.dp_core_applied_pop(self.ptr, C.byref(self._applied)):
            a = self._applied
            out.append({"tick": int(a.tick), "seq": int(a.seq), "mode": int(a.mode), "segment": segment_dict(a.seg)})
        return out
