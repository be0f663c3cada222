"""The STM32F407 lower controller's stand-in: the MCU state machine of docs/protocol.md (handshake,
config, newest-wins segments planned from its own setpoint, queue, stop, latched e-stop, watchdog,
fault bits, telemetry) over a real pty, driving the simulated arm of the digital twin in real time
or faster (`time_scale`), in a background thread (or by hand: begin() then poll()).

The scene of `scene_seed` is exactly DragonFruitPickEnv.reset(seed=S)'s with the same mix, and the
camera's report is the environment's detection at reset (or the truth with vision "perfect"), so a
deployment can be compared with the simulation scene by scene. Clocks: the controller clock (tick
counter, segment times, telemetry) is simulated time, `time_scale` times the wall clock; the
watchdog counts wall time, since the host's heartbeat is wall-clock paced.

A living twin (EmulatorConfig.world) holds its reset state until the first segment starts (nothing
moves: no wind yet, the cladodes gravity-compensated at rest); from there, on the env's control grid,
the wind blows, the true cut pose follows the fruit and the camera (emulator.camera.TwinCamera)
makes a report each period, published to `reports` (and rewritten to `report_file` when set).
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from collections import Counter, deque
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from envs.config import PickConfig, VisionConfig
from envs.robot import params as P
from envs.robot.trapezoid import Segment, plan
from envs.target import Target
from envs.task import World, at_cut_pose, episode_rng, is_success, pose_errors_at
from policies.deploy import protocol as p
from policies.deploy.camera_report import report_dict
from policies.deploy.emulator.camera import TwinCamera
from policies.deploy.emulator.checks import FrameReader, config_refusal, limit_violation
from policies.deploy.emulator.config import (
    APPLIED_LOG,
    HOST_TYPES,
    N_JOINTS,
    POS_ATOL,
    URGENT,
    EmulatorConfig,
)
from policies.deploy.emulator.report import AppliedSegment, run_report
from policies.deploy.emulator.wire import Wire
from policies.deploy.live_report import ReportBox, write_report


# --- the emulator ---------------------------------------------------------------------------------
class Emulator:
    """The MCU stand-in: a pty, a scene, a LowerController and the protocol. Use start()/stop() or as
    a context manager; `port` is the path the host opens. With firmware "c" the instance is a
    c_mcu.CoreEmulator: the C firmware core decides the protocol, this class keeps the pty and the arm."""

    def __new__(cls, config: EmulatorConfig | None = None, **overrides: Any) -> Emulator:
        """An Emulator, or a CoreEmulator for firmware "c"."""
        if cls is Emulator and overrides.get("firmware", (config or EmulatorConfig()).firmware) == "c":
            from policies.deploy.emulator.c_mcu import CoreEmulator

            return super().__new__(CoreEmulator)
        return super().__new__(cls)

    def __init__(self, config: EmulatorConfig | None = None, **overrides: Any) -> None:
        cfg = config if config is not None else EmulatorConfig()
        if overrides:
            cfg = EmulatorConfig(**{**asdict(cfg), **overrides})
        self.cfg = cfg.validate()
        # vision "env": the environment's camera (the world's, where it sets one); "perfect": the truth
        perfect = {"vision": VisionConfig.perfect()} if cfg.vision == "perfect" else {}
        self.pick = PickConfig.with_fields(cfg.pick_config(), perfect)
        # The environment's own episode world (envs.task.World): the scene and the camera's report
        # equal DragonFruitPickEnv.reset(seed=scene_seed)'s; the generator goes on as the env's
        # np_random does (the camera's jitter and dropouts each period).
        rng = episode_rng(cfg.scene_seed)
        self.world = world = World(self.pick, exact_ik=cfg.env_version != "v0")
        world.reset(rng)
        assert world.episode is not None and world.camera.report is not None
        self.scene = world.episode.scene
        self.model, self.data, self.handles = world.model, world.data, world.handles
        self.ctrl = world.controller
        if cfg.physics_dt is not None:
            self.model.opt.timestep = self.ctrl.dt = cfg.physics_dt
        self.dt = float(self.model.opt.timestep)
        self.tick = float(self.ctrl.tick)
        # The motion law's first call in a process loads its compiled code (~0.3 s): here, before the
        # port opens, not on the first SEGMENT, where it stalled the loop past the watchdog.
        hold = np.clip(self.ctrl.hold, P.JOINT_LOWER, P.JOINT_UPPER)
        plan(hold, hold, v0=np.zeros(N_JOINTS), tick=self.tick).sample(0.0)
        cam = world.camera.report
        self.camera_target = Target(*(np.array(x, float) for x in (cam.point, cam.approach, cam.roll_ref, cam.q)))
        self.seen_layout = world.episode.seen_layout()
        self._ctrl_steps = int(round(self.pick.control_dt / self.dt))
        #: a living twin's episode grid (wind, true target, camera): set when the first segment starts
        self._next_gust: int | None = None
        #: the living twin's camera, its reports (one per control period) and the file it rewrites
        self.camera = TwinCamera(world, rng, self.pick) if cfg.world is not None else None
        self.reports = ReportBox()
        self.report_file: Path | None = None
        # pty
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._wire = Wire(self._master, self._slave, cfg)
        self._reader = FrameReader()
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
        self.unseen_contact_at: float | None = None  # first contact with a branch the camera missed
        self._contact_window = False
        self.energy = np.zeros(N_JOINTS)
        self.peak_torque = np.zeros(N_JOINTS)
        self.error: BaseException | None = None
        #: exceptions the loop caught (each stopped the arm, fault INTERNAL): the newest 100; all are
        #: counted in events["internal_error"]
        self.internal_errors: deque[str] = deque(maxlen=100)
        self._lock = threading.RLock()
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        if self.camera is not None:
            self._publish()  # frame 0: the reset frame, held until the episode starts

    @property
    def true_target(self) -> Target:
        """The true cut pose now (it follows the fruit where a swaying cladode carries it)."""
        return self.world.episode.true_target

    def start_episode(self) -> None:
        """The episode's clock starts (the MCU calls it when the first segment starts; a test driving
        poll() by hand may call it): elapsed and the success test's control grid from here, and in a
        living twin the wind's and the camera's, as DragonFruitPickEnv's from its reset."""
        self._first_seg_step = self.steps
        self._next_check = self.steps + self._ctrl_steps
        if self.camera is not None:
            self._next_gust = self._next_check
            self.world.before_period(self.pick.control_dt)

    def _gust(self) -> None:
        """At a control-grid step of a living twin: the true cut pose follows the fruit, the camera
        makes its report and the wind moves on, as the environment does between its steps."""
        if self._next_gust is not None and self.steps >= self._next_gust:
            self.world.after_period()
            self.camera.step()  # _next_gust is set only where there is a camera (start_episode)
            self._publish()
            self.world.before_period(self.pick.control_dt)
            self._next_gust += self._ctrl_steps

    def _publish(self) -> None:
        """The camera's report now into `reports` (and `report_file`)."""
        rep = self.camera.report(self.sim_time, source="emulator", scene_seed=self.cfg.scene_seed,
                                 world=self.cfg.world, mix=self.pick.mix, vision=self.cfg.vision)  # fmt: skip
        self.reports.publish(rep)
        path = self.report_file  # read once: a test or the CLI may unset it from another thread
        if path is not None:
            write_report(path, rep)

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> Emulator:
        """Run the MCU loop in a background thread; returns self."""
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
        """The loop thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def sim_time(self) -> float:
        """Controller time since the start [s] (physics steps times their length)."""
        return self.steps * self.dt

    @property
    def elapsed(self) -> float | None:
        """Simulated seconds since the first segment started (the episode's clock), None before."""
        return None if self._first_seg_step is None else (self.steps - self._first_seg_step) * self.dt

    # --- the twin's camera -----------------------------------------------------------------------
    def twin(self) -> dict[str, Any]:
        """The camera's report for the host (policies.deploy.camera_report's format): the reset
        detection, or a living twin's newest live report."""
        if self.camera is not None:
            return {**self.reports.latest(), "port": self.port}
        return report_dict(self.camera_target, self.seen_layout, source="emulator", scene_seed=self.cfg.scene_seed,
                           mix=self.pick.mix, vision=self.cfg.vision, port=self.port)  # fmt: skip

    def write_target(self, path: str | Path) -> Path:
        """Write the camera's report atomically (a host may read it any time)."""
        return write_report(path, self.twin())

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
            if (wake := self._next_wake()) is not None:
                due = min(due, self._wall0 + wake * self.dt / self.cfg.time_scale)
            if (deadline := self._watchdog_deadline()) is not None:
                due = min(due, deadline)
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

    def _next_wake(self) -> int | None:
        """The physics step the loop must run by (the next telemetry, or a living twin's next camera
        frame, due on the control grid), None: no such deadline."""
        due = [s for s in (self._next_tel, self._next_gust) if s is not None]
        return min(due) if due else None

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
        last_urgent = max(
            (i for i, (_, it) in enumerate(items) if isinstance(it, p.Frame) and isinstance(it.msg, URGENT)), default=-1
        )
        for i, (t_avail, item) in enumerate(items):
            if i < last_urgent and isinstance(item, p.Frame) and isinstance(item.msg, p.SegmentCmd):
                self.events["segment_superseded_by_stop"] += 1  # a stop behind it in the same burst wins
                continue
            self._run_until(t_avail)
            with self._lock:
                self._guarded(self._handle, item, t_avail)
        self._run_until(now)
        wire.flush(now)

    def _run_until(self, wall: float) -> None:
        """Physics up to wall time `wall`; a watchdog deadline on the way trips at its own time, so a
        late pass (a loaded host, a frame arriving after the silence) cannot mask it."""
        deadline = self._watchdog_deadline()
        if deadline is not None and deadline < wall:
            self._guarded(self._advance_to, self._sim_step_at(deadline))
            with self._lock:
                self._guarded(self._watchdog, deadline + 1e-9)
        self._guarded(self._advance_to, self._sim_step_at(wall))
        with self._lock:
            self._guarded(self._watchdog, wall)

    def _watchdog_deadline(self) -> float | None:
        """Wall time the watchdog trips unless a valid frame arrives (None: not armed or tripped)."""
        if self._wd_last is None or self.faults & p.Fault.WATCHDOG:
            return None
        return self._wd_last + self.cfg.watchdog_misses * self.hb_period

    def _guarded(self, fn: Any, *args: Any) -> None:
        """Run one part of the loop; an exception stops the arm with fault INTERNAL."""
        try:
            fn(*args)
        except Exception as e:  # noqa: BLE001 - the firmware's fail-safe: stop, latch, report, go on
            with self._lock:
                self.events["internal_error"] += 1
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
            for b in (self._next_tel, self._next_check, self._next_gust):
                if b is not None and b > self.steps:
                    n = min(n, b - self.steps)
            if self._queued:
                n = 1  # a queued segment may start at any step: know which step
            with self._lock:
                self._physics(n)
                self._gust()  # before telemetry: the report of a period is out before its telemetry
                if self._next_tel is not None and self.steps >= self._next_tel:
                    self._telemetry()
                    self._next_tel += self.tel_steps
                if self._next_check is not None and self.steps >= self._next_check:
                    self._check_target()
                    self._next_check += self._ctrl_steps

    def _physics(self, n: int) -> None:
        ctrl = self.ctrl
        stats = ctrl.advance(n * self.dt, on_contact=self._on_contact)
        self._tick_clock()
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

    def _tick_clock(self) -> None:
        """The segment's clock in whole ticks, as the firmware counts it (docs/protocol.md: t from the
        integer tick count). The controller sums its steps in floating point; past about 1 s the sum
        falls a few ulp short of the duration, and the segment (and STOPPING or MOVING in telemetry,
        and the start of the next queued one) ran one physics step past its last tick."""
        ctrl = self.ctrl
        seg = ctrl.segment
        if seg is None:
            return
        ctrl.t_seg = round(ctrl.t_seg / self.tick) * self.tick
        if ctrl.t_seg >= seg.duration - 1e-6 * self.tick:
            ctrl.hold = seg.q1.copy()
            ctrl.segment = ctrl.queue.popleft() if ctrl.queue else None
            ctrl.t_seg = 0.0

    def _on_contact(self) -> bool:
        """After a physics step with contacts: the arm touching the world, classified as the
        environment classifies it (envs.task.ArmContacts); first_contact_at is any contact's, an
        allowed push under the gentle rule included."""
        c = self.world.contacts.classify()
        if c is None:
            return False
        if c.hard and self.hard_contact_at is None:
            self.hard_contact_at = self.sim_time
        if c.unseen and self.unseen_contact_at is None:
            self.unseen_contact_at = self.sim_time
        self._contact_window |= c.blocks  # the gentle rule's allowed pushes do not block success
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
            if is_success(pose_errors_at(self.ctrl.q, self.true_target), self.pick, contact=self._contact_window):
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
            try:
                self._stop(decel=1.0)
            finally:  # answered even if braking failed (the loop's guard then stops and faults)
                self._ack(seq, msg.TYPE)
        elif isinstance(msg, p.EStop):
            self.events["estop"] += 1
            if not self.faults & p.Fault.ESTOP:
                self.faults_seen["ESTOP"] += 1
            self.faults |= p.Fault.ESTOP
            try:
                self._stop(decel=self.cfg.estop_decel)
            finally:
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
        self._send(p.HandshakeAck(ack_seq=seq, n_joints=N_JOINTS, tick=self.tick, firmware=self.cfg.firmware_build))

    def _configure(self, seq: int, msg: p.Config) -> None:
        if not self.session:
            self._nack(seq, msg.TYPE, p.NackReason.NOT_READY)
            return
        if msg.joint_count != N_JOINTS:
            self._nack(seq, msg.TYPE, p.NackReason.BAD_JOINT_COUNT)
            return
        refusal = config_refusal(msg, self.ctrl.hold, self.ctrl.idle)
        if refusal is not None:
            self._nack(seq, msg.TYPE, refusal)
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
        self.faults &= ~p.LATCHED_FAULTS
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
        if self.faults & p.LATCHED_FAULTS:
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
            self.start_episode()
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
        deadline = self._watchdog_deadline()
        if deadline is not None and now > deadline:
            if self.ctrl.idle:
                self.events["watchdog_at_rest"] += 1  # the host went quiet with the arm at rest (its run ended)
            self.events["watchdog"] += 1
            self._raise_fault(p.Fault.WATCHDOG)

    def state(self) -> p.McuState:
        """The state TELEMETRY reports: ESTOPPED, STOPPING, FAULT, MOVING or IDLE, in that priority."""
        ctrl = self.ctrl
        if self.faults & p.Fault.ESTOP:
            return p.McuState.ESTOPPED
        if self._stop_seg is not None and ctrl.segment is self._stop_seg:
            return p.McuState.STOPPING
        if self.faults & p.LATCHED_FAULTS:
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
        """The measured TCP against the true cut pose: position [m], axis and roll [rad]."""
        return pose_errors_at(self.ctrl.q, self.true_target)._asdict()

    def at_target(self) -> bool:
        """The final TCP at the true V-cut pose within the environment's tolerances."""
        return at_cut_pose(pose_errors_at(self.ctrl.q, self.true_target), self.pick)

    def success(self, time_limit: float | None = None) -> bool:
        """As the environment counts it: the pose reached on its control grid, before any hard
        contact and (with time_limit, s after the first segment) in time."""
        if self.reached_at is None:
            return False
        return time_limit is None or self.reached_at <= time_limit + 1e-9

    def report(self) -> dict[str, Any]:
        """What the emulator ran (report.run_report), taken under the loop's lock."""
        with self._lock:
            return run_report(self)
