"""Monte Carlo workspace (Eq. 20): reach within the geometry's, reproducible, Figure 6 written."""

import numpy as np
import pytest

from envs.robot import kinematics as K
from envs.robot import params as P
from envs.robot import workspace as W

REACH = P.L1 + P.L2 + P.L3  # 1.184 m from the J1 axis


@pytest.fixture(scope="module")
def cloud():
    return W.sample_workspace(100_000, seed=0)


def test_analytic_reach_is_the_table1_geometry():
    a = W.analytic_bounds()
    assert a["x"] == pytest.approx((-1.184, 1.184)) and a["y"] == pytest.approx((-1.184, 1.184))
    assert a["z"] == pytest.approx((0.07 - 0.912, 0.65 + 0.912))


def test_bounds_lie_within_the_analytic_reach_and_come_close_to_it(cloud):
    assert cloud.shape == (100_000, 3) and np.all(np.isfinite(cloud))
    b, a = W.bounds(cloud), W.analytic_bounds()
    for ax in "xyz":
        lo, hi = b[ax]
        assert a[ax][0] - 1e-9 <= lo < hi <= a[ax][1] + 1e-9
        # 10^5 samples fill the reachable set: the extremes are within 6 % of the arm's span
        assert lo < a[ax][0] + 0.06 * (a[ax][1] - a[ax][0])
        assert hi > a[ax][1] - 0.06 * (a[ax][1] - a[ax][0])
    assert np.hypot(cloud[:, 0], cloud[:, 1]).max() <= REACH + 1e-9


def test_points_are_the_fk_of_eq20_samples():
    q = W.sample_joints(500, seed=4)
    assert np.all(q >= P.JOINT_LOWER) and np.all(q <= P.JOINT_UPPER)
    assert np.allclose(W.sample_workspace(500, seed=4), K.fk(q)[:, :3, 3], atol=1e-12)


def test_same_seed_same_cloud_whatever_the_chunk():
    a = W.sample_workspace(20_000, seed=7)
    assert np.array_equal(a, W.sample_workspace(20_000, seed=7))
    assert np.array_equal(a, W.sample_workspace(20_000, seed=7, chunk=999))
    assert not np.array_equal(a, W.sample_workspace(20_000, seed=8))


@pytest.mark.parametrize("n", [0, -3, 2.5, True])
def test_bad_sample_count_raises(n):
    with pytest.raises(ValueError):
        W.sample_workspace(n, seed=0)


def test_bounds_rejects_bad_shapes():
    with pytest.raises(ValueError):
        W.bounds(np.zeros((4, 2)))
    with pytest.raises(ValueError):
        W.bounds(np.zeros((0, 3)))


def test_plot_written_and_non_empty(cloud, tmp_path):
    path = W.plot_workspace(cloud, tmp_path / "fig" / "workspace.png", max_3d=5000, max_2d=20_000)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 20_000  # a plot with four panels of points, not a blank canvas
