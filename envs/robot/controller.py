"""The simulated STM32 lower controller: runs trapezoid segments on the MuJoCo arm through the
position servos at the physics rate and reads back q, qd, torque and power like the HCA motors.

The same class serves the environment, the paper's experiment and the serial emulator, so what is
trained is what the real controller runs.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from envs.robot import params as P
from envs.robot.model import joint_ids, torque_sensor_adr
from envs.robot.trapezoid import Segment, brake, plan


@dataclass
class Record:
    """Per-physics-step feedback, appended while `recording` is on."""

    t: list = field(default_factory=list)
    q: list = field(default_factory=list)
    qd: list = field(default_factory=list)
    tau: list = field(default_factory=list)
    q_set: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """Stacked arrays, plus joint power tau * qd [W]."""
        out = {k: np.asarray(getattr(self, k)) for k in ("t", "q", "qd", "tau", "q_set")}
        out["power"] = out["tau"] * out["qd"]
        return out


@dataclass
class StepStats:
    """What one `advance` call saw: energy [J] per joint, peak |torque|, and the step callback's flag.
    `sensordata` holds every physics step's sensors (steps x nsensordata) when the period ran as one
    rollout (a view, valid until the next advance), else None."""

    energy: np.ndarray
    peak_torque: np.ndarray
    flagged: bool = False
    sensordata: np.ndarray | None = None


#: What a rollout sets before each physics step: the servo setpoints (ctrl, first) and the mocap bodies
#: (held, so the rollout does not reset them to the model's defaults).
_S = mujoco.mjtState
_CONTROL_SPEC = int(_S.mjSTATE_CTRL | _S.mjSTATE_MOCAP_POS | _S.mjSTATE_MOCAP_QUAT)
_FULL = _S.mjSTATE_FULLPHYSICS


class LowerController:
    """Trajectory mode (segments, re-planned from the moving setpoint) and a step mode (the servo
    target jumps, as in the paper's non-trajectory comparison)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        v_max: np.ndarray = P.V_MAX,
        a_max: np.ndarray = P.A_MAX,
        tick: float = P.CONTROL_TICK,
    ):
        self.model, self.data = model, data
        self.v_max, self.a_max, self.tick = np.asarray(v_max, float), np.asarray(a_max, float), tick
        self.qadr, self.dadr = joint_ids(model)
        # the arm's joints are contiguous in every model built here: slices avoid fancy-index copies
        self._qsl = _as_slice(self.qadr)
        self._sl = _as_slice(self.dadr)
        self.dt = model.opt.timestep
        self.queue: deque[Segment] = deque()
        self.segment: Segment | None = None
        self.t_seg = 0.0
        self.hold = P.Q_PRE_PICK.copy()
        self.step_mode = False
        self.step_target, self.step_speed = self.hold.copy(), None
        self.recording = False
        self.record = Record()
        self.time = 0.0
        # slices where contiguous: a fancy index would give the per-step arrays Fortran order, and
        # numpy's sum over steps would then round differently from the step-by-step path
        self._tau_adr = _as_slice(torque_sensor_adr(model))
        self._rollout: mj_rollout.Rollout | None = None  # made on first use (one per controller, no threads)
        self._period: Period | None = None  # the rollout's buffers, reused
        self._saved: Period | None = None  # the last period run as a rollout (rewind)
        self._ticks = np.zeros(0)  # dt * (1 .. n): a period's sample times after its start
        self._last_set: tuple | None = None  # (segment, t_seg, q, qd): the setpoint the last period ended on

    # -- state ----------------------------------------------------------------------------------
    def reset(self, q: np.ndarray) -> None:
        """Put the arm at rest at q with the servos holding it."""
        q = np.asarray(q, dtype=float)
        self.data.qpos[self.qadr] = q
        self.data.qvel[self.dadr] = 0.0
        self.data.ctrl[:6] = q
        self.data.ctrl[6:12] = 0.0
        self.queue.clear()
        self.segment, self.t_seg, self.hold, self.time = None, 0.0, q.copy(), 0.0
        self.record = Record()
        self._saved = None
        mujoco.mj_forward(self.model, self.data)

    def setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        """Current servo setpoint position and velocity (what a re-plan continues from)."""
        if self.segment is None:
            return self.hold.copy(), np.zeros(6)
        if self._last_set is not None and self._last_set[0] is self.segment and self._last_set[1] == self.t_seg:
            return self._last_set[2].copy(), self._last_set[3].copy()  # the last period's last setpoint
        q, qd, _ = self.segment.sample(self.t_seg, acc=False)
        return q, qd

    @property
    def q(self) -> np.ndarray:
        """Measured joint positions [rad; J2 m] (a copy)."""
        return self.data.qpos[self.qadr].copy()

    @property
    def qd(self) -> np.ndarray:
        """Measured joint velocities [rad/s; J2 m/s] (a copy)."""
        return self.data.qvel[self.dadr].copy()

    @property
    def torque(self) -> np.ndarray:
        """Joint torque the motors apply (servo + gravity feed-forward) [N m; N for J2]."""
        return self.data.qfrc_actuator[self.dadr].copy()

    @property
    def idle(self) -> bool:
        """No segment running and none queued: the setpoint holds."""
        return self.segment is None and not self.queue

    # -- commands -------------------------------------------------------------------------------
    def command(self, q_target: np.ndarray) -> Segment:
        """Newest wins: drop the queue and re-plan from the moving setpoint to q_target."""
        q0, v0 = self.setpoint()
        q0 = np.minimum(np.maximum(q0, P.JOINT_LOWER), P.JOINT_UPPER)  # sampling round-off at a limit (clip)
        q_target = np.asarray(q_target, dtype=float)
        ok = q_target.shape == (6,) and (q_target >= P.JOINT_LOWER).all() and (q_target <= P.JOINT_UPPER).all()
        # (NaN fails both comparisons); a bad target gets the checked plan's ValueError naming the joint
        seg = plan(q0, q_target, self.v_max, self.a_max, v0=v0, tick=self.tick, check=not ok)
        self.queue.clear()
        self.step_mode = False
        self._start(seg)
        return seg

    def enqueue(self, seg: Segment) -> None:
        """Queue a segment to run after the current one (the serial link's queued start)."""
        self.step_mode = False
        if self.segment is None:
            self._start(seg)
        else:
            self.queue.append(seg)

    def step_to(self, q_target: np.ndarray, speed: np.ndarray | None = P.MOTOR_SPEED) -> None:
        """Non-trajectory mode: the servo target goes straight to q_target, at the motors' own speed
        limit `speed` but with no acceleration limit (None: it jumps there at once)."""
        self.queue.clear()
        self.segment = None
        self.step_target = np.clip(np.asarray(q_target, float), P.JOINT_LOWER, P.JOINT_UPPER)
        self.step_speed = None if speed is None else np.asarray(speed, float)
        if self.step_speed is None:
            self.hold = self.step_target.copy()
        self.step_mode = True

    def stop(
        self, a_max: np.ndarray | None = None, limits: tuple[np.ndarray, np.ndarray] | None = None
    ) -> Segment | None:
        """Controlled stop from whatever state the setpoint is in: each joint brakes at `a_max`
        (default the controller's) to rest, harder only where that would leave `limits` (default the
        joint range). Never refuses (trapezoid.brake); returns the braking segment, None at rest."""
        q0, v0 = self.setpoint()
        lo, hi = limits if limits is not None else (P.JOINT_LOWER, P.JOINT_UPPER)
        q0 = np.clip(q0, lo, hi)  # sampling round-off at a limit
        self.queue.clear()
        self.step_mode = False
        if not np.any(v0):
            self.segment, self.hold = None, q0
            return None
        seg = brake(q0, v0, self.a_max if a_max is None else a_max, tick=self.tick, limits=(lo, hi))
        self._start(seg)
        return seg

    def _start(self, seg: Segment) -> None:
        self.segment, self.t_seg = seg, 0.0

    # -- running --------------------------------------------------------------------------------
    def advance(self, duration: float, on_contact: Callable[[], bool] | None = None) -> StepStats:
        """Run the physics for `duration` seconds (whole physics steps), following the setpoints.

        Without `on_contact` or recording, and with the setpoints known for the whole period, the
        period runs as one mujoco.rollout call (one call into C: prepare, run, finish) and the stats
        carry each step's sensordata. `on_contact`, if given, is called after every physics step
        that has contacts (a Python loop over the steps); the result is flagged if it ever returns
        True. Both give the same physics, bit for bit (tests/envs/test_controller.py)."""
        n = max(1, int(round(duration / self.dt)))
        if on_contact is None:
            period = self.prepare(duration)
            if period is not None:
                self.run(period)
                stats = self.finish(period)
                if stats is not None:
                    return stats
        setpoints, velocities = self._setpoints(n)
        stats = self._advance_loop(n, setpoints, velocities, on_contact)
        self._advance_clock(n, setpoints, velocities)
        return stats

    def prepare(self, duration: float) -> "Period | None":
        """The first part of advance(): the period's setpoints as a rollout's controls. None where it
        cannot run as one rollout (a queued segment may start meanwhile, or recording is on)."""
        if self.queue or self.recording:
            return None
        m, d = self.model, self.data
        n = max(1, int(round(duration / self.dt)))
        if self._rollout is None:
            self._rollout = mj_rollout.Rollout(nthread=0)
            self._qv = _as_slice(1 + m.nq + self.dadr)  # qvel columns of the full-physics state
        p = self._period
        if p is None or p.n != n:
            p = self._period = Period(m, n)
        p.before = (self.segment, self.t_seg, self.hold, self.time, self.step_mode)
        p.setpoints, p.velocities = self._setpoints(n)
        mujoco.mj_getState(m, d, p.state0[0], _FULL)
        mujoco.mj_getState(m, d, p.ctl_row, _CONTROL_SPEC)
        p.warm[0] = d.qacc_warmstart
        ctl = p.control[0]
        ctl[:] = p.ctl_row
        ctl[:, :6] = p.setpoints
        ctl[:, 6:12] = p.velocities
        p.t_end = d.time + n * self.dt
        self._saved = p
        return p

    def run(self, period: "Period") -> None:
        """The period's physics: one mujoco.rollout call, which releases the GIL (a vector env runs
        several controllers' periods in threads)."""
        self._rollout.rollout(
            [self.model], [self.data], period.state0, period.control, control_spec=_CONTROL_SPEC, skip_checks=True,
            nstep=period.n, initial_warmstart=period.warm, state=period.states, sensordata=period.sens,
        )  # fmt: skip

    def finish(self, period: "Period") -> StepStats | None:
        """The last part of advance(): the stats, and the segment's clock. None, with the period
        undone (rewind), if a MuJoCo warning cut the rollout short."""
        if abs(self.data.time - period.t_end) > 0.5 * self.dt:
            self.rewind()
            return None
        sens = period.sens[0]
        tau = sens[:, self._tau_adr]
        qd = period.states[0][:, self._qv]
        self._advance_clock(period.n, period.setpoints, period.velocities)
        return StepStats(np.abs(tau * qd).sum(axis=0) * self.dt, np.abs(tau).max(axis=0), False, sens)

    def rewind(self) -> None:
        """Undo the last period run as a rollout: the physics and the setpoint state as before it (so
        that it can be re-run step by step with a callback; the same physics follows)."""
        p = self._saved
        if p is None:
            raise RuntimeError("LowerController.rewind: no rollout period to undo")
        self.segment, self.t_seg, self.hold, self.time, self.step_mode = p.before
        m, d = self.model, self.data
        mujoco.mj_setState(m, d, p.state0[0], _FULL)
        mujoco.mj_setState(m, d, p.ctl_row, _CONTROL_SPEC)
        d.qacc_warmstart[:] = p.warm[0]
        mujoco.mj_forward(m, d)
        self._saved = None

    def _advance_loop(self, n: int, setpoints, velocities, on_contact) -> StepStats:
        """The period step by step from Python (queued segments, recording, a per-step callback)."""
        self._saved = None  # rewind() undoes a rollout period only, and only the last one
        flagged = False
        m, d = self.model, self.data
        sl = self._sl
        tau = np.empty((n, 6))
        qd = np.empty((n, 6))
        if self.recording:
            q = np.empty((n, 6))
            q_sets = np.empty((n, 6))
        for k in range(n):
            if setpoints is not None:
                q_set, v_set = setpoints[k], velocities[k]
            else:
                q_set, v_set = self._next_setpoint()
            d.ctrl[:6] = q_set
            d.ctrl[6:12] = v_set
            mujoco.mj_step(m, d)
            tau[k] = d.qfrc_actuator[sl]
            qd[k] = d.qvel[sl]
            if on_contact is not None and d.ncon and on_contact():
                flagged = True
            if self.recording:
                q[k] = d.qpos[self._qsl]
                q_sets[k] = q_set
        if self.recording:
            r = self.record
            r.t.extend(self.time + self.dt * np.arange(1, n + 1))
            r.q.extend(q)
            r.qd.extend(qd)
            r.tau.extend(tau)
            r.q_set.extend(q_sets)
        return StepStats(np.abs(tau * qd).sum(axis=0) * self.dt, np.abs(tau).max(axis=0), flagged)

    def _advance_clock(self, n: int, setpoints=None, velocities=None) -> None:
        """After n physics steps along precomputed setpoints: the segment's clock (and its end), and
        the last setpoint, which is where the next re-plan starts (setpoint())."""
        self.time += n * self.dt
        if setpoints is not None and self.segment is not None:
            self.t_seg += n * self.dt
            if self.t_seg >= self.segment.duration:
                self.hold, self.segment, self.t_seg = self.segment.q1.copy(), None, 0.0
            else:
                self._last_set = (self.segment, self.t_seg, setpoints[-1], velocities[-1])

    def _setpoints(self, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """All n setpoints (and their velocities) at once when no queued segment can start meanwhile."""
        if self.queue:
            return None, None
        if self.segment is None and self.step_mode and self.step_speed is not None:
            k = np.arange(1, n + 1)[:, None] * (self.step_speed * self.dt)
            ramp = self.hold + np.clip(self.step_target - self.hold, -k, k)
            self.hold = ramp[-1].copy()
            return ramp, np.zeros((n, 6))  # the motor's own step mode: no velocity feed-forward
        if self.segment is None:
            return np.broadcast_to(self.hold, (n, 6)), np.zeros((n, 6))
        if len(self._ticks) != n:
            self._ticks = self.dt * np.arange(1, n + 1)
        q, qd, _ = self.segment.sample(self.t_seg + self._ticks, acc=False)
        return q, qd

    def _next_setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        """One physics step along the active segment, moving on to the queue at its end."""
        self.t_seg += self.dt
        if self.segment is None:
            return self.hold, np.zeros(6)
        q_set, v_set, _ = self.segment.sample(self.t_seg)
        if self.t_seg >= self.segment.duration - 1e-12:
            self.hold = self.segment.q1.copy()
            self.segment = self.queue.popleft() if self.queue else None
            self.t_seg = 0.0
        return q_set, v_set


class Period:
    """One control period as a rollout: its inputs (the start state, warm start and per-step controls)
    and outputs (per-step state and sensordata), in buffers reused from period to period."""

    def __init__(self, model: mujoco.MjModel, n: int):
        self.n = n
        self.state0 = np.empty((1, mujoco.mj_stateSize(model, _FULL)))
        self.ctl_row = np.empty(mujoco.mj_stateSize(model, _CONTROL_SPEC))
        self.warm = np.empty((1, model.nv))
        self.control = np.empty((1, n, len(self.ctl_row)))
        self.states = np.empty((1, n, self.state0.shape[1]))
        self.sens = np.empty((1, n, model.nsensordata))
        self.setpoints = self.velocities = None
        self.before: tuple = ()
        self.t_end = 0.0


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """A slice for contiguous indices (cheap views), else the index array itself."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx
