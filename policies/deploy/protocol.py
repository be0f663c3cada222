"""Wire format between the host and the STM32F407 lower controller (specified in docs/protocol.md).

COBS-delimited frames, an 8-byte header, little-endian float32 SI payloads and a CRC-32/MPEG-2 that
the STM32F4's hardware CRC unit checks; the streaming Decoder counts wire garbage and never raises.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Any, ClassVar, NamedTuple

import numpy as np
from cobs import cobs
from numpy.typing import ArrayLike

PROTOCOL_VERSION = 2
HEADER = struct.Struct("<BBHHH")  # version, type, seq, payload length, reserved (0)
CRC = struct.Struct("<I")
DELIMITER = b"\x00"
MAX_JOINTS = 16
MAX_PAYLOAD = 1024
MAX_BODY = HEADER.size + MAX_PAYLOAD + CRC.size
#: Longest COBS-encoded frame, without its delimiter: one overhead byte per started 254 bytes.
MAX_ENCODED = MAX_BODY + MAX_BODY // 254 + 1
SEQ_MASK = 0xFFFF

# --- Timing rules (docs/protocol.md, "Timing") -------------------------------------------------
HEARTBEAT_PERIOD = 0.05  # s, host -> MCU
WATCHDOG_MISSES = 3  # MCU stops after this many heartbeat periods without a valid frame
TELEMETRY_PERIOD = 0.02  # s, MCU -> host
STALE_AFTER = 0.25  # s, host stops the arm when the newest telemetry is older than this
ACK_TIMEOUT = 0.2  # s, per try, for messages that are acknowledged
ACK_RETRIES = 5  # tries before the host gives up
#: Longest HEARTBEAT and TELEMETRY periods a HANDSHAKE may ask for (s): the watchdog is 3 heartbeat
#: periods, and a drive that may run blind for longer than about 3 s is not failing safe.
MAX_HEARTBEAT_PERIOD = 1.0
MAX_TELEMETRY_PERIOD = 1.0
DEFAULT_TICK = 1e-3  # s, matches envs.robot.params.CONTROL_TICK
DEFAULT_BAUDRATE = 921_600

#: Byte bit-reversal table: CRC-32/MPEG-2 is zlib's (reflected) CRC-32 on bit-reversed input with
#: the result bit-reversed and without its final xor, so zlib's C code computes it, with no shared state.
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _bitrev32(x: int) -> int:
    return int(f"{x:032b}"[::-1], 2)


def crc32_mpeg2(data: bytes) -> int:
    """CRC-32/MPEG-2 of a byte string (poly 0x04C11DB7, init 0xFFFFFFFF, no reflection, no xor):
    what the STM32F4's CRC unit computes. Thread-safe (zlib keeps no state between calls)."""
    return _bitrev32(zlib.crc32(bytes(data).translate(_REV8)) ^ 0xFFFFFFFF)


class MsgType(IntEnum):
    """The message type byte of the frame header (docs/protocol.md)."""

    HANDSHAKE = 0x01
    HANDSHAKE_ACK = 0x02
    CONFIG = 0x03
    SEGMENT = 0x10
    STOP = 0x11
    ESTOP = 0x12
    CLEAR = 0x13
    HEARTBEAT = 0x20
    TELEMETRY = 0x21
    ACK = 0x30
    NACK = 0x31


class StartMode(IntEnum):
    """When a SEGMENT starts: at once, replacing the motion, or after the queue."""

    IMMEDIATE = 0  # replace the running motion (and drop the queue) now
    QUEUED = 1  # start when the running motion and the queue ahead of it have finished


class McuState(IntEnum):
    """The controller's state in TELEMETRY."""

    IDLE = 0  # no handshake yet, or holding position
    MOVING = 1
    STOPPING = 2  # braking after STOP, HANDSHAKE, the watchdog or a fault (an ESTOP shows ESTOPPED)
    ESTOPPED = 3  # latched until CLEAR
    FAULT = 4  # latched fault other than e-stop, until CLEAR


