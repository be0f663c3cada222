"""Screw-form inverse dynamics against MuJoCo's own (mj_inverse, mj_fullM) on the compiled arm."""

import mujoco
import numpy as np
import pytest

from envs.robot import dynamics as D
from envs.robot import load_model
from envs.robot import params as P

TOL = 1e-6  # N m (N for J2)


@pytest.fixture(scope="module")
def mj_free():
    """The arm with constraints off: random poses put links through the ground, and mj_inverse would
    then add contact forces that are not part of the arm's rigid-body dynamics."""
    m = load_model()
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    return m, mujoco.MjData(m)


def mj_inverse(m, d, q, qd, qdd):
    d.qpos[:] = q
    d.qvel[:] = qd
    d.qacc[:] = qdd
    mujoco.mj_inverse(m, d)
    return d.qfrc_inverse.copy()


def random_states(n, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER, (n, 6))
    return q, rng.uniform(-2, 2, (n, 6)), rng.uniform(-5, 5, (n, 6))


def test_body_origins_and_inertials_are_mujocos(mj_free):
    m, d = mj_free
    d.qpos[:] = 0
    mujoco.mj_kinematics(m, d)
    base = d.site("base_frame").xpos
    for i in range(6):
        b = d.body(f"link{i + 1}")
        assert np.allclose(b.xpos - base, D.BODY_ORIGINS[i], atol=1e-12)
        assert np.allclose(b.xipos - base, D.COM0[i], atol=1e-12)
        assert np.isclose(m.body(f"link{i + 1}").mass[0], D.MASS[i])
        assert np.allclose(np.diag(m.body(f"link{i + 1}").inertia), D.INERTIA0[i])
    assert np.allclose(m.dof_armature, D.ARMATURE)


def test_inverse_dynamics_equals_mj_inverse_at_1000_states(mj_free):
    q, qd, qdd = random_states(1000, seed=0)
    ref = np.array([mj_inverse(*mj_free, *s) for s in zip(q, qd, qdd)])
    batch = D.inverse_dynamics(q, qd, qdd)
    single = np.array([D.inverse_dynamics(*s) for s in zip(q, qd, qdd)])
    assert np.abs(ref).max() > 10  # the comparison is not trivially between zeros
    assert np.abs(batch - ref).max() < TOL
    assert np.abs(single - ref).max() < TOL


def test_default_model_matches_where_nothing_touches():
    # The model as shipped (constraints on): at the pre-picking pose no link touches the ground.
    m = load_model()
    d = mujoco.MjData(m)
    qd, qdd = np.full(6, 0.3), np.linspace(-1, 1, 6)
    ref = mj_inverse(m, d, P.Q_PRE_PICK, qd, qdd)
    assert d.ncon == 0
    assert np.abs(D.inverse_dynamics(P.Q_PRE_PICK, qd, qdd) - ref).max() < TOL


def test_gravity_torque_equals_mj_inverse_at_rest(mj_free):
    m, d = mj_free
    q, _, _ = random_states(200, seed=1)
    z = np.zeros(6)
    ref = np.array([mj_inverse(m, d, x, z, z) for x in q])
    g = D.gravity_torque(q)
    assert np.abs(g - ref).max() < TOL
    # J2 lifts links 2..6 whatever the pose; J1 (vertical axis) never feels gravity.
    assert np.allclose(g[:, 1], P.LINK_MASS[1:].sum() * P.GRAVITY)
    assert np.allclose(g[:, 0], 0, atol=1e-12)


def test_gravcomp_goes_through_the_actuators_not_passive_forces(mj_free):
    # gravcomp="1" on every link with actuatorgravcomp: MuJoCo's compensation equals the gravity
    # torque, lands in qfrc_actuator, and qfrc_passive stays empty, so qfrc_inverse keeps gravity.
    m, d = mj_free
    q = random_states(1, seed=2)[0][0]
    d.qpos[:] = q
    d.qvel[:] = 0
    d.ctrl[:6], d.ctrl[6:] = q, 0.0  # servos at their targets, no velocity command: zero servo force
    mujoco.mj_forward(m, d)
    assert np.allclose(d.qfrc_passive, 0)
    assert np.abs(d.qfrc_gravcomp - D.gravity_torque(q)).max() < TOL
    assert np.abs(d.qfrc_actuator - D.gravity_torque(q)).max() < TOL


