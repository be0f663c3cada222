"""The emulator with the firmware core as the MCU's brain (EmulatorConfig(firmware="c"), `python -m
policies.deploy.emulator --firmware c`): the C core (policies/deploy/firmware/core, through c_core)
gets the bytes off the pty and decides everything the protocol decides (frames, replies, telemetry,
segments, stops, watchdog, faults); the emulator keeps the pty and its wire faults, the simulated arm,
the twin's camera and success verdict, and the run report.

Each 1 ms tick runs dp_core_tick; each physics step (2 ms) the arm follows the core's setpoint of
its last tick and the core reads the arm back (dp_core_feedback), as the board's motor bus would.
A frame is handed to the core before the first tick at or after it arrived. The watchdog counts the
core's ticks, controller time: at time_scale s it is s times the configured heartbeat periods, so that
it trips after the same wall time as the Python MCU's.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from typing import Any

import numpy as np
from cobs import cobs

from envs.robot.trapezoid import Segment
from policies.deploy import protocol as p
from policies.deploy.emulator.c_core import CCore
from policies.deploy.emulator.config import EmulatorConfig
from policies.deploy.emulator.mcu import Emulator
from policies.deploy.emulator.report import AppliedSegment


class _CoreStats:
    """Stands in for the Python MCU's FrameReader in the report: the core's receiver counters."""

    def __init__(self, core: CCore) -> None:
        self.core = core

    @property
    def stats(self) -> dict[str, int]:
        return self.core.stats()["rx"]


def _segment(d: dict[str, Any]) -> Segment:
    """The core's segment as planned (its float-float fields, as float64)."""
    f = {k: d[k] for k in ("x_q0", "x_v0", "x_q1", "x_ta", "x_td", "x_aa", "x_vc", "x_ad")}
    return Segment(f["x_q0"], f["x_v0"], f["x_q1"], d["duration"], f["x_ta"], f["x_td"], f["x_aa"], f["x_vc"],
                   f["x_ad"])  # fmt: skip


class CoreEmulator(Emulator):
    """Emulator whose MCU state machine is the C firmware core."""

    def __init__(self, config: EmulatorConfig | None = None, **overrides: Any) -> None:
        super().__init__(config, **overrides)
        cfg = self.cfg
        self.core = CCore(
            options={
                "firmware": cfg.firmware_build,
                "rx_buffer": cfg.rx_buffer,
                "queue_size": cfg.queue_size,
                "estop_decel": cfg.estop_decel,
                "watchdog_misses": cfg.watchdog_misses * cfg.time_scale,
                "tracking_limit": cfg.tracking_limit,
                "limit_margin": cfg.limit_margin,
                "over_torque_time": cfg.over_torque_time,
            }
        )
        self.core.set_hold(self.ctrl.hold)
        self.core.feedback(self.ctrl.q, self.ctrl.qd, self.ctrl.torque)
        self._reader = _CoreStats(self.core)  # type: ignore[assignment]
        self._per_step = max(1, int(round(self.dt / self.tick)))
        self._k = 0  # the core's ticks
        self._synced = 0

    # --- the loop ------------------------------------------------------------------------------------
    def _tick_at(self, wall: float) -> int:
        """The first tick at or after wall time `wall` (the one that serves a frame arriving then)."""
        return int(math.ceil((wall - self._wall0) * self.cfg.time_scale / self.tick - 1e-6))

    def _next_wake(self) -> int | None:
        """The physics step by which the loop must run: the core's next telemetry or watchdog tick, or
        a living twin's next camera frame."""
        due = -(-self.core.next_due // self._per_step)
        return due if self._next_gust is None else min(due, self._next_gust)

    def poll(self, now: float) -> None:
        """One pass: the frames due go to the core at their ticks, the ticks and physics up to now, the
        core's output onto the wire."""
        wire = self._wire
        for t_avail, data in wire.pop_due(now):
            self._run_ticks(self._tick_at(t_avail) - 1)
            with self._lock:
                self.core.rx(data)
        self._run_ticks(int(math.floor((now - self._wall0) * self.cfg.time_scale / self.tick + 1e-9)))
        wire.flush(now)

    def _run_ticks(self, target: int) -> None:
        if target <= self._k:
            return
        self.lag_max = max(self.lag_max, (target - self._k) * self.tick / self.cfg.time_scale)
        ctrl, core, per = self.ctrl, self.core, self._per_step
        while self._k < target:
            n = min(target - self._k, per - self._k % per)  # up to the next physics step
            with self._lock:
                core.tick(n)
                self._k += n
                self._collect()
                if self._k % per == 0:
                    q, qd = core.setpoint()
                    ctrl.hold = q  # what ctrl.setpoint() reports: the core's setpoint
                    stats = ctrl._advance_loop(1, q[None], qd[None], self._on_contact)
                    ctrl.time += self.dt
                    self.steps += 1
                    self.energy += stats.energy
                    np.maximum(self.peak_torque, stats.peak_torque, out=self.peak_torque)
                    core.feedback(ctrl.q, ctrl.qd, ctrl.torque)
                    self._gust()
                    if self._next_check is not None and self.steps >= self._next_check:
                        self._check_target()
                        self._next_check += self._ctrl_steps
                out = core.tx()
            if out:
                self._put(out)
        if self._k >= self._synced + 10:  # the counters, every 10 ticks (and for every report)
            with self._lock:
                self._sync()

    def _put(self, out: bytes) -> None:
        """The core's frames onto the wire (telemetry droppable when the line is busy, as in mcu)."""
        now = time.monotonic()
        for chunk in out.split(b"\x00")[:-1]:
            try:
                droppable = cobs.decode(chunk)[1] == p.MsgType.TELEMETRY
            except (cobs.DecodeError, IndexError):  # the core's own frames: cannot happen
                droppable = False
            self._wire.send(chunk + b"\x00", now, droppable)

    def _collect(self) -> None:
        """Segments the core started this tick: the applied log (and the episode's clock)."""
        started = self.core.applied()
        if not started:
            return
        config = self.core.config()
        for a in started:
            if self._first_seg_step is None:
                self.start_episode()
            d = a["segment"]
            mode = p.StartMode(a["mode"])
            cmd = p.SegmentCmd.to(d["target"], mode)
            self.applied.append(AppliedSegment(a["seq"], a["tick"] * self.tick, mode.name, cmd, _segment(d), config))
            self.applied_count += 1

    def _sync(self) -> None:
        """The Python MCU's counters (the report's fields) from the core's."""
        self._synced = self._k
        s = self.core.stats()
        events: Counter[str] = Counter(s["events"])
        events.update({f"nack_{k}": v for k, v in s["nacks"].items()})
        self.events = events
        self.rejected = Counter({k[len("SEGMENT_") :]: v for k, v in s["nacks"].items() if k.startswith("SEGMENT_")})
        self.faults_seen = Counter(s["faults_seen"])
        self.telemetry_sent = s["telemetry_sent"]
        self.faults = p.Fault(int(self.core.faults) & ~int(p.Fault.NOT_CONFIGURED))
        self.config = self.core.config()

    def state(self) -> p.McuState:
        """The state TELEMETRY reports: the core's."""
        with self._lock:
            return self.core.state

    def report(self) -> dict[str, Any]:
        """What the emulator ran (report.run_report), the core's counters as of now."""
        with self._lock:
            self._sync()
        return super().report()