class Fault(IntFlag):
    """The bits of TELEMETRY's fault word."""

    ESTOP = 1 << 0
    WATCHDOG = 1 << 1
    POSITION_LIMIT = 1 << 2
    OVER_TORQUE = 1 << 3
    MOTOR = 1 << 4
    UNDERVOLTAGE = 1 << 5
    TRACKING = 1 << 6
    NOT_CONFIGURED = 1 << 7
    INTERNAL = 1 << 8  # the firmware's own error (an exception in its loop): stopped, latched


#: Faults of the drives: the host cannot clear them, a person must look first.
DRIVE_FAULTS = Fault.POSITION_LIMIT | Fault.OVER_TORQUE | Fault.TRACKING | Fault.MOTOR | Fault.UNDERVOLTAGE
#: Faults that stay set until CLEAR (WATCHDOG also until HANDSHAKE); each refuses SEGMENT.
LATCHED_FAULTS = Fault.ESTOP | Fault.WATCHDOG | Fault.INTERNAL | DRIVE_FAULTS


def fault_names(f: int) -> list[str]:
    """Names of the bits set in a fault word, lowest first (unknown bits are left out)."""
    return [x.name for x in Fault if x & f]


class NackReason(IntEnum):
    """Why the controller refused a frame: the NACK's reason code."""

    BAD_VERSION = 1
    BAD_JOINT_COUNT = 2
    NOT_READY = 3  # SEGMENT/CONFIG before HANDSHAKE, or SEGMENT before CONFIG
    LIMIT = 4  # the segment leaves the configured position/velocity/acceleration limits
    QUEUE_FULL = 5
    STALE_SEQ = 6  # SEGMENT not newer than the newest accepted one: ignored
    ESTOP_LATCHED = 7
    FAULT_ACTIVE = 8
    BAD_VALUE = 9  # a frame past the CRC whose values are not acceptable (NaN, a period over 1 s, seq 0)
    NOT_AT_REST = 11  # CONFIG while the arm moves (limits change only at rest)


_INT_RANGES = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF}


def _f32(x: Any) -> float:
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.float32(x))


