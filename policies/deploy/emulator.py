"""An STM32F407 lower-controller stand-in on a real pty pair, speaking docs/protocol.md.

It runs the host's trapezoid segments with the simulated lower controller
(envs.robot.controller.LowerController) on the MuJoCo arm in an orchard scene, in real time or faster
(`time_scale`), in a background thread, and streams TELEMETRY like the HCA motors' feedback. It also
plays the depth camera of the digital twin: `write_target` writes the camera's report of the cut pose
and the branches it sees in the JSON format that policies.deploy.adapter.FileTarget reads.

    python -m policies.deploy.emulator --scene-seed S [--corrupt P] [--drop P] [--latency S]

prints `PORT <slave path>` (and `TARGET <file>`) and serves until SIGINT/SIGTERM, then writes what it
ran to --out (default ./emulator_run.json).

The scene of `--scene-seed S` is exactly the environment's after `DragonFruitPickEnv.reset(seed=S)`
with the same `--mix` (the emulator builds it with that very code: load_scene_model, SceneHandles,
SceneSampler), so that a deployment can be compared with the simulation on the same scenes; the
camera's report is the environment's detection at reset (its bias and jitter), or the truth with
`--vision perfect`. The camera reports once (the paper's pipeline detects, then moves).

MCU behaviour (docs/protocol.md Sections 4-7):
  - frames that fail checks 1-7 (COBS, length, CRC, version, header, type, size) are dropped and
    counted; a frame with a trusted header but unacceptable values (NaN, Inf, bad enum, a heartbeat
    period over 1 s) is answered NACK BAD_VALUE and never executed;
  - a SEGMENT carries only its target q1: the MCU plans the segment itself with the motion law
    (envs.robot.trapezoid.plan) from its own setpoint at the 1 ms tick on which the frame arrived
    (IMMEDIATE) or from rest at the end of the queue (QUEUED), with the CONFIG limits. Nothing the
    host claims about the current motion is trusted, so no stream of segments can exceed v_max or
    a_max, and a lost segment cannot make a later one discontinuous;
  - SEGMENT is refused, in this order, with NACK BAD_JOINT_COUNT, NOT_READY (no HANDSHAKE/CONFIG),
    ESTOP_LATCHED, FAULT_ACTIVE, BAD_VALUE (seq 0), STALE_SEQ (newest wins), LIMIT (q1 outside
    [q_min, q_max], or a planned path that would leave it), QUEUE_FULL;
  - CONFIG only at rest (NACK NOT_AT_REST while moving), and not one that leaves the resting arm
    outside its range (NACK LIMIT);
  - STOP brakes every joint at a_max (trapezoid.brake: from any state, never refused, never out of
    range); ESTOP brakes at `estop_decel` times a_max and latches until CLEAR; any valid frame feeds
    the watchdog, and 3 heartbeat periods without one stop the arm with fault WATCHDOG (state FAULT
    once at rest) until CLEAR or HANDSHAKE;
  - latched faults POSITION_LIMIT (a joint past its range by more than `limit_margin`), TRACKING
    (measured position off the setpoint by more than `tracking_limit`) and OVER_TORQUE (a drive at
    its torque limit for `over_torque_time`) stop the arm too; an exception anywhere in the MCU's
    loop stops it with fault INTERNAL and the loop goes on serving STOP and ESTOP;
  - the receive buffer holds `rx_buffer` bytes: past that the oldest are dropped and counted, and
    STOP and ESTOP among the frames due at once are served first.

Clocks. The controller clock (tick counter, segment times, telemetry period) is simulated time,
which runs `time_scale` times faster than the wall clock; the watchdog counts wall-clock time, since
the host's heartbeat is wall-clock paced (at time_scale 1 the two agree).

Fault injection (both directions, per frame between delimiters): `drop` loses a frame, `corrupt`
flips each byte with that probability (XOR with a random non-zero byte: a corrupted delimiter merges
frames, a byte corrupted to 0 splits one), `latency` delays each frame by that many wall-clock
seconds. With `line_rate` the bytes are paced at the baud rate the host set on the port (10 bits per
byte, read back with termios; or `baud`): telemetry that would queue more than `max_tx_backlog` of
line time is skipped, as firmware skips a report while its UART is busy.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import sys
import termios
import threading
import time
import tty
from collections import Counter, deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from cobs import cobs

from envs.jsonable import jsonable as _jsonable
from envs.config import PickConfig, VisionConfig
from envs.observation import Target, pose_errors
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.robot.trapezoid import Segment, plan
from envs.scene.sampler import MIXES
from policies.deploy import protocol as p

N_JOINTS = P.N_JOINTS
FIRMWARE = 0x0001_0000  # "emulator 1.0"
#: Relative tolerance of the velocity and acceleration limits (docs/protocol.md, SEGMENT).
LIMIT_RTOL = 1e-4
#: Absolute tolerance of the position limits (float32 round-off of a position at a limit).
POS_ATOL = 1e-6
#: Host -> MCU message types.
HOST_TYPES = {p.MsgType.HANDSHAKE, p.MsgType.CONFIG, p.MsgType.SEGMENT, p.MsgType.STOP, p.MsgType.ESTOP,
              p.MsgType.CLEAR, p.MsgType.HEARTBEAT}  # fmt: skip
LATCHED = p.LATCHED_FAULTS
#: Applied segments kept for the report (several episodes' worth; older ones are counted, not kept).
APPLIED_LOG = 20_000
#: Frames served before the others when several are due at once.
URGENT = (p.Stop, p.EStop)

_BAUDS = {getattr(termios, n): int(n[1:]) for n in dir(termios) if n.startswith("B") and n[1:].isdigit()}


def termios_baud(fd: int) -> int | None:
    """The output baud rate set on a tty (what pyserial set when the host opened the port)."""
    try:
        return _BAUDS.get(termios.tcgetattr(fd)[5]) or None
    except (termios.error, OSError):
        return None


@dataclass
class EmulatorConfig:
    """Options of the emulator (SI units; probabilities in [0, 1])."""

    scene_seed: int = 0
    mix: str = "default"
    vision: str = "env"  # "env": the environment's detection at reset; "perfect": the true cut pose
    time_scale: float = 1.0  # simulated seconds per wall-clock second
    #: heartbeat periods without a valid frame before the watchdog stops the arm (protocol: 3);
    #: more only for tests whose subject is not the watchdog, on a loaded machine
    watchdog_misses: int = p.WATCHDOG_MISSES
    corrupt: float = 0.0  # per byte, both directions
    drop: float = 0.0  # per frame, both directions
    latency: float = 0.0  # s added to every frame, each direction
    line_rate: bool = True  # pace bytes at the port's baud rate
    baud: int | None = None  # None: the baud the host set on the port (termios)
    max_tx_backlog: float = 0.05  # s of line time queued before telemetry is skipped
    rx_buffer: int = 4096  # bytes the receive buffer holds; past that the oldest are dropped
    queue_size: int = 4
    estop_decel: float = 4.0  # ESTOP deceleration as a multiple of a_max
    tracking_limit: tuple[float, ...] = (0.3, 0.05, 0.3, 0.3, 0.3, 0.3)  # rad (J2: m)
    limit_margin: tuple[float, ...] = (0.02, 0.005, 0.02, 0.02, 0.02, 0.02)  # rad (J2: m)
    over_torque_time: float = 0.1  # s at the torque limit before OVER_TORQUE
    fault_seed: int = 0
    firmware: int = FIRMWARE

    def validate(self) -> "EmulatorConfig":
        if not isinstance(self.scene_seed, int) or self.scene_seed < 0:
            raise ValueError(f"scene_seed = {self.scene_seed!r}: expected an integer >= 0")
        if self.mix not in MIXES:
            raise ValueError(f"mix = {self.mix!r}: expected one of {sorted(MIXES)}")
        if self.vision not in ("env", "perfect"):
            raise ValueError(f"vision = {self.vision!r}: expected 'env' or 'perfect'")
        if not (math.isfinite(self.time_scale) and 0.01 <= self.time_scale <= 100):
            raise ValueError(f"time_scale = {self.time_scale!r}: expected a number in [0.01, 100]")
        for name in ("corrupt", "drop"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} = {v!r}: expected a probability in [0, 1]")
        if not (math.isfinite(self.latency) and 0.0 <= self.latency <= 10.0):
            raise ValueError(f"latency = {self.latency!r}: expected seconds in [0, 10]")
        if self.baud is not None and not (isinstance(self.baud, int) and self.baud > 0):
            raise ValueError(f"baud = {self.baud!r}: expected a positive integer or None")
        for name in ("estop_decel", "over_torque_time", "max_tx_backlog"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: expected a number > 0")
        if not (isinstance(self.queue_size, int) and self.queue_size >= 1):
            raise ValueError(f"queue_size = {self.queue_size!r}: expected an integer >= 1")
        if not (isinstance(self.rx_buffer, int) and self.rx_buffer >= 2 * p.MAX_ENCODED):
            raise ValueError(f"rx_buffer = {self.rx_buffer!r}: expected an integer >= {2 * p.MAX_ENCODED} (two longest frames)")
        for name in ("tracking_limit", "limit_margin"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (N_JOINTS,) or not np.all(np.isfinite(v) & (v > 0)):
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected {N_JOINTS} numbers > 0")
        return self


# --- the wire: fault injection and line-rate pacing ---------------------------------------------
class _Wire:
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
        while self._rx_bytes > self.cfg.rx_buffer:  # a fixed buffer: the oldest bytes go
            _, old = self.rx.popleft()
            self._rx_bytes -= len(old)
            self.stats["rx_overflow_bytes"] += len(old)
        self.stats["rx_backlog_peak_bytes"] = max(self.stats["rx_backlog_peak_bytes"], self._rx_bytes)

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
        times = [self.tx[0][0]] if self.tx else []
        if self.rx:
            times.append(self._rx_end() + self.cfg.latency)
        if self._tx_pending:
            times.append(0.0)
        return min(times) if times else math.inf


# --- frame reading with the receiver's checks ---------------------------------------------------
class _Reader:
    """Splits the byte stream at delimiters and decodes each chunk with protocol.Decoder, so that the
    failed check of every dropped frame is known (bad_value frames have a trusted header)."""

    def __init__(self) -> None:
        self.decoder = p.Decoder()
        self._buf = bytearray()

    @property
    def stats(self) -> dict[str, int]:
        return self.decoder.stats

    def feed(self, data: bytes) -> list[p.Frame | tuple[int, int]]:
        """Good frames, and (seq, type) of frames that failed only the value check (check 8)."""
        out: list[p.Frame | tuple[int, int]] = []
        self._buf += data
        while (i := self._buf.find(0)) >= 0:
            chunk = bytes(self._buf[: i + 1])
            del self._buf[: i + 1]
            before = self.decoder.stats["bad_value"]
            frames = self.decoder.feed(chunk)
            out.extend(frames)
            if self.decoder.stats["bad_value"] > before:
                header = _trusted_header(chunk[:-1])
                if header is not None:
                    out.append(header)
        if len(self._buf) > p.MAX_ENCODED:
            self.decoder.feed(bytes(self._buf))  # counts the overflow and discards to the next 0
            self._buf.clear()
        return out


def _trusted_header(chunk: bytes) -> tuple[int, int] | None:
    """(seq, type) of a chunk whose header passed the CRC (the Decoder already said: bad_value)."""
    try:
        raw = cobs.decode(chunk)
        _, mtype, seq, _, _ = p.HEADER.unpack_from(raw)
    except Exception:  # noqa: BLE001 - not a frame the Decoder would have got this far with
        return None
    return seq, mtype


# --- segment checks (the firmware's view) --------------------------------------------------------
def limit_violation(seg: Segment, cfg: p.Config) -> str | None:
    """Why a planned segment breaks the CONFIG limits (None if it does not): its whole path against
    [q_min, q_max], its speeds and accelerations against v_max and a_max (relative LIMIT_RTOL)."""
    lo, hi = np.asarray(cfg.q_min), np.asarray(cfg.q_max)
    vmax, amax = np.asarray(cfg.v_max) * (1 + LIMIT_RTOL), np.asarray(cfg.a_max) * (1 + LIMIT_RTOL)
    low, high = seg.extent()
    for name, bad, val in (("lowest", low < lo - POS_ATOL, low), ("highest", high > hi + POS_ATOL, high)):
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            return f"path of joint {j + 1} reaches {val[j]:.6g} ({name}), outside [{lo[j]:.6g}, {hi[j]:.6g}]"
    for name, lim in (("v0", vmax), ("v_cruise", vmax), ("a_acc", amax), ("a_dec", amax)):
        v = np.abs(np.asarray(getattr(seg, name)))
        if (v > lim).any():
            j = int(np.flatnonzero(v > lim)[0])
            return f"|{name}| of joint {j + 1} = {v[j]:.6g} above {lim[j] / (1 + LIMIT_RTOL):.6g}"
    return None


@dataclass
class AppliedSegment:
    """One SEGMENT that started on the controller (the applied-segment log)."""

    seq: int
    t: float  # simulated time it started [s]
    mode: str
    cmd: p.SegmentCmd
    segment: Segment  # what the MCU planned from its own setpoint
    config: p.Config

    def record(self) -> dict[str, Any]:
        return {
            "seq": self.seq,
            "t": self.t,
            "mode": self.mode,
            "duration": self.segment.duration,
            "q0": self.segment.q0.tolist(),
            "q1": list(self.cmd.q1),
        }


# --- the emulator ---------------------------------------------------------------------------------
class Emulator:
    """The MCU stand-in: a pty, a scene, a LowerController and the protocol. Use start()/stop() or as
    a context manager; `port` is the path the host opens."""

    def __init__(self, config: EmulatorConfig | None = None, **overrides: Any) -> None:
        from envs.picking import DragonFruitPickEnv

        cfg = config if config is not None else EmulatorConfig()
        if overrides:
            cfg = EmulatorConfig(**{**asdict(cfg), **overrides})
        self.cfg = cfg.validate()
        vision = VisionConfig.perfect() if cfg.vision == "perfect" else VisionConfig()
        self.pick = PickConfig(mix=cfg.mix, vision=vision).validate()
        # The environment's own scene construction (load_scene_model, SceneHandles, SceneSampler):
        # the scene and the camera's report equal DragonFruitPickEnv.reset(seed=scene_seed)'s.
        self._env = env = DragonFruitPickEnv(self.pick)
        env.reset(seed=cfg.scene_seed)
        self.scene = env.scene
        self.model, self.data, self.handles = env.model, env.data, env.handles
        self.ctrl = env.controller
        self.dt = float(self.model.opt.timestep)
        self.tick = float(self.ctrl.tick)
        cam = env.camera_target
        self.camera_target = Target(*(np.array(x, float) for x in (cam.point, cam.approach, cam.roll_ref, cam.q)))
        self.seen_layout = env.seen_layout()
        self.true_target = Target(self.scene.cut_point, self.scene.approach, self.scene.roll_ref, self.scene.q_goal.copy())
        self._is_arm = self.handles.is_arm_geom
        self._force = np.zeros(6)
        self._ctrl_steps = int(round(self.pick.control_dt / self.dt))
        # pty
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._wire = _Wire(self._master, self._slave, cfg)
        self._reader = _Reader()
        # protocol state
        self.session = False
        self.config: p.Config | None = None
        self.newest = p.NewestWins()
        self.faults = p.Fault(0)
        self.last_applied = 0
        self.tx_seq = 0
        self.hb_period = p.HEARTBEAT_PERIOD
        self.tel_steps = max(1, int(round(p.TELEMETRY_PERIOD / self.dt)))
        self._wd_last: float | None = None  # wall time of the last valid frame (armed by HANDSHAKE)
        self._stop_seg: Segment | None = None  # the controller's own stop segment while it runs
        self._queued: deque[tuple[Segment, int]] = deque()
        self._pending_cmds: dict[int, p.SegmentCmd] = {}  # id(queued Segment) -> its command
        self._running: Segment | None = None
        self._torque_time = 0.0
        self._frac = 0.0  # s into the current physics step at which the frame being handled arrived
        # simulated time
        self.steps = 0
        self._next_tel: int | None = None
        self._first_seg_step: int | None = None
        self._next_check: int | None = None
        self._wall0: float | None = None
        # records
        #: the newest applied segments (a bounded log: a flood of valid segments must not grow memory)
        self.applied: deque[AppliedSegment] = deque(maxlen=APPLIED_LOG)
        self.applied_count = 0
        self.rejected: Counter[str] = Counter()
        self.rejections: deque[tuple[int, str, str]] = deque(maxlen=1000)  # seq, reason, detail
        self.events: Counter[str] = Counter()
        self.faults_seen: Counter[str] = Counter()
        self.telemetry_sent = 0
        self.lag_max = 0.0
        self.reached_at: float | None = None
        self.first_contact_at: float | None = None
        self.hard_contact_at: float | None = None
        self._contact_window = False
        self.energy = np.zeros(N_JOINTS)
        self.peak_torque = np.zeros(N_JOINTS)
        self.error: BaseException | None = None
        self.internal_errors: list[str] = []  # exceptions the loop caught (each stopped the arm, fault INTERNAL)
        self._lock = threading.RLock()
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> Emulator:
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self._thread = threading.Thread(target=self._run, name=f"emulator {self.port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the pty (the host sees the device vanish)."""
        self._halt.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        if not self._closed:
            self._closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __enter__(self) -> Emulator:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def sim_time(self) -> float:
        return self.steps * self.dt

    @property
    def elapsed(self) -> float | None:
        """Simulated seconds since the first segment started (the episode's clock), None before."""
        return None if self._first_seg_step is None else (self.steps - self._first_seg_step) * self.dt

    # --- the twin's camera -----------------------------------------------------------------------
    def twin(self) -> dict[str, Any]:
        """The camera's report for the host (policies.deploy.adapter target-file format)."""
        from policies.deploy.adapter import layout_to_dict, target_to_dict

        return {
            "format": "dragonpick-target/1",
            "source": "emulator",
            "scene_seed": self.cfg.scene_seed,
            "mix": self.cfg.mix,
            "vision": self.cfg.vision,
            "port": self.port,
            "target": target_to_dict(self.camera_target),
            "camera": {"valid": 1.0, "age": 0},
            "layout": layout_to_dict(self.seen_layout),
        }

    def write_target(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.twin(), indent=1))
        os.replace(tmp, path)
        return path

    # --- the loop ----------------------------------------------------------------------------------
    def _sim_step_at(self, wall: float) -> int:
        return int(math.floor((wall - self._wall0) * self.cfg.time_scale / self.dt + 1e-9))

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as e:  # noqa: BLE001 - reported by report() and the CLI
            self.error = e
            self.events["crash"] += 1

    def _loop(self) -> None:
        self.begin(time.monotonic())
        wire = self._wire
        while not self._halt.is_set():
            now = time.monotonic()
            self.poll(now)
            # sleep until something is due
            due = min(wire.next_due(), now + 0.01)
            if self._next_tel is not None:
                due = min(due, self._wall0 + self._next_tel * self.dt / self.cfg.time_scale)
            if self._wd_last is not None and not (self.faults & p.Fault.WATCHDOG):
                due = min(due, self._wd_last + self.cfg.watchdog_misses * self.hb_period)
            timeout = max(0.0, due - time.monotonic())
            try:
                ready, _, _ = select.select([self._master], [], [], timeout)
            except (OSError, ValueError):
                return
            if ready:
                try:
                    data = os.read(self._master, 65536)
                except BlockingIOError:
                    continue
                except OSError:
                    return
                if data:
                    wire.received(data, time.monotonic())

    def begin(self, wall0: float) -> None:
        """Start the controller's clock at wall time `wall0` (the thread does; a test driving poll()
        by hand calls it once)."""
        self._wall0 = wall0

    def poll(self, now: float) -> None:
        """One pass of the MCU loop at wall time `now`: serve the frames due, run the physics up to
        now, feed the watchdog, send what is due. An exception inside ends in a stop and fault
        INTERNAL, never in silence; the loop goes on serving."""
        wire = self._wire
        items: list[tuple[float, p.Frame | tuple[int, int]]] = []
        for t_avail, data in wire.pop_due(now):
            items.extend((t_avail, item) for item in self._reader.feed(data))
        last_urgent = max((i for i, (_, it) in enumerate(items) if isinstance(it, p.Frame) and isinstance(it.msg, URGENT)), default=-1)
        for i, (t_avail, item) in enumerate(items):
            if i < last_urgent and isinstance(item, p.Frame) and isinstance(item.msg, p.SegmentCmd):
                self.events["segment_superseded_by_stop"] += 1  # a stop behind it in the same burst wins
                continue
            self._guarded(self._advance_to, self._sim_step_at(t_avail))
            with self._lock:
                self._guarded(self._handle, item, t_avail)
        self._guarded(self._advance_to, self._sim_step_at(now))
        with self._lock:
            self._guarded(self._watchdog, now)
        wire.flush(now)

    def _guarded(self, fn: Any, *args: Any) -> None:
        """Run one part of the loop; an exception stops the arm with fault INTERNAL."""
        try:
            fn(*args)
        except Exception as e:  # noqa: BLE001 - the firmware's fail-safe: stop, latch, report, go on
            with self._lock:
                self.internal_errors.append(f"{type(e).__name__}: {e}")
                if not self.faults & p.Fault.INTERNAL:
                    self.faults_seen["INTERNAL"] += 1
                self.faults |= p.Fault.INTERNAL
                try:
                    self._stop(decel=1.0)
                except Exception as e2:  # noqa: BLE001 - even the braking failed: hold where it is
                    self.internal_errors.append(f"stop failed: {type(e2).__name__}: {e2}")
                    self.ctrl.queue.clear()
                    self.ctrl.segment, self.ctrl.hold = None, np.clip(self.ctrl.q, P.JOINT_LOWER, P.JOINT_UPPER)

    def _advance_to(self, target: int) -> None:
        """Run the physics up to simulated step `target`, stopping at telemetry and check times."""
        lag = (target - self.steps) * self.dt
        self.lag_max = max(self.lag_max, lag / self.cfg.time_scale)
        while self.steps < target:
            n = min(target - self.steps, 50)
            for b in (self._next_tel, self._next_check):
                if b is not None and b > self.steps:
                    n = min(n, b - self.steps)
            if self._queued:
                n = 1  # a queued segment may start at any step: know which step
            with self._lock:
                self._physics(n)
                if self._next_tel is not None and self.steps >= self._next_tel:
                    self._telemetry()
                    self._next_tel += self.tel_steps
                if self._next_check is not None and self.steps >= self._next_check:
                    self._check_target()
                    self._next_check += self._ctrl_steps

    def _physics(self, n: int) -> None:
        ctrl = self.ctrl
        stats = ctrl.advance(n * self.dt, on_contact=self._on_contact)
        self.steps += n
        self.energy += stats.energy
        np.maximum(self.peak_torque, stats.peak_torque, out=self.peak_torque)
        # which segment runs now (queued ones start inside advance)
        if ctrl.segment is not self._running:
            self._running = ctrl.segment
            started: list[tuple[Segment, int]] = []
            if any(ctrl.segment is s for s, _ in self._queued):
                while self._queued[0][0] is not ctrl.segment:
                    started.append(self._queued.popleft())  # zero-length ones ran within the step
                started.append(self._queued.popleft())
            elif ctrl.segment is None and not ctrl.queue:
                started, self._queued = list(self._queued), deque()
            for seg, seq in started:
                self.last_applied = seq
                self._log_applied(seq, self._pending_cmds.pop(id(seg)), "QUEUED", seg)
            if ctrl.segment is None:
                self._stop_seg = None
        self._monitor(n)

    def _on_contact(self) -> bool:
        """After a physics step with contacts: the arm touching the world (as the environment checks)."""
        d = self.data
        arm = self._is_arm
        pairs = np.flatnonzero(arm[d.contact.geom1] != arm[d.contact.geom2])
        if len(pairs) == 0:
            return False
        for i in pairs:
            mujoco.mj_contactForce(self.model, d, int(i), self._force)
            if self._force[0] > self.pick.hard_contact_force and self.hard_contact_at is None:
                self.hard_contact_at = self.sim_time
        self._contact_window = True
        if self.first_contact_at is None:
            self.first_contact_at = self.sim_time
        return True

    def _monitor(self, n: int) -> None:
        """Drive-side faults: position limit, tracking error, torque at the limit."""
        ctrl = self.ctrl
        q = ctrl.q
        margin = np.asarray(self.cfg.limit_margin)
        new = p.Fault(0)
        if np.any(q < P.JOINT_LOWER - margin) or np.any(q > P.JOINT_UPPER + margin):
            new |= p.Fault.POSITION_LIMIT
        q_set, _ = ctrl.setpoint()
        if np.any(np.abs(q - q_set) > np.asarray(self.cfg.tracking_limit)):
            new |= p.Fault.TRACKING
        if np.any(np.abs(ctrl.torque) >= P.TORQUE_LIMIT * (1 - 1e-6)):
            self._torque_time += n * self.dt
            if self._torque_time >= self.cfg.over_torque_time:
                new |= p.Fault.OVER_TORQUE
        else:
            self._torque_time = 0.0
        new &= ~self.faults
        if new:
            self._raise_fault(new)

    def _raise_fault(self, fault: p.Fault) -> None:
        for f in p.Fault:
            if f & fault:
                self.faults_seen[f.name] += 1
        self.faults |= fault
        self._stop(decel=1.0)

    def _check_target(self) -> None:
        """The environment's success test on its control grid: the true cut pose within the
        tolerances, no contact during the last control period, no hard contact before."""
        if self.reached_at is None and self.hard_contact_at is None:
            pos, axis, roll = pose_errors(K.fk_unchecked(self.ctrl.q), self.true_target)
            pk = self.pick
            if pos <= pk.position_tolerance and axis <= pk.axis_tolerance and roll <= pk.roll_tolerance and not self._contact_window:
                self.reached_at = self.elapsed
        self._contact_window = False

    # --- protocol ---------------------------------------------------------------------------------
    def _send(self, msg: p.Message, droppable: bool = False) -> None:
        self.tx_seq = p.seq_next(self.tx_seq)
        self._wire.send(p.encode(msg, self.tx_seq), time.monotonic(), droppable)

    def _ack(self, seq: int, mtype: p.MsgType) -> None:
        self._send(p.Ack(seq, mtype))

    def _nack(self, seq: int, mtype: int, reason: p.NackReason, detail: str = "") -> None:
        try:
            mt = p.MsgType(mtype)
        except ValueError:
            return
        if mt == p.MsgType.SEGMENT:
            self.rejected[reason.name] += 1
            self.rejections.append((seq, reason.name, detail))
        self.events[f"nack_{mt.name}_{reason.name}"] += 1
        self._send(p.Nack(seq, mt, reason))

    def _handle(self, item: p.Frame | tuple[int, int], wall: float) -> None:
        if not isinstance(item, p.Frame):
            seq, mtype = item
            if mtype in HOST_TYPES:
                self._nack(seq, mtype, p.NackReason.BAD_VALUE, "values not acceptable (NaN, Inf, enum)")
            return
        seq, msg = item
        # where in the current physics step the frame arrived, on the controller's 1 ms tick: an
        # IMMEDIATE segment replaces the motion from that tick on, not from the next physics step
        t_tick = math.ceil((wall - self._wall0) * self.cfg.time_scale / self.tick - 1e-6) * self.tick
        self._frac = min(max(t_tick - self.steps * self.dt, 0.0), self.dt)
        if msg.TYPE not in HOST_TYPES:
            self.events["unexpected"] += 1
            return
        self._wd_last = wall if self.session else self._wd_last
        if isinstance(msg, p.Handshake):
            self._handshake(seq, msg, wall)
        elif isinstance(msg, p.Config):
            self._configure(seq, msg)
        elif isinstance(msg, p.SegmentCmd):
            self._segment(seq, msg)
        elif isinstance(msg, p.Stop):
            self.events["stop"] += 1
            self._stop(decel=1.0)
            self._ack(seq, msg.TYPE)
        elif isinstance(msg, p.EStop):
            self.events["estop"] += 1
            if not self.faults & p.Fault.ESTOP:
                self.faults_seen["ESTOP"] += 1
            self.faults |= p.Fault.ESTOP
            self._stop(decel=self.cfg.estop_decel)
            self._ack(seq, msg.TYPE)
        elif isinstance(msg, p.Clear):
            self._clear(seq)
        elif isinstance(msg, p.Heartbeat):
            self.events["heartbeat"] += 1

    def _handshake(self, seq: int, msg: p.Handshake, wall: float) -> None:
        self.events["handshake"] += 1
        if msg.version != p.PROTOCOL_VERSION:
            self._nack(seq, msg.TYPE, p.NackReason.BAD_VERSION)
            return
        if msg.n_joints != N_JOINTS:
            self._nack(seq, msg.TYPE, p.NackReason.BAD_JOINT_COUNT)
            return
        self._stop(decel=1.0)
        self.newest.reset()
        self.config = None
        self.faults &= ~p.Fault.WATCHDOG
        self.last_applied = 0
        self.hb_period = float(msg.heartbeat_period)
        self.tel_steps = max(1, int(round(float(msg.telemetry_period) / self.dt)))
        self._next_tel = self.steps + self.tel_steps
        self.session = True
        self._wd_last = wall
        self._send(p.HandshakeAck(ack_seq=seq, n_joints=N_JOINTS, tick=self.tick, firmware=self.cfg.firmware))

    def _configure(self, seq: int, msg: p.Config) -> None:
        if not self.session:
            self._nack(seq, msg.TYPE, p.NackReason.NOT_READY)
            return
        if msg.joint_count != N_JOINTS:
            self._nack(seq, msg.TYPE, p.NackReason.BAD_JOINT_COUNT)
            return
        tol = 1 + LIMIT_RTOL
        ok = (
            np.all(np.asarray(msg.v_max) <= P.V_MAX * tol)
            and np.all(np.asarray(msg.a_max) <= P.A_MAX * tol)
            and np.all(np.asarray(msg.q_min) >= P.JOINT_LOWER - POS_ATOL - 1e-6 * np.abs(P.JOINT_LOWER))
            and np.all(np.asarray(msg.q_max) <= P.JOINT_UPPER + POS_ATOL + 1e-6 * np.abs(P.JOINT_UPPER))
        )
        if not ok:
            self._nack(seq, msg.TYPE, p.NackReason.BAD_VALUE)
            return
        if not self.ctrl.idle:  # limits change only at rest: a stop plans with the ones it started under
            self._nack(seq, msg.TYPE, p.NackReason.NOT_AT_REST)
            return
        hold = self.ctrl.hold
        if np.any(hold < np.asarray(msg.q_min) - POS_ATOL) or np.any(hold > np.asarray(msg.q_max) + POS_ATOL):
            self._nack(seq, msg.TYPE, p.NackReason.LIMIT)  # the arm would be trapped outside its range
            return
        self.config = msg
        self.ctrl.v_max = np.asarray(msg.v_max, float)
        self.ctrl.a_max = np.asarray(msg.a_max, float)
        self._ack(seq, msg.TYPE)

    def _clear(self, seq: int) -> None:
        self.events["clear"] += 1
        q = self.ctrl.q
        margin = np.asarray(self.cfg.limit_margin)
        if np.any(q < P.JOINT_LOWER - margin) or np.any(q > P.JOINT_UPPER + margin):
            self._nack(seq, p.MsgType.CLEAR, p.NackReason.FAULT_ACTIVE)
            return
        self.faults &= ~LATCHED
        self._torque_time = 0.0
        self._ack(seq, p.MsgType.CLEAR)

    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        """The joint range in force: CONFIG's (its float32 values held inside the arm's), else the arm's."""
        if self.config is None:
            return P.JOINT_LOWER, P.JOINT_UPPER
        lo = np.clip(np.asarray(self.config.q_min, float), P.JOINT_LOWER, P.JOINT_UPPER)
        return lo, np.clip(np.asarray(self.config.q_max, float), lo, P.JOINT_UPPER)

    def _stop(self, decel: float) -> None:
        """Brake from whatever the setpoint is doing (trapezoid.brake: never refused, stays in range)."""
        ctrl = self.ctrl
        self._queued.clear()
        self._pending_cmds.clear()
        if self.faults & p.Fault.ESTOP and decel < self.cfg.estop_decel and self._stop_seg is not None:
            ctrl.queue.clear()  # already braking harder for the e-stop
            return
        self._stop_seg = ctrl.stop(a_max=ctrl.a_max * decel, limits=self._limits())
        self._running = ctrl.segment

    def _refusal(self, seq: int, cmd: p.SegmentCmd) -> tuple[p.NackReason, str] | None:
        if cmd.joint_count != N_JOINTS:
            return p.NackReason.BAD_JOINT_COUNT, f"{cmd.joint_count} joints"
        if not self.session or self.config is None:
            return p.NackReason.NOT_READY, "no HANDSHAKE" if not self.session else "no CONFIG"
        if self.faults & p.Fault.ESTOP:
            return p.NackReason.ESTOP_LATCHED, ""
        if self.faults & LATCHED:
            return p.NackReason.FAULT_ACTIVE, ",".join(p.fault_names(self.faults))
        if seq == 0:
            return p.NackReason.BAD_VALUE, "seq 0 names no host frame"
        if self.newest.last is not None and not p.seq_newer(seq, self.newest.last):
            return p.NackReason.STALE_SEQ, f"newest accepted {self.newest.last}"
        lo, hi = self._limits()
        q1 = np.asarray(cmd.q1)
        out = (q1 < lo - POS_ATOL) | (q1 > hi + POS_ATOL)
        if out.any():
            j = int(np.flatnonzero(out)[0])
            return p.NackReason.LIMIT, f"q1 of joint {j + 1} = {q1[j]:.6g} outside [{lo[j]:.6g}, {hi[j]:.6g}]"
        if cmd.start_mode == p.StartMode.QUEUED and not self.ctrl.idle and len(self._queued) >= self.cfg.queue_size:
            return p.NackReason.QUEUE_FULL, ""
        return None

    def _plan(self, cmd: p.SegmentCmd) -> Segment:
        """The segment to cmd.q1 with the motion law: from the setpoint at the arrival tick
        (IMMEDIATE, or QUEUED on an idle arm), or from rest at the end of the queue (QUEUED)."""
        lo, hi = self._limits()
        cfg = self.config
        assert cfg is not None
        v_max, a_max = np.asarray(cfg.v_max, float), np.asarray(cfg.a_max, float)
        if cmd.start_mode == p.StartMode.QUEUED and not self.ctrl.idle:
            q0 = self._queued[-1][0].q1 if self._queued else self.ctrl.segment.q1
            v0 = np.zeros(N_JOINTS)
        else:
            q0, v0 = self._arrival_setpoint()
        q0 = np.clip(q0, lo, hi)  # float round-off of a setpoint at a limit
        v0 = np.clip(v0, -v_max, v_max)  # round-off of a cruise at v_max
        q1 = np.clip(np.asarray(cmd.q1, float), lo, hi)  # float32 of a target at a limit lies a hair past it
        return plan(q0, q1, v_max, a_max, v0=v0, tick=self.tick, limits=(lo, hi))

    def _segment(self, seq: int, cmd: p.SegmentCmd) -> None:
        refusal = self._refusal(seq, cmd)
        if refusal is None:
            seg = self._plan(cmd)
            why = limit_violation(seg, self.config)
            refusal = (p.NackReason.LIMIT, why) if why else None
        if refusal is not None:
            self._nack(seq, p.MsgType.SEGMENT, *refusal)
            return
        self.newest.accept(seq)
        ctrl = self.ctrl
        if self._first_seg_step is None:
            self._first_seg_step = self.steps
            self._next_check = self.steps + self._ctrl_steps
        if cmd.start_mode == p.StartMode.QUEUED and not ctrl.idle:
            self._queued.append((seg, seq))
            self._pending_cmds[id(seg)] = cmd
            ctrl.enqueue(seg)
            return
        ctrl.queue.clear()
        self._queued.clear()
        self._pending_cmds.clear()
        ctrl.segment = None
        ctrl.enqueue(seg)  # idle now: starts at once ...
        ctrl.t_seg = -self._frac  # ... at the tick it arrived (the next physics step samples dt - frac)
        self._running = seg
        self._stop_seg = None
        self.last_applied = seq
        self._log_applied(seq, cmd, cmd.start_mode.name, seg)

    def _arrival_setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        """The controller's setpoint at the tick the current frame arrived."""
        ctrl = self.ctrl
        if ctrl.segment is None:
            return ctrl.hold.copy(), np.zeros(N_JOINTS)
        q, qd, _ = ctrl.segment.sample(ctrl.t_seg + self._frac)
        return q, qd

    def _log_applied(self, seq: int, cmd: p.SegmentCmd, mode: str, seg: Segment) -> None:
        t = self.sim_time + (self._frac if mode != "QUEUED" else 0.0)
        self.applied.append(AppliedSegment(seq, t, mode, cmd, seg, self.config))
        self.applied_count += 1

    def _watchdog(self, now: float) -> None:
        if self._wd_last is None or self.faults & p.Fault.WATCHDOG:
            return
        if now - self._wd_last > self.cfg.watchdog_misses * self.hb_period:
            self.events["watchdog"] += 1
            self._raise_fault(p.Fault.WATCHDOG)

    def state(self) -> p.McuState:
        ctrl = self.ctrl
        if self.faults & p.Fault.ESTOP:
            return p.McuState.ESTOPPED
        if self._stop_seg is not None and ctrl.segment is self._stop_seg:
            return p.McuState.STOPPING
        if self.faults & LATCHED:
            return p.McuState.FAULT
        return p.McuState.IDLE if ctrl.idle else p.McuState.MOVING

    def _telemetry(self) -> None:
        ctrl = self.ctrl
        tau, qd = ctrl.torque, ctrl.qd
        bits = int(self.faults) | (0 if self.config is not None else int(p.Fault.NOT_CONFIGURED))
        tick = int(round(self.sim_time / self.tick)) & 0xFFFFFFFF
        msg = p.Telemetry(tick, self.last_applied, len(self._queued), bits, self.state(), ctrl.q, qd, tau)
        self.telemetry_sent += 1
        self._send(msg, droppable=True)

    # --- results ----------------------------------------------------------------------------------
    def pose_errors(self) -> dict[str, float]:
        pos, axis, roll = pose_errors(K.fk_unchecked(self.ctrl.q), self.true_target)
        return {"position": pos, "axis": axis, "roll": roll}

    def at_target(self) -> bool:
        """The final TCP at the true V-cut pose within the environment's tolerances."""
        e, pk = self.pose_errors(), self.pick
        return e["position"] <= pk.position_tolerance and e["axis"] <= pk.axis_tolerance and e["roll"] <= pk.roll_tolerance

    def success(self, time_limit: float | None = None) -> bool:
        """As the environment counts it: the pose reached on its control grid, before any hard
        contact and (with time_limit, s after the first segment) in time."""
        if self.reached_at is None:
            return False
        return time_limit is None or self.reached_at <= time_limit + 1e-9

    def report(self) -> dict[str, Any]:
        from policies.deploy.adapter import target_to_dict

        with self._lock:
            pk = self.pick
            err = self.pose_errors()
            return {
                "scene_seed": self.cfg.scene_seed,
                "mix": self.cfg.mix,
                "vision": self.cfg.vision,
                "occlusion_bucket": self.scene.occlusion.bucket,
                "occlusion": float(self.scene.occlusion.value),
                "config": _jsonable(asdict(self.cfg)),
                "sim_time": self.sim_time,
                "lag_max_s": self.lag_max,
                "sessions": self.events["handshake"],
                "segments": {
                    "applied": self.applied_count,
                    "rejected": int(sum(self.rejected.values())),
                    "rejected_by_reason": dict(self.rejected),
                },
                "frames": dict(self._reader.stats),
                "wire": dict(self._wire.stats),
                "baud": self._wire.baud(),
                "telemetry_sent": self.telemetry_sent,
                "events": dict(self.events),
                "faults": {"active": p.fault_names(self.faults), "seen": dict(self.faults_seen)},
                "internal_errors": list(self.internal_errors),
                "target": {
                    "reached": self.at_target(),
                    "final_errors": err,
                    "tolerances": {"position": pk.position_tolerance, "axis": pk.axis_tolerance, "roll": pk.roll_tolerance},
                    "reached_at": self.reached_at,
                    "success": self.success(pk.max_steps * pk.control_dt),
                    "contact": self.first_contact_at is not None,
                    "first_contact_at": self.first_contact_at,
                    "hard_contact_at": self.hard_contact_at,
                    "true_target": target_to_dict(self.true_target),
                    "camera_target": target_to_dict(self.camera_target),
                },
                "final_q": self.ctrl.q.tolist(),
                "energy_j": float(self.energy.sum()),
                "peak_torque": self.peak_torque.tolist(),
                "error": repr(self.error) if self.error is not None else None,
            }


