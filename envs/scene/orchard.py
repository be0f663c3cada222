"""The orchard row of Sec. 2.1 as MJCF: stakes and cable, a fixed pool of three-winged cladode
branches, and the fruit with its stem. Everything that changes per episode is a mocap body or a
geom size, so a reset moves bodies and never recompiles the model."""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from envs.robot import params as P
from envs.robot.kinematics import cross3
from envs.robot.model import WORLD_CONAFFINITY, WORLD_CONTYPE, load_model
from envs.scene import compliance as C

#: Pool size: one parent branch carrying the fruit plus occluding / background branches.
N_BRANCHES = 8
WINGS = 3  # dragon-fruit cladodes are three-winged (Sec. 2.1)
WING_THICKNESS = 0.018
#: Geom groups, so that ray casts can select what they see.
GROUP_WORLD, GROUP_ARM, GROUP_BRANCH, GROUP_FRUIT = 0, 1, 2, 3
HIDDEN_POS = np.array([0.0, 0.0, -20.0])
#: Wing k of a cladode points along _WING_DIR[k] in the branch frame, turned by _WING_QUAT[k] about its axis.
_WING_PHI = [2 * np.pi * k / WINGS for k in range(WINGS)]
_WING_DIR = [np.array([np.cos(phi), np.sin(phi), 0.0]) for phi in _WING_PHI]
_WING_QUAT = [np.array([np.cos(phi / 2), 0, 0, np.sin(phi / 2)]) for phi in _WING_PHI]
#: Slots of the arm's contact sensor: the contacts with the largest forces of a physics step, each
#: (count of all arm contacts, normal force, two tangential forces) in N.
ARM_CONTACT_SLOTS = 4
STAKE_Y = 1.8  # stakes at both ends of the modelled stretch of row


@dataclass(frozen=True)
class Branch:
    """A straight cladode: centre line from `start` along unit `direction` for `length` [m] (world)."""

    start: np.ndarray
    direction: np.ndarray
    length: float
    wing_width: float
    #: unit vector normal to `direction` along which wing 0 points
    wing0: np.ndarray

    def end(self) -> np.ndarray:
        """The cladode's far end [m, world frame]."""
        return self.start + self.direction * self.length


@dataclass(frozen=True)
class Fruit:
    """Fruit with its base at the cut point; `axis` points from the base to the tip (world)."""

    cut_point: np.ndarray
    axis: np.ndarray
    #: direction of the parent branch at the stem: the blades must straddle it (roll reference)
    stem_ref: np.ndarray
    length: float = 0.11
    radius: float = 0.045
    stem_length: float = 0.02
    embed: float = 0.008


@dataclass(frozen=True)
class Layout:
    """Every random choice of one episode's world."""

    fruit: Fruit
    row_x: float
    branches: tuple[Branch, ...] = field(default_factory=tuple)