def _f32_tuple(name: str, x: Any) -> tuple[float, ...]:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D sequence of joint values, got shape {a.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        return tuple(float(v) for v in a.astype(np.float32))


@dataclass(frozen=True)
class Message:
    """Base of all messages. Floats are held as the float32 values that the wire carries."""

    TYPE: ClassVar[MsgType]
    #: Scalar fields in wire order as (name, struct code); "n" is the joint count, "_" reserved 0.
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = ()
    #: Per-joint float32 arrays, in wire order, after the scalars.
    ARRAYS: ClassVar[tuple[str, ...]] = ()
    ENUMS: ClassVar[dict[str, type[IntEnum]]] = {}

    def __post_init__(self) -> None:
        for name, code in self.LAYOUT:
            if name in ("n", "_"):
                continue
            value = getattr(self, name)
            if code == "f":
                value = _f32(value)
            elif name in self.ENUMS:
                value = _as_enum(self.ENUMS[name], value)
            else:
                value = int(value)
            object.__setattr__(self, name, value)
        for name in self.ARRAYS:
            object.__setattr__(self, name, _f32_tuple(name, getattr(self, name)))

    @property
    def joint_count(self) -> int:
        """Length of the per-joint arrays (0 for messages without any)."""
        return len(getattr(self, self.ARRAYS[0])) if self.ARRAYS else 0

    # --- validation, shared by encode and the Decoder --------------------------------------
    def validate(self) -> None:
        """Raise ValueError naming the first field whose value cannot go on the wire."""
        cls = type(self).__name__
        for name, code in self.LAYOUT:
            if name in ("n", "_"):
                continue
            value = getattr(self, name)
            if code == "f" and not math.isfinite(value):
                raise ValueError(f"{cls}.{name} = {value!r}: not a finite float32")
            if code in _INT_RANGES and not 0 <= value <= _INT_RANGES[code]:
                raise ValueError(f"{cls}.{name} = {value!r}: outside 0..{_INT_RANGES[code]}")
            if name in self.ENUMS and not isinstance(value, self.ENUMS[name]):
                raise ValueError(f"{cls}.{name} = {value!r}: not a {self.ENUMS[name].__name__}")
        self._validate_arrays(cls)
        self._check()

    def _validate_arrays(self, cls: str) -> None:
        if not self.ARRAYS:
            return
        n = self.joint_count
        if not 1 <= n <= MAX_JOINTS:
            raise ValueError(f"{cls}.{self.ARRAYS[0]}: joint count {n} outside 1..{MAX_JOINTS}")
        for name in self.ARRAYS:
            values = getattr(self, name)
            if len(values) != n:
                raise ValueError(f"{cls}.{name}: wrong joint count {len(values)}, {self.ARRAYS[0]} has {n}")
            for i, v in enumerate(values):
                if not math.isfinite(v):
                    raise ValueError(f"{cls}.{name}[{i}] = {v!r}: not a finite float32")

    def _check(self) -> None:
        """Rules of one message type beyond finiteness and ranges."""

    # --- payload --------------------------------------------------------------------------
    @classmethod
    def _scalar_struct(cls) -> struct.Struct:
        return struct.Struct("<" + "".join(code for _, code in cls.LAYOUT))

    def pack(self) -> bytes:
        """Payload bytes, after validate()."""
        self.validate()
        n = self.joint_count
        scalars = [n if k == "n" else 0 if k == "_" else getattr(self, k) for k, _ in self.LAYOUT]
        out = self._scalar_struct().pack(*scalars)
        for name in self.ARRAYS:
            out += np.asarray(getattr(self, name), dtype="<f4").tobytes()
        return out

    @classmethod
    def unpack(cls, payload: bytes) -> Message:
        """Inverse of pack(). Raises _WireError (a ValueError) with the stat key that failed."""
        head = cls._scalar_struct()
        if len(payload) < head.size:
            raise _WireError("bad_length")
        names = [k for k, _ in cls.LAYOUT]
        scalars = head.unpack_from(payload)
        if any(v != 0 for k, v in zip(names, scalars) if k == "_"):
            raise _WireError("bad_value")
        values: dict[str, Any] = {k: v for k, v in zip(names, scalars) if k != "_"}
        n = values.pop("n", 0)
        if cls.ARRAYS and not 1 <= n <= MAX_JOINTS:
            raise _WireError("bad_value")
        if len(payload) != head.size + 4 * n * len(cls.ARRAYS):
            raise _WireError("bad_length")
        flat = np.frombuffer(payload, dtype="<f4", offset=head.size)
        for i, name in enumerate(cls.ARRAYS):
            values[name] = flat[i * n : (i + 1) * n]
        try:
            msg = cls(**values)
            msg.validate()
        except ValueError:
            raise _WireError("bad_value") from None
        return msg


def _as_enum(enum: type[IntEnum], value: Any) -> Any:
    try:
        return enum(value)
    except ValueError:
        return int(value)  # kept so that validate() can name it


class _WireError(ValueError):
    """A frame that failed one check; args[0] is the Decoder.stats key."""


def _require(ok: bool, msg: Message, text: str) -> None:
    if not ok:
        raise ValueError(f"{type(msg).__name__}: {text}")


# --- messages ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Handshake(Message):
    """Host -> MCU: opens a session. The MCU answers HANDSHAKE_ACK."""

    TYPE: ClassVar[MsgType] = MsgType.HANDSHAKE
    LAYOUT: ClassVar = (
        ("version", "B"),
        ("n_joints", "B"),
        ("_", "H"),
        ("tick", "f"),
        ("heartbeat_period", "f"),
        ("telemetry_period", "f"),
    )
    version: int = PROTOCOL_VERSION
    n_joints: int = 6
    tick: float = DEFAULT_TICK
    heartbeat_period: float = HEARTBEAT_PERIOD
    telemetry_period: float = TELEMETRY_PERIOD

    def _check(self) -> None:
        _require(1 <= self.n_joints <= MAX_JOINTS, self, f"n_joints = {self.n_joints} outside 1..{MAX_JOINTS}")
        for name in ("tick", "heartbeat_period", "telemetry_period"):
            _require(getattr(self, name) > 0, self, f"{name} = {getattr(self, name)!r} must be > 0")
        for name, top in (("heartbeat_period", MAX_HEARTBEAT_PERIOD), ("telemetry_period", MAX_TELEMETRY_PERIOD)):
            _require(getattr(self, name) <= _f32(top), self, f"{name} = {getattr(self, name)!r} must be <= {top} s")


@dataclass(frozen=True)
class HandshakeAck(Message):
    """MCU -> host: answers HANDSHAKE seq ack_seq with what the firmware speaks and runs."""

    TYPE: ClassVar[MsgType] = MsgType.HANDSHAKE_ACK
    LAYOUT: ClassVar = (
        ("version", "B"),
        ("n_joints", "B"),
        ("ack_seq", "H"),
        ("tick", "f"),
        ("firmware", "I"),
    )
    ack_seq: int
    version: int = PROTOCOL_VERSION
    n_joints: int = 6
    tick: float = DEFAULT_TICK
    firmware: int = 0

    def _check(self) -> None:
        _require(1 <= self.n_joints <= MAX_JOINTS, self, f"n_joints = {self.n_joints} outside 1..{MAX_JOINTS}")
        _require(self.tick > 0, self, f"tick = {self.tick!r} must be > 0")


@dataclass(frozen=True)
class Config(Message):
    """Host -> MCU: joint limits the MCU enforces on every SEGMENT (SI units). Answered ACK/NACK."""

    TYPE: ClassVar[MsgType] = MsgType.CONFIG
    LAYOUT: ClassVar = (("n", "B"), ("_", "B"), ("_", "H"))
    ARRAYS: ClassVar = ("v_max", "a_max", "q_min", "q_max")
    v_max: tuple[float, ...]
    a_max: tuple[float, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]

    def _check(self) -> None:
        for i in range(self.joint_count):
            _require(self.v_max[i] > 0, self, f"v_max[{i}] = {self.v_max[i]!r} must be > 0")
            _require(self.a_max[i] > 0, self, f"a_max[{i}] = {self.a_max[i]!r} must be > 0")
            _require(
                self.q_min[i] <= self.q_max[i],
                self,
                f"q_min[{i}] = {self.q_min[i]!r} > q_max[{i}] = {self.q_max[i]!r}",
            )

    @classmethod
    def from_params(cls) -> Config:
        """The limits of envs.robot.params (Table 1 ranges, fitted velocity/acceleration)."""
        from envs.robot import params

        return cls(params.V_MAX, params.A_MAX, params.JOINT_LOWER, params.JOINT_UPPER)


@dataclass(frozen=True)
class SegmentCmd(Message):
    """Host -> MCU: move to q1. The MCU plans the trapezoid segment itself, with the motion law
    (envs.robot.trapezoid.plan) from its own setpoint and the CONFIG limits; its seq is the header's."""

    TYPE: ClassVar[MsgType] = MsgType.SEGMENT
    LAYOUT: ClassVar = (("n", "B"), ("start_mode", "B"), ("_", "H"))
    ARRAYS: ClassVar = ("q1",)
    ENUMS: ClassVar = {"start_mode": StartMode}

    start_mode: StartMode
    q1: tuple[float, ...]

    @classmethod
    def to(cls, q1: ArrayLike, start_mode: StartMode = StartMode.IMMEDIATE) -> SegmentCmd:
        """A segment to joint target q1 (float32 on the wire)."""
        return cls(start_mode=start_mode, q1=q1)


@dataclass(frozen=True)
class Stop(Message):
    """Host -> MCU: controlled deceleration to rest at the configured a_max; drops the queue."""

    TYPE: ClassVar[MsgType] = MsgType.STOP


@dataclass(frozen=True)
class EStop(Message):
    """Host -> MCU: emergency stop, latched until CLEAR."""

    TYPE: ClassVar[MsgType] = MsgType.ESTOP


@dataclass(frozen=True)
class Clear(Message):
    """Host -> MCU: clears the e-stop latch and latched faults. Answered ACK or NACK."""

    TYPE: ClassVar[MsgType] = MsgType.CLEAR


@dataclass(frozen=True)
class Heartbeat(Message):
    """Host -> MCU every heartbeat period; host_time_ms is the host's monotonic clock mod 2^32."""

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT
    LAYOUT: ClassVar = (("host_time_ms", "I"),)
    host_time_ms: int = 0


@dataclass(frozen=True)
class Telemetry(Message):
    """MCU -> host every telemetry period: controller state and the HCA motors' feedback (SI)."""

    TYPE: ClassVar[MsgType] = MsgType.TELEMETRY
    LAYOUT: ClassVar = (
        ("tick", "I"),
        ("last_applied_seq", "H"),
        ("n", "B"),
        ("queue_depth", "B"),
        ("fault_bits", "H"),
        ("state", "B"),
        ("_", "B"),
    )
    ARRAYS: ClassVar = ("q", "qd", "tau")
    ENUMS: ClassVar = {"state": McuState}
    tick: int
    last_applied_seq: int
    queue_depth: int
    fault_bits: int
    state: McuState
    q: tuple[float, ...]
    qd: tuple[float, ...]
    tau: tuple[float, ...]

    @property
    def faults(self) -> Fault:
        """The fault word's known bits as flags (bits beyond Fault are dropped)."""
        return Fault(self.fault_bits & ((1 << len(Fault)) - 1))

    @property
    def power(self) -> tuple[float, ...]:
        """Joint power tau * qd [W], as the HCA drives compute it (not sent: the host has both)."""
        return tuple(float(t * v) for t, v in zip(np.float32(self.tau), np.float32(self.qd)))


@dataclass(frozen=True)
class Ack(Message):
    """MCU -> host: the frame with seq ack_seq and type ack_type was accepted."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    LAYOUT: ClassVar = (("ack_seq", "H"), ("ack_type", "B"), ("_", "B"))
    ENUMS: ClassVar = {"ack_type": MsgType}
    ack_seq: int
    ack_type: MsgType


@dataclass(frozen=True)
class Nack(Message):
    """MCU -> host: the frame with seq ack_seq and type ack_type was refused, for reason."""

    TYPE: ClassVar[MsgType] = MsgType.NACK
    LAYOUT: ClassVar = (("ack_seq", "H"), ("ack_type", "B"), ("reason", "B"))
    ENUMS: ClassVar = {"ack_type": MsgType, "reason": NackReason}
    ack_seq: int
    ack_type: MsgType
    reason: NackReason


MESSAGE_CLASSES: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (Handshake, HandshakeAck, Config, SegmentCmd, Stop, EStop, Clear, Heartbeat,
                Telemetry, Ack, Nack)
}  # fmt: skip


# --- framing ------------------------------------------------------------------------------------
class Frame(NamedTuple):
    """One decoded frame: the header's sequence number and the message."""

    seq: int
    msg: Message


def encode(msg: Message, seq: int) -> bytes:
    """Frame a message: COBS(header + payload + CRC) followed by the 0x00 delimiter."""
    if not isinstance(seq, int) or not 0 <= seq <= SEQ_MASK:
        raise ValueError(f"seq = {seq!r}: outside 0..{SEQ_MASK}")
    payload = msg.pack()
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"{type(msg).__name__}: payload of {len(payload)} bytes > {MAX_PAYLOAD}")
    body = HEADER.pack(PROTOCOL_VERSION, int(msg.TYPE), seq, len(payload), 0) + payload
    return cobs.encode(body + CRC.pack(crc32_mpeg2(body))) + DELIMITER


