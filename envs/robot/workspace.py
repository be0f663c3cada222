"""Monte Carlo workspace of the arm (paper Sec. 5.2.1, Eq. 20; Sec. 6.1, Figure 6).

Joint values are drawn uniformly in the Table 1 ranges, theta_i = min_i + (max_i - min_i) * Rand, and
pushed through the POE forward kinematics in chunks, so that 10^6 samples need only a few tens of MB.
Positions are TCP positions in the base frame [m]; the plot shows them in mm like the paper.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from envs.robot import kinematics as K
from envs.robot import params as P

#: Samples per FK chunk: (chunk, 6, 4, 4) float64 transforms are ~6 MB.
CHUNK = 8192


def sample_joints(n: int, seed: int | None = None) -> np.ndarray:
    """n joint vectors (n, 6) drawn per Eq. 20 within the Table 1 ranges."""
    n = _check_n(n)
    rng = np.random.default_rng(seed)
    return P.JOINT_LOWER + (P.JOINT_UPPER - P.JOINT_LOWER) * rng.random((n, P.N_JOINTS))


def sample_workspace(n: int, seed: int | None = None, *, chunk: int = CHUNK) -> np.ndarray:
    """n TCP positions (n, 3) [m] in the base frame from Eq. 20 joint samples.

    The random stream is drawn chunk by chunk in the same order as one (n, 6) draw, so the cloud
    depends only on (n, seed), not on `chunk`.
    """
    n = _check_n(n)
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    rng = np.random.default_rng(seed)
    span = P.JOINT_UPPER - P.JOINT_LOWER
    out = np.empty((n, 3))
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        q = P.JOINT_LOWER + span * rng.random((stop - start, P.N_JOINTS))
        out[start:stop] = K.fk_unchecked(q)[:, :3, 3]
    return out


def bounds(points: np.ndarray) -> dict[str, tuple[float, float]]:
    """Extent of a point cloud (n, 3) [m]: {"x": (min, max), "y": ..., "z": ...}."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"points must be a non-empty (n, 3) array, got shape {pts.shape}")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return {ax: (float(lo[i]), float(hi[i])) for i, ax in enumerate("xyz")}


def analytic_bounds() -> dict[str, tuple[float, float]]:
    """Reach the geometry allows [m]: |x|, |y| <= l1 + l2 + l3 from the J1 axis; z within the lift
    range plus or minus the upper arm and forearm (l2 + l3) about the J3 axis line at height d1 + dd."""
    horiz = P.L1 + P.L2 + P.L3
    arm = P.L2 + P.L3
    z0 = P.D1
    return {
        "x": (-horiz, horiz),
        "y": (-horiz, horiz),
        "z": (float(z0 + P.JOINT_LOWER[1] - arm), float(z0 + P.JOINT_UPPER[1] + arm)),
    }


def plot_workspace(
    points: np.ndarray, path: str | Path, *, max_3d: int = 20_000, max_2d: int = 200_000, seed: int = 0
) -> Path:
    """Write Figure 6 as a PNG: the 3-D cloud and its xoy, xoz, yoz projections (mm, base frame).

    The 3-D scatter shows a random subset of `max_3d` points, the projections `max_2d`.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    pts = np.asarray(points, dtype=float)
    b = bounds(pts)  # validates the shape
    rng = np.random.default_rng(seed)
    mm = pts / P.MM

    def subset(k: int) -> np.ndarray:
        return mm if len(mm) <= k else mm[rng.choice(len(mm), k, replace=False)]

    fig = Figure(figsize=(11, 9), dpi=110)
    FigureCanvasAgg(fig)
    color = "tab:blue"
    p3 = subset(max_3d)
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    ax.scatter(p3[:, 0], p3[:, 1], p3[:, 2], s=0.3, c=color, alpha=0.4, rasterized=True)
    ax.set_xlabel("x / mm")
    ax.set_ylabel("y / mm")
    ax.set_zlabel("z / mm")
    ax.set_box_aspect(np.ptp(p3, axis=0) + 1e-9)
    ax.set_title("(a) three-dimensional workspace")
    p2 = subset(max_2d)
    for k, (i, j, name) in enumerate([(0, 1, "xoy"), (0, 2, "xoz"), (1, 2, "yoz")], start=2):
        ax = fig.add_subplot(2, 2, k)
        ax.scatter(p2[:, i], p2[:, j], s=0.2, c=color, alpha=0.3, linewidths=0, rasterized=True)
        ax.set_xlabel(f"{'xyz'[i]} / mm")
        ax.set_ylabel(f"{'xyz'[j]} / mm")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_title(f"({'abcd'[k - 1]}) {name} projection plane")
    ext = ", ".join(f"{a}: {lo / P.MM:.0f}..{hi / P.MM:.0f}" for a, (lo, hi) in b.items())
    fig.suptitle(f"Monte Carlo workspace, N = {len(pts):,} (Eq. 20); {ext} mm")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def _check_n(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"number of samples must be a positive integer, got {n!r}")
    return int(n)