def frame_from_z(z: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Rotation matrix with columns (x, y, z), z along `z` and x as close to `x_hint` as possible."""
    z = z / np.linalg.norm(z)
    x = x_hint - z * (x_hint @ z)
    if np.linalg.norm(x) < 1e-9:
        x = cross3(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = cross3(z, x)
    return np.column_stack([x, y, z])


def mat2quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), MuJoCo's order, of a rotation matrix."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).reshape(9))
    return q


def _fruit_xml(compliant: bool) -> str:
    """The fruit body: a mocap body on a rigid scene; on a compliant one a body on its parent cladode
    (pool branch 0) that the arm can touch (envs.task's contact rules)."""
    if compliant:
        w = f'contype="{WORLD_CONTYPE}" conaffinity="{WORLD_CONAFFINITY}"'
        head = '<body name="fruit" gravcomp="1"><inertial pos="0 0 0.05" mass="0.4" diaginertia="1e-3 1e-3 1e-3"/>'
    else:
        w = 'contype="0" conaffinity="0"'
        head = f'<body name="fruit" mocap="true" pos="{_v(HIDDEN_POS)}">'
    return f"""{head}
  <geom name="fruit" type="ellipsoid" size="0.045 0.045 0.055" pos="0 0 0.05" {w} group="{GROUP_FRUIT}" rgba=".85 .15 .45 1"/>
  <geom name="stem" type="cylinder" size="0.012 0.01" pos="0 0 -0.01" contype="0" conaffinity="0" group="{GROUP_FRUIT}" rgba=".35 .6 .25 1"/>
  <site name="cut_point" size="0.008" rgba="1 1 0 1"/>
</body>"""


def scene_xml(compliant: bool = False) -> str:
    """World bodies of the row: the row frame (stakes, cable), the branch pool and the fruit. Rigid
    (v0's): every branch and the fruit are mocap bodies. Compliant: each branch hangs from its
    attachment (its `start`) on two spring hinges (envs.scene.compliance), the fruit on branch 0."""
    w = f'contype="{WORLD_CONTYPE}" conaffinity="{WORLD_CONAFFINITY}"'
    branches = []
    for b in range(N_BRANCHES):
        wings = "".join(
            f'<geom name="branch{b}_wing{k}" type="box" size="0.03 {WING_THICKNESS / 2} 0.3" group="{GROUP_BRANCH}" '
            f'{w} rgba=".28 .55 .25 1"/>'
            for k in range(WINGS)
        )
        if compliant:
            joints = "".join(
                f'<joint name="branch{b}_sway_{ax}" type="hinge" axis="{axis}" range="{-C.SWAY_LIMIT} {C.SWAY_LIMIT}" '
                f'armature="{C.SWAY_ARMATURE}" stiffness="1" damping="0.1" limited="true" actuatorgravcomp="false"/>'
                for ax, axis in (("x", "1 0 0"), ("y", "0 1 0"))
            )
            inertial = '<inertial pos="0 0 0.3" mass="1" diaginertia="0.03 0.03 0.001"/>'
            fruit = _fruit_xml(True) if b == 0 else ""
            branches.append(
                f'<body name="branch{b}" pos="{_v(HIDDEN_POS)}" gravcomp="1">{inertial}{joints}{wings}{fruit}</body>'
            )
        else:
            branches.append(f'<body name="branch{b}" mocap="true" pos="{_v(HIDDEN_POS)}">{wings}</body>')
    return f"""
<body name="row" mocap="true" pos="-1.2 0 0">
  <geom name="cable" type="capsule" size="0.004" fromto="0 {-STAKE_Y} {P.CABLE_HEIGHT} 0 {STAKE_Y} {P.CABLE_HEIGHT}" {w} group="{GROUP_WORLD}" rgba=".6 .6 .6 1"/>
  <geom name="stake_a" type="cylinder" size="0.05 {P.CABLE_HEIGHT / 2 + 0.05}" pos="0 {-STAKE_Y} {P.CABLE_HEIGHT / 2 + 0.05}" {w} group="{GROUP_WORLD}" rgba=".5 .45 .4 1"/>
  <geom name="stake_b" type="cylinder" size="0.05 {P.CABLE_HEIGHT / 2 + 0.05}" pos="0 {STAKE_Y} {P.CABLE_HEIGHT / 2 + 0.05}" {w} group="{GROUP_WORLD}" rgba=".5 .45 .4 1"/>
</body>
{"".join(branches)}
{"" if compliant else _fruit_xml(False)}"""


def scene_sensors_xml(compliant: bool = False) -> str:
    """Contact sensors, so that a rollout of a control period returns every physics step's contacts:
    the arm's against anything (`arm_contact`, the ARM_CONTACT_SLOTS largest forces) and the count
    of its contacts with each branch of the pool (`arm_branch<b>`); on a compliant scene also the
    arm's contact with the fruit body (`arm_fruit`: count and the largest force)."""
    rows = [
        f'<contact name="arm_contact" subtree1="link1" data="found force" reduce="maxforce" num="{ARM_CONTACT_SLOTS}"/>'
    ]
    rows += [
        f'<contact name="arm_branch{b}" subtree1="link1" body2="branch{b}" data="found"/>' for b in range(N_BRANCHES)
    ]
    if compliant:
        rows.append('<contact name="arm_fruit" subtree1="link1" body2="fruit" data="found force" reduce="maxforce"/>')
    return "\n  ".join(rows)


#: On a compliant scene the end effector (link 6: the bucket and the claws) takes the fruit in: its
#: contacts with the fruit are the pick itself, not a collision.
COMPLIANT_CONTACT_XML = '<contact><exclude body1="fruit" body2="link6"/></contact>'


def _v(x) -> str:
    return " ".join(f"{float(a):.6g}" for a in x)


def load_scene_model(timestep: float = 0.002, compliant: bool = False) -> mujoco.MjModel:
    """The arm in the orchard row (compiled once per environment); `compliant`: swaying cladodes."""
    if not compliant:
        return load_model(scene_xml(), timestep=timestep, sensors_xml=scene_sensors_xml())
    return load_model(
        scene_xml(True),
        timestep=timestep,
        sensors_xml=scene_sensors_xml(True),
        contact_xml=COMPLIANT_CONTACT_XML,
        extra_qpos=2 * N_BRANCHES,
    )


class SceneHandles:
    """Ids of the scene's bodies and geoms in a compiled model, and in-place layout application."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        body = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
        geom = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        self.branch_body = np.array([body(f"branch{b}") for b in range(N_BRANCHES)])
        self.branch_mocap = model.body_mocapid[self.branch_body].copy()  # -1 on a compliant scene
        #: swaying cladodes (scene_xml(compliant=True)): the branches are jointed bodies, not mocap ones
        self.compliant = bool(self.branch_mocap[0] < 0)
        if self.compliant:
            jnt = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)  # noqa: E731
            self.sway_joints = np.array([[jnt(f"branch{b}_sway_{ax}") for ax in "xy"] for b in range(N_BRANCHES)])
            self.sway_qadr = model.jnt_qposadr[self.sway_joints]
            self.sway_dadr = model.jnt_dofadr[self.sway_joints]
        self.fruit_body = body("fruit")
        self.layout: Layout | None = None  # the layout last applied
        self._const_data: mujoco.MjData | None = None  # scratch of mj_setConst (compliant scenes)
        self.branch_geoms = np.array([[geom(f"branch{b}_wing{k}") for k in range(WINGS)] for b in range(N_BRANCHES)])
        self.fruit_mocap = model.body_mocapid[self.fruit_body]
        self.row_mocap = model.body_mocapid[body("row")]
        self.fruit_geom, self.stem_geom = geom("fruit"), geom("stem")
        self.cut_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "cut_point")
        arm_bodies = {body(f"link{i}") for i in range(1, 7)}
        self.arm_geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in arm_bodies])
        self.is_branch_geom = np.zeros(model.ngeom, bool)
        self.is_branch_geom[self.branch_geoms.ravel()] = True
        self.is_arm_geom = np.zeros(model.ngeom, bool)
        self.is_arm_geom[self.arm_geoms] = True
        # The compiler marks geoms at their body's origin as "same frame" and then ignores geom_pos;
        # these geoms are moved inside their bodies at reset, so clear the flag.
        model.geom_sameframe[self.branch_geoms.ravel()] = 0
        model.geom_sameframe[[self.fruit_geom, self.stem_geom]] = 0
        # The midphase culls with each body's geom tree (bvh_aabb), built at compile time from the
        # pool's original boxes: with resized wings it dropped about half of the deep arm-branch
        # contacts. The scene has few geoms per body, so the broadphase alone is cheap.
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE

    def arm_touches_world(self, data: mujoco.MjData, q: np.ndarray, branches_only: bool = True) -> bool:
        """True when the arm at joint configuration q is in contact (within its geom margins) with a
        branch (or, with branches_only=False, with anything of the world)."""
        data.qpos[:6] = q
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_collision(self.model, data)
        if data.ncon == 0:
            return False
        g1, g2 = data.contact.geom1, data.contact.geom2
        other = self.is_branch_geom if branches_only else ~self.is_arm_geom
        arm = self.is_arm_geom
        return bool(np.any((arm[g1] & other[g2]) | (arm[g2] & other[g1])))

    def clearance(self, data: mujoco.MjData, q: np.ndarray, branches: range | list[int], distmax: float) -> float:
        """Smallest distance (capped at distmax) from the arm at q to the wings of `branches` (pool indices)."""
        data.qpos[:6] = q
        mujoco.mj_kinematics(self.model, data)
        best = distmax
        for b in branches:
            for gb in self.branch_geoms[b]:
                for ga in self.arm_geoms:
                    best = min(best, mujoco.mj_geomDistance(self.model, data, int(ga), int(gb), best, None))
        return best

    def _set_box(self, g: int, half: np.ndarray, rbound: float, pos: np.ndarray, quat: np.ndarray) -> None:
        m = self.model
        m.geom_size[g] = half
        m.geom_pos[g] = pos
        m.geom_quat[g] = quat
        m.geom_rbound[g] = rbound  # compile-time bounds must follow the new size
        m.geom_aabb[g, :3] = 0.0
        m.geom_aabb[g, 3:] = half

    def apply(self, data: mujoco.MjData, layout: Layout) -> None:
        """Move the pool's bodies to `layout` (unused branches are hidden far below the ground); on a
        compliant scene also set each cladode's mass and springs and put it at rest."""
        self.layout = layout
        if self.compliant:
            self._apply_compliant(data, layout)
            return
        data.mocap_pos[self.row_mocap] = (layout.row_x, 0.0, 0.0)
        for b in range(N_BRANCHES):
            mid = self.branch_mocap[b]
            if b >= len(layout.branches):
                data.mocap_pos[mid] = HIDDEN_POS
                continue
            br = layout.branches[b]
            R = frame_from_z(br.direction, br.wing0)
            data.mocap_pos[mid] = br.start + br.direction * (br.length / 2)
            data.mocap_quat[mid] = mat2quat(R)
            self._wings(b, br, 0.0)
        f = layout.fruit
        R = frame_from_z(f.axis, f.stem_ref)
        data.mocap_pos[self.fruit_mocap] = f.cut_point
        data.mocap_quat[self.fruit_mocap] = mat2quat(R)
        self._fruit_geoms(f)

    def _wings(self, b: int, br: Branch, along: float) -> None:
        """Size and place branch b's wing boxes; `along`: the box centre's offset along the body z."""
        half = np.array([br.wing_width / 2, WING_THICKNESS / 2, br.length / 2])
        rbound = np.linalg.norm(half)
        for k in range(WINGS):
            pos = (br.wing_width / 2) * _WING_DIR[k] + np.array([0.0, 0.0, along])
            self._set_box(self.branch_geoms[b, k], half, rbound, pos, _WING_QUAT[k])

    def _apply_compliant(self, data: mujoco.MjData, layout: Layout) -> None:
        m = self.model
        data.mocap_pos[self.row_mocap] = (layout.row_x, 0.0, 0.0)
        for b in range(N_BRANCHES):
            bid, jids, dadr = self.branch_body[b], self.sway_joints[b], self.sway_dadr[b]
            data.qpos[self.sway_qadr[b]] = 0.0
            data.qvel[dadr] = 0.0
            m.qpos_spring[self.sway_qadr[b]] = 0.0
            if b >= len(layout.branches):
                m.body_pos[bid], m.body_quat[bid] = HIDDEN_POS, (1.0, 0.0, 0.0, 0.0)
                continue
            br = layout.branches[b]
            m.body_pos[bid] = br.start  # the attachment: the hinges' axis
            m.body_quat[bid] = mat2quat(frame_from_z(br.direction, br.wing0))
            self._wings(b, br, br.length / 2)
            mass = C.cladode_mass(br.length, br.wing_width, WING_THICKNESS)
            m.body_mass[bid] = mass
            m.body_ipos[bid] = (0.0, 0.0, br.length / 2)
            m.body_inertia[bid] = C.cladode_inertia(mass, br.length, br.wing_width)
            k, c = C.sway_spring(mass, br.length)
            m.jnt_stiffness[jids] = k
            m.dof_damping[dadr] = c
        # the fruit on its parent cladode (branch 0), in that cladode's frame
        f, parent = layout.fruit, layout.branches[0]
        Rb = frame_from_z(parent.direction, parent.wing0)
        Rf = frame_from_z(f.axis, f.stem_ref)
        m.body_pos[self.fruit_body] = Rb.T @ (f.cut_point - parent.start)
        m.body_quat[self.fruit_body] = mat2quat(Rb.T @ Rf)
        mass = C.fruit_mass(f.radius, f.length)
        m.body_mass[self.fruit_body] = mass
        m.body_ipos[self.fruit_body] = (0.0, 0.0, f.length / 2 - f.embed)
        a, c = f.radius, f.length / 2
        m.body_inertia[self.fruit_body] = (mass * (a * a + c * c) / 5, mass * (a * a + c * c) / 5, mass * 2 * a * a / 5)
        self._fruit_geoms(f)
        # the constants MuJoCo derives from the masses at compile time (the inverse weights that set
        # each contact's and joint limit's softness, subtree masses): recomputed for these bodies
        if self._const_data is None:
            self._const_data = mujoco.MjData(m)
        mujoco.mj_setConst(m, self._const_data)

    def _fruit_geoms(self, f: Fruit) -> None:
        m = self.model
        m.geom_size[self.fruit_geom] = (f.radius, f.radius, f.length / 2)
        m.geom_pos[self.fruit_geom] = (0.0, 0.0, f.length / 2 - f.embed)
        m.geom_rbound[self.fruit_geom] = max(f.radius, f.length / 2)
        m.geom_aabb[self.fruit_geom] = (0, 0, 0, f.radius, f.radius, f.length / 2)
        m.geom_size[self.stem_geom] = (0.012, f.stem_length / 2, 0)
        m.geom_pos[self.stem_geom] = (0.0, 0.0, -f.stem_length / 2)
        m.geom_rbound[self.stem_geom] = np.hypot(0.012, f.stem_length / 2)
        m.geom_aabb[self.stem_geom] = (0, 0, 0, 0.012, 0.012, f.stem_length / 2)

    def current_layout(self, data: mujoco.MjData) -> Layout:
        """The layout as it is now (kinematics must be current): on a compliant scene each cladode and
        the fruit where the springs, the wind and the arm have moved them; otherwise the one applied."""
        lay = self.layout
        if lay is None:
            raise RuntimeError("SceneHandles.current_layout: no layout applied yet")
        if not self.compliant:
            return lay
        branches = []
        for b, br in enumerate(lay.branches):
            R = data.xmat[self.branch_body[b]].reshape(3, 3)
            start = data.xpos[self.branch_body[b]].copy()
            branches.append(Branch(start, R[:, 2].copy(), br.length, br.wing_width, R[:, 0].copy()))
        Rf = data.xmat[self.fruit_body].reshape(3, 3)
        f = lay.fruit
        fruit = Fruit(
            data.xpos[self.fruit_body].copy(),
            Rf[:, 2].copy(),
            Rf[:, 0].copy(),
            f.length,
            f.radius,
            f.stem_length,
            f.embed,
        )
        return Layout(fruit, lay.row_x, tuple(branches))
