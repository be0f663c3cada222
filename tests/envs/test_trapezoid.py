"""Tests of the motion law (envs/robot/trapezoid.py): limits, arrival, synchronization, re-planning,
the batch path, input errors, and ruckig as an independent reference for the durations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from envs.robot import params
from envs.robot.trapezoid import BatchSegment, Segment, plan, plan_batch

TOL = 1e-9
WIDE = 1e6  # joint range for the random tests: wide enough for any overshoot
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def problems(draw, moving: bool = True, n=None):
    """(q0, v0, q1, v_max, a_max, tick) with some joints still and some at rest."""
    n = draw(st.integers(1, 7)) if n is None else n

    def vec(lo, hi):
        return np.array(draw(st.lists(st.floats(lo, hi, **finite), min_size=n, max_size=n)))

    v_max = vec(0.05, 5.0)
    a_max = vec(0.05, 10.0)
    q0 = vec(-3.0, 3.0)
    q1 = vec(-3.0, 3.0)
    still = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    q1 = np.where(still & draw(st.booleans()), q0, q1)
    if moving:
        v0 = vec(-1.0, 1.0) * v_max
        v0 = np.where(np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n))), 0.0, v0)
    else:
        v0 = np.zeros(n)
    tick = draw(st.sampled_from([0.0, 1e-3, 0.01, 0.1]))
    return q0, v0, q1, v_max, a_max, tick


def wide(n: int) -> tuple[np.ndarray, np.ndarray]:
    return -WIDE * np.ones(n), WIDE * np.ones(n)


def check_segment(seg: Segment, q0, v0, q1, v_max, a_max, tick) -> None:
    """Everything a segment must satisfy, from its analytic phases and from dense sampling."""
    T = seg.duration
    # Analytic phase values.
    assert np.all(seg.t_acc >= 0.0) and np.all(seg.t_acc <= seg.t_dec + TOL)
    assert np.all(seg.t_dec <= T + TOL)
    assert np.all(np.abs(seg.a_acc) <= a_max + TOL)
    assert np.all(np.abs(seg.a_dec) <= a_max + TOL)
    assert np.all(np.abs(seg.v_cruise) <= v_max + TOL)
    np.testing.assert_allclose(v0 + seg.a_acc * seg.t_acc, seg.v_cruise, atol=TOL)
    np.testing.assert_allclose(seg.v_cruise + seg.a_dec * (T - seg.t_dec), 0.0, atol=TOL)
    if tick > 0:
        assert abs(T / tick - round(T / tick)) < 1e-6
    # Dense sampling, including both sides of every phase boundary.
    edges = [seg.t_acc, seg.t_dec, seg.t_acc + 1e-12, seg.t_dec - 1e-12]
    ts = np.concatenate([np.linspace(0.0, T, 1001), *edges])
    ts = np.sort(np.clip(ts, 0.0, T))
    q, qd, qdd = seg.sample(ts)
    assert q.shape == (ts.size, q0.size)
    assert np.all(np.abs(qd) <= v_max + TOL)
    assert np.all(np.abs(qdd) <= a_max + TOL)
    # Position is the integral of velocity: no jumps anywhere (trapezoid rule error <= a dt^2 / 4).
    dt = np.diff(ts)[:, None]
    step_err = np.abs(np.diff(q, axis=0) - 0.5 * (qd[1:] + qd[:-1]) * dt)
    np.testing.assert_array_less(step_err, a_max * dt**2 + TOL)
    qs, qds, _ = seg.sample(0.0)
    np.testing.assert_allclose(qs, q0, atol=TOL)
    np.testing.assert_allclose(qds, v0, atol=TOL)
    qT, qdT, _ = seg.sample(T)
    np.testing.assert_allclose(qT, q1, atol=TOL)
    np.testing.assert_allclose(qdT, 0.0, atol=TOL)
    # Outside [0, T]: the start state before, the target at rest after.
    qb, qdb, _ = seg.sample(-1.0)
    np.testing.assert_array_equal(qb, qs)
    np.testing.assert_array_equal(qdb, qds)
    qa, qda, qdda = seg.sample(T + 1.0)
    np.testing.assert_array_equal(qa, q1)
    assert not qda.any() and not qdda.any()


def ruckig_duration(q0, v0, q1, v_max, a_max, sync) -> tuple[float, Trajectory]:
    """Duration of ruckig's acceleration-limited (infinite jerk) trajectory."""
    n = len(q0)
    inp = InputParameter(n)
    inp.current_position = list(q0)
    inp.current_velocity = list(v0)
    inp.current_acceleration = [0.0] * n
    inp.target_position = list(q1)
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = list(v_max)
    inp.max_acceleration = list(a_max)
    inp.max_jerk = [math.inf] * n
    inp.synchronization = sync
    traj = Trajectory(n)
    assert Ruckig(n).calculate(inp, traj) == Result.Working
    return traj.duration, traj


