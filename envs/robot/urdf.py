"""URDF of the arm for ROS and MoveIt users (`python -m envs.robot.urdf --out FILE`), written from the compiled
MJCF of envs.robot.model so that its frames, axes, limits, inertials and geometry cannot drift from the simulation.
"""

from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from envs.robot import params as P
from envs.robot.model import load_model

ROBOT_NAME = "dragonpick_arm"
ROOT_LINK = "world"
BASE_LINK = "base"
TCP_LINK = "tcp"
CAMERA_LINK = "depth_camera_optical_frame"
#: The MJCF camera looks along its -z with y up; the ROS optical frame looks along +z with y down.
_CAM_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])
#: How far the URDF's joint limits may be from the MJCF's jnt_range (the MJCF prints them with 9 digits).
_RANGE_TOL = 1e-8


def _num(x: float) -> str:
    """Shortest text that reads back as the same float64 (no -0)."""
    return repr(float(x) + 0.0)


def _vec(v) -> str:
    return " ".join(_num(x) for x in np.asarray(v, dtype=float).ravel())


def _quat_mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix of a MuJoCo quaternion (w, x, y, z), as MuJoCo computes it."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


def _rpy_mat(rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF's rotation of fixed-axis roll, pitch, yaw: Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def mat_to_rpy(mat: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw of a rotation matrix, in float64; at pitch = +-90 deg roll is 0.

    Raises ValueError if the angles do not rebuild `mat` to 1e-12 (not a rotation matrix).
    """
    R = np.asarray(mat, dtype=float)
    cos_p = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], cos_p)
    if cos_p > 1e-9:
        roll, yaw = math.atan2(R[2, 1], R[2, 2]), math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: only yaw - roll (or yaw + roll) is defined
        roll, yaw = 0.0, math.atan2(-R[0, 1], R[1, 1])
    rpy = (roll + 0.0, pitch + 0.0, yaw + 0.0)
    err = float(np.abs(_rpy_mat(rpy) - R).max())
    if err > 1e-12:
        raise ValueError(f"matrix is not a rotation (rpy rebuilds it to {err:.2g})")
    return rpy


def _origin(parent: ET.Element, pos, mat: np.ndarray | None = None) -> None:
    """An <origin> child; omitted where pos and rotation are both zero/identity.

    Rounding residue below 1e-15 (m or rad) is written as 0.
    """
    pos = np.asarray(pos, dtype=float)
    rpy = np.zeros(3) if mat is None else np.array(mat_to_rpy(mat))
    pos, rpy = (np.where(np.abs(v) < 1e-15, 0.0, v) for v in (pos, rpy))
    if not pos.any() and not any(rpy):
        return
    attrs = {"xyz": _vec(pos)}
    if any(rpy):
        attrs["rpy"] = _vec(rpy)
    ET.SubElement(parent, "origin", attrs)


def _shape(parent: ET.Element, tag: str, name: str, shape: str, dims: dict, pos, mat, rgba) -> None:
    el = ET.SubElement(parent, tag, {"name": name})
    _origin(el, pos, mat)
    ET.SubElement(ET.SubElement(el, "geometry"), shape, {k: _vec(v) for k, v in dims.items()})
    if tag == "visual":
        color = " ".join(f"{float(c):.6g}" for c in rgba)  # MuJoCo keeps rgba in float32
        ET.SubElement(ET.SubElement(el, "material", {"name": name}), "color", {"rgba": color})


def _geoms(link: ET.Element, m: mujoco.MjModel, body: int) -> None:
    """The body's geoms as URDF primitives: visual for all, collision for those the MJCF collides.

    URDF has no capsule, so a capsule is its cylinder plus a sphere at each end (the same solid).
    """
    T = mujoco.mjtGeom
    for g in np.flatnonzero(m.geom_bodyid == body):
        name = m.geom(g).name or f"{m.body(body).name}_geom{g}"
        kind, size, pos, mat = m.geom_type[g], m.geom_size[g], m.geom_pos[g], _quat_mat(m.geom_quat[g])
        if kind == T.mjGEOM_BOX:
            parts = [(name, "box", {"size": 2 * size}, pos)]
        elif kind == T.mjGEOM_SPHERE:
            parts = [(name, "sphere", {"radius": size[0]}, pos)]
        elif kind == T.mjGEOM_CYLINDER:
            parts = [(name, "cylinder", {"radius": size[0], "length": 2 * size[1]}, pos)]
        elif kind == T.mjGEOM_CAPSULE:
            half = mat[:, 2] * size[1]
            parts = [
                (name, "cylinder", {"radius": size[0], "length": 2 * size[1]}, pos),
                (f"{name}_end0", "sphere", {"radius": size[0]}, pos - half),
                (f"{name}_end1", "sphere", {"radius": size[0]}, pos + half),
            ]
        else:
            raise ValueError(f"geom {name}: MuJoCo type {T(kind).name} has no URDF primitive")
        collides = bool(m.geom_contype[g] or m.geom_conaffinity[g])
        for part, shape, dims, p in parts:
            rot = None if shape == "sphere" else mat
            _shape(link, "visual", part, shape, dims, p, rot, m.geom_rgba[g])
            if collides:
                _shape(link, "collision", part, shape, dims, p, rot, None)


def _inertial(link: ET.Element, m: mujoco.MjModel, body: int) -> None:
    el = ET.SubElement(link, "inertial")
    _origin(el, m.body_ipos[body], _quat_mat(m.body_iquat[body]))
    ET.SubElement(el, "mass", {"value": _num(m.body_mass[body])})
    ixx, iyy, izz = m.body_inertia[body]
    zero = _num(0.0)
    ET.SubElement(
        el, "inertia", {"ixx": _num(ixx), "ixy": zero, "ixz": zero, "iyy": _num(iyy), "iyz": zero, "izz": _num(izz)}
    )


def _fixed(robot: ET.Element, name: str, parent: str, child: str, pos, mat: np.ndarray | None = None) -> None:
    joint = ET.SubElement(robot, "joint", {"name": name, "type": "fixed"})
    _origin(joint, pos, mat)
    ET.SubElement(joint, "parent", {"link": parent})
    ET.SubElement(joint, "child", {"link": child})


def _moving(robot: ET.Element, m: mujoco.MjModel, body: int) -> None:
    """The joint that moves `body` against its parent body, with the parent's body pos/quat as origin."""
    if m.body_jntnum[body] != 1:
        raise ValueError(f"body {m.body(body).name}: {m.body_jntnum[body]} joints, URDF needs exactly one")
    j = m.body_jntadr[body]
    name = m.joint(j).name
    if m.jnt_pos[j].any():
        raise ValueError(f"joint {name}: not at its body's origin (pos {m.jnt_pos[j]}), not expressed here")
    kinds = {int(mujoco.mjtJoint.mjJNT_HINGE): "revolute", int(mujoco.mjtJoint.mjJNT_SLIDE): "prismatic"}
    if int(m.jnt_type[j]) not in kinds:
        raise ValueError(f"joint {name}: MuJoCo type {mujoco.mjtJoint(m.jnt_type[j]).name} is not 1-DOF")
    i = P.JOINT_NAMES.index(name)
    lo, hi = float(P.JOINT_LOWER[i]), float(P.JOINT_UPPER[i])
    if abs(lo - m.jnt_range[j, 0]) > _RANGE_TOL or abs(hi - m.jnt_range[j, 1]) > _RANGE_TOL:
        raise ValueError(f"joint {name}: params limits [{lo}, {hi}] differ from the MJCF's {m.jnt_range[j]}")
    joint = ET.SubElement(robot, "joint", {"name": name, "type": kinds[int(m.jnt_type[j])]})
    _origin(joint, m.body_pos[body], _quat_mat(m.body_quat[body]))
    ET.SubElement(joint, "parent", {"link": m.body(m.body_parentid[body]).name})
    ET.SubElement(joint, "child", {"link": m.body(body).name})
    ET.SubElement(joint, "axis", {"xyz": _vec(m.jnt_axis[j])})
    # effort: the actuator's torque (J2: force) cap; velocity: the motors' own speed limit (both ASSUMED in params).
    limit = {
        "lower": _num(lo),
        "upper": _num(hi),
        "effort": _num(P.TORQUE_LIMIT[i]),
        "velocity": _num(P.MOTOR_SPEED[i]),
    }
    ET.SubElement(joint, "limit", limit)


def urdf_xml() -> str:
    """The arm's URDF document (an XML string), from the same parameters as the MJCF. SI units (m, rad, kg).

    Links: world (the MJCF world, ground at z = 0) -> base (the paper's base frame, site base_frame) ->
    link1..link6 (joints j1..j6, J2 the prismatic lift) -> tcp (the MJCF site tcp, approach along its z), and
    depth_camera_optical_frame on the base (ROS optical convention: z forward, x right, y down).
    """
    m = load_model()
    base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, BASE_LINK)
    bodies = [base]  # the arm's subtree, parents before children (MuJoCo numbers bodies that way)
    for b in range(base + 1, m.nbody):
        if m.body_parentid[b] in bodies:
            bodies.append(b)

    robot = ET.Element("robot", {"name": ROBOT_NAME})
    robot.append(
        ET.Comment(
            " Generated by python -m envs.robot.urdf from envs.robot.params and the MJCF of envs.robot.model; "
            "do not edit. SI units (m, rad, kg). Limits: effort = TORQUE_LIMIT, velocity = MOTOR_SPEED. "
        )
    )
    ET.SubElement(robot, "link", {"name": ROOT_LINK})
    for b in bodies:
        link = ET.SubElement(robot, "link", {"name": m.body(b).name})
        # The base is welded to the world: its MJCF mass is only the chassis box at MuJoCo's default density.
        if b != base:
            _inertial(link, m, b)
        _geoms(link, m, b)
    ET.SubElement(robot, "link", {"name": TCP_LINK})
    ET.SubElement(robot, "link", {"name": CAMERA_LINK})

    _fixed(robot, f"{ROOT_LINK}_to_{BASE_LINK}", ROOT_LINK, BASE_LINK, m.body_pos[base], _quat_mat(m.body_quat[base]))
    for b in bodies[1:]:
        _moving(robot, m, b)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, TCP_LINK)
    tcp_parent = m.body(m.site_bodyid[site]).name
    _fixed(robot, f"{tcp_parent}_to_{TCP_LINK}", tcp_parent, TCP_LINK, m.site_pos[site], _quat_mat(m.site_quat[site]))
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "depth_camera")
    cam_parent = m.body(m.cam_bodyid[cam]).name
    cam_mat = _quat_mat(m.cam_quat[cam]) @ _CAM_TO_OPTICAL
    _fixed(robot, f"{cam_parent}_to_{CAMERA_LINK}", cam_parent, CAMERA_LINK, m.cam_pos[cam], cam_mat)

    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def write_urdf(path: str | Path) -> Path:
    """Write urdf_xml() to `path` (its directory must exist) and return the path; OSError if it cannot."""
    path = Path(path)
    path.write_text(urdf_xml())
    return path


def main(argv: list[str] | None = None) -> int:
    """CLI: write the URDF to --out FILE, or print it to stdout without --out; exit 2 if FILE cannot be written."""
    prog = "python -m envs.robot.urdf"
    ap = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, metavar="FILE", help="write the URDF here (default: print it to stdout)")
    args = ap.parse_args(argv)
    if args.out is None:
        sys.stdout.write(urdf_xml())
        return 0
    try:
        write_urdf(args.out)
    except OSError as e:
        print(f"{prog}: error: cannot write {args.out}: {e.strerror or e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
