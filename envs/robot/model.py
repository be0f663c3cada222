"""The paper's arm as MJCF, built from `params` so that every length and mass has one source.

Body frames keep the base frame's orientation in the zero pose, so each joint axis reads directly
off Eq. 3-8: J1 +z, J2 +z (slide), J3 -x, J4 +y, J5 +y, J6 -x, and the arm points along -x.
"""

from __future__ import annotations

import mujoco
import numpy as np

from envs.robot import params as P

#: Collision bits: the arm collides with the world (branches, ground, stakes) but not with itself.
ARM_CONTYPE, ARM_CONAFFINITY = 1, 2
WORLD_CONTYPE, WORLD_CONAFFINITY = 2, 1

#: Link radii for the collision capsules and the central inertia estimate (ASSUMED, docs/model.md).
LINK_RADIUS = np.array([0.06, 0.055, 0.045, 0.04, 0.035, 0.06])
#: Link 3 runs from the carriage (l11) to the J4 axis (l1), so it is l1 - l11 long.
LINK_LENGTH = np.array([0.80, P.L11, P.L1 - P.L11, P.L2, P.L31, P.L32])
#: Column (link 1) centre of mass height above the base frame, from Table 2 read about the CAD
#: origin (docs/model.md): I_xx ~ m z^2 gives z = 0.35 m.
COLUMN_COM_Z = 0.35