# --- properties ------------------------------------------------------------------------------------


@SETTINGS
@given(problems())
def test_limits_and_arrival(p):
    q0, v0, q1, v_max, a_max, tick = p
    seg = plan(q0, q1, v_max, a_max, v0=v0, tick=tick, limits=wide(q0.size))
    check_segment(seg, q0, v0, q1, v_max, a_max, tick)
    # Rounded up to whole ticks, never by a whole tick (a still segment stays at 0).
    exact = plan(q0, q1, v_max, a_max, v0=v0, tick=0.0, limits=wide(q0.size)).duration
    assert exact * (1 - 1e-12) - 1e-9 * tick <= seg.duration <= exact + tick * (1 + 1e-9)
    assert (seg.duration == 0.0) == (exact == 0.0)


@SETTINGS
@given(problems(), st.floats(0.0, 1.0), st.lists(st.floats(-3.0, 3.0, **finite), min_size=7, max_size=7))
def test_replan_is_continuous(p, frac, target):
    q0, v0, q1, v_max, a_max, tick = p
    n = q0.size
    old = plan(q0, q1, v_max, a_max, v0=v0, tick=tick, limits=wide(n))
    t = frac * old.duration
    q, qd, _ = old.sample(t)
    q2 = np.array(target[:n])
    new = plan(q, q2, v_max, a_max, v0=qd, tick=tick, limits=wide(n))
    qn, qdn, _ = new.sample(0.0)
    np.testing.assert_allclose(qn, q, atol=TOL)
    np.testing.assert_allclose(qdn, qd, atol=TOL)
    check_segment(new, q, new.v0, q2, v_max, a_max, tick)


@SETTINGS
@given(problems(moving=False))
def test_from_rest_is_a_straight_line(p):
    q0, _, q1, v_max, a_max, tick = p
    seg = plan(q0, q1, v_max, a_max, tick=tick, limits=wide(q0.size))
    d = q1 - q0
    if not d.any():
        assert seg.duration == 0.0
        return
    q, _, _ = seg.sample(np.linspace(0.0, seg.duration, 301))
    scale = np.abs(d).max()
    u = d / scale
    lam = ((q - q0) / scale) @ u / (u @ u)  # path parameter, 0 at q0 and 1 at q1
    # Positions resolve to an ulp of the coordinates, which matters for tiny moves only.
    fi = np.finfo(float)
    tol = TOL + 4.0 * (fi.eps * (np.abs(q0).max() + scale) + fi.smallest_subnormal) / scale
    np.testing.assert_allclose((q - q0) / scale, lam[:, None] * u, atol=tol)
    assert np.all(np.diff(lam) >= -tol)
    assert lam[0] == pytest.approx(0.0, abs=tol) and lam[-1] == pytest.approx(1.0, abs=tol)
    # Same shape for all joints: one switching time pair.
    assert np.ptp(seg.t_acc) == 0.0 and np.ptp(seg.t_dec) == 0.0


