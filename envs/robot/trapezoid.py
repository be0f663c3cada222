"""The lower controller's motion law (paper Sec. 5.2.2): synchronized trapezoidal joint segments.

Uniform acceleration, cruise, uniform deceleration; all joints start and arrive together. Written once
and used by the simulator, the baselines and the serial deployment, so the same segment means the same
motion everywhere.

Every joint follows three phases: constant acceleration ``a_acc`` on ``[0, t_acc]`` (from ``v0`` to
``v_cruise``), constant velocity ``v_cruise`` on ``[t_acc, t_dec]`` and constant acceleration ``a_dec``
on ``[t_dec, duration]`` (from ``v_cruise`` to rest at ``q1``).

From rest the segment is a straight line in joint space: ``q(t) = q0 + (q1 - q0) s(t)`` with one
trapezoidal (or triangular) time law ``s`` for all joints. Its duration is the least one at which every
joint keeps its own velocity and acceleration limits, rounded up to whole controller ticks. That is the
largest of the joints' own minimum times whenever one joint binds both limits (always so when all joints
have the same limits); when the joint that binds the velocity is not the one that binds the
acceleration, a straight line needs a little longer than the slowest joint alone, and the line wins.
The duration is stretched by lowering the cruise speed at full acceleration of the binding joint.

From a moving state (re-planning while streaming targets) each joint runs its own three-phase profile at
full acceleration ``A`` whose cruise speed is solved so that it arrives at the common duration
``T = max_i T_min,i`` (tick-rounded). Feasibility for every ``T >= T_min,i``: mirror so that the joint
must end up moving in the +direction (``R = D - v0|v0|/(2A) > 0``, D the distance, ``v0|v0|/(2A)`` the
stopping distance) and write the duration as a function of the cruise speed ``c`` in ``(0, c_max]``::

    T(c) = (c - v0)/A + (A D + v0^2/2)/(A c)    if c >= v0   (phase 1 accelerates)
    T(c) = v0/A + R/c                           if c <  v0   (phase 1 brakes to the cruise)

Both pieces meet at ``c = v0``, both decrease strictly in ``c`` below the triangle peak, and
``T -> inf`` as ``c -> 0``: every ``T >= T(c_max) = T_min`` has exactly one cruise speed, the smaller
root of ``c^2 - (v0 + A T) c + (A D + v0^2/2) = 0`` or ``c = R / (T - v0/A)``. With ``R == 0`` the joint
brakes to rest at ``q1`` and waits there (``c = 0``). The excursion past ``q1`` (or backwards) when a
joint cannot stop in time is its stopping distance at full braking, the least there is; it is not
checked against the joint range.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numba
import numpy as np

from envs.robot.params import A_MAX, CONTROL_TICK, JOINT_LOWER, JOINT_NAMES, JOINT_UPPER, N_JOINTS, V_MAX

__all__ = ["Segment", "BatchSegment", "brake", "plan", "plan_batch", "walk"]

#: |v0| may exceed v_max by this (relative) before it is an error; it is clipped to v_max then.
_V0_TOL = 1e-9
#: A time less than this fraction of a tick above a whole tick is rounded down to it (float noise).
_TICK_TOL = 1e-9

#: The law's arithmetic is compiled (numba, cached next to this file): a re-plan and its samples cost
#: microseconds, as the lower controller does them every control step. Only IEEE +, -, *, / and sqrt
#: in a fixed order, so the results are the same as NumPy's, bit for bit (tests/envs/test_trapezoid.py).
_jit = numba.njit(cache=True, nogil=True)


@_jit
def _law(q0, v0, q1, duration, t_acc, t_dec, a_acc, v_cruise, a_dec, t, acc):
    """The three-phase law of m segments (fields (m, n), duration (m,)) at times t (m, k): q, qd and
    (if acc, else zeros) qdd of shape (m, k, n). Before 0 the start state holds, after the
    duration the target at rest."""
    m, k = t.shape
    n = q0.shape[1]
    q = np.empty((m, k, n))
    qd = np.empty((m, k, n))
    qdd = np.zeros((m, k, n))
    for i in range(m):
        T = duration[i]
        for s in range(k):
            ts = t[i, s]
            _sample_one(
                q0[i], v0[i], q1[i], T, t_acc[i], t_dec[i], a_acc[i], v_cruise[i], a_dec[i], ts, q[i, s], qd[i, s]
            )
            if acc and ts <= T:
                tc = max(ts, 0.0)
                for j in range(n):
                    qdd[i, s, j] = a_acc[i, j] if tc < t_acc[i, j] else (a_dec[i, j] if tc >= t_dec[i, j] else 0.0)
    return q, qd, qdd


@dataclass(frozen=True)
class Segment:
    """One synchronized segment of n joints; see the module docstring for the phases."""

    q0: np.ndarray
    v0: np.ndarray
    q1: np.ndarray
    duration: float
    t_acc: np.ndarray
    t_dec: np.ndarray
    a_acc: np.ndarray
    v_cruise: np.ndarray
    a_dec: np.ndarray

    def sample(self, t: float | np.ndarray, acc: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(q, qd, qdd) at time(s) ``t``: (n,) arrays for a scalar, (k, n) for ``t`` of shape (k,).

        Before 0 the start state is held, after ``duration`` the target at rest. ``acc=False``
        leaves out qdd (None), which the servo setpoints do not need.
        """
        t = np.asarray(t, dtype=float)
        q, qd, qdd = _law(*self._as_batch, t.reshape(1, -1), acc)
        if t.ndim == 0:
            return q[0, 0], qd[0, 0], qdd[0, 0] if acc else None
        return q[0], qd[0], qdd[0] if acc else None

    @functools.cached_property
    def _as_batch(self) -> tuple:
        """The fields as a batch of one, in _law's order (made once: the controller samples every step)."""
        f = (self.q0, self.v0, self.q1, self.t_acc, self.t_dec, self.a_acc, self.v_cruise, self.a_dec)
        q0, v0, q1, ta, td, aa, vc, ad = (x[None] for x in f)
        return q0, v0, q1, np.array([self.duration]), ta, td, aa, vc, ad

    def extent(self) -> tuple[np.ndarray, np.ndarray]:
        """(lowest, highest) position of each joint over the whole segment.

        Each phase has constant acceleration and only phase 1 can change the sign of the velocity, so
        the extremes lie among q0, phase 1's turning point, the phase ends and q1."""
        q0, v0, aa, ta = self.q0, self.v0, self.a_acc, self.t_acc
        with np.errstate(divide="ignore", invalid="ignore"):
            t_turn = np.where(aa != 0.0, -v0 / aa, 0.0)
        t_turn = np.clip(np.nan_to_num(t_turn), 0.0, ta)
        q_turn = q0 + v0 * t_turn + 0.5 * aa * t_turn**2
        qa = q0 + v0 * ta + 0.5 * aa * ta**2
        qd = qa + self.v_cruise * (self.t_dec - ta)
        pts = np.stack([q0, q_turn, qa, qd, self.q1])
        return pts.min(axis=0), pts.max(axis=0)