def _parse(chunk: bytes) -> Frame:
    """Decode one COBS chunk (without delimiter); raises _WireError naming the failed check."""
    try:
        raw = cobs.decode(chunk)
    except cobs.DecodeError:
        raise _WireError("cobs_error") from None
    if len(raw) < HEADER.size + CRC.size:
        raise _WireError("too_short")
    body, (crc_value,) = raw[: -CRC.size], CRC.unpack(raw[-CRC.size :])
    if crc32_mpeg2(body) != crc_value:
        raise _WireError("crc_error")
    version, mtype, seq, length, reserved = HEADER.unpack_from(body)
    if version != PROTOCOL_VERSION:
        raise _WireError("bad_version")
    if reserved != 0:
        raise _WireError("bad_header")
    cls = MESSAGE_CLASSES.get(mtype)
    if cls is None:
        raise _WireError("unknown_type")
    payload = body[HEADER.size :]
    if length != len(payload) or length % 4 or length > MAX_PAYLOAD:
        raise _WireError("bad_length")
    return Frame(seq, cls.unpack(payload))


def decode_frame(data: bytes) -> Frame:
    """Decode exactly one frame (a trailing delimiter is allowed); ValueError if it is not valid."""
    chunk = bytes(data)
    if chunk.endswith(DELIMITER):
        chunk = chunk[:-1]
    if DELIMITER in chunk:
        raise ValueError("more than one frame")
    try:
        return _parse(chunk)
    except _WireError as e:
        raise ValueError(f"invalid frame: {e.args[0]}") from None