@SETTINGS
@given(problems(moving=False))
def test_from_rest_duration_is_least_for_a_line(p):
    q0, _, q1, v_max, a_max, _ = p
    seg = plan(q0, q1, v_max, a_max, tick=0.0, limits=wide(q0.size))
    if seg.duration == 0.0:
        return
    # Time-optimal for the path: some joint at full acceleration, and either no cruise (triangle)
    # or some joint cruising at its speed limit.
    assert np.max(np.abs(seg.a_acc) / a_max) == pytest.approx(1.0, rel=1e-9)
    triangle = np.all(seg.t_dec - seg.t_acc <= 1e-9 * seg.duration)
    assert triangle or np.max(np.abs(seg.v_cruise) / v_max) == pytest.approx(1.0, rel=1e-9)
    # Never faster than each joint alone allows (ruckig, time synchronization).
    t_ref, _ = ruckig_duration(q0, np.zeros_like(q0), q1, v_max, a_max, Synchronization.Time)
    assert seg.duration >= t_ref * (1 - 1e-9) - 1e-12


@SETTINGS
@given(problems())
def test_moving_duration_matches_ruckig(p):
    """From a moving state (tick 0) the duration is the slowest joint's minimum time."""
    q0, v0, q1, v_max, a_max, _ = p
    if not v0.any():
        v0 = v0.copy()
        v0[0] = 0.5 * v_max[0]
    seg = plan(q0, q1, v_max, a_max, v0=v0, tick=0.0, limits=wide(q0.size))
    t_ref, _ = ruckig_duration(q0, v0, q1, v_max, a_max, Synchronization.Time)
    assert seg.duration == pytest.approx(t_ref, rel=1e-7, abs=1e-9)


@SETTINGS
@given(st.integers(1, 7), st.floats(0.05, 5.0), st.floats(0.05, 10.0), st.data())
def test_equal_limits_match_ruckig_phase_sync(n, v, a, data):
    q0 = np.array(data.draw(st.lists(st.floats(-3.0, 3.0, **finite), min_size=n, max_size=n)))
    q1 = np.array(data.draw(st.lists(st.floats(-3.0, 3.0, **finite), min_size=n, max_size=n)))
    seg = plan(q0, q1, v, a, tick=0.0, limits=wide(n))
    t_ref, traj = ruckig_duration(q0, np.zeros(n), q1, [v] * n, [a] * n, Synchronization.Phase)
    assert seg.duration == pytest.approx(t_ref, rel=1e-7, abs=1e-9)
    for t in np.linspace(0.0, seg.duration, 7):
        q_ref, qd_ref, _ = traj.at_time(float(t))
        q, qd, _ = seg.sample(t)
        np.testing.assert_allclose(q, q_ref, atol=1e-7)
        np.testing.assert_allclose(qd, qd_ref, atol=1e-7)


@SETTINGS
@given(st.integers(1, 7), st.data())
def test_triangle_peaks_below_v_max(n, data):
    def floats(lo, hi):
        return np.array(data.draw(st.lists(st.floats(lo, hi, **finite), min_size=n, max_size=n)))

    v_max, a_max = floats(0.05, 5.0), floats(0.05, 10.0)
    # |d_i| < v_i^2 / a_i for every joint: no joint, hence no scaled line, reaches its speed limit.
    d = floats(-0.99, 0.99) * v_max**2 / a_max
    q0 = floats(-3.0, 3.0)
    seg = plan(q0, q0 + d, v_max, a_max, tick=0.0, limits=wide(n))
    if not d.any():
        return
    np.testing.assert_allclose(seg.t_acc, seg.t_dec, rtol=1e-9)
    _, qd, _ = seg.sample(np.linspace(0.0, seg.duration, 2001))
    assert np.all(np.abs(qd).max(axis=0) < v_max)
    assert np.all(np.abs(seg.v_cruise) < v_max)