@dataclass(frozen=True)
class BatchSegment:
    """m segments of n joints at once: the fields of :class:`Segment` with a leading m axis."""

    q0: np.ndarray
    v0: np.ndarray
    q1: np.ndarray
    duration: np.ndarray
    t_acc: np.ndarray
    t_dec: np.ndarray
    a_acc: np.ndarray
    v_cruise: np.ndarray
    a_dec: np.ndarray

    def __len__(self) -> int:
        return self.q0.shape[0]

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd): (m, n) arrays for ``t`` of shape (m,), (m, k, n) for ``t`` of shape (m, k)."""
        t = np.asarray(t, dtype=float)
        m = self.q0.shape[0]
        if t.ndim not in (1, 2) or t.shape[0] != m:
            raise ValueError(f"t has shape {t.shape}, expected ({m},) or ({m}, k)")
        f = (self.q0, self.v0, self.q1, self.t_acc, self.t_dec, self.a_acc, self.v_cruise, self.a_dec)
        q, qd, qdd = _law(*f[:3], self.duration, *f[3:], t.reshape(m, -1), True)
        return (q[:, 0], qd[:, 0], qdd[:, 0]) if t.ndim == 1 else (q, qd, qdd)

    def segment(self, i: int) -> Segment:
        """The i-th segment on its own."""
        return Segment(
            self.q0[i],
            self.v0[i],
            self.q1[i],
            float(self.duration[i]),
            self.t_acc[i],
            self.t_dec[i],
            self.a_acc[i],
            self.v_cruise[i],
            self.a_dec[i],
        )


# --- validation --------------------------------------------------------------------------------


def _where(idx: tuple[int, ...], n: int) -> str:
    """'[j3]' for joint 2 of a 6-joint arm, '[4]' otherwise; a batch index goes first."""
    *lead, j = idx
    name = JOINT_NAMES[j] if n == N_JOINTS else str(j)
    return "[" + ", ".join([*map(str, lead), name]) + "]"


def _vector(name: str, x, n: int | None, batch: bool) -> np.ndarray:
    a = np.array(x, dtype=float)  # a copy: segments are shared, callers may reuse their buffers
    ndim = 2 if batch else 1
    if a.ndim != ndim:
        raise ValueError(f"{name} has shape {a.shape}, expected {'(m, n)' if batch else '(n,)'}")
    if n is not None and a.shape[-1] != n:
        raise ValueError(f"{name} has {a.shape[-1]} joints, expected {n} (the length of q0)")
    if not np.isfinite(a).all():
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        at = _where(idx, a.shape[-1])
        raise ValueError(f"{name}{at} = {a[idx]} is not finite (expected a finite number)")
    return a


def _limit(name: str, x, default: np.ndarray, n: int) -> np.ndarray:
    if x is None:
        if n != N_JOINTS:
            raise ValueError(f"{name} must be given for {n} joints (defaults exist for {N_JOINTS})")
        return default
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} has shape {a.shape}, expected a scalar or ({n},)")
    bad = ~(np.isfinite(a) & (a > 0))
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}{_where((j,), n)} = {a[j]} must be finite and > 0")
    return a


def _check_range(name: str, q: np.ndarray, limits, n: int) -> None:
    if limits is None:
        if n != N_JOINTS:
            return
        lo, hi = JOINT_LOWER, JOINT_UPPER
    else:
        lo, hi = (np.asarray(b, dtype=float) for b in limits)
        if lo.shape != (n,) or hi.shape != (n,):
            raise ValueError(f"limits have shapes {lo.shape} and {hi.shape}, expected ({n},) and ({n},)")
    bad = (q < lo) | (q > hi)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        j = idx[-1]
        raise ValueError(f"{name}{_where(idx, n)} = {q[idx]} is outside the joint range [{lo[j]}, {hi[j]}]")


def _check_tick(tick: float) -> float:
    tick = float(tick)
    if not (np.isfinite(tick) and tick >= 0.0):
        raise ValueError(f"tick = {tick} must be finite and >= 0 (0: no rounding)")
    return tick


@_jit
def _round_up(t: float, tick: float) -> float:
    """Round a duration > 0 up to whole ticks, at least one (a hair above a whole tick counts as it)."""
    return max(math.ceil(t / tick - _TICK_TOL), 1) * tick if tick else t


# --- planning ----------------------------------------------------------------------------------


# From rest, joint i moves dist_i * s(t) with s from 0 to 1. The path parameter's limits are
# 1/k_v and 1/k_a with k_v = max_i |dist_i| / v_max_i and k_a = max_i |dist_i| / a_max_i; its minimum
# time is 2 sqrt(k_a) (triangle, when sqrt(k_a) >= k_v) or k_v + k_a / k_v. A stretched T keeps the
# path acceleration 1/k_a and cruises at the smaller root c of k_a c^2 - T c + 1 = 0, reached at
# t_acc = c k_a. The arithmetic runs on dist / max|dist| (k = scale * k') so that tiny moves neither
# underflow nor lose precision. _line_one (floats, one segment) and _line (arrays, a batch) are the
# same arithmetic.


@_jit
def _line_one(dist: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, tick: float):
    """Straight-line law from rest for one segment: (T, t_acc, t_dec, a_acc, v_cruise, a_dec)."""
    ad = np.abs(dist)
    scale = float(ad.max())
    n = dist.shape[0]
    if scale == 0.0:
        z = np.zeros(n)
        return 0.0, z, z, z, z, z
    dn = dist / scale
    ad /= scale
    kv = float((ad / v_max).max())
    ka = float((ad / a_max).max())
    rs = math.sqrt(scale)
    sq = rs * math.sqrt(ka)  # sqrt(k_a), unscaled
    ratio = ka / kv  # k_a / k_v, the same scaled or not
    triangle = math.sqrt(ka) >= rs * kv
    t_min = 2.0 * sq if triangle else scale * kv + ratio
    T = _round_up(t_min, tick)
    if T <= t_min:  # not stretched: the root is double (triangle) or known, and ill-conditioned
        ta = sq if triangle else ratio
    else:
        disc = math.sqrt(max(T - 2.0 * sq, 0.0) * (T + 2.0 * sq))
        ta = min(2.0 * sq * (sq / (T + disc)), ratio)
    td = max(T - ta, ta)
    a_acc = dn / ka
    return T, np.full(n, ta), np.full(n, td), a_acc, a_acc * ta, -a_acc


def _line(dist: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, tick: float):
    """Straight-line law from rest for segments ``dist`` of shape (m, n): duration (m,), rest (m, n)."""
    ad = np.abs(dist)
    scale = ad.max(axis=-1)
    still = scale == 0.0
    scale = np.where(still, 1.0, scale)  # 1.0 (and T = 1 below): placeholders that keep numbers finite
    dn = dist / scale[:, None]
    ad = np.abs(dn)
    kv = np.where(still, 1.0, (ad / v_max).max(axis=-1))
    ka = np.where(still, 1.0, (ad / a_max).max(axis=-1))
    rs = np.sqrt(scale)
    sq = rs * np.sqrt(ka)
    ratio = ka / kv
    triangle = np.sqrt(ka) >= rs * kv
    t_min = np.where(triangle, 2.0 * sq, scale * kv + ratio)
    T = np.maximum(np.ceil(t_min / tick - _TICK_TOL), 1.0) * tick if tick else t_min
    T = np.where(still, 1.0, T)
    disc = np.sqrt(np.maximum(T - 2.0 * sq, 0.0) * (T + 2.0 * sq))
    ta = np.minimum(2.0 * sq * (sq / (T + disc)), ratio)
    ta = np.where(T <= t_min, np.where(triangle, sq, ratio), ta)
    ta = np.where(still, 0.0, ta)
    T = np.where(still, 0.0, T)
    td = np.maximum(T - ta, ta)
    a_acc = dn / ka[:, None]
    n = dist.shape[1]
    return (
        T,
        np.repeat(ta[:, None], n, axis=1),
        np.repeat(td[:, None], n, axis=1),
        a_acc,
        a_acc * ta[:, None],
        -a_acc,
    )


@_jit
def _moving(dist, v0, v_max, a_max, tick):
    """Per-joint three-phase profiles from a moving state, all arriving at the common duration. One
    pass for the duration, one per joint for its profile: scalar arithmetic, no temporary arrays (the
    lower controller and the via-point prediction re-plan every control step)."""
    n = dist.shape[0]
    t_max = -math.inf
    for j in range(n):
        t_max = max(t_max, _moving_t_min(dist[j], v0[j], v_max[j], a_max[j]))
    T = _round_up(t_max, tick)
    t_acc, t_dec, a_acc, vc, a_dec = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for j in range(n):
        A, v, d = a_max[j], v0[j], dist[j]
        stop = v * abs(v) / (2.0 * A)  # signed stopping distance at full braking
        r = d - stop
        s = _sign(r)  # direction of the cruise; 0: braking alone lands on q1
        u0 = s * v  # start velocity mirrored so that the cruise is positive
        p2 = A * (s * d) + 0.5 * v * v  # triangle peak squared (> 0 where s != 0)
        c_max = min(v_max[j], _sqrt(p2))
        t_min = _moving_t_min(d, v, v_max[j], A)
        # Phase 1 brakes to a slower cruise (u0 > c) ...
        den = T - u0 / A
        c_brake = abs(r) / (den if den > 0.0 else 1.0)
        brake = u0 > 0.0 and den > 0.0 and c_brake <= u0
        # ... or accelerates to it: smaller root of c^2 - (u0 + A T) c + p2 = 0 (stable form).
        b = u0 + A * T
        disc = _sqrt(max(b * b - 4.0 * p2, 0.0))
        c_acc = 2.0 * p2 / max(b + disc, 1e-300)
        # Joints not stretched keep their own optimum (the root is ill-conditioned near a triangle).
        c = c_max if t_min >= T else min(c_brake if brake else c_acc, c_max)
        vc[j] = s * c if s != 0.0 else 0.0
        t_acc[j] = abs(vc[j] - v) / A
        t_dec[j] = max(T - abs(vc[j]) / A, t_acc[j])
        a_acc[j] = A * _sign(vc[j] - v)
        a_dec[j] = -A * _sign(vc[j])
    return T, t_acc, t_dec, a_acc, vc, a_dec


@_jit
def _moving_t_min(d: float, v: float, v_max: float, A: float) -> float:
    """One joint's least time from velocity v over distance d to rest (_moving's t_min)."""
    stop = v * abs(v) / (2.0 * A)
    s = _sign(d - stop)
    u0 = s * v
    p2 = A * (s * d) + 0.5 * v * v
    c_max = min(v_max, _sqrt(p2))
    c_safe = c_max if c_max > 0.0 else 1.0  # c_max == 0 with s != 0: a sub-normal distance
    return (c_max - u0) / A + p2 / (A * c_safe) if s != 0.0 else abs(v) / A


@_jit
def _sign(x: float) -> float:
    """np.sign of a float (NaN stays NaN)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x * 0.0 if x != x else 0.0