STAT_KEYS = (
    "frames",
    "cobs_error",
    "too_short",
    "crc_error",
    "bad_version",
    "bad_header",
    "unknown_type",
    "bad_length",
    "bad_value",
    "overflow",
    "internal_error",
)


class Decoder:
    """Streaming decoder: feed() any bytes, get the valid frames; errors are counted in stats."""

    def __init__(self, max_encoded: int = MAX_ENCODED) -> None:
        self.max_encoded = max_encoded
        self.stats: dict[str, int] = dict.fromkeys(STAT_KEYS, 0)
        self._buf = bytearray()
        self._discarding = False  # inside an overlong run: drop bytes up to the next delimiter

    @property
    def errors(self) -> int:
        """Frames and byte runs dropped so far, for any reason (every counter but `frames`)."""
        return sum(v for k, v in self.stats.items() if k != "frames")

    def feed(self, data: bytes) -> list[Frame]:
        """Take any bytes; the valid frames they complete, in order (a partial frame waits for the next call)."""
        out: list[Frame] = []
        self._buf += data
        while (i := self._buf.find(0)) >= 0:
            chunk = bytes(self._buf[:i])
            del self._buf[: i + 1]
            if self._discarding:
                self._discarding = False
            elif len(chunk) > self.max_encoded:
                self.stats["overflow"] += 1
            elif chunk:
                frame = self._decode(chunk)
                if frame is not None:
                    out.append(frame)
        if len(self._buf) > self.max_encoded:
            if not self._discarding:
                self.stats["overflow"] += 1
            self._discarding = True
            self._buf.clear()
        return out

    def _decode(self, chunk: bytes) -> Frame | None:
        try:
            frame = _parse(chunk)
        except _WireError as e:
            self.stats[e.args[0]] += 1
            return None
        except Exception:  # a bug here must not kill a reader thread; the fuzz tests watch this
            self.stats["internal_error"] += 1
            return None
        self.stats["frames"] += 1
        return frame


# --- sequence numbers ----------------------------------------------------------------------------
def seq_next(seq: int) -> int:
    """The host's next sequence number: 16-bit, wrapping, never 0 (0 means "none" in telemetry)."""
    return ((seq + 1) & SEQ_MASK) or 1


def seq_newer(a: int, b: int) -> bool:
    """True if a is newer than b in 16-bit serial-number arithmetic (RFC 1982)."""
    d = (a - b) & SEQ_MASK
    return 0 < d < 0x8000


class NewestWins:
    """The MCU's rule for SEGMENT: apply one only if its seq is newer than the newest accepted."""

    def __init__(self) -> None:
        self.last: int | None = None

    def accept(self, seq: int) -> bool:
        """True, and remembered, if seq is newer than the newest accepted; False for a stale or repeated one."""
        if self.last is not None and not seq_newer(seq, self.last):
            return False
        self.last = seq
        return True

    def reset(self) -> None:
        """On HANDSHAKE: a new host session may start its numbers anywhere."""
        self.last = None