def test_trapezoid_reaches_v_max():
    """The counterpart of the triangle: one joint moving further than v^2/a cruises at v_max."""
    seg = plan([0.0], [3.0], 1.0, 2.0, tick=0.0)
    _, qd, _ = seg.sample(np.linspace(0.0, seg.duration, 1001))
    assert np.abs(qd).max() == pytest.approx(1.0)
    assert seg.t_dec[0] - seg.t_acc[0] > 0.0


@SETTINGS
@given(problems(moving=False))
def test_still_joints_do_not_set_the_duration(p):
    q0, _, q1, v_max, a_max, tick = p
    seg = plan(q0, q1, v_max, a_max, tick=tick, limits=wide(q0.size))
    still = q1 == q0
    assert not seg.a_acc[still].any() and not seg.v_cruise[still].any() and not seg.a_dec[still].any()
    if still.all():
        assert seg.duration == 0.0
        return
    mov = ~still
    sub = plan(q0[mov], q1[mov], v_max[mov], a_max[mov], tick=tick, limits=wide(int(mov.sum())))
    assert seg.duration == sub.duration


def test_zero_length_move():
    q = params.Q_PICK
    for v0 in (None, np.zeros(6)):
        seg = plan(q, q, v0=v0)
        assert seg.duration == 0.0
        for t in (-1.0, 0.0, 0.5):
            qs, qds, qdds = seg.sample(t)
            np.testing.assert_array_equal(qs, q)
            assert not qds.any() and not qdds.any()


def test_default_limits_and_tick():
    """With no limits given the arm's own (params) apply, and the duration is in controller ticks."""
    seg = plan(params.Q_PRE_PICK, params.Q_PICK)
    lim = (params.V_MAX, params.A_MAX, params.CONTROL_TICK)
    check_segment(seg, params.Q_PRE_PICK, np.zeros(6), params.Q_PICK, *lim)
    slower = plan(params.Q_PRE_PICK, params.Q_PICK, params.V_MAX / 2, params.A_MAX / 2)
    assert slower.duration > seg.duration
    assert seg.duration == plan(params.Q_PRE_PICK, params.Q_PICK, params.V_MAX, params.A_MAX).duration


def test_sample_shapes():
    seg = plan(params.Q_PRE_PICK, params.Q_PLACE)
    assert all(x.shape == (6,) for x in seg.sample(0.3))
    assert all(x.shape == (5, 6) for x in seg.sample(np.linspace(0, 1, 5)))
    q, qd, qdd = seg.sample(np.array([0.3]))
    np.testing.assert_array_equal(q[0], seg.sample(0.3)[0])


# --- batch path ----------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 7), st.integers(1, 12), st.sampled_from([0.0, 1e-3, 0.05]), st.data())
def test_batch_equals_single(n, m, tick, data):
    def arr(lo, hi, k):
        return np.array(data.draw(st.lists(st.floats(lo, hi, **finite), min_size=k, max_size=k)))

    v_max, a_max = arr(0.05, 5.0, n), arr(0.05, 10.0, n)
    q0 = arr(-3.0, 3.0, m * n).reshape(m, n)
    q1 = arr(-3.0, 3.0, m * n).reshape(m, n)
    q1[0] = q0[0]  # a zero-length segment in every batch
    if n > 1:
        q1[-1, 0] = q0[-1, 0]  # and a still joint
    batch = plan_batch(q0, q1, v_max, a_max, tick=tick, limits=wide(n))
    assert isinstance(batch, BatchSegment) and batch.duration.shape == (m,) and len(batch) == m
    t = arr(-0.5, 1.5, m) * np.maximum(batch.duration, 1.0)
    tk = arr(-0.5, 1.5, 3 * m).reshape(m, 3) * np.maximum(batch.duration, 1.0)[:, None]
    qb, qdb, qddb = batch.sample(t)
    qk, qdk, qddk = batch.sample(tk)
    assert qb.shape == (m, n) and qk.shape == (m, 3, n)
    for i in range(m):
        single = plan(q0[i], q1[i], v_max, a_max, tick=tick, limits=wide(n))
        seg = batch.segment(i)
        assert seg.duration == pytest.approx(single.duration, rel=1e-12, abs=1e-15)
        for f in ("q0", "v0", "q1", "t_acc", "t_dec", "a_acc", "v_cruise", "a_dec"):
            got, want = getattr(seg, f), getattr(single, f)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15, err_msg=f)
        for got, want in zip((qb[i], qdb[i], qddb[i]), single.sample(t[i])):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        for got, want in zip((qk[i], qdk[i], qddk[i]), single.sample(tk[i])):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_batch_default_arm():
    rng = np.random.default_rng(0)
    q0 = rng.uniform(params.JOINT_LOWER, params.JOINT_UPPER, (50, 6))
    q1 = rng.uniform(params.JOINT_LOWER, params.JOINT_UPPER, (50, 6))
    batch = plan_batch(q0, q1)
    for i in (0, 17, 49):
        single = plan(q0[i], q1[i])
        assert batch.segment(i).duration == pytest.approx(single.duration, rel=1e-12)
    with pytest.raises(ValueError, match=r"q1\[3, j2\] = 0\.9 is outside the joint range"):
        bad = q1.copy()
        bad[3, 1] = 0.9
        plan_batch(q0, bad)


