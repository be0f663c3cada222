"""Random orchard scenes that hit a requested occlusion mix.

A scene starts from a reachable cut pose (sampled in joint space, so no IK is needed at reset), hangs
the fruit there on its parent cladode, and adds occluding and background branches placed for the
requested bucket; the measured bucket decides, and the sampler retries until it matches.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from envs.robot import kinematics as K
from envs.robot import params as P
from envs.scene import occlusion as O
from envs.scene.orchard import Branch, Fruit, Layout, SceneHandles

BASE = np.array([0.0, 0.0, P.BASE_HEIGHT])
#: The paper's field mix (Sec. 6.5): 75 % of fruit unobstructed, 25 % obstructed by stems.
DEFAULT_MIX = {
    "none": 1 - P.FIELD_OBSTRUCTED_FRACTION,
    "partial": P.FIELD_OBSTRUCTED_FRACTION / 2,
    "heavy": P.FIELD_OBSTRUCTED_FRACTION / 2,
}
#: Buckets a mix may ask for: the measured occlusion buckets, and "enclosed" (issue 16: a cladode lies
#: across the cut pose itself, so no collision-free path exists, but a gentle push reaches it; needs
#: compliant cladodes and the gentle contact rule, envs.task.World draws and checks these scenes).
SCENE_BUCKETS = (*O.BUCKETS, "enclosed")
#: The living orchard's mix (with envs.config.PRESETS["living"]): the paper's obstructed share and
#: more, a fifth of the scenes enclosed.
LIVING_MIX = {"none": 0.6, "partial": 0.1, "heavy": 0.1, "enclosed": 0.2}
MIXES = {
    "default": DEFAULT_MIX,
    "clear": {"none": 1.0},
    "heavy": {"heavy": 1.0},
    "obstructed": {"partial": 0.5, "heavy": 0.5},
    "enclosed": {"enclosed": 1.0},
    "living": LIVING_MIX,
}
#: Pushers of an enclosed scene: cladodes through the forearm (J5 to the J6 flange) at the cut pose,
#: at these fractions along it.
PUSH_SPAN = (0.3, 0.9)
#: Joint box in which cut poses are drawn (around the paper's picking pose of Table 3). J4 stays
#: 20 deg clear of 0, where the upper arm lies on the J3 axis (a singularity: there a few mm of
#: camera error leave the reachable set), and J2 clear of the lift's ends for the same reason.
GOAL_LOW = np.array([-0.45, 0.15, -0.7, 0.35, -1.9, 0.0])
GOAL_HIGH = np.array([0.45, 0.55, 0.7, 1.25, -0.3, 0.0])
#: Cut poses closer than this to a singularity (smallest singular value of the TCP Jacobian, in
#: mixed m/rad units) are not drawn: there a few mm of camera error move the IK joints by tenths.
MIN_SIGMA = 0.04
#: Free space [m] every occluder leaves around the arm at the start and at the cut pose.
CLEARANCE = 0.03
#: Occluder layouts drawn per fruit before a new fruit is drawn.
OCCLUDER_DRAWS = 5
START_NOISE = np.array([0.03, 0.01, 0.03, 0.03, 0.03, 0.03])  # around the pre-picking pose


@dataclass(frozen=True)
class Scene:
    """One episode's world and task: the layout, start and cut-pose joints, and its occlusion."""

    layout: Layout
    q_start: np.ndarray
    q_goal: np.ndarray
    occlusion: O.Occlusion
    requested: str
    tries: int

    @property
    def bucket(self) -> str:
        """The scene's bucket: "enclosed" for an enclosed scene, else the measured one (Occlusion.bucket)."""
        return "enclosed" if self.requested == "enclosed" else self.occlusion.bucket

    @property
    def cut_point(self) -> np.ndarray:
        """Cut point in the base frame [m]."""
        return self.layout.fruit.cut_point - BASE

    @property
    def approach(self) -> np.ndarray:
        """Required tool approach axis (base frame): from the fruit tip towards its base."""
        return -self.layout.fruit.axis

    @property
    def roll_ref(self) -> np.ndarray:
        """Direction the claws must line up with (mod 90 deg) to straddle the stem."""
        return self.layout.fruit.stem_ref


