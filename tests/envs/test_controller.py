"""The simulated lower controller on the real MuJoCo arm: trajectory, queue, stop and step modes."""

import mujoco
import numpy as np
import pytest

from envs.robot import load_model
from envs.robot import params as P
from envs.robot.controller import LowerController
from envs.robot.trapezoid import plan


@pytest.fixture()
def ctrl():
    m = load_model()
    return LowerController(m, mujoco.MjData(m))


def test_runs_a_segment_and_tracks_the_setpoint(ctrl):
    ctrl.reset(P.Q_PRE_PICK)
    ctrl.recording = True
    seg = ctrl.command(P.Q_PICK)
    ctrl.advance(seg.duration + 0.5)
    r = ctrl.record.arrays()
    assert np.abs(ctrl.q - P.Q_PICK).max() < 1e-3
    # velocity feed-forward: the arm follows the moving setpoint closely
    assert np.abs(r["q"] - r["q_set"]).max() < 0.01
    assert np.allclose(r["power"], r["tau"] * r["qd"])
    assert r["t"].shape[0] == r["q"].shape[0] and np.all(np.diff(r["t"]) > 0)


def test_queue_runs_segments_back_to_back(ctrl):
    ctrl.reset(P.Q_PRE_PICK)
    a = plan(P.Q_PRE_PICK, P.Q_PICK)
    b = plan(P.Q_PICK, P.Q_PLACE)
    ctrl.enqueue(a)
    ctrl.enqueue(b)
    ctrl.advance(a.duration + b.duration + 0.6)
    assert ctrl.idle
    assert np.abs(ctrl.q - P.Q_PLACE).max() < 1e-3


def test_replan_from_moving_setpoint_is_continuous(ctrl):
    ctrl.reset(P.Q_PRE_PICK)
    ctrl.command(P.Q_PICK)
    ctrl.advance(1.0)
    q0, v0 = ctrl.setpoint()
    assert np.abs(v0).max() > 0.05
    seg = ctrl.command(P.Q_PLACE)
    assert np.allclose(seg.q0, q0) and np.allclose(seg.v0, v0)


def test_stop_brakes_within_limits(ctrl):
    ctrl.reset(P.Q_PRE_PICK)
    ctrl.command(P.Q_PICK)
    ctrl.advance(1.5)
    ctrl.stop()
    ctrl.advance(3.0)
    assert np.abs(ctrl.qd).max() < 1e-3 and ctrl.idle


def test_step_mode_peaks_above_the_trajectory(ctrl):
    ctrl.reset(P.Q_PRE_PICK)
    seg = ctrl.command(P.Q_PICK)
    planned = ctrl.advance(seg.duration + 0.5).peak_torque[3]
    ctrl.reset(P.Q_PRE_PICK)
    ctrl.step_to(P.Q_PICK)
    stepped = ctrl.advance(3.0).peak_torque[3]
    assert np.abs(ctrl.q - P.Q_PICK).max() < 2e-3
    assert stepped > planned