@_jit
def _sqrt(x: float) -> float:
    """np.sqrt of a float: NaN below zero, as NumPy (math.sqrt raises there)."""
    return math.sqrt(x) if x >= 0.0 else math.nan


def plan(
    q0,
    q1,
    v_max=None,
    a_max=None,
    *,
    v0=None,
    tick: float = CONTROL_TICK,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
    check: bool = True,
) -> Segment:
    """Plan one synchronized segment from (q0, v0) to q1 at rest.

    ``v0``: start velocity (n,); None or all zero plans from rest (a straight line), otherwise every
    joint runs its own profile from v0 (|v0| <= v_max, else ValueError) and all arrive together.
    ``v_max``/``a_max``: scalar or (n,), default ``params.V_MAX``/``A_MAX`` (n must be 6 then).
    ``limits``: (lower, upper) joint range checked for q0 and q1, default the arm's range when n == 6,
    else no check. ``tick``: the duration is a whole number of ticks (0: not rounded).
    Raises ValueError naming the quantity, the joint, the value and the expected range.
    ``check=False`` skips the checks for a caller that re-plans from its own setpoint (the lower
    controller, every control step): float arrays of n joints, finite, in range, v_max and a_max given.
    """
    if check:
        q0 = _vector("q0", q0, None, False)
        n = q0.shape[0]
        q1 = _vector("q1", q1, n, False)
        v_max = _limit("v_max", v_max, V_MAX, n)
        a_max = _limit("a_max", a_max, A_MAX, n)
        tick = _check_tick(tick)
        _check_range("q0", q0, limits, n)
        _check_range("q1", q1, limits, n)
    else:
        q0, q1, n = q0.copy(), q1.copy(), q0.shape[0]
    dist = q1 - q0
    if v0 is not None:
        if check:
            v0 = _vector("v0", v0, n, False)
            over = np.abs(v0) > v_max * (1.0 + _V0_TOL)
            if over.any():
                j = int(np.flatnonzero(over)[0])
                raise ValueError(f"v0{_where((j,), n)} = {v0[j]} exceeds v_max: expected |v0| <= {v_max[j]}")
        v0 = np.minimum(np.maximum(v0, -v_max), v_max)  # np.clip, at a fraction of its call cost
    v0, T, t_acc, t_dec, a_acc, v_cruise, a_dec = _fields(dist, np.zeros(n) if v0 is None else v0, v_max, a_max, tick)
    return Segment(q0, v0, q1, T, t_acc, t_dec, a_acc, v_cruise, a_dec)


