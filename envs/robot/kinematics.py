"""Screw-theory kinematics of the arm (paper Eq. 1-9): POE forward kinematics, space Jacobian, IK.

All in the paper's base frame (site `base_frame`), SI units. Twists are stacked [v; w] as in Eq. 1,
with v = r x w for a revolute joint through point r and v = direction for the prismatic J2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.robot import params as P

# Axis directions and a point on each axis in the zero pose (Eq. 3-8, docs/model.md).
AXES = np.array([[0, 0, 1], [0, 0, 1], [-1, 0, 0], [0, 1, 0], [0, 1, 0], [-1, 0, 0]], dtype=float)
POINTS = np.array(
    [[0, 0, 0], [0, 0, 0], [0, 0, P.D1], [-P.L1, 0, P.D1], [-(P.L1 + P.L2), 0, P.D1], [0, 0, P.D1]],
    dtype=float,
)
#: Twists zeta_i = [v; w] of Eq. 1 in the base frame.
SCREWS = np.where(
    P.PRISMATIC[:, None],
    np.hstack([AXES, np.zeros((6, 3))]),
    np.hstack([np.cross(POINTS, AXES), AXES]),
)
#: g_st(0) of Eq. 9: the TCP at the end of the straight arm, tool z (approach) along -x.
TOOL_ROT0 = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
TOOL_POS0 = np.array([-(P.L1 + P.L2 + P.L3), 0.0, P.D1])
G_ST0 = np.eye(4)
G_ST0[:3, :3] = TOOL_ROT0
G_ST0[:3, 3] = TOOL_POS0
_HAT = np.array([[[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]] for w in AXES])
_HAT2 = _HAT @ _HAT
_EYE3 = np.eye(3)
_PRISMATIC_IDX = [int(i) for i in np.flatnonzero(P.PRISMATIC)]


def _joint_label(i: int) -> str:
    return P.JOINT_NAMES[i] if 0 <= i < P.N_JOINTS else str(i)


def check_q(q, *, limits: bool = True, name: str = "q") -> np.ndarray:
    """Validate a joint vector (or a batch (..., 6)); raise ValueError naming the joint, value and limit."""
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != P.N_JOINTS:
        raise ValueError(f"{name} must have {P.N_JOINTS} joint values (j1..j6), got shape {q.shape}")
    bad = ~np.isfinite(q)
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise ValueError(f"{name}: joint {_joint_label(int(idx[-1]))} is {q[tuple(idx)]}, expected a finite number")
    if limits:
        tol = 1e-9
        low = q < P.JOINT_LOWER - tol
        high = q > P.JOINT_UPPER + tol
        if low.any() or high.any():
            idx = np.argwhere(low | high)[0]
            j = int(idx[-1])
            raise ValueError(
                f"{name}: joint {_joint_label(j)} = {q[tuple(idx)]:.6g} is outside its limit "
                f"[{P.JOINT_LOWER[j]:.6g}, {P.JOINT_UPPER[j]:.6g}] (Table 1)"
            )
    return q


def _skew(w: np.ndarray) -> np.ndarray:
    """Batched hat map (..., 3) -> (..., 3, 3)."""
    z = np.zeros(w.shape[:-1])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def joint_transforms(q: np.ndarray) -> np.ndarray:
    """exp(zeta_i theta_i) for each joint (Eq. 2): (..., 6) -> (..., 6, 4, 4), unchecked."""
    q = np.asarray(q, dtype=float)
    s, c = np.sin(q)[..., None, None], np.cos(q)[..., None, None]
    R = _EYE3 + s * _HAT + (1 - c) * _HAT2  # Rodrigues for all joints at once
    for i in _PRISMATIC_IDX:
        R[..., i, :, :] = _EYE3
    out = np.zeros(q.shape + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = np.einsum("...kij,kj->...ki", _EYE3 - R, POINTS)
    for i in _PRISMATIC_IDX:
        out[..., i, :3, 3] = q[..., i, None] * AXES[i]
    out[..., 3, 3] = 1.0
    return out


def fk_unchecked(q: np.ndarray) -> np.ndarray:
    """POE forward kinematics (Eq. 9) without input checks: (..., 6) -> (..., 4, 4)."""
    E = joint_transforms(q)
    g = E[..., 0, :, :]
    for i in range(1, 6):
        g = g @ E[..., i, :, :]
    return g @ G_ST0


def fk(q, *, limits: bool = True) -> np.ndarray:
    """TCP pose g_st(q) in the base frame (Eq. 9) as a 4x4 matrix (or a batch (..., 4, 4))."""
    return fk_unchecked(check_q(q, limits=limits))


def adjoint(g: np.ndarray) -> np.ndarray:
    """Adjoint of a homogeneous transform acting on [v; w] twists: (..., 4, 4) -> (..., 6, 6)."""
    R, p = g[..., :3, :3], g[..., :3, 3]
    out = np.zeros(g.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., :3, 3:] = _skew(p) @ R
    out[..., 3:, 3:] = R
    return out


def space_jacobian(q, *, limits: bool = True) -> np.ndarray:
    """Space Jacobian J_s(q) (6 x 6): columns Ad(e^{zeta_1 th_1} ... e^{zeta_{i-1} th_{i-1}}) zeta_i."""
    q = check_q(q, limits=limits)
    E = joint_transforms(q)
    J = np.empty(q.shape[:-1] + (6, 6))
    g = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4))
    for i in range(6):
        J[..., :, i] = (adjoint(g) @ SCREWS[i][:, None])[..., 0] if i else SCREWS[0]
        g = g @ E[..., i, :, :]
    return J


def tcp_jacobian(q, *, limits: bool = True) -> np.ndarray:
    """Geometric Jacobian of the TCP point: rows [p_dot; w] in the base frame (6 x 6)."""
    J = space_jacobian(q, limits=limits)
    p = fk_unchecked(np.asarray(q, dtype=float))[..., :3, 3]
    out = J.copy()
    out[..., :3, :] = J[..., :3, :] - _skew(p) @ J[..., 3:, :]
    return out


def cross3(a, b) -> np.ndarray:
    """np.cross of two 3-vectors, the same products and differences (bit for bit) at a tenth of its
    call cost: scene sampling and the camera call it thousands of times per reset."""
    a0, a1, a2 = (float(x) for x in a)
    b0, b1, b2 = (float(x) for x in b)
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def tool_rotation(approach, roll: float = 0.0) -> np.ndarray:
    """Tool frame whose z axis is `approach` and whose x axis is base +z projected normal to it,
    turned by `roll` [rad] about the approach axis (roll 0 in the zero pose)."""
    z = np.asarray(approach, dtype=float)
    n = np.linalg.norm(z)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"approach axis {z} must be a finite non-zero vector")
    z = z / n
    ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    x = ref - z * (ref @ z)
    x /= np.linalg.norm(x)
    y = cross3(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    return np.column_stack([x, y, z])


def rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector w (base frame) with exp([w]) R = R_target."""
    Rd = R_target @ R.T
    cos = np.clip((np.trace(Rd) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    v = np.array([Rd[2, 1] - Rd[1, 2], Rd[0, 2] - Rd[2, 0], Rd[1, 0] - Rd[0, 1]])
    if angle < 1e-7:
        return v / 2
    if np.pi - angle < 1e-4:  # near pi: axis from the symmetric part
        B = (Rd + np.eye(3)) / 2
        axis = np.sqrt(np.clip(np.diag(B), 0, None))
        k = int(np.argmax(axis))
        axis = B[k] / axis[k]
        axis /= np.linalg.norm(axis)
        if axis @ v < 0:
            axis = -axis
        return axis * angle
    return v * angle / (2 * np.sin(angle))


@dataclass(frozen=True)
class IKResult:
    """Every IK solution within the joint limits, or an empty set and the reason it is unreachable."""

    solutions: np.ndarray  # (k, 6)
    reason: str = ""

    @property
    def reachable(self) -> bool:
        """At least one joint solution within the joint ranges."""
        return len(self.solutions) > 0

    def closest(self, q_ref) -> np.ndarray:
        """The solution nearest `q_ref` in joint space (J2 weighted as 1 m ~ 1 rad)."""
        if not self.reachable:
            raise ValueError(f"no IK solution: {self.reason}")
        d = np.linalg.norm(self.solutions - np.asarray(q_ref, dtype=float), axis=1)
        return self.solutions[int(np.argmin(d))]


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _candidates(p: np.ndarray, R: np.ndarray, n_grid: int) -> list[np.ndarray]:
    """Approximate solutions from the closed form in (th3, dd, th4, th5, th6) and a 1-D root scan in th1.

    For a given th1 the arm plane must contain the tool axis a and the J5 point w = p - l3 a; that
    fixes th3 and the lift dd, and the upper arm closes the triangle only where
    f(th1) = (w'_x + l1)^2 + w'_y^2 + (w'_z - dd)^2 - l2^2 = 0.
    """
    a = R[:, 2]
    w = p - P.L3 * a
    base = np.arctan2(a[1], a[0])
    th1 = np.concatenate(
        [
            np.linspace(-np.pi, np.pi, n_grid),
            base + np.linspace(-0.05, 0.05, 401),
            base + np.pi + np.linspace(-0.05, 0.05, 401),
        ]
    )
    th1 = np.unique(_wrap(th1))

    def plane(t1):
        c1, s1 = np.cos(t1), np.sin(t1)
        ay = -s1 * a[0] + c1 * a[1]
        wx, wy = c1 * w[0] + s1 * w[1], -s1 * w[0] + c1 * w[1]
        th3 = np.arctan2(ay, a[2])
        s3, c3 = np.sin(th3), np.cos(th3)
        with np.errstate(divide="ignore", invalid="ignore"):
            dd = w[2] - P.D1 - c3 * wy / s3
        f = (wx + P.L1) ** 2 + wy**2 + (w[2] - P.D1 - dd) ** 2 - P.L2**2
        return f, th3, dd

    f, _, _ = plane(th1)
    ok = np.isfinite(f)
    sign = np.sign(f)
    idx = np.nonzero(ok[:-1] & ok[1:] & (sign[:-1] * sign[1:] <= 0))[0]
    lo, hi, flo = th1[idx], th1[idx + 1], f[idx]
    for _ in range(55):  # vectorized bisection over every bracket at once
        mid = 0.5 * (lo + hi)
        fm = plane(mid)[0]
        same = np.sign(fm) == np.sign(flo)
        lo, flo, hi = np.where(same, mid, lo), np.where(same, fm, flo), np.where(same, hi, mid)
    roots = list(0.5 * (lo + hi))
    # near-tangent roots: local minima of |f| close to zero
    af = np.abs(np.where(ok, f, np.inf))
    mins = np.nonzero((af[1:-1] <= af[:-2]) & (af[1:-1] <= af[2:]) & (af[1:-1] < 1e-3))[0] + 1
    roots.extend(th1[mins])

    out = []
    for t1 in roots:
        c1, s1 = np.cos(t1), np.sin(t1)
        ap = np.array([c1 * a[0] + s1 * a[1], -s1 * a[0] + c1 * a[1], a[2]])
        wp = np.array([c1 * w[0] + s1 * w[1], -s1 * w[0] + c1 * w[1], w[2] - P.D1])
        th3a = np.arctan2(ap[1], ap[2])
        if abs(np.sin(th3a)) > 1e-9:
            dd = wp[2] - np.cos(th3a) * wp[1] / np.sin(th3a)
            branches = [(th3a, dd), (th3a + np.pi, dd)]
        else:  # arm plane vertical: dd from the triangle, two elbow heights
            disc = P.L2**2 - (wp[0] + P.L1) ** 2 - wp[1] ** 2
            if disc < 0:
                continue
            branches = [(t3, wp[2] - sgn * np.sqrt(disc)) for t3 in (0.0, np.pi) for sgn in (1, -1)]
        for th3, dd in branches:
            s3, c3 = np.sin(th3), np.cos(th3)
            rho = s3 * wp[1] + c3 * (wp[2] - dd)
            th4 = np.arctan2(rho, -(wp[0] + P.L1))
            th45 = np.arctan2(s3 * ap[1] + c3 * ap[2], -ap[0])
            q = np.array([t1, dd, th3, th4, th45 - th4, 0.0])
            # J6 from the remaining roll about the tool axis.
            R5 = fk_unchecked(q)[:3, :3]
            rel = R5.T @ R  # J6 turns about -x, which is tool z: rel = Rot(z_tool, th6)
            q[5] = np.arctan2(rel[1, 0], rel[0, 0])
            out.append(q)
    return out


def _polish(q: np.ndarray, p: np.ndarray, R: np.ndarray, iters: int = 8) -> tuple[np.ndarray, float, float]:
    """Gauss-Newton on the full pose; returns q and the final position/rotation errors."""
    for k in range(iters):
        g = fk_unchecked(q)
        e = np.concatenate([p - g[:3, 3], rotation_error(R, g[:3, :3])])
        if np.abs(e).max() < 1e-13 or (k == 0 and np.abs(e).max() > 0.05):
            break  # converged, or not a real candidate (the wrong elbow branch)
        J = tcp_jacobian(q, limits=False)
        q = q + np.linalg.lstsq(J, e, rcond=None)[0]
    g = fk_unchecked(q)
    return q, float(np.linalg.norm(p - g[:3, 3])), float(np.linalg.norm(rotation_error(R, g[:3, :3])))


def solve_ik(
    position, rotation=None, *, approach=None, roll: float = 0.0, n_grid: int = 1441, tol: float = 1e-9
) -> IKResult:
    """All joint solutions within the Table 1 limits that put the TCP at `position` [m] with tool
    frame `rotation` (or with tool z along `approach` turned by `roll`). Never raises on an
    unreachable target: the result is empty and says why."""
    p = np.asarray(position, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"IK target position must be 3 finite numbers [m], got {position!r}")
    if rotation is None:
        if approach is None:
            raise ValueError("IK needs a rotation matrix or an approach axis")
        R = tool_rotation(approach, roll)
    else:
        R = np.asarray(rotation, dtype=float)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise ValueError(f"IK target rotation must be a 3x3 rotation matrix, got {rotation!r}")
    reach = P.L1 + P.L2 + P.L3
    lateral = np.hypot(p[0], p[1])
    if lateral > reach + 1e-9:
        return IKResult(np.empty((0, 6)), f"target {lateral:.3f} m from the J1 axis, beyond the {reach:.3f} m reach")
    sols, out_of_limits = [], 0
    for q in _candidates(p, R, n_grid):
        q, ep, er = _polish(q, p, R)
        if ep > 1e-7 or er > 1e-7:
            continue
        q[[0, 2, 3, 4, 5]] = _wrap(q[[0, 2, 3, 4, 5]])
        if np.any(q < P.JOINT_LOWER - tol) or np.any(q > P.JOINT_UPPER + tol):
            out_of_limits += 1
            continue
        q = np.clip(q, P.JOINT_LOWER, P.JOINT_UPPER)
        if not any(np.allclose(q, s, atol=1e-6) for s in sols):
            sols.append(q)
    if sols:
        return IKResult(np.array(sols))
    if out_of_limits:
        return IKResult(np.empty((0, 6)), f"{out_of_limits} pose solution(s) exist but all break a Table 1 joint limit")
    return IKResult(np.empty((0, 6)), "no arm configuration reaches this position with this tool axis")