def link_inertials() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass, centre of mass (in the body frame) and principal inertia of links 1-6.

    Table 2's tensors are taken about a CAD origin 0.8-1.3 m away (docs/model.md); read as point
    masses they put each centre of mass at its link's mid-length, which is what is used here (with
    our l1 = 272 mm). The central inertia is that of a solid cylinder of the link's length and radius.
    """
    m = P.LINK_MASS.copy()
    com = np.zeros((6, 3))
    com[0] = (0.0, 0.0, COLUMN_COM_Z)
    # Links 2..6 lie along -x; their COMs sit at mid-length of each segment (Table 2 analysis).
    com[1] = (-P.L11 / 2, 0.0, 0.0)
    com[2] = (-(P.L11 + P.L1) / 2, 0.0, 0.0)
    com[3] = (-P.L2 / 2, 0.0, 0.0)
    com[4] = (-P.L31 / 2, 0.0, 0.0)
    com[5] = (-P.L32 / 2, 0.0, 0.0)
    r, length = LINK_RADIUS, LINK_LENGTH
    axial = m * r**2 / 2
    transverse = m * (3 * r**2 + length**2) / 12
    inertia = np.stack([axial, transverse, transverse], axis=1)  # long axis x
    inertia[0] = (transverse[0], transverse[0], axial[0])  # the column stands along z
    return m, com, inertia


def check_inertia(mass: float, diag: np.ndarray, name: str) -> None:
    """Raise ValueError unless (mass, principal inertia) is a physical rigid body."""
    a, b, c = diag
    if not mass > 0:
        raise ValueError(f"{name}: mass {mass} kg, expected > 0")
    if min(diag) <= 0:
        raise ValueError(f"{name}: principal inertia {diag} kg m^2, expected all > 0")
    if a + b < c or a + c < b or b + c < a:
        raise ValueError(f"{name}: principal inertia {diag} breaks the triangle inequality")


def _fmt(v) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.atleast_1d(v))


def arm_body_xml() -> str:
    """The arm's <body> tree (chassis, base_frame site, links 1-6, cutter, tcp site)."""
    m, com, inertia = link_inertials()
    for i in range(6):
        check_inertia(m[i], inertia[i], f"link{i + 1}")

    def inertial(i: int) -> str:
        return f'<inertial pos="{_fmt(com[i])}" mass="{m[i]:.17g}" diaginertia="{_fmt(inertia[i])}"/>'

    lo, hi = P.JOINT_LOWER, P.JOINT_UPPER
    r = LINK_RADIUS
    arm = 'class="arm"'
    claws = []
    for k in range(4):  # the four claws, 90 degrees apart around the tool axis
        ang = k * np.pi / 2 + np.pi / 4
        cy, cz = 0.045 * np.cos(ang), 0.045 * np.sin(ang)
        claws.append(
            f'<geom name="claw{k}" {arm} type="capsule" size="0.008" '
            f'fromto="{-P.L32 + 0.09:.4f} {cy:.4f} {cz:.4f} {-P.L32 + 0.005:.4f} {cy * 0.35:.4f} {cz * 0.35:.4f}" rgba=".75 .75 .8 1"/>'
        )
    claws_xml = "\n              ".join(claws)
    return f"""
<body name="base" pos="0 0 {P.BASE_HEIGHT}">
  <site name="base_frame" size="0.02" rgba="1 0 0 1"/>
  <geom name="chassis" type="box" size="0.35 0.3 {P.BASE_HEIGHT / 2 - 0.01:.4f}" pos="0.12 0 {-P.BASE_HEIGHT / 2 - 0.01:.4f}"
        contype="0" conaffinity="0" rgba=".25 .27 .3 1"/>
  <camera name="depth_camera" pos="0.05 0 1.05" xyaxes="0 -1 0 0.45 0 1" fovy="70"/>
  <body name="link1" gravcomp="1">
    {inertial(0)}
    <joint name="j1" armature="{P.ARMATURE[0]:.17g}" actuatorfrcrange="{-P.TORQUE_LIMIT[0]:.17g} {P.TORQUE_LIMIT[0]:.17g}" type="hinge" axis="0 0 1" range="{lo[0]:.9g} {hi[0]:.9g}"/>
    <geom name="column" {arm} type="cylinder" size="{r[0]} 0.40" pos="0 0 0.40" rgba=".55 .57 .6 1"/>
    <body name="link2" gravcomp="1">
      {inertial(1)}
      <joint name="j2" armature="{P.ARMATURE[1]:.17g}" actuatorfrcrange="{-P.TORQUE_LIMIT[1]:.17g} {P.TORQUE_LIMIT[1]:.17g}" type="slide" axis="0 0 1" range="{lo[1]:.9g} {hi[1]:.9g}"/>
      <geom name="carriage" {arm} type="box" size="{P.L11 / 2:.4f} 0.05 0.06" pos="{-P.L11 / 2 + 0.02:.4f} 0 {P.D1}" rgba=".9 .5 .1 1"/>
      <body name="link3" gravcomp="1" pos="0 0 {P.D1}">
        {inertial(2)}
        <joint name="j3" armature="{P.ARMATURE[2]:.17g}" actuatorfrcrange="{-P.TORQUE_LIMIT[2]:.17g} {P.TORQUE_LIMIT[2]:.17g}" type="hinge" axis="-1 0 0" range="{lo[2]:.9g} {hi[2]:.9g}"/>
        <geom name="link3" {arm} type="capsule" size="{r[2]}" fromto="{-P.L11:.4f} 0 0 {-P.L1 + 0.03:.4f} 0 0" rgba=".9 .5 .1 1"/>
        <body name="link4" gravcomp="1" pos="{-P.L1:.9g} 0 0">
          {inertial(3)}
          <joint name="j4" armature="{P.ARMATURE[3]:.17g}" actuatorfrcrange="{-P.TORQUE_LIMIT[3]:.17g} {P.TORQUE_LIMIT[3]:.17g}" type="hinge" axis="0 1 0" range="{lo[3]:.9g} {hi[3]:.9g}"/>
          <geom name="upper_arm" {arm} type="capsule" size="{r[3]}" fromto="-0.02 0 0 {-P.L2 + 0.02:.4f} 0 0" rgba=".85 .85 .85 1"/>
          <body name="link5" gravcomp="1" pos="{-P.L2:.9g} 0 0">
            {inertial(4)}
            <joint name="j5" armature="{P.ARMATURE[4]:.17g}" actuatorfrcrange="{-P.TORQUE_LIMIT[4]:.17g} {P.TORQUE_LIMIT[4]:.17g}" type="hinge" axis="0 1 0" range="{lo[4]:.9g} {hi[4]:.9g}"/>
            <geom name="forearm" {arm} type="capsule" size="{r[4]}" fromto="-0.02 0 0 {-P.L31 + 0.01:.4f} 0 0" rgba=".9 .5 .1 1"/>
            <body name="link6" gravcomp="1" pos="{-P.L31:.9g} 0 0">
              {inertial(5)}
              <joint name="j6" armature="{P.ARMATURE[5]:.17g}" actuatorfrcrange="{-P.TORQUE_LIMIT[5]:.17g} {P.TORQUE_LIMIT[5]:.17g}" type="hinge" axis="-1 0 0" range="{lo[5]:.9g} {hi[5]:.9g}"/>
              <geom name="motor6" {arm} type="cylinder" size="0.04 0.04" pos="-0.04 0 0" euler="0 90 0" rgba=".3 .3 .35 1"/>
              <geom name="bucket" {arm} type="cylinder" size="{r[5]} 0.09" pos="{-P.L32 + 0.19:.4f} 0 0" euler="0 90 0" rgba=".2 .5 .25 1"/>
              {claws_xml}
              <site name="tcp" pos="{-P.L32:.9g} 0 0" quat="0.70710678 0 -0.70710678 0" size="0.012" rgba="0 1 0 1"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </body>
</body>"""


