"""The motion a via-point decision commands, predicted before it runs: the joint target walks toward
the via-point for `switch` control steps, then toward the goal; the lower controller re-plans its
trapezoid (envs.robot.trapezoid) from the moving setpoint to the new target every step, so the arm
blends through the via-point instead of stopping on it. `predict` replays that exactly, the
controller's re-plan rule and the env's joint-target step included, compiled (numba): a candidate's
path costs tens of microseconds, so a decision can check several against the seen branches.

A decision is (via, switch): switch = 0 is the straight line to the goal; a switch past the via's
arrival stops on it (the at-rest corner of policies.viapoint)."""

from __future__ import annotations

import numba
import numpy as np

from envs.robot import params as P
from envs.robot.trapezoid import _along_line, _line_one, _moving

#: Setpoints sampled per control step for the collision check: at the joints' top speed of 30 deg/s
#: and 0.1 s per step, 3 samples are at most 0.017 rad apart (policies.viapoint checks every 0.02).
SAMPLES_PER_STEP = 3
#: Longest switch [control steps] a decision may choose (6 s: past any via-point's arrival).
MAX_SWITCH = 60

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _rate_along(dist: np.ndarray, v0: np.ndarray, tol: float) -> float:
    """envs.robot.trapezoid._rate_along, compiled: the rate s' with v0 = dist * s' (> 0), else -1."""
    n = dist.shape[0]
    any_moving = False
    total, count = 0.0, 0
    for j in range(n):
        if abs(dist[j]) > 1e-9:
            any_moving = True
            total += v0[j] / dist[j]
            count += 1
        elif v0[j] != 0.0 or dist[j] != 0.0:
            return -1.0
    if not any_moving:
        return -1.0
    rate = total / count
    if rate <= 0.0:
        return -1.0
    for j in range(n):
        if abs(dist[j]) > 1e-9 and abs(v0[j] / dist[j] - rate) > tol * rate:
            return -1.0
    return rate


@_jit
def _plan(q0, v0, q1, v_max, a_max, tick):
    """envs.robot.trapezoid.plan(check=False), compiled: the segment's fields."""
    n = q0.shape[0]
    dist = q1 - q0
    v = np.minimum(np.maximum(v0, -v_max), v_max)
    moving = False
    for j in range(n):
        if v[j] != 0.0:
            moving = True
    if not moving:
        T, ta, td, aa, vc, ad = _line_one(dist, v_max, a_max, tick)
        return np.zeros(n), T, ta, td, aa, vc, ad
    rate = _rate_along(dist, v, 1e-4)
    if rate > 0.0:
        T, ta, td, aa, vc, ad, rate = _along_line(dist, rate, v_max, a_max, tick)
        return dist * rate, T, ta, td, aa, vc, ad
    T, ta, td, aa, vc, ad = _moving(dist, v, v_max, a_max, tick)
    return v, T, ta, td, aa, vc, ad


@_jit
def _sample(q0, v0, q1, T, ta, td, aa, vc, ad, t, q, qd):
    """envs.robot.trapezoid._law of one segment at one time t, into q and qd (no allocation)."""
    tc = min(max(t, 0.0), T)
    for j in range(q0.shape[0]):
        if t > T:
            q[j], qd[j] = q1[j], 0.0
            continue
        tau1 = min(tc, ta[j])
        tau23 = max(tc - ta[j], 0.0)
        tau3 = max(tc - td[j], 0.0)
        q[j] = q0[j] + tau1 * (v0[j] + (0.5 * aa[j]) * tau1) + vc[j] * tau23 + (0.5 * ad[j]) * tau3 * tau3
        qd[j] = v0[j] + aa[j] * tau1 + ad[j] * tau3


@_jit
def _predict(start, via, goal, switch, step, lower, upper, v_max, a_max, dt, tick, max_steps, sub):
    """(setpoints (max_steps * sub, n), steps until the setpoint rests on the goal, or max_steps + 1)."""
    n = start.shape[0]
    out = np.empty((max_steps * sub, n))
    q_cmd = start.copy()
    q0 = start.copy()
    v0 = np.zeros(n)
    qd = np.zeros(n)
    for k in range(max_steps):
        target = via if k < switch else goal
        # the policy's action toward the target (policies.base.toward), the env's joint-target step
        scale = 1.0
        for j in range(n):
            scale = max(scale, abs(target[j] - q_cmd[j]) / step[j])
        for j in range(n):
            a = min(max((target[j] - q_cmd[j]) / step[j] / scale, -1.0), 1.0)
            q_cmd[j] = min(max(q_cmd[j] + a * step[j], lower[j]), upper[j])
        # the controller: newest target wins, re-planned from the moving setpoint (q0, v0)
        vs, T, ta, td, aa, vc, ad = _plan(q0, v0, q_cmd, v_max, a_max, tick)
        for s in range(sub):
            _sample(q0, vs, q_cmd, T, ta, td, aa, vc, ad, dt * (s + 1) / sub, out[k * sub + s], qd)
        if dt >= T - 1e-12:  # the segment ends within the period: the setpoint holds its target
            q0[:] = q_cmd
            v0[:] = 0.0
            if k >= switch:
                done = True
                for j in range(n):
                    if q_cmd[j] != goal[j]:
                        done = False
                if done:
                    return out[: (k + 1) * sub], k + 1
        else:
            q_start = q0.copy()
            _sample(q_start, vs, q_cmd, T, ta, td, aa, vc, ad, dt, q0, v0)
            for j in range(n):
                q0[j] = min(max(q0[j], lower[j]), upper[j])
    return out, max_steps + 1


class MotionModel:
    """The env's joint-target step and the lower controller's limits, for predict()."""

    def __init__(self, step_size: np.ndarray, control_dt: float = 0.1, max_steps: int = 150):
        step = np.asarray(step_size, float)
        if step.shape != (P.N_JOINTS,) or not np.all(step > 0):
            raise ValueError(f"step_size = {step_size!r}, expected {P.N_JOINTS} positive joint steps")
        self.step, self.dt, self.max_steps = step, float(control_dt), int(max_steps)

    def predict(self, start: np.ndarray, via: np.ndarray, goal: np.ndarray, switch: int) -> tuple[np.ndarray, int]:
        """(setpoints, steps): the setpoints the controller will follow, SAMPLES_PER_STEP per control
        step, and the control steps until it rests on the goal (max_steps + 1 if it never does)."""
        f = np.ascontiguousarray
        return _predict(
            f(start, float), f(via, float), f(goal, float), int(switch), self.step, P.JOINT_LOWER,
            P.JOINT_UPPER, P.V_MAX, P.A_MAX, self.dt, P.CONTROL_TICK, self.max_steps, SAMPLES_PER_STEP,
        )  # fmt: skip

    def steps(self, start: np.ndarray, via: np.ndarray, goal: np.ndarray, switch: int) -> int:
        """Control steps until the setpoint rests on the goal."""
        return self.predict(start, via, goal, switch)[1]


def switch_steps(fraction: np.ndarray | float) -> np.ndarray:
    """A switch in [0, 1] as whole control steps in [1, MAX_SWITCH]."""
    return np.clip(np.rint(1 + np.asarray(fraction) * (MAX_SWITCH - 1)), 1, MAX_SWITCH).astype(int)