# --- CLI ------------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m policies.deploy.emulator",
        description="STM32 lower-controller emulator on a pty: runs the protocol's segments on the MuJoCo arm. "
        "Prints 'PORT <path>' and 'TARGET <file>', serves until SIGINT/SIGTERM, then writes --out.",
    )
    ap.add_argument("--scene-seed", type=int, required=True, help="scene of DragonFruitPickEnv.reset(seed=S)")
    ap.add_argument("--mix", default="default", choices=sorted(MIXES), help="occlusion mix of the scene sampler")
    ap.add_argument("--vision", default="env", choices=("env", "perfect"), help="camera report: the env's noisy detection or the truth")
    ap.add_argument("--corrupt", type=float, default=0.0, help="per-byte corruption probability (both directions)")
    ap.add_argument("--drop", type=float, default=0.0, help="per-frame loss probability (both directions)")
    ap.add_argument("--latency", type=float, default=0.0, help="added latency per frame and direction [s]")
    ap.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per wall second (physics stays real)")
    ap.add_argument("--baud", type=int, default=None, help="line rate to emulate (default: what the host sets on the port)")
    ap.add_argument("--no-line-rate", action="store_true", help="do not pace bytes at the baud rate")
    ap.add_argument("--fault-seed", type=int, default=0, help="seed of the fault injection")
    ap.add_argument("--out", type=Path, default=Path("emulator_run.json"), help="run report written on exit")
    ap.add_argument("--target-out", type=Path, default=None, help="camera report for the host (default: next to --out)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        cfg = EmulatorConfig(
            scene_seed=args.scene_seed, mix=args.mix, vision=args.vision, time_scale=args.time_scale,
            corrupt=args.corrupt, drop=args.drop, latency=args.latency, line_rate=not args.no_line_rate,
            baud=args.baud, fault_seed=args.fault_seed,
        ).validate()  # fmt: skip
        em = Emulator(cfg)
    except (ValueError, RuntimeError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    target_out = args.target_out or args.out.with_name("emulator_target.json")
    em.write_target(target_out)
    done = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        done.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    em.start()
    print(f"PORT {em.port}", flush=True)
    print(f"TARGET {target_out}", flush=True)
    while not done.wait(0.2):
        if not em.running:
            break
    em.stop()
    rep = em.report()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rep, indent=1))
    t = rep["target"]
    print(
        f"emulator: {rep['segments']['applied']} segments applied, {rep['segments']['rejected']} rejected, "
        f"faults seen {rep['faults']['seen'] or 'none'}, V-cut pose {'reached' if t['reached'] else 'not reached'} "
        f"(position {t['final_errors']['position'] * 1000:.1f} mm); report {args.out}",
        flush=True,
    )
    return 1 if em.error is not None else 0


if __name__ == "__main__":
    sys.exit(main())
