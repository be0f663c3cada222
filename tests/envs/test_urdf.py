"""The URDF (envs.robot.urdf) against the MJCF it is written from: FK, joints, inertials, geometry, CLI."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest
import yourdfpy

from envs.robot import params as P
from envs.robot import urdf as U
from envs.robot.model import joint_ids, load_model

TOL = 1e-9
LINKS = ("base", "link1", "link2", "link3", "link4", "link5", "link6")
N_RANDOM = 60


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return load_model()


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    path = U.write_urdf(tmp_path_factory.mktemp("urdf") / "arm.urdf")
    return yourdfpy.URDF.load(str(path))


def _frame(pos, mat) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(mat).reshape(3, 3)
    T[:3, 3] = pos
    return T


def _configs(model) -> np.ndarray:
    """Seeded random joint vectors within the MJCF's ranges, plus the range corners and Table 3's poses."""
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    rng = np.random.default_rng(17)
    rand = rng.uniform(lo, hi, size=(N_RANDOM, P.N_JOINTS))
    return np.vstack([rand, lo, hi, np.zeros(P.N_JOINTS), P.Q_PRE_PICK, P.Q_PICK, P.Q_PLACE])


def _mujoco_frames(model, data, q) -> dict[str, np.ndarray]:
    qadr, _ = joint_ids(model)
    data.qpos[:] = 0
    data.qpos[qadr] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)  # camera frames are not part of mj_kinematics
    frames = {name: _frame(data.body(name).xpos, data.body(name).xmat) for name in LINKS}
    frames["tcp"] = _frame(data.site("tcp").xpos, data.site("tcp").xmat)
    cam = data.cam("depth_camera")
    frames[U.CAMERA_LINK] = _frame(cam.xpos, cam.xmat.reshape(3, 3) @ np.diag([1.0, -1.0, -1.0]))
    return frames


def test_fk_matches_mujoco(model, robot):
    assert robot.base_link == U.ROOT_LINK
    assert list(robot.actuated_joint_names) == list(P.JOINT_NAMES)
    data = mujoco.MjData(model)
    worst = 0.0
    for q in _configs(model):
        robot.update_cfg(dict(zip(P.JOINT_NAMES, q)))
        for name, T_mj in _mujoco_frames(model, data, q).items():
            T_urdf = robot.get_transform(name, U.ROOT_LINK)
            err = float(np.abs(T_urdf - T_mj).max())
            assert err < TOL, f"{name} at q = {q.tolist()}: |URDF - MuJoCo| = {err:.3g}"
            worst = max(worst, err)
    print(f"max FK error {worst:.3g}")


def test_tcp_is_the_mjcf_tcp_site(model, robot):
    # Zero pose: TCP at the end of the straight arm, tool z (approach) along -x (kinematics.G_ST0, 0.58 m up).
    robot.update_cfg(np.zeros(P.N_JOINTS))
    T = robot.get_transform("tcp", "base")
    np.testing.assert_allclose(T[:3, :3], [[0, 0, -1], [0, 1, 0], [1, 0, 0]], atol=TOL)
    np.testing.assert_allclose(T[:3, 3], [-(P.L1 + P.L2 + P.L3), 0, P.D1], atol=TOL)
    np.testing.assert_allclose(robot.get_transform("base", "world")[:3, 3], [0, 0, P.BASE_HEIGHT], atol=0)


def test_joints_match_mjcf(model, robot):
    types = {int(mujoco.mjtJoint.mjJNT_HINGE): "revolute", int(mujoco.mjtJoint.mjJNT_SLIDE): "prismatic"}
    moving = [j for j in robot.robot.joints if j.type != "fixed"]
    assert [j.name for j in moving] == list(P.JOINT_NAMES)
    for i, joint in enumerate(moving):
        mj = model.joint(joint.name)
        assert joint.type == types[int(mj.type[0])]
        assert (joint.type == "prismatic") == bool(P.PRISMATIC[i])
        assert joint.parent == model.body(model.body_parentid[mj.bodyid[0]]).name
        assert joint.child == model.body(mj.bodyid[0]).name
        np.testing.assert_array_equal(joint.axis, mj.axis)
        np.testing.assert_allclose([joint.limit.lower, joint.limit.upper], mj.range, atol=1e-8, rtol=0)
        assert (joint.limit.lower, joint.limit.upper) == (P.JOINT_LOWER[i], P.JOINT_UPPER[i])
        assert joint.limit.effort == model.jnt_actfrcrange[mj.id, 1] == P.TORQUE_LIMIT[i]
        assert joint.limit.velocity == P.MOTOR_SPEED[i]
    fixed = {j.child: j.parent for j in robot.robot.joints if j.type == "fixed"}
    assert fixed == {"base": "world", "tcp": "link6", U.CAMERA_LINK: "base"}


def test_inertials_match_mjcf(model, robot):
    for link in robot.robot.links:
        if link.name not in LINKS[1:]:
            assert link.inertial is None, link.name
            continue
        body = model.body(link.name)
        np.testing.assert_array_equal(link.inertial.mass, body.mass[0])
        np.testing.assert_allclose(link.inertial.origin, _frame(body.ipos, np.eye(3)), atol=0)
        np.testing.assert_allclose(link.inertial.inertia, np.diag(body.inertia), atol=0)


def test_geometry_frames_and_sizes_match_mjcf(model, robot):
    """Every MJCF arm geom is a URDF visual with its name, frame and size; collision where the MJCF collides."""
    data = mujoco.MjData(model)
    T = mujoco.mjtGeom
    base = model.body("base").id
    arm_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] >= base]
    for q in _configs(model)[:5]:
        _mujoco_frames(model, data, q)
        robot.update_cfg(dict(zip(P.JOINT_NAMES, q)))
        for g in arm_geoms:
            geom = model.geom(g)
            link = robot.link_map[model.body(geom.bodyid[0]).name]
            (visual,) = [v for v in link.visuals if v.name == geom.name]
            origin = np.eye(4) if visual.origin is None else visual.origin
            T_urdf = robot.get_transform(link.name, "world") @ origin
            err = np.abs(T_urdf - _frame(data.geom(g).xpos, data.geom(g).xmat)).max()
            assert err < TOL, geom.name
            size, kind = geom.size, int(geom.type[0])
            if kind == T.mjGEOM_BOX:
                np.testing.assert_array_equal(visual.geometry.box.size, 2 * size)
            else:
                assert kind in (T.mjGEOM_CYLINDER, T.mjGEOM_CAPSULE), geom.name
                assert (visual.geometry.cylinder.radius, visual.geometry.cylinder.length) == (size[0], 2 * size[1])
            collides = bool(geom.contype[0] or geom.conaffinity[0])
            assert any(c.name == geom.name for c in link.collisions) == collides, geom.name
            if kind == T.mjGEOM_CAPSULE:  # cylinder + two end spheres
                ends = [c for c in link.collisions if c.name.startswith(f"{geom.name}_end")]
                assert len(ends) == 2 and all(c.geometry.sphere.radius == size[0] for c in ends)


def test_rpy_round_trip_and_gimbal_lock():
    rng = np.random.default_rng(3)
    quats = list(rng.normal(size=(200, 4))) + [[1, 0, -1, 0], [1, 0, 1, 0], [1, 1, 1, 1], [0, 0, 1, 0]]
    for quat in quats:
        quat = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
        mat = U._quat_mat(quat)
        np.testing.assert_allclose(U._rpy_mat(U.mat_to_rpy(mat)), mat, atol=1e-15)
    with pytest.raises(ValueError, match="not a rotation"):
        U.mat_to_rpy(np.diag([1.0, 1.0, -1.0]))


def test_cli_writes_the_same_urdf(tmp_path, capsys):
    out = tmp_path / "cli.urdf"
    assert U.main(["--out", str(out)]) == 0
    assert out.read_text() == U.urdf_xml()
    assert str(out) in capsys.readouterr().out
    robot = yourdfpy.URDF.load(str(out))
    assert robot.robot.name == U.ROBOT_NAME
    assert U.main([]) == 0
    assert capsys.readouterr().out == U.urdf_xml()


@pytest.mark.parametrize("where", ["missing_dir", "proc"])
def test_cli_rejects_bad_out(tmp_path, capsys, where):
    bad = str(tmp_path / "no_such_dir" / "x.urdf") if where == "missing_dir" else "/proc/forbidden/x.urdf"
    assert U.main(["--out", bad]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and bad in err and "Traceback" not in err
    assert not (tmp_path / "no_such_dir").exists()


def test_cli_module_entry_point_exit_2(tmp_path):
    bad = tmp_path / "x.urdf"
    bad.mkdir()  # a directory: not writable as a file
    r = subprocess.run(
        [sys.executable, "-m", "envs.robot.urdf", "--out", str(bad)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and str(bad) in r.stderr
    assert "Traceback" not in r.stderr
