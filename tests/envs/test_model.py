"""The compiled MuJoCo arm: physical inertias, and a stable run under random servo targets."""

import mujoco
import numpy as np

from envs.robot import load_model

WARNINGS = [w for name, w in mujoco.mjtWarning.__members__.items() if name != "mjNWARNING"]


def test_every_body_inertia_is_physical():
    m = load_model()
    checked = 0
    for b in range(1, m.nbody):
        if m.body_mass[b] == 0:
            continue
        a, bb, c = m.body_inertia[b]
        name = m.body(b).name
        assert m.body_mass[b] > 0, name
        assert min(a, bb, c) > 0, name  # principal inertia: positive definite
        assert a + bb >= c and a + c >= bb and bb + c >= a, name  # triangle inequality
        checked += 1
    assert checked >= 7  # base (chassis) and links 1..6


def test_five_seconds_under_random_servo_targets_without_warnings():
    m = load_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    per_target = round(0.5 / m.opt.timestep)
    moved = np.zeros(m.nq)
    for k in range(round(5.0 / m.opt.timestep)):
        if k % per_target == 0:
            d.ctrl[:] = rng.uniform(lo, hi)
            assert np.all(d.ctrl >= lo) and np.all(d.ctrl <= hi)
            q0 = d.qpos.copy()
        mujoco.mj_step(m, d)
        moved = np.maximum(moved, np.abs(d.qpos - q0))
    warnings = {w.name: d.warning[int(w)].number for w in WARNINGS}
    assert len(warnings) >= 7 and not any(warnings.values()), warnings
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)) and np.all(np.isfinite(d.qacc))
    assert np.all(moved > 0.01)  # every joint followed its servo