def check_mix(mix: dict[str, float]) -> dict[str, float]:
    """Validate a bucket mix: known buckets, non-negative weights summing to 1."""
    if not isinstance(mix, dict) or not mix:
        raise ValueError(f"occlusion mix must be a non-empty dict of bucket -> weight, got {mix!r}")
    for k, w in mix.items():
        if k not in SCENE_BUCKETS:
            raise ValueError(f"occlusion mix: unknown bucket {k!r}, expected one of {SCENE_BUCKETS}")
        if not (np.isfinite(w) and w >= 0):
            raise ValueError(f"occlusion mix: weight of {k!r} is {w}, expected >= 0")
    total = sum(mix.values())
    if abs(total - 1) > 1e-6:
        raise ValueError(f"occlusion mix weights sum to {total}, expected 1")
    return dict(mix)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _perp(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    p = K.cross3(v, rng.normal(size=3))
    return _unit(p)


class SceneSampler:
    """Draws scenes into the pool of a compiled scene model (mutates model geoms and data mocaps)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, handles: SceneHandles, max_tries: int = 60):
        self.model, self.data, self.h = model, data, handles
        self.max_tries = max_tries
        self.qadr = np.arange(6)
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "depth_camera")

    # -- pieces ---------------------------------------------------------------------------------
    def _goal(self, rng: np.random.Generator) -> np.ndarray:
        """A joint cut pose whose fruit hangs plausibly: pointing out of the row and not down."""
        for _ in range(50):
            q = rng.uniform(GOAL_LOW, GOAL_HIGH, size=(32, 6))
            g = K.fk_unchecked(q)
            fruit_axis = -g[:, :3, 2]
            p = g[:, :3, 3] + BASE
            ok = (fruit_axis[:, 0] > 0.3) & (fruit_axis[:, 2] > -0.2) & (p[:, 2] > P.FRUIT_HEIGHT_MIN + 0.1)
            ok &= (p[:, 2] < P.CABLE_HEIGHT - 0.12) & (p[:, 0] < -0.6) & (np.abs(p[:, 1]) < 0.6)
            for i in np.flatnonzero(ok):
                if np.linalg.svd(K.tcp_jacobian(q[i], limits=False), compute_uv=False)[-1] > MIN_SIGMA:
                    return q[i]
        raise RuntimeError("could not draw a cut pose: GOAL_LOW/GOAL_HIGH leave no plausible fruit")

    def _fruit_and_parent(self, q: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, Fruit, Branch]:
        g = K.fk_unchecked(q)
        a = g[:3, 2]
        # Parent cladode direction at the stem: roughly vertical, tilted about the fruit axis.
        ref = K.tool_rotation(a, rng.uniform(-0.35, 0.35))[:, 0]
        # J6 so that the claws (x axis, 4-fold symmetric) line up with ref: the smallest such turn.
        x0, y0 = g[:3, 0], g[:3, 1]
        psi = np.arctan2(ref @ y0, ref @ x0)
        q = q.copy()
        q[5] = (psi + np.pi / 4) % (np.pi / 2) - np.pi / 4
        cut = g[:3, 3] + BASE
        fruit = Fruit(
            cut_point=cut,
            axis=-a,
            stem_ref=ref,
            length=rng.uniform(0.09, 0.13),
            radius=rng.uniform(0.035, 0.05),
            stem_length=rng.uniform(0.015, 0.03),
        )
        width = rng.uniform(0.04, 0.07)
        centre = cut + a * (fruit.stem_length + width)
        up = ref if ref[2] > 0 else -ref
        t_up = min((P.CABLE_HEIGHT - centre[2]) / max(up[2], 0.3), 0.9)
        top = centre + up * t_up
        parent = Branch(start=top, direction=-up, length=t_up + rng.uniform(0.15, 0.35), wing_width=width, wing0=-a)
        return q, fruit, parent

    def _hanging(self, through: np.ndarray, row_x: float, rng: np.random.Generator, extra=(0.1, 0.35)) -> Branch:
        """A cladode passing through `through` (world): hanging from the cable, drooping from a
        higher cladode, or rising from a lower one (the plant is a tangle along the row)."""
        kind = rng.random()
        top = np.array([row_x + rng.uniform(-0.05, 0.05), through[1] + rng.uniform(-0.25, 0.25), P.CABLE_HEIGHT])
        if kind < 0.4:  # hangs from the cable
            pass
        elif kind < 0.7:  # droops from a cladode somewhat higher up
            top[2] = min(P.CABLE_HEIGHT, through[2] + rng.uniform(0.2, 0.45))
        else:  # rises from a cladode lower down
            top[2] = max(0.3, through[2] - rng.uniform(0.25, 0.5))
        if abs(through[2] - top[2]) < 0.1:
            top[2] = through[2] + 0.3
        d = _unit(through - top)
        length = np.linalg.norm(through - top) + rng.uniform(*extra)
        return Branch(start=top, direction=d, length=length, wing_width=rng.uniform(0.04, 0.08), wing0=_perp(d, rng))

    def _occluders(self, bucket: str, fruit: Fruit, q_start, q_goal, row_x, camera, rng) -> list[Branch]:
        out = []
        if bucket == "heavy":
            for _ in range(rng.integers(1, 3)):
                u = rng.uniform(0.3, 0.65)
                line = O.arm_polylines(q_start + u * (q_goal - q_start)) + BASE
                k = rng.integers(2, 4)  # the forearm or the cutter: they sweep the most
                p = line[k] + rng.uniform(0.2, 0.8) * (line[k + 1] - line[k])
                out.append(self._hanging(p, row_x, rng, extra=(0.03, 0.15)))
        elif bucket == "partial":
            centre = fruit.cut_point + fruit.axis * fruit.length / 2
            view = centre - camera
            p = camera + view * rng.uniform(0.55, 0.92)
            p += _perp(view, rng) * rng.uniform(0.02, 0.10)
            out.append(self._hanging(p, row_x, rng))
        for _ in range(rng.integers(1, 4)):  # background branches along the row, clear of the fruit
            side = rng.choice([-1.0, 1.0])
            y = fruit.cut_point[1] + side * rng.uniform(0.45, 1.3)
            p = np.array([row_x + rng.uniform(-0.1, 0.05), y, rng.uniform(0.4, 1.1)])
            out.append(self._hanging(p, row_x, rng))
        return out

    def _clear(self, layout: Layout, q_start: np.ndarray, q_goal: np.ndarray) -> bool:
        """Occluders keep CLEARANCE from the arm at the start and at the cut pose, so that a cut pose
        computed from a few mm of camera error is still free (the parent branch, 0, is excluded)."""
        others = range(1, len(layout.branches))
        return all(self.h.clearance(self.data, q, others, CLEARANCE) >= CLEARANCE for q in (q_start, q_goal))

    def arm_hits_branch(self, q: np.ndarray) -> bool:
        """True when the arm at joint configuration q touches a branch of the current layout."""
        return self.h.arm_touches_world(self.data, q)

    # -- public ---------------------------------------------------------------------------------
    @staticmethod
    def draw_bucket(rng: np.random.Generator, mix: dict[str, float] | None = None) -> str:
        """The bucket of the next scene, drawn from `mix` (the paper's field mix by default)."""
        mix = mix or DEFAULT_MIX
        names = list(mix)
        return names[rng.choice(len(names), p=np.array([mix[n] for n in names]))]

    def enclosed_candidate(self, rng: np.random.Generator) -> Scene:
        """A scene whose cut pose is blocked: one or two cladodes cross the forearm at the cut pose
        (so no collision-free path exists: the goal itself touches them), the start and the other
        branches kept clear. Whether a gentle push reaches it is envs.task.World's check."""
        for tries in range(1, self.max_tries + 1):
            q_start = np.clip(P.Q_PRE_PICK + rng.normal(0, START_NOISE), P.JOINT_LOWER, P.JOINT_UPPER)
            q_goal, fruit, parent = self._fruit_and_parent(self._goal(rng), rng)
            row_x = parent.start[0]
            camera = self._camera_pos(q_start)
            line = O.arm_polylines(q_goal) + BASE
            pushers = [
                self._hanging(line[2] + rng.uniform(*PUSH_SPAN) * (line[3] - line[2]), row_x, rng, extra=(0.05, 0.2))
                for _ in range(rng.integers(1, 3))
            ]
            background = self._occluders("none", fruit, q_start, q_goal, row_x, camera, rng)
            branches = [parent, *pushers, *background][: len(self.h.branch_mocap)]
            layout = Layout(fruit=fruit, row_x=row_x, branches=tuple(branches))
            self.h.apply(self.data, layout)
            others = [b for b in range(1, len(branches)) if b > len(pushers)]
            if (
                self.arm_hits_branch(q_start)
                or not self.arm_hits_branch(q_goal)
                or self.h.clearance(self.data, q_start, range(1, len(branches)), CLEARANCE) < CLEARANCE
                or self.h.clearance(self.data, q_goal, others, CLEARANCE) < CLEARANCE
            ):
                continue
            if not self._every_ik_blocked(fruit, q_goal):
                continue  # another arm posture reaches the cut pose clear of the pushers
            occ = O.measure(self.model, self.data, camera, fruit, q_start, q_goal)
            return Scene(layout, q_start, q_goal, occ, "enclosed", tries)
        raise RuntimeError(f"no enclosed scene in {self.max_tries} draws")

    def _every_ik_blocked(self, fruit: Fruit, q_goal: np.ndarray) -> bool:
        """Every IK solution of the cut pose (K.solve_ik, as the planner solves it), for each of the
        four claw rolls the success test takes for the same cut, touches a branch: no collision-free
        path ends there."""
        R = K.fk_unchecked(q_goal)[:3, :3]
        for k in range(4):  # the claws' 90 deg symmetry about the tool axis
            c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
            Rk = R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            if not all(self.arm_hits_branch(q) for q in K.solve_ik(fruit.cut_point - BASE, Rk).solutions):
                return False
        return True

    def sample(self, rng: np.random.Generator, mix: dict[str, float] | None = None, bucket: str | None = None) -> Scene:
        """Draw the bucket from `mix` (or take `bucket`), then draw scenes until one measures so."""
        if bucket is None:
            bucket = self.draw_bucket(rng, mix)
        if bucket == "enclosed":
            raise ValueError("enclosed scenes are drawn by envs.task.World (they need a physics check)")
        if bucket not in O.BUCKETS:
            raise ValueError(f"unknown occlusion bucket {bucket!r}, expected one of {O.BUCKETS}")
        best = None
        tries = 0
        for _ in range(self.max_tries // OCCLUDER_DRAWS):
            q_start = np.clip(P.Q_PRE_PICK + rng.normal(0, START_NOISE), P.JOINT_LOWER, P.JOINT_UPPER)
            q_goal, fruit, parent = self._fruit_and_parent(self._goal(rng), rng)
            row_x = parent.start[0]
            camera = self._camera_pos(q_start)
            for _ in range(OCCLUDER_DRAWS):  # the fruit stays; only the other branches are drawn again
                tries += 1
                branches = [parent, *self._occluders(bucket, fruit, q_start, q_goal, row_x, camera, rng)]
                layout = Layout(fruit=fruit, row_x=row_x, branches=tuple(branches[: len(self.h.branch_mocap)]))
                self.h.apply(self.data, layout)
                if (
                    self.arm_hits_branch(q_goal)
                    or self.arm_hits_branch(q_start)
                    or not self._clear(layout, q_start, q_goal)
                ):
                    continue
                occ = O.measure(self.model, self.data, camera, fruit, q_start, q_goal)
                best = Scene(layout, q_start, q_goal, occ, bucket, tries)
                if occ.bucket == bucket:
                    return best
        while best is None:  # nothing collision-free for this bucket: a scene without occluders
            q_start = np.clip(P.Q_PRE_PICK + rng.normal(0, START_NOISE), P.JOINT_LOWER, P.JOINT_UPPER)
            q_goal, fruit, parent = self._fruit_and_parent(self._goal(rng), rng)
            layout = Layout(fruit=fruit, row_x=parent.start[0], branches=(parent,))
            self.h.apply(self.data, layout)
            tries += 1
            if not (self.arm_hits_branch(q_goal) or self.arm_hits_branch(q_start)):
                occ = O.measure(self.model, self.data, self._camera_pos(q_start), fruit, q_start, q_goal)
                best = Scene(layout, q_start, q_goal, occ, bucket, tries)
        self.h.apply(self.data, best.layout)
        return best

    def compose(
        self, q_start: np.ndarray, q_goal: np.ndarray, occluders: list[Branch], rng: np.random.Generator
    ) -> Scene:
        """A hand-built scene: the fruit at q_goal's cut pose on its parent branch, plus `occluders`."""
        q_goal, fruit, parent = self._fruit_and_parent(np.asarray(q_goal, float), rng)
        layout = Layout(fruit=fruit, row_x=parent.start[0], branches=(parent, *occluders))
        self.h.apply(self.data, layout)
        q_start = np.asarray(q_start, float)
        occ = O.measure(self.model, self.data, self._camera_pos(q_start), fruit, q_start, q_goal)
        return Scene(layout, q_start, q_goal, occ, occ.bucket, 1)

    def branch_through(self, point: np.ndarray, row_x: float, rng: np.random.Generator) -> Branch:
        """A cladode hanging from the cable through `point` (world), e.g. across the approach corridor."""
        return self._hanging(np.asarray(point, float), row_x, rng)

    def corridor_scene(self, q_start: np.ndarray, q_goal: np.ndarray, rng_seed: int = 0) -> Scene:
        """A hand-built heavy scene: one branch across the straight approach (through the cutter
        part-way along it) that leaves the start and the cut pose free, so a detour exists."""
        q_start, q_goal = np.asarray(q_start, float), np.asarray(q_goal, float)
        row_x = self.compose(q_start, q_goal, [], np.random.default_rng(rng_seed)).layout.row_x
        for k in range(50):
            u = 0.4 + 0.3 * (k % 5) / 4
            line = O.arm_polylines(q_start + u * (q_goal - q_start)) + BASE
            branch = self.branch_through(0.5 * (line[3] + line[4]), row_x, np.random.default_rng(rng_seed + k))
            scene = self.compose(q_start, q_goal, [branch], np.random.default_rng(rng_seed))
            if not self.arm_hits_branch(q_start) and not self.arm_hits_branch(scene.q_goal):
                return scene
        raise RuntimeError("no branch across the straight approach leaves the start and the cut pose free")

    def _camera_pos(self, q: np.ndarray) -> np.ndarray:
        self.data.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.cam_xpos[self.cam_id].copy()
