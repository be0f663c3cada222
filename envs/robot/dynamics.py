"""Rigid-body inverse dynamics of the arm in screw form (paper Sec. 4.2), for torque and power read-back.

A recursive Newton-Euler pass on twists and wrenches in the base frame (Lynch & Park Ch. 8, space
form): the joint screws of `kinematics.SCREWS` carried by the POE product give each link's twist and
its derivative, Newton-Euler gives each link's wrench about the base origin, and the wrenches summed
outboard projected on the screws are the joint torques. This is Kane's equation of the paper (Eq. 11)
with the screws as partial velocities. Links carry the same mass, centre of mass and inertia that
MuJoCo gets (`model.link_inertials()`), joints the same armature, so the result equals
`mujoco.mj_inverse` of the compiled arm. All functions take a single vector (6,) or a batch (..., 6).
"""

from __future__ import annotations

import numpy as np

from envs.robot import kinematics as K
from envs.robot import model as _model
from envs.robot import params as P

#: Origin of each link's body frame in the base frame in the zero pose. The body frames keep the base
#: frame's orientation there (model.py), so a body-frame vector is a base-frame vector at q = 0.
BODY_ORIGINS = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0],
        [0.0, 0.0, P.D1],
        [-P.L1, 0.0, P.D1],
        [-(P.L1 + P.L2), 0.0, P.D1],
        [-(P.L1 + P.L2 + P.L31), 0.0, P.D1],
    ]
)

_MASS, _COM_BODY, _INERTIA_DIAG = _model.link_inertials()
#: Centre of mass of each link in the base frame, zero pose.
COM0 = BODY_ORIGINS + _COM_BODY
#: Central inertia tensor of each link in the base frame, zero pose (the body frames carry no
#: inertial rotation, so the principal axes are the base axes).
INERTIA0 = np.einsum("ij,ki->kij", np.eye(3), _INERTIA_DIAG)
MASS = _MASS
ARMATURE = P.ARMATURE.copy()

_REV = ~P.PRISMATIC
_REV_COL = _REV[:, None]
_EYE = np.eye(3)
_EYE4 = np.eye(4)
_HAT = np.stack([K._skew(a) for a in K.AXES])
_HAT2 = _HAT @ _HAT
#: Each joint's axis direction and a point on it as homogeneous columns [a, 0] and [r, 1] (6, 4, 2).
_AXPT = np.zeros((6, 4, 2))
_AXPT[:, :3, 0] = K.AXES
_AXPT[:, :3, 1] = K.POINTS
_AXPT[:, 3, 1] = 1.0
#: Base acceleration that stands in for gravity (-z at 9.81 m/s^2), as a twist rate [v; w].
_A_GRAVITY = np.array([0.0, 0.0, P.GRAVITY, 0.0, 0.0, 0.0])
_EYE6 = np.eye(6)
_SLIDE = int(np.flatnonzero(P.PRISMATIC)[0])
#: Generators of each joint's exponential: rows sin(q), 1 - cos(q), q -> flattened 4x4 (6, 3, 16).
_EXP_GEN = np.zeros((6, 3, 4, 4))
for _i in range(6):
    if _REV[_i]:
        _EXP_GEN[_i, 0, :3, :3] = _HAT[_i]
        _EXP_GEN[_i, 0, :3, 3] = -_HAT[_i] @ K.POINTS[_i]
        _EXP_GEN[_i, 1, :3, :3] = _HAT2[_i]
        _EXP_GEN[_i, 1, :3, 3] = -_HAT2[_i] @ K.POINTS[_i]
    else:
        _EXP_GEN[_i, 2, :3, 3] = K.AXES[_i]
_EXP_GEN = _EXP_GEN.reshape(6, 3, 16)
_TRIL_STRICT = np.tril(np.ones((6, 6)), -1)

# hat(x) = x[..., _HAT_IDX] * _HAT_SIGN, and ad(V) for V = [v; w] likewise: [[w^, v^], [0, w^]].
_HAT_IDX = np.array([[0, 2, 1], [2, 0, 0], [1, 0, 0]])
_HAT_SIGN = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])
_AD_IDX = np.zeros((6, 6), dtype=int)
_AD_SIGN = np.zeros((6, 6))
_AD_IDX[:3, :3] = _AD_IDX[3:, 3:] = _HAT_IDX + 3
_AD_IDX[:3, 3:] = _HAT_IDX
_AD_SIGN[:3, :3] = _AD_SIGN[3:, 3:] = _AD_SIGN[:3, 3:] = _HAT_SIGN