@_jit
def _fields(dist, v0, v_max, a_max, tick):
    """plan()'s law for a start velocity v0 within the limits: (start velocity, T, t_acc, t_dec,
    a_acc, v_cruise, a_dec). From rest the straight line; moving along the line, the line with v0
    projected onto it (it differed by at most the tolerance); else each joint's own profile."""
    if not v0.any():
        T, t_acc, t_dec, a_acc, v_cruise, a_dec = _line_one(dist, v_max, a_max, tick)
        return np.zeros(dist.shape[0]), T, t_acc, t_dec, a_acc, v_cruise, a_dec
    rate = _rate_along(dist, v0, 1e-4)
    if rate is not None:
        T, t_acc, t_dec, a_acc, v_cruise, a_dec, r = _along_line(dist, rate, v_max, a_max, tick)
        return dist * r, T, t_acc, t_dec, a_acc, v_cruise, a_dec
    T, t_acc, t_dec, a_acc, v_cruise, a_dec = _moving(dist, v0, v_max, a_max, tick)
    return v0, T, t_acc, t_dec, a_acc, v_cruise, a_dec


@_jit
def _sample_one(q0, v0, q1, T, ta, td, aa, vc, ad, t, q, qd):
    """_law of one segment at one time t, into q and qd (no allocation)."""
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
def _walk(start, vias, goal, switches, step, lower, upper, v_max, a_max, dt, tick, max_steps, sub):
    """walk()'s compiled loop: (setpoints, steps until at rest on the goal, or max_steps + 1)."""
    n = start.shape[0]
    last = switches[-1]
    out = np.empty((max_steps * sub, n))
    q_cmd = start.copy()
    q0 = start.copy()
    v0 = np.zeros(n)
    qd = np.zeros(n)
    for k in range(max_steps):
        target = goal
        for i in range(switches.shape[0]):
            if k < switches[i]:
                target = vias[i]
                break
        # the target steps toward its goal, every joint in proportion, at most `step` (then clipped)
        scale = 1.0
        for j in range(n):
            scale = max(scale, abs(target[j] - q_cmd[j]) / step[j])
        for j in range(n):
            a = min(max((target[j] - q_cmd[j]) / step[j] / scale, -1.0), 1.0)
            q_cmd[j] = min(max(q_cmd[j] + a * step[j], lower[j]), upper[j])
        # newest target wins: re-planned from the moving setpoint (q0, v0)
        vs, T, ta, td, aa, vc, ad = _fields(q_cmd - q0, np.minimum(np.maximum(v0, -v_max), v_max), v_max, a_max, tick)
        for s in range(sub):
            _sample_one(q0, vs, q_cmd, T, ta, td, aa, vc, ad, dt * (s + 1) / sub, out[k * sub + s], qd)
        if dt >= T - 1e-12:  # the segment ends within the period: the setpoint holds its target
            q0[:] = q_cmd
            v0[:] = 0.0
            if k >= last and np.array_equal(q_cmd, goal):
                return out[: (k + 1) * sub], k + 1
        else:
            q_start = q0.copy()
            _sample_one(q_start, vs, q_cmd, T, ta, td, aa, vc, ad, dt, q0, v0)
            for j in range(n):
                q0[j] = min(max(q0[j], lower[j]), upper[j])
    return out, max_steps + 1


