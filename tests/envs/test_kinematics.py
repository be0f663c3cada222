"""Screw-theory kinematics against the paper's Table 3 and against MuJoCo's own forward kinematics."""

import mujoco
import numpy as np
import pytest

from envs.robot import kinematics as K
from envs.robot import load_model
from envs.robot import params as P


@pytest.fixture(scope="module")
def mj():
    m = load_model()
    return m, mujoco.MjData(m)


def tcp_in_base(m, d, q):
    d.qpos[:6] = q
    mujoco.mj_kinematics(m, d)
    Rb = d.site("base_frame").xmat.reshape(3, 3)
    pb = d.site("base_frame").xpos
    return Rb.T @ (d.site("tcp").xpos - pb), Rb.T @ d.site("tcp").xmat.reshape(3, 3)


@pytest.mark.parametrize(
    "q, p_paper",
    [(P.Q_PRE_PICK, P.P_PRE_PICK), (P.Q_PLACE, P.P_PLACE_SIGN_FIXED)],
    ids=["pre-picking", "placement"],
)
def test_table3_rows_within_5mm(mj, q, p_paper):
    p = K.fk(q)[:3, 3]
    assert np.linalg.norm(p - p_paper) < 5e-3
    assert np.allclose(tcp_in_base(*mj, q)[0], p, atol=1e-12)


def test_table3_picking_row_residual_is_the_documented_one():
    # docs/model.md: the picking row cannot be met together with the other two rows.
    residual = np.linalg.norm(K.fk(P.Q_PICK)[:3, 3] - P.P_PICK)
    assert 0.03 < residual < 0.06


def test_placement_literal_sign_is_the_paper_typo():
    p = K.fk(P.Q_PLACE)[:3, 3]
    assert abs(p[2] - P.P_PLACE[2]) > 0.02 and abs(abs(p[2]) - abs(P.P_PLACE[2])) < 1e-3


def test_poe_equals_mujoco_tcp_at_1000_configs(mj):
    rng = np.random.default_rng(1)
    worst = 0.0
    for q in rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER, (1000, 6)):
        p, R = tcp_in_base(*mj, q)
        g = K.fk(q)
        worst = max(worst, np.abs(g[:3, 3] - p).max(), np.abs(g[:3, :3] - R).max())
    assert worst < 1e-9


def test_batched_fk_equals_single():
    q = np.random.default_rng(2).uniform(P.JOINT_LOWER, P.JOINT_UPPER, (50, 6))
    assert np.allclose(K.fk(q), np.stack([K.fk(x) for x in q]), atol=1e-14)


def test_jacobian_equals_finite_differences():
    rng = np.random.default_rng(3)
    eps = 1e-6
    for q in rng.uniform(P.JOINT_LOWER + 0.01, P.JOINT_UPPER - 0.01, (20, 6)):
        J = K.tcp_jacobian(q)
        Js = K.space_jacobian(q)
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = eps
            g1, g0 = K.fk_unchecked(q + dq), K.fk_unchecked(q - dq)
            dp = (g1[:3, 3] - g0[:3, 3]) / (2 * eps)
            dw = K.rotation_error(g1[:3, :3], g0[:3, :3]) / (2 * eps)
            assert np.allclose(J[:3, i], dp, atol=1e-7)
            assert np.allclose(J[3:, i], dw, atol=1e-7)
            # space Jacobian: twist [v; w] with v = p_dot - w x p
            p = K.fk_unchecked(q)[:3, 3]
            assert np.allclose(Js[:3, i], dp - np.cross(dw, p), atol=1e-6)


def test_ik_round_trip_1000_targets():
    rng = np.random.default_rng(4)
    worst_p = worst_r = 0.0
    for q in rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER, (1000, 6)):
        g = K.fk(q)
        res = K.solve_ik(g[:3, 3], g[:3, :3])
        assert res.reachable, (q, res.reason)
        for s in res.solutions:
            assert np.all(s >= P.JOINT_LOWER) and np.all(s <= P.JOINT_UPPER)
            gs = K.fk(s)
            worst_p = max(worst_p, np.linalg.norm(gs[:3, 3] - g[:3, 3]))
            worst_r = max(worst_r, np.linalg.norm(K.rotation_error(g[:3, :3], gs[:3, :3])))
    assert worst_p < 1e-6 and worst_r < 1e-6


def test_ik_from_approach_axis_and_roll():
    q = np.array([0.1, 0.4, 0.3, 0.5, -0.4, 0.2])
    g = K.fk(q)
    R0 = K.tool_rotation(g[:3, 2], 0.0)
    roll = np.arctan2(g[:3, 0] @ R0[:, 1], g[:3, 0] @ R0[:, 0])
    assert np.allclose(K.tool_rotation(g[:3, 2], roll), g[:3, :3], atol=1e-12)
    res = K.solve_ik(g[:3, 3], approach=g[:3, 2], roll=roll)
    assert np.allclose(res.closest(q), q, atol=1e-8)


def test_zero_pose_tool_frame_matches_roll_zero():
    assert np.allclose(K.tool_rotation([-1, 0, 0], 0.0), K.fk_unchecked(np.zeros(6))[:3, :3])


@pytest.mark.parametrize(
    "p, approach",
    [([3.0, 0.0, 0.5], [-1, 0, 0]), ([-0.2, 0.0, 2.5], [0, 0, 1]), ([0.0, 0.0, -1.5], [0, 0, -1])],
)
def test_ik_unreachable_gives_reason_not_nan(p, approach):
    res = K.solve_ik(p, approach=approach)
    assert not res.reachable and res.reason
    assert res.solutions.shape == (0, 6)
    with pytest.raises(ValueError, match="no IK solution"):
        res.closest(P.Q_PRE_PICK)


def test_ik_out_of_limit_only_solutions_are_reported():
    # J2 (lift) below 70 mm: the pose exists for dd = 0.02 m but breaks Table 1.
    q = P.Q_PRE_PICK.copy()
    q[1] = 0.02
    g = K.fk(q, limits=False)
    res = K.solve_ik(g[:3, 3], g[:3, :3])
    assert all(abs(s[1] - 0.02) > 1e-6 for s in res.solutions)


@pytest.mark.parametrize(
    "q, match",
    [
        (np.zeros(5), "6 joint values"),
        (np.array([0, 0.3, np.nan, 0, 0, 0]), "j3 is nan"),
        (np.array([0, 0.9, 0, 0, 0, 0]), r"j2 = 0.9 is outside its limit \[0.07, 0.65\]"),
        (np.array([0, 0.3, 0, 2.0, 0, 0]), r"j4 = 2 is outside its limit \[-1.5708, 1.5708\]"),
    ],
)
def test_bad_joint_vectors_raise_naming_joint_value_limit(q, match):
    with pytest.raises(ValueError, match=match):
        K.fk(q)
    with pytest.raises(ValueError, match=match):
        K.space_jacobian(q)


def test_bad_ik_targets_raise():
    with pytest.raises(ValueError, match="position"):
        K.solve_ik([np.nan, 0, 0], approach=[1, 0, 0])
    with pytest.raises(ValueError, match="approach"):
        K.solve_ik([0.5, 0, 0], approach=[0, 0, 0])
    with pytest.raises(ValueError, match="rotation"):
        K.solve_ik([0.5, 0, 0], np.ones((3, 3)))