def _hat(x: np.ndarray) -> np.ndarray:
    """Batched skew matrix (..., 3) -> (..., 3, 3)."""
    return x[..., _HAT_IDX] * _HAT_SIGN


def _ad(V: np.ndarray) -> np.ndarray:
    """Batched Lie bracket matrix of twists [v; w] (..., 6) -> (..., 6, 6): ad(V) X = [V, X]."""
    return V[..., _AD_IDX] * _AD_SIGN


def _kinematics(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Link poses T_i = e^{z1 q1}...e^{zi qi} (B, 6, 4, 4) and current joint screws
    S_i = Ad(T_{i-1}) zeta_i as rows [v; w] (B, 6, 6) (the space Jacobian, transposed), for q (B, 6)."""
    # e^{zeta q} = I + sin(q) E1 + (1 - cos(q)) E2 + q E3 (Eq. 2), one matrix product for all joints.
    coef = np.empty(q.shape + (1, 3))
    np.sin(q, out=coef[..., 0, 0])
    np.cos(q, out=coef[..., 0, 1])
    np.subtract(1.0, coef[..., 0, 1], out=coef[..., 0, 1])
    coef[..., 0, 2] = q
    Tj = (coef @ _EXP_GEN).reshape(q.shape + (4, 4))
    Tj += _EYE4
    # POE products, link index first so that the sequential loop indexes cheaply.
    Tl = np.empty((7, q.shape[0], 4, 4))  # Tl[0] = I, Tl[i] = pose of link i
    Tl[0] = _EYE4
    Tjl = Tj.swapaxes(0, 1)
    for i in range(6):
        np.matmul(Tl[i], Tjl[i], out=Tl[i + 1])
    T = Tl.swapaxes(0, 1)
    X = T[:, :-1] @ _AXPT  # each axis direction and point carried by the joint's parent
    d, r = X[..., :3, 0], X[..., :3, 1]
    S = np.empty(q.shape + (6,))
    S[..., :3] = (_hat(r) @ d[..., None])[..., 0]  # v = r x w for a revolute joint ...
    S[..., _SLIDE, :3] = d[..., _SLIDE, :]  # ... and the direction itself for the slide
    S[..., 3:] = d * _REV_COL
    return T[:, 1:], S


def _spatial_inertia(T: np.ndarray) -> np.ndarray:
    """Each link's spatial inertia in the base frame (..., 6, 6, 6) acting on twists [v; w]:
    [[m I, -m c^], [m c^, I_c - m c^ c^]] with c the centre of mass and I_c the central inertia."""
    R = T[..., :3, :3]
    c = (R @ COM0[:, :, None])[..., 0] + T[..., :3, 3]
    C = _hat(c)
    mC = MASS[:, None, None] * C
    G = np.empty(T.shape[:-2] + (6, 6))
    G[..., :3, :3] = MASS[:, None, None] * _EYE
    G[..., :3, 3:] = -mC
    G[..., 3:, :3] = mC
    G[..., 3:, 3:] = R @ INERTIA0 @ np.swapaxes(R, -1, -2) - mC @ C
    return G


def _rnea(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, gravity: bool) -> np.ndarray:
    """Unchecked recursive Newton-Euler on twists and wrenches in the base frame; inputs (..., 6)."""
    T, S = _kinematics(q)
    G = _spatial_inertia(T)
    # Link twists V_i = sum_{j<=i} S_j qd_j; their rates A_i = sum_{j<=i} S_j qdd_j + [V_{j-1}, S_j] qd_j.
    V = np.cumsum(S * qd[..., None], axis=-2)
    Vp = np.zeros(V.shape)
    Vp[..., 1:, :] = V[..., :-1, :]
    dS = (_ad(Vp) @ S[..., None])[..., 0]
    A = np.cumsum(S * qdd[..., None] + dS * qd[..., None], axis=-2)
    if gravity:
        A += _A_GRAVITY
    # Each link's wrench [f; moment about the base origin]: F = G A - ad(V)^T G V (Newton-Euler).
    F = (G @ A[..., None] - np.swapaxes(_ad(V), -1, -2) @ (G @ V[..., None]))[..., 0]
    # Joint i carries every wrench outboard of it; tau_i = S_i . F_i (Kane: screws as partial velocities).
    Fo = np.cumsum(F[..., ::-1, :], axis=-2)[..., ::-1, :]
    return np.einsum("...ik,...ik->...i", S, Fo) + ARMATURE * qdd


def _mass_matrix(q: np.ndarray) -> np.ndarray:
    """Composite-rigid-body M(q): M_jk = S_j . Gc_max(j,k) S_k with Gc_i the inertia outboard of joint i."""
    T, S = _kinematics(q)
    G = _spatial_inertia(T)
    Gc = np.cumsum(G[..., ::-1, :, :], axis=-3)[..., ::-1, :, :]
    Y = (S[..., None, :] @ Gc)[..., 0, :]  # row j: S_j^T Gc_j
    L = Y @ np.swapaxes(S, -1, -2)  # L[j, k] = S_j^T Gc_j S_k, valid for j >= k
    low = L * _TRIL_STRICT
    return low + np.swapaxes(low, -1, -2) + np.einsum("...ii->...i", L)[..., None] * _EYE6 + ARMATURE * _EYE6


def _check_rate(x, shape: tuple[int, ...], name: str, unit: str) -> np.ndarray:
    """Validate a joint-rate vector (qd, qdd, tau): same shape as q, finite; ValueError names the joint."""
    x = np.asarray(x, dtype=float)
    if x.shape != shape:
        raise ValueError(f"{name} must have shape {shape} like q (joints j1..j6), got shape {x.shape}")
    bad = ~np.isfinite(x)
    if bad.any():
        idx = tuple(np.argwhere(bad)[0])
        raise ValueError(f"{name}: joint {P.JOINT_NAMES[idx[-1]]} is {x[idx]} {unit}, expected a finite number")
    return x


def inverse_dynamics(q, qd, qdd, *, gravity: bool = True, limits: bool = True) -> np.ndarray:
    """Joint torques tau (..., 6) [N m; N for J2] that give `qdd` at (q, qd), with gravity (-z, 9.81
    m/s^2) unless `gravity=False`, and the joints' armature. Batches (..., 6) work the same.

    Raises ValueError naming the joint for a wrong shape, a non-finite value or q past a Table 1
    limit (pass `limits=False` to skip the limit check only).
    """
    q = K.check_q(q, limits=limits)
    qd = _check_rate(qd, q.shape, "qd", "[rad/s or m/s]")
    qdd = _check_rate(qdd, q.shape, "qdd", "[rad/s^2 or m/s^2]")
    return _rnea(q.reshape(-1, 6), qd.reshape(-1, 6), qdd.reshape(-1, 6), gravity).reshape(q.shape)


def gravity_torque(q, *, limits: bool = True) -> np.ndarray:
    """Torques (..., 6) that hold the arm still against gravity at q."""
    q = K.check_q(q, limits=limits)
    z = np.zeros((q.size // 6, 6))
    return _rnea(q.reshape(-1, 6), z, z, True).reshape(q.shape)


def mass_matrix(q, *, limits: bool = True) -> np.ndarray:
    """Joint-space inertia matrix M(q) (..., 6, 6) [kg m^2; kg for J2], armature included, exactly
    symmetric (composite-rigid-body algorithm on the same screws and inertias)."""
    q = K.check_q(q, limits=limits)
    return _mass_matrix(q.reshape(-1, 6)).reshape(q.shape + (6,))


def bias_torque(q, qd, *, gravity: bool = True, limits: bool = True) -> np.ndarray:
    """Coriolis, centrifugal (and gravity) torques c(q, qd) (..., 6): tau = M(q) qdd + c(q, qd)."""
    q = K.check_q(q, limits=limits)
    qd = _check_rate(qd, q.shape, "qd", "[rad/s or m/s]")
    return _rnea(q.reshape(-1, 6), qd.reshape(-1, 6), np.zeros((q.size // 6, 6)), gravity).reshape(q.shape)


def joint_power(tau, qd) -> np.ndarray:
    """Mechanical power tau * qd [W] delivered by each joint's motor (..., 6), as the HCA motors read back."""
    tau = np.asarray(tau, dtype=float)
    if tau.ndim == 0 or tau.shape[-1] != P.N_JOINTS:
        raise ValueError(f"tau must have {P.N_JOINTS} joint values (j1..j6), got shape {tau.shape}")
    _check_rate(tau, tau.shape, "tau", "[N m or N]")
    qd = _check_rate(qd, tau.shape, "qd", "[rad/s or m/s]")
    return tau * qd