# --- bad input -----------------------------------------------------------------------------------

Q = params.Q_PRE_PICK


def _with(x, j, value):
    y = np.array(x, dtype=float)
    y[j] = value
    return y


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(q0=_with(Q, 2, np.nan)), r"q0\[j3\] = nan is not finite"),
        (dict(q1=_with(Q, 4, np.inf)), r"q1\[j5\] = inf is not finite"),
        (dict(v0=_with(np.zeros(6), 0, -np.inf)), r"v0\[j1\] = -inf is not finite"),
        (dict(v_max=_with(params.V_MAX, 1, -0.1)), r"v_max\[j2\] = -0\.1 must be finite and > 0"),
        (dict(a_max=_with(params.A_MAX, 3, 0.0)), r"a_max\[j4\] = 0\.0 must be finite and > 0"),
        (dict(a_max=_with(params.A_MAX, 5, np.nan)), r"a_max\[j6\] = nan must be finite and > 0"),
        (dict(v_max=-1.0), r"v_max\[j1\] = -1\.0 must be finite and > 0"),
        (dict(q1=_with(Q, 3, 2.0)), r"q1\[j4\] = 2\.0 is outside the joint range \[-1\.57\d*, 1\.57\d*\]"),
        (dict(q0=_with(Q, 1, 0.01)), r"q0\[j2\] = 0\.01 is outside the joint range \[0\.07\d*, 0\.65\d*\]"),
        (dict(q1=Q[:5]), r"q1 has 5 joints, expected 6"),
        (dict(v0=np.zeros(7)), r"v0 has 7 joints, expected 6"),
        (dict(v_max=np.ones(4)), r"v_max has shape \(4,\)"),
        (dict(tick=-1e-3), r"tick = -0\.001 must be finite and >= 0"),
        (dict(v0=_with(np.zeros(6), 5, 0.6)), r"v0\[j6\] = 0\.6 exceeds v_max: expected \|v0\| <= 0\.52\d*"),
        (dict(v0=_with(np.zeros(6), 1, -0.2)), r"v0\[j2\] = -0\.2 exceeds v_max: expected \|v0\| <= 0\.1"),
    ],
)
def test_bad_input_names_joint_and_value(kwargs, match):
    args = dict(q0=Q, q1=params.Q_PICK)
    args.update(kwargs)
    q0, q1 = args.pop("q0"), args.pop("q1")
    with pytest.raises(ValueError, match=match):
        plan(q0, q1, **args)