def test_mass_matrix_symmetric_positive_definite_and_equals_mj_fullM(mj_free):
    m, d = mj_free
    q, _, _ = random_states(200, seed=3)
    M = D.mass_matrix(q)
    full = np.zeros((6, 6))
    for k in range(len(q)):
        d.qpos[:] = q[k]
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)  # mujoco 4: (model, data, dst)
        assert np.abs(M[k] - full).max() < TOL
    assert np.array_equal(M, np.swapaxes(M, -1, -2))
    assert np.linalg.eigvalsh(M).min() > 0
    assert np.allclose(D.mass_matrix(q[7]), M[7], rtol=0, atol=1e-12)


def test_inverse_dynamics_splits_into_mass_matrix_and_bias():
    q, qd, qdd = random_states(50, seed=4)
    tau = D.inverse_dynamics(q, qd, qdd)
    M = D.mass_matrix(q)
    c = D.bias_torque(q, qd)
    assert np.abs(tau - (np.einsum("bij,bj->bi", M, qdd) + c)).max() < 1e-9
    no_g = D.inverse_dynamics(q, np.zeros_like(qd), qdd, gravity=False)
    assert np.abs(no_g - np.einsum("bij,bj->bi", M, qdd)).max() < 1e-9


def test_kinetic_energy_rate_is_joint_power_without_gravity():
    # d/dt (qd' M qd / 2) = qd . tau when gravity is off: checks the Coriolis terms' skew structure.
    q, qd, qdd = (x[0] for x in random_states(1, seed=5))
    h = 1e-6

    def energy(t):
        qt, qdt = q + qd * t + qdd * t**2 / 2, qd + qdd * t
        return 0.5 * qdt @ D.mass_matrix(qt, limits=False) @ qdt

    rate = (energy(h) - energy(-h)) / (2 * h)
    tau = D.inverse_dynamics(q, qd, qdd, gravity=False)
    assert abs(rate - D.joint_power(tau, qd).sum()) < 1e-5


def test_joint_power():
    tau = np.array([1.0, -50.0, 2.0, 10.0, -3.0, 0.5])
    qd = np.array([0.5, 0.1, -1.0, 0.2, 2.0, 0.0])
    assert np.allclose(D.joint_power(tau, qd), [0.5, -5.0, -2.0, 2.0, -6.0, 0.0])
    batch = D.joint_power(np.tile(tau, (3, 1)), np.tile(qd, (3, 1)))
    assert batch.shape == (3, 6)
    with pytest.raises(ValueError, match="j5"):
        D.joint_power(tau, np.where(np.arange(6) == 4, np.inf, qd))
    with pytest.raises(ValueError, match="shape"):
        D.joint_power(tau, qd[:5])


@pytest.mark.parametrize(
    "which, value, joint",
    [("q", np.nan, "j3"), ("qd", np.nan, "j2"), ("qdd", np.inf, "j6"), ("q", 2.0, "j4"), ("q", 0.0, "j2")],
)
def test_bad_input_names_the_joint(which, value, joint):
    args = {"q": P.Q_PRE_PICK.copy(), "qd": np.zeros(6), "qdd": np.zeros(6)}
    args[which][int(joint[1]) - 1] = value
    with pytest.raises(ValueError, match=joint):
        D.inverse_dynamics(**args)


@pytest.mark.parametrize("which", ["q", "qd", "qdd"])
def test_wrong_length_raises(which):
    args = {"q": P.Q_PRE_PICK.copy(), "qd": np.zeros(6), "qdd": np.zeros(6)}
    args[which] = args[which][:5]
    with pytest.raises(ValueError, match="j1..j6"):
        D.inverse_dynamics(**args)


def test_past_limit_raises_everywhere_but_can_be_skipped():
    q = P.Q_PRE_PICK.copy()
    q[4] = -2.6  # J5 limit is -144 deg = -2.513 rad
    for f in (D.gravity_torque, D.mass_matrix):
        with pytest.raises(ValueError, match="j5"):
            f(q)
    assert np.all(np.isfinite(D.gravity_torque(q, limits=False)))
