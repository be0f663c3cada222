"""The host's run loop: a policy drives the real (or emulated) lower controller over the link, one
control period at a time on the controller's clock (docs/protocol.md has the rules).

Each period: the newest TELEMETRY (q, qd); the environment's observation over the adapter's own
scene model of what the camera saw (envs.observation.Observer); the policy's action applied to the
joint target as the environment applies it; the gate; the target sent as a SEGMENT (IMMEDIATE,
newest wins), which the MCU plans from its own setpoint with the environment's motion law, so the
host predicts nothing and a lost segment only delays the motion. Policies see the adapter as their
RobotView (policies.base), like DragonFruitPickEnv. A WATCHDOG fault at rest is cleared up to
`watchdog_recoveries` times; an e-stop, a drive fault or INTERNAL ends the run.

With a live camera (host.live: one report per control period) each period first takes the newest
report, waiting up to `report_wait` for the frame that period expects (the run's first frame plus the
periods since); camera_target, seen_layout() and the observation (the live one, with the branch ages,
when the world's detection is "live") follow it. A period that acts on an older frame counts in
camera_late. A report that is bad or goes back in frames or time, or no new frame for more than
`max_stale_steps` control periods, stops the arm (AdapterError naming it) before anything is sent on it.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any, Callable

import mujoco
import numpy as np

from envs.jsonable import jsonable as _jsonable
from envs.observation import Observer
from envs.robot import params as P
from envs.robot.model import joint_ids
from envs.scene.orchard import Layout, SceneHandles, load_scene_model
from envs.target import Target
from envs.task import at_cut_pose, joint_target_step, pose_errors_at
from policies.base import Policy, world_env_version
from policies.deploy import protocol as p
from policies.deploy.camera_report import TargetError, target_to_dict
from policies.deploy.host.clock import McuClock
from policies.deploy.host.config import AdapterConfig
from policies.deploy.host.gate import Gate
from policies.deploy.host.sent import SentTargets
from policies.deploy.host.targets import TargetInfo, TargetSource
from policies.deploy.host.telemetry_log import TelemetryLog, joint_list
from policies.deploy.link import Link, LinkError, TelemetrySample

log = logging.getLogger(__name__)

N = P.N_JOINTS
#: Telemetry faults that end a run (the adapter clears WATCHDOG itself, ESTOP needs a person).
FATAL_FAULTS = p.DRIVE_FAULTS | p.Fault.INTERNAL


class AdapterError(RuntimeError):
    """The deployment cannot go on (policy failure, MCU fault, e-stop, no telemetry)."""


class CameraRefused(AdapterError):
    """A live camera report the host would not act on (bad, gone back, stale): the arm was stopped."""


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """The objects alive now (and those gc.freeze() adds inside the block) left out of the garbage
    collector's collections for the block. A full collection walks every object the process holds
    and stops every thread meanwhile, the link's heartbeat included: over a host's heap (the scene,
    the policy, torch: 270k objects) it took 176 ms, over the 150 ms (3 heartbeat periods) after
    which the MCU's watchdog stops the arm. Frozen, a collection walks only what the run itself
    allocates. Nested (the heap already frozen), the outer block unfreezes."""
    outer = gc.get_freeze_count() > 0
    gc.freeze()
    try:
        yield
    finally:
        if not outer:
            gc.unfreeze()


# --- the adapter ----------------------------------------------------------------------------------
class Adapter:
    """Runs a policy against the lower controller over a Link (see module docstring); target_source is
    a FileTarget, DictTarget or PoseTarget (read once), or a live camera's LiveTarget or LiveFileTarget
    (read each control period: host.live)."""

    def __init__(
        self, link: Link, policy: Policy, target_source: TargetSource, config: AdapterConfig | None = None
    ) -> None:
        self.link, self.policy, self.source = link, policy, target_source
        self.config = cfg = (config or AdapterConfig()).validate()
        self.pick = cfg.pick
        self.q_min, self.q_max, self.v_max, self.a_max = cfg.limits()
        self.gate = Gate(self.q_min, self.q_max)
        self.clock = McuClock(link.tick)
        self.targets = SentTargets()
        self._step_size = np.asarray(self.pick.action_step, float)
        self.max_steps = int(
            math.ceil((cfg.max_time or self.pick.max_steps * self.pick.control_dt) / self.pick.control_dt - 1e-9)
        )
        self.ctrl_ticks = int(round(self.pick.control_dt / link.tick))
        self.tel_ticks = max(1, int(round(link.telemetry_period / link.tick)))
        self.counters: Counter[str] = Counter()
        self.events: list[dict[str, Any]] = []
        self.policy_times: list[float] = []
        self.obs_times: list[float] = []
        self.info: TargetInfo | None = None
        self._q = np.zeros(N)
        self._qd = np.zeros(N)
        self._q_cmd = np.zeros(N)
        self.steps = 0
        self.latency = 0.0  # wall s, host -> MCU -> host (from the acknowledged requests)
        self.stop_event = threading.Event()
        self._cond = threading.Condition()
        self._latest: TelemetrySample | None = None
        self._latest_ticks = -1
        self._t0 = time.monotonic()
        self.log = TelemetryLog(cfg.log_path)
        self._nacks_seen: set[int] = set()
        self._stops_seen = 0
        self._recoveries = 0
        self._mcu_stopping = False
        self._begin_ticks: int | None = None  # controller tick at which the run began (begin())
        self._observer: Observer | None = None
        self._applied: Layout | None = None  # the layout last applied to the adapter's model
        self._stale = 0  # control periods in a row without a new live frame
        self._frame0 = 0  # the live camera's frame at begin(): step n expects frame _frame0 + n (+ periods missed)
        self._chain = link.on_telemetry
        link.on_telemetry = self._on_telemetry

    # --- RobotView -------------------------------------------------------------------------------
    @property
    def version(self) -> str:
        """The observation version: the policy's env_version (v0 for the baselines), v1 in a world with
        living-orchard options (PickConfig.living), as eval runs every policy there."""
        return world_env_version(self.policy, self.pick)

    @property
    def live(self) -> bool:
        """The source is a live camera (a report each control period: host.live)."""
        return bool(getattr(self.source, "live", False))

    @property
    def camera_target(self) -> Target:
        """The camera's cut pose of this run (RobotView); AdapterError before the run starts."""
        if self.info is None:
            raise AdapterError("no target yet: the camera target is read when the run starts")
        return self.info.target

    @property
    def q_cmd(self) -> np.ndarray:
        """The joint target the policy steers (RobotView), as the environment's q_cmd."""
        return self._q_cmd

    @property
    def control_dt(self) -> float:
        """Seconds per control period: one policy action (PickConfig.control_dt)."""
        return self.pick.control_dt

    @property
    def contact_rule(self) -> str:
        """What the arm may touch in this world (RobotView; PickConfig.contact)."""
        return self.pick.contact

    @property
    def step_size(self) -> np.ndarray:
        """Largest joint-target step per control period (PickConfig.action_step) [rad; J2 m]."""
        return self._step_size

    @property
    def q(self) -> np.ndarray:
        """Measured joint positions from the newest TELEMETRY [rad; J2 m]."""
        return self._q.copy()

    @property
    def qd(self) -> np.ndarray:
        """Measured joint velocities from the newest TELEMETRY [rad/s; J2 m/s]."""
        return self._qd.copy()

    def seen_layout(self) -> Layout:
        """The branches the camera reported (RobotView; a live camera's newest report); AdapterError
        before the run starts."""
        if self.info is None:
            raise AdapterError("no target yet")
        return self.info.layout

    # --- telemetry ---------------------------------------------------------------------------------
    def _on_telemetry(self, sample: TelemetrySample) -> None:
        ticks = self.clock.observe(sample.msg.tick, sample.t)
        self.log.add(sample.t - self._t0, ticks, sample.msg, self.counters)
        with self._cond:
            self._latest = sample
            self._latest_ticks = ticks
            self._cond.notify_all()
        if self._chain is not None:
            self._chain(sample)

    def _event(self, kind: str, **data: Any) -> None:
        ev = {
            "host_time": round(time.monotonic() - self._t0, 6),
            "mcu_time": round(self.clock.ticks * self.link.tick, 4),
            "step": self.steps,
            "kind": kind,
            **data,
        }
        self.events.append(ev)
        self.counters[kind] += 1
        if kind.endswith("clamp"):
            self.counters["clamps"] += 1
        log.info("%s %s", kind, data)

    def _period_due(self, tick: int) -> bool:
        """The control period starting at `tick` is due: its TELEMETRY is here, or it is overdue by a
        telemetry period on the controller's clock (that report was lost)."""
        if self._latest_ticks >= tick:
            return True
        if self.clock.span() < McuClock.CALIBRATION_SPAN:
            return False
        grace = self.link.telemetry_period + 0.01
        return self.clock.now() >= tick * self.link.tick + grace

    def _wait(
        self, cond: Callable[[TelemetrySample], bool], timeout: float, what: str, poll: float = 0.05
    ) -> TelemetrySample:
        """Block until the newest TELEMETRY satisfies cond; AdapterError/LinkError on trouble."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self.link.error is not None:
                    raise self.link.error
                s = self._latest
                if s is not None and cond(s):
                    return s
                now = time.monotonic()
                if self.stop_event.is_set():
                    raise _Stopped()
                if s is not None and now - s.t > self.config.no_telemetry_timeout:
                    raise AdapterError(f"no telemetry for {now - s.t:.1f} s on {self.link.url!r}")
                if now >= deadline:
                    raise AdapterError(f"timed out after {timeout:.1f} s waiting for {what}")
                self._cond.wait(min(poll, deadline - now))

    # --- session ---------------------------------------------------------------------------------
    def connect(self) -> None:
        """HANDSHAKE and CONFIG, retried as a whole (a lossy line may eat all 5 tries of one)."""
        cfg = p.Config(self.v_max, self.a_max, self.q_min, self.q_max)
        last: LinkError | None = None
        for _ in range(self.config.connect_tries):
            try:
                t0 = time.monotonic()
                self.link.handshake()
                t1 = time.monotonic()
                self.link.configure(cfg)
                t2 = time.monotonic()
                self.latency = min(t1 - t0, t2 - t1, 0.1)
                return
            except LinkError as e:
                if self.link.error is not None:
                    raise
                last = e
                self._event("connect_retry", error=str(e))
        assert last is not None
        raise last

    def _setup_observer(self, info: TargetInfo) -> None:
        """The seen scene in the adapter's own model (compiled once, then only moved): the branches
        the clearances measure to (the report's clearance layout, else its layout)."""
        if self._observer is None:
            model = load_scene_model(self.pick.physics_dt)
            self._model, self._data = model, mujoco.MjData(model)
            self._handles = SceneHandles(model)
            self._qadr, _ = joint_ids(model)
            live = self.pick.detection == "live" and self.version != "v0"
            self._observer = Observer(model, self._data, self._handles, self.version, live=live)
        if self._observer.live and info.ages is None:
            raise TargetError(
                f"{info.source}: the world's camera is live (detection='live'): its reports need camera.branch_ages"
            )
        layout = info.clearance if info.clearance is not None else info.layout
        if layout is self._applied:
            return
        handles = self._handles
        if len(layout.branches) > len(handles.branch_mocap):
            raise TargetError(
                f"the target's layout has {len(layout.branches)} branches, the model holds {len(handles.branch_mocap)}"
            )
        handles.apply(self._data, layout)
        self._applied = layout
        self._visible = handles.branch_geoms[: len(layout.branches)].ravel().astype(int)

    def observe(self) -> np.ndarray:
        """The environment's observation vector for the current telemetry and target."""
        assert self._observer is not None and self.info is not None
        self._data.qpos[self._qadr] = self._q
        mujoco.mj_kinematics(self._model, self._data)
        time_left = max(0.0, 1.0 - self.steps / self.pick.max_steps)
        i = self.info
        return self._observer.build(
            self._q, self._qd, self._q_cmd, i.target, i.valid, i.age, self._visible, time_left, seen=i.layout,
            ages=i.ages if self._observer.live else None,
        )  # fmt: skip

    def run(self, until: Callable[[], bool] | None = None) -> dict[str, Any]:
        """Connect, read the target, then one policy step per control period until max_time, until()
        or stop_event. On any failure the arm is stopped before the error is raised."""
        with frozen_heap():  # no collection over the whole heap while the watchdog is armed
            return self._run(until)

    def _run(self, until: Callable[[], bool] | None) -> dict[str, Any]:
        self.log.open()
        t_start = time.monotonic()
        ended = "max_time"
        try:
            self.connect()
            self._wait(lambda s: True, self.config.start_timeout, "the first telemetry")
            s = self._wait_start()
            self.begin(s)
            gc.freeze()  # what the policy's reset and the observer allocated, too
            # the grid starts at a report that arrives while the host is idle (so, read on time)
            self._wait(
                lambda s, t=self._latest_ticks: self._latest_ticks > t, self.config.no_telemetry_timeout, "telemetry"
            )
            next_tick = self._latest_ticks + 1
            first = True
            bar = _progress(self.max_steps, self.config.progress)
            while self.steps < self.max_steps:
                if until is not None and until():
                    ended = "until"
                    break
                s = self._wait(
                    lambda s, t=next_tick: self._period_due(t),
                    self.config.no_telemetry_timeout + 1,
                    "telemetry",
                    poll=0.002,
                )
                ticks = self._latest_ticks
                if ticks < next_tick:
                    self.counters["late_telemetry_steps"] += 1  # its report was lost: act on the newest
                self.step(s)
                bar.update(1)
                if first:
                    next_tick, first = ticks, False
                next_tick += self.ctrl_ticks
                # a step that came late (the host stalled, reports were lost) does not make the next
                # ones come early: periods already past by a telemetry period are skipped
                now = max(self._latest_ticks, int(self.clock.now() / self.link.tick))
                while next_tick + self.tel_ticks <= now:
                    next_tick += self.ctrl_ticks
                    self.counters["periods_missed"] += 1
                self.log.flush()
            bar.close()
            if ended == "max_time" and self.config.settle:
                try:
                    s = self._wait(
                        lambda s: s.msg.state != p.McuState.MOVING and self._at_rest(s),
                        self.config.settle_timeout,
                        "the arm to settle",
                    )
                    self._take(s)
                except AdapterError as e:
                    self._event("settle_timeout", error=str(e))
        except _Stopped:
            ended = "stopped"
            self._safe_stop()
        except BaseException:
            self._safe_stop()
            raise
        finally:
            self.log.close(self.events)
        return self.summary(ended, time.monotonic() - t_start)

    def begin(self, s: TelemetrySample) -> None:
        """Start an episode from TELEMETRY of the arm at rest: read the target (IK from there when
        the source has no joint goal), build the seen scene, reset the policy."""
        self._take(s)
        self._begin_ticks = self._latest_ticks
        self.info = self.source.get(self._q)
        self._setup_observer(self.info)
        self._stale = 0
        self._frame0 = self.info.frame or 0
        self._q_cmd = np.clip(self._q.copy(), self.q_min, self.q_max)
        self._stops_seen = self.link.stats["stop_sent"]
        self.steps = 0
        try:
            self.policy.reset(self)
        except Exception as e:  # noqa: BLE001
            raise AdapterError(
                f"policy {getattr(self.policy, 'name', '?')} failed in reset: {type(e).__name__}: {e}"
            ) from e
        # warm up what the first period runs (first calls are slow), so that it starts on time
        self.observe()
        p.encode(p.SegmentCmd.to(self._q_cmd), 1)

    def _safe_stop(self) -> None:
        if self.link.error is None:
            try:
                self.link.stop()
                self.counters["stops"] += 1
            except LinkError:
                pass

    def _take(self, s: TelemetrySample) -> None:
        self._q = np.asarray(s.msg.q, float)
        self._qd = np.asarray(s.msg.qd, float)

    def _at_rest(self, s: TelemetrySample) -> bool:
        m = s.msg
        return m.state == p.McuState.IDLE and float(np.max(np.abs(m.qd))) < self.config.rest_speed

    # --- one control period -----------------------------------------------------------------------
    def step(self, s: TelemetrySample) -> None:
        """One control period from TELEMETRY s: observe, act, gate, send the target."""
        self._take(s)
        self._supervise(s)
        if self.live:
            self._read_camera(wait=self.steps > 0)
        t0 = time.perf_counter()
        obs = self.observe()
        t1 = time.perf_counter()
        try:
            action = self.policy.act(obs)
        except Exception as e:  # noqa: BLE001
            raise AdapterError(f"policy {getattr(self.policy, 'name', '?')} failed: {type(e).__name__}: {e}") from e
        t2 = time.perf_counter()
        self.obs_times.append(t1 - t0)
        self.policy_times.append(t2 - t1)
        self.steps += 1
        a = self.gate.finite_action(action)
        if a is None:
            self._event(
                "nonfinite_action",
                action=_jsonable(np.asarray(action, dtype=object).tolist()) if _listable(action) else repr(action),
            )
            self._command_stop("non-finite action")
            return
        update = joint_target_step(self._q_cmd, a, self._step_size)  # the environment's update (envs.task)
        if np.any(update.action_clipped):
            self._event("action_clamp", joints=joint_list(update.action_clipped), action=a.tolist())
        raw = update.raw
        target, clipped = self.gate.clamp_target(update.q_cmd)
        clipped |= update.range_clipped
        if np.any(clipped):
            self._event(
                "position_clamp",
                joints=joint_list(clipped),
                requested=raw[clipped].tolist(),
                sent=target[clipped].tolist(),
            )
        self._q_cmd = target
        self._send_toward(target, s)

    def _read_camera(self, wait: bool = True) -> None:
        """This period's live report: the newest, waiting up to report_wait (controller s) for the
        frame this period expects (`wait`; the run's first frame plus the periods since: steps and
        periods missed), a period on an older one counted in camera_late; AdapterError, the arm to be
        stopped, on a bad report, one that goes back, or no new frame for more than max_stale_steps
        control periods."""
        src, cfg, last = self.source, self.config, self.info
        assert last is not None and last.frame is not None
        expected = self._frame0 + self.steps + self.counters["periods_missed"]
        deadline = time.monotonic() + (cfg.report_wait / self.clock.rate() if wait else 0.0)
        try:
            info = src.get(self._q)
            while info.frame < expected and (left := deadline - time.monotonic()) > 0:
                src.wait_newer(expected - 1, left)
                info = src.get(self._q)
            if info.frame < last.frame or (info.time is not None and last.time is not None and info.time < last.time):
                raise TargetError(
                    f"{info.source}: frame {info.frame} (t = {info.time} s) came after frame {last.frame} "
                    f"(t = {last.time} s): the camera went back (restarted?)"
                )
            if wait and info.frame < expected:
                self.counters["camera_late"] += 1
            if info.frame == last.frame and wait:
                self._stale += 1
                if self._stale > cfg.max_stale_steps:
                    raise TargetError(
                        f"{info.source}: stale, no new frame for {self._stale} control periods (still frame "
                        f"{info.frame}, t = {info.time} s; frame {expected} expected), at most {cfg.max_stale_steps}"
                    )
            elif info.frame > last.frame:
                self._stale = 0
            self._setup_observer(info)
        except TargetError as e:
            self._event("camera_error", error=str(e))
            raise CameraRefused(f"camera report refused, arm stopped: {e}") from None
        self.info = info

    def _recover(self, s: TelemetrySample) -> bool:
        """E-stop and drive faults end the run; a WATCHDOG fault at rest (the link went quiet for a
        moment) is cleared, up to watchdog_recoveries times. True if a CLEAR was sent."""
        m = s.msg
        faults = p.Fault(m.fault_bits & 0xFFFF)
        if faults & p.Fault.ESTOP or m.state == p.McuState.ESTOPPED:
            raise AdapterError("the lower controller is e-stopped: CLEAR it by hand before a new run")
        if faults & FATAL_FAULTS:
            raise AdapterError(f"lower controller fault {p.fault_names(faults & FATAL_FAULTS)}: arm stopped")
        if not (faults & p.Fault.WATCHDOG and m.state == p.McuState.FAULT):
            return False
        if self._recoveries >= self.config.watchdog_recoveries:
            raise AdapterError(f"watchdog fault {self._recoveries + 1} times: the link keeps going quiet")
        self._recoveries += 1
        self._event("watchdog_clear", n=self._recoveries)
        try:
            self.link.clear()
        except LinkError as e:
            if self.link.error is not None:
                raise
            self._event("clear_failed", error=str(e))  # tried again with the next report
        return True

    def _wait_start(self) -> TelemetrySample:
        """The arm at rest (recovering a watchdog fault from a slow start) and the clock calibrated."""
        deadline = time.monotonic() + self.config.start_timeout
        while True:
            s = self._wait(
                lambda s, t=self._latest_ticks: self._latest_ticks > t,
                self.config.no_telemetry_timeout + 1,
                "telemetry",
            )
            if self._at_rest(s) and self.clock.span() >= McuClock.CALIBRATION_SPAN:
                return s
            self._recover(s)
            if time.monotonic() > deadline:
                m = s.msg
                raise AdapterError(
                    f"timed out after {self.config.start_timeout:.1f} s waiting for the arm to be at rest "
                    f"(state {p.McuState(m.state).name}, faults {p.fault_names(m.fault_bits)}, "
                    f"max |qd| {float(np.max(np.abs(m.qd))):.3g})"
                )

    def _supervise(self, s: TelemetrySample) -> None:
        """React to what TELEMETRY and the link say: stops, faults, NACKs, which target runs."""
        m = s.msg
        faults = p.Fault(m.fault_bits & 0xFFFF)
        stops = self.link.stats["stop_sent"]
        if stops != self._stops_seen:
            self._stops_seen = stops
            self._event("link_stop", reason="the link sent STOP (stale telemetry)")
        stopping = m.state == p.McuState.STOPPING or bool(faults & p.LATCHED_FAULTS)
        if stopping and not self._mcu_stopping:
            self._event("mcu_stopping", state=p.McuState(m.state).name, faults=p.fault_names(faults))
        self._mcu_stopping = stopping
        self._recover(s)
        for f in list(self.link.nacks):
            nack = f.msg
            if f.seq in self._nacks_seen or not isinstance(nack, p.Nack):
                continue
            self._nacks_seen.add(f.seq)
            if nack.ack_type == p.MsgType.SEGMENT and self.targets.reject(nack.ack_seq):
                self.counters["nacks"] += 1
                self._event("nack", seq=nack.ack_seq, reason=nack.reason.name)
        self.targets.confirm(m.last_applied_seq)
        self.counters["segments_unconfirmed"] = self.targets.unconfirmed

    def _command_stop(self, why: str) -> None:
        self._event("stop", reason=why)
        self._safe_stop()

    def _send_toward(self, target: np.ndarray, s: TelemetrySample) -> None:
        """Send the target; the MCU plans the segment to it from its own setpoint."""
        cmd = p.SegmentCmd.to(target)
        try:
            seq = self.link.send_segment(cmd)
        except LinkError:
            if self.link.error is not None:
                raise
            self.counters["stale_skips"] += 1  # telemetry stale: the link is stopping the arm
            return
        self.targets.record(seq, np.asarray(cmd.q1, float))
        self.counters["segments_sent"] += 1

    # --- results ---------------------------------------------------------------------------------------
    def estimate_errors(self) -> dict[str, float] | None:
        """Pose errors of the measured TCP against the camera's target (what the host can know)."""
        if self.info is None:
            return None
        return pose_errors_at(self._q, self.info.target)._asdict()

    def summary(self, ended: str = "", wall: float = 0.0) -> dict[str, Any]:
        """The run's summary (counters, events, timings, final state, the link's statistics) as JSON-ready data."""
        pt = np.array(self.policy_times) if self.policy_times else np.zeros(1)
        ot = np.array(self.obs_times) if self.obs_times else np.zeros(1)
        err = self.estimate_errors()
        pk = self.pick
        reached = err is not None and at_cut_pose(err, pk)
        return {
            "policy": getattr(self.policy, "name", type(self.policy).__name__),
            "ended": ended,
            "steps": self.steps,
            "wall_s": wall,
            "run_time_s": (self.clock.ticks - self._begin_ticks) * self.link.tick
            if self._begin_ticks is not None
            else 0.0,
            "mcu_uptime_s": self.clock.ticks * self.link.tick,
            "clock_rate": self.clock.rate(),
            "latency_s": self.latency,
            "counters": dict(self.counters),
            "events": dict(Counter(e["kind"] for e in self.events)),
            "policy_time_ms": {
                "mean": float(pt.mean() * 1e3),
                "p95": float(np.percentile(pt, 95) * 1e3),
                "max": float(pt.max() * 1e3),
            },
            "obs_time_ms": {"mean": float(ot.mean() * 1e3), "p95": float(np.percentile(ot, 95) * 1e3)},
            "final_q": self._q.tolist(),
            "q_cmd": self._q_cmd.tolist(),
            # the target telemetry last confirmed the MCU runs (None before any): q_cmd unless the last
            # segments were lost on the wire
            "mcu_target": None if (t := self.targets.running()) is None else t.tolist(),
            "target_source": self.info.source if self.info else None,
            "camera_target": target_to_dict(self.info.target) if self.info else None,
            "camera_frame": self.info.frame if self.info else None,
            "estimated_errors": err,
            "estimated_reached": bool(reached),
            "link": {"stats": dict(self.link.stats), "decoder": dict(self.link.decoder.stats)},
            "log": str(self.config.log_path) if self.config.log_path else None,
        }


class _Stopped(Exception):
    """stop_event was set while waiting."""


def _progress(total: int, enabled: bool):
    if enabled:
        try:
            from tqdm import tqdm

            return tqdm(total=total, desc="deploy", unit="step", leave=False)
        except ImportError:
            pass
    return _NoBar()


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _listable(x: Any) -> bool:
    try:
        np.asarray(x, dtype=object).tolist()
        return True
    except Exception:  # noqa: BLE001
        return False