def walk(
    start: np.ndarray,
    via: np.ndarray,
    goal: np.ndarray,
    switch: int | np.ndarray,
    step: np.ndarray,
    dt: float,
    max_steps: int,
    samples: int,
) -> tuple[np.ndarray, int]:
    """The lower controller's setpoints while a streamed joint target walks, from `start` at rest,
    toward `via` for `switch` control periods of dt, then toward `goal`, at most `step` per period
    (every joint in proportion, clipped to the arm's range), the segment re-planned from the moving
    setpoint every period (LowerController.command). Returns (setpoints, steps): `samples` per period,
    and the periods until the setpoint rests on the goal (max_steps + 1 if it does not within them).
    A chain of via-points: `via` (m, 6) and `switch` (m,) non-decreasing, the target is via[i] while
    the period is below switch[i] (the first such i), then the goal. Six joints, the arm's limits
    (params); ValueError for a chain of the wrong shape; finite float inputs: the caller validates."""
    f = np.ascontiguousarray
    vias = f(np.atleast_2d(via), float)
    switches = f(np.atleast_1d(switch), np.int64)
    if vias.shape != (len(switches), len(JOINT_LOWER)) or not len(switches) or np.any(np.diff(switches) < 0):
        raise ValueError(
            f"walk: via of shape {np.shape(via)} and switch {switch!r}, expected one (6,) via-point and a switch, "
            "or m via-points (m, 6) and m non-decreasing switches (m >= 1)"
        )
    return _walk(
        f(start, float), vias, f(goal, float), switches, f(step, float), JOINT_LOWER, JOINT_UPPER,
        V_MAX, A_MAX, float(dt), CONTROL_TICK, int(max_steps), int(samples),
    )  # fmt: skip