def arm_defaults_xml() -> str:
    """<default> classes for the arm: collision bits and joint armature."""
    return f"""
<default>
  <default class="arm">
    <geom contype="{ARM_CONTYPE}" conaffinity="{ARM_CONAFFINITY}" group="1"/>
  </default>
  <joint actuatorgravcomp="true" limited="true"/>
</default>"""


def arm_actuators_xml() -> str:
    """Per joint a position servo (ctrl 0-5: the setpoint) and a velocity loop (ctrl 6-11: the
    setpoint's velocity, fed forward), so the arm tracks a moving setpoint without lag; the torque
    limit of the joint (actuatorfrcrange) caps their sum and the gravity feed-forward together."""
    rows = []
    for i, name in enumerate(P.JOINT_NAMES):
        rows.append(
            f'<position name="{name}" joint="{name}" kp="{P.SERVO_KP[i]:.17g}" '
            f'ctrlrange="{P.JOINT_LOWER[i]:.17g} {P.JOINT_UPPER[i]:.17g}"/>'
        )
    for i, name in enumerate(P.JOINT_NAMES):
        rows.append(
            f'<velocity name="{name}_v" joint="{name}" kv="{P.SERVO_KV[i]:.17g}" ctrlrange="{-4 * P.V_MAX[i]:.17g} {4 * P.V_MAX[i]:.17g}"/>'
        )
    return "<actuator>\n  " + "\n  ".join(rows) + "\n</actuator>"


def arm_sensors_xml() -> str:
    """Per joint the motor's torque (qfrc_actuator: servo, velocity loop and gravity feed-forward),
    so a rollout of many physics steps returns it for each step (envs.robot.controller)."""
    rows = [f'<jointactuatorfrc name="tau_{name}" joint="{name}"/>' for name in P.JOINT_NAMES]
    return "\n  ".join(rows)


def build_mjcf(
    world_xml: str = "",
    assets_xml: str = "",
    timestep: float = 0.002,
    sensors_xml: str = "",
    contact_xml: str = "",
    extra_qpos: int = 0,
) -> str:
    """A complete MJCF document: the arm plus any extra world bodies, sensors and contact rules (the
    orchard scene); `extra_qpos`: the world's own joint coordinates after the arm's (zero in the keyframe)."""
    key_qpos = np.concatenate([P.Q_PRE_PICK, np.zeros(extra_qpos)])
    return f"""<mujoco model="dragonpick">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast" gravity="0 0 {-P.GRAVITY}"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="2048"/></visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1=".55 .7 .9" rgb2=".95 .95 1" width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1=".42 .36 .28" rgb2=".38 .32 .25"/>
    <material name="ground" texture="grid" texrepeat="8 8"/>
    {assets_xml}
  </asset>
  {arm_defaults_xml()}
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" diffuse=".8 .8 .8"/>
    <light pos="-2 2 3" dir="1 -1 -1" diffuse=".4 .4 .4"/>
    <geom name="ground" type="plane" size="6 6 0.1" material="ground" contype="{WORLD_CONTYPE}" conaffinity="{WORLD_CONAFFINITY}"/>
    {arm_body_xml()}
    {world_xml}
  </worldbody>
  {contact_xml}
  {arm_actuators_xml()}
  <sensor>
  {arm_sensors_xml()}
  {sensors_xml}
  </sensor>
  <keyframe>
    <key name="pre_picking" qpos="{_fmt(key_qpos)}" ctrl="{_fmt(np.concatenate([P.Q_PRE_PICK, np.zeros(6)]))}"/>
  </keyframe>
</mujoco>"""


def load_model(
    world_xml: str = "",
    assets_xml: str = "",
    timestep: float = 0.002,
    sensors_xml: str = "",
    contact_xml: str = "",
    extra_qpos: int = 0,
) -> mujoco.MjModel:
    """Compile the arm (optionally inside a scene with its sensors and contact rules) and return the MjModel."""
    return mujoco.MjModel.from_xml_string(
        build_mjcf(world_xml, assets_xml, timestep, sensors_xml, contact_xml, extra_qpos)
    )


def torque_sensor_adr(model: mujoco.MjModel) -> np.ndarray:
    """sensordata addresses of the six joint torques (arm_sensors_xml), J1 to J6."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"tau_{n}") for n in P.JOINT_NAMES]
    return model.sensor_adr[ids].copy()


def joint_ids(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """qpos and dof addresses of j1..j6 in `model`."""
    jids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in P.JOINT_NAMES]
    return model.jnt_qposadr[jids].copy(), model.jnt_dofadr[jids].copy()