def test_bad_input_without_names():
    """Arms other than the 6-joint one are named by index; their limits must be given."""
    with pytest.raises(ValueError, match=r"q1\[2\] = nan is not finite"):
        plan([0.0, 0.0, 0.0], [0.0, 0.0, np.nan], 1.0, 1.0)
    with pytest.raises(ValueError, match=r"q0\[1\] = 5\.0 is outside the joint range \[-1\.0, 1\.0\]"):
        plan([0.0, 5.0], [0.0, 0.0], 1.0, 1.0, limits=(-np.ones(2), np.ones(2)))
    with pytest.raises(ValueError, match=r"a_max\[0\] = -2\.0 must be finite and > 0"):
        plan([0.0], [1.0], 1.0, -2.0)
    with pytest.raises(ValueError, match=r"v_max must be given for 3 joints"):
        plan([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"q0\[1, 0\] = inf is not finite"):
        plan_batch([[0.0], [np.inf]], [[1.0], [0.0]], 1.0, 1.0)
    with pytest.raises(ValueError, match=r"q1 has 1 segments, expected 2"):
        plan_batch([[0.0], [0.0]], [[1.0]], 1.0, 1.0)


def test_replan_along_the_line_stays_on_it_and_arrives():
    """Streaming targets further along one line (and a float32 round trip of the state) keeps the
    straight line: every sample lies on it, and the segment ends at its target."""
    q0 = np.array([0.0, 0.3, 0.1, 1.0, -1.0, 0.2])
    q_far = q0 + np.array([0.5, 0.05, -0.3, -0.4, 0.6, 0.2])
    first = plan(q0, q0 + 0.3 * (q_far - q0))
    q, qd, _ = first.sample(0.5 * first.duration)
    q32, qd32 = q.astype(np.float32).astype(float), qd.astype(np.float32).astype(float)
    seg = plan(q32, q_far, v0=qd32)
    assert np.allclose(seg.v0, qd32, rtol=1e-4, atol=1e-9)
    qs, _, _ = seg.sample(np.linspace(0, seg.duration, 200))
    d = q_far - q32
    s = (qs - q32) @ d / (d @ d)
    off = qs - (q32 + s[:, None] * d)
    assert np.abs(off).max() < 1e-9
    assert np.allclose(seg.sample(seg.duration)[0], q_far, atol=1e-9)


def test_compiled_law_equals_the_interpreted_source_bit_for_bit():
    """numba compiles the law's arithmetic; it must not change a single bit of it (no fused
    multiply-add, the same operation order), so the episodes stay those of the NumPy law."""
    from envs.robot import params as P
    from envs.robot import trapezoid as T

    rng = np.random.default_rng(11)
    for i in range(150):
        q0 = rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER)
        q1 = np.clip(q0 + rng.normal(0, 0.3 if i % 2 else 0.02, 6), P.JOINT_LOWER, P.JOINT_UPPER)
        v0 = (
            np.zeros(6)
            if i % 3 == 0
            else (q1 - q0) * rng.uniform(0.2, 1.5)
            if i % 3 == 1
            else rng.uniform(-1, 1, 6) * P.V_MAX * 0.7
        )
        v0 = np.clip(v0, -P.V_MAX, P.V_MAX)
        dist = q1 - q0
        for fn, args in (
            (T._moving, (dist, v0, P.V_MAX, P.A_MAX, P.CONTROL_TICK)),
            (T._line_one, (dist, P.V_MAX, P.A_MAX, P.CONTROL_TICK)),
            (T._rate_along, (dist, v0)),
        ):
            a, b = fn(*args), fn.py_func(*args)
            a, b = (x if isinstance(x, tuple) else (x,) for x in (a, b))
            assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b)), fn.__name__
        seg = T.plan(q0, q1, v0=v0)
        t = np.concatenate([[-0.1, 0.0, seg.duration], rng.uniform(0, 1.2 * seg.duration, 12)])
        f = (seg.q0, seg.v0, seg.q1, seg.t_acc, seg.t_dec, seg.a_acc, seg.v_cruise, seg.a_dec)
        args = (*(x[None] for x in f[:3]), np.array([seg.duration]), *(x[None] for x in f[3:]), t[None], True)
        assert all(np.array_equal(x, y) for x, y in zip(T._law(*args), T._law.py_func(*args)))