def brake(
    q0,
    v0,
    a_max=None,
    *,
    tick: float = CONTROL_TICK,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> Segment:
    """A stop from any state: every joint brakes from its own velocity at its own ``a_max`` to rest
    and holds there until the slowest has stopped (duration rounded up to ticks). Never refuses:
    a velocity past any limit is braked, not checked. With ``limits``, a joint whose stopping
    distance would leave [lower, upper] brakes harder, just enough to stop at the limit (what a
    drive's position limit does), so the stop stays in range from any state inside it.
    Raises ValueError only for non-finite input or a_max <= 0.
    """
    q0 = _vector("q0", q0, None, False)
    n = q0.shape[0]
    v0 = _vector("v0", v0, n, False)
    a = _limit("a_max", a_max, A_MAX, n).copy()
    tick = _check_tick(tick)
    if limits is not None:
        lo, hi = (np.asarray(b, dtype=float) for b in limits)
        q0 = np.clip(q0, lo, hi)
        room = np.where(v0 > 0.0, hi - q0, q0 - lo)
        with np.errstate(divide="ignore"):
            need = np.where(room > 0.0, v0 * v0 / (2.0 * np.maximum(room, 1e-300)), np.inf)
        a = np.where(v0 != 0.0, np.maximum(a, need), a)
        a = np.where(np.isfinite(a), a, np.abs(v0) / tick if tick else 1e300)  # at the limit: one tick
        a = np.maximum(a, 1e-300)
    t_stop = np.abs(v0) / a
    T = _round_up(float(t_stop.max()), tick) if np.any(v0) else 0.0
    a_acc = -np.sign(v0) * a
    q1 = q0 + v0 * t_stop + 0.5 * a_acc * t_stop**2
    if limits is not None:
        q1 = np.clip(q1, lo, hi)  # round-off of a stop exactly at the limit
    z = np.zeros(n)
    return Segment(q0, v0.copy(), q1, T, t_stop, np.full(n, T), a_acc, z, z)


@_jit
def _rate_along(dist: np.ndarray, v0: np.ndarray, tol: float = 1e-4) -> float | None:
    """s' if v0 = dist * s' with s' > 0 (moving along the line toward q1), else None. The tolerance
    admits states that went through float32 (the serial link) and are still on the line."""
    total, count = 0.0, 0
    for j in range(dist.shape[0]):
        if abs(dist[j]) > 1e-9:  # below this the per-joint law is the better conditioned one
            total += v0[j] / dist[j]
            count += 1
        elif v0[j] != 0.0 or dist[j] != 0.0:
            return None
    if count == 0:
        return None
    rate = total / count
    if rate <= 0.0:
        return None
    for j in range(dist.shape[0]):
        if abs(dist[j]) > 1e-9 and abs(v0[j] / dist[j] - rate) > tol * rate:
            return None
    return rate


@_jit
def _along_line(dist, rate, v_max, a_max, tick):
    """Re-plan from a state moving along the line to q1: one law s(t) for q0 + dist * s, so the path
    stays the straight line (streamed targets on a line neither stop and go nor cut corners)."""
    moving = dist != 0.0
    ad = np.abs(dist[moving])
    v_line = float(np.min(v_max[moving] / ad))
    a_line = float(np.min(a_max[moving] / ad))
    rate = min(rate, v_line)
    T, ta, td, aa, vc, adec = _moving(np.ones(1), np.array([rate]), np.array([v_line]), np.array([a_line]), tick)
    n = dist.shape[0]
    return T, np.full(n, ta[0]), np.full(n, td[0]), dist * aa[0], dist * vc[0], dist * adec[0], rate


def plan_batch(
    q0,
    q1,
    v_max=None,
    a_max=None,
    *,
    tick: float = CONTROL_TICK,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> BatchSegment:
    """Plan m straight-line segments from rest at once; q0 and q1 of shape (m, n).

    Same law, arguments and errors as :func:`plan`; segment i equals ``plan(q0[i], q1[i], ...)``.
    """
    q0 = _vector("q0", q0, None, True)
    m, n = q0.shape
    q1 = _vector("q1", q1, n, True)
    if q1.shape[0] != m:
        raise ValueError(f"q1 has {q1.shape[0]} segments, expected {m} (the rows of q0)")
    v_max = _limit("v_max", v_max, V_MAX, n)
    a_max = _limit("a_max", a_max, A_MAX, n)
    tick = _check_tick(tick)
    _check_range("q0", q0, limits, n)
    _check_range("q1", q1, limits, n)
    T, t_acc, t_dec, a_acc, v_cruise, a_dec = _line(q1 - q0, v_max, a_max, tick)
    return BatchSegment(q0, np.zeros_like(q0), q1, T, t_acc, t_dec, a_acc, v_cruise, a_dec)
