"""The living orchard's physics (issue 16, items 1-2): compliant cladodes that the arm pushes aside
and that spring back, and a seeded wind that sways them and carries the fruit. Real MuJoCo."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import envs  # noqa: F401 - registers the ids
from envs.config import PickConfig
from envs.scene import compliance as C
from envs.scene.orchard import WING_THICKNESS
from envs.scene.sampler import BASE


def make(**fields):
    return gym.make("DragonFruitPick-v1", **fields).unwrapped


def tip_displacement(env) -> np.ndarray:
    """Each cladode's far end now, less where the scene put it [m]."""
    now = env.handles.current_layout(env.data).branches
    return np.array([np.linalg.norm(a.end() - b.end()) for a, b in zip(now, env.scene.layout.branches)])


def toward(env, q: np.ndarray) -> np.ndarray:
    return np.clip((q - env.q_cmd) / env.step_size, -1, 1)


def test_living_options_are_v1_only_and_checked() -> None:
    with pytest.raises(ValueError, match="DragonFruitPick-v1"):
        gym.make("DragonFruitPick-v0", branches="compliant")
    with pytest.raises(ValueError, match="'branches' = 'soft'"):
        make(branches="soft")
    with pytest.raises(ValueError, match="needs branches='compliant'"):
        make(wind="windy")
    with pytest.raises(ValueError, match="bruise_force"):
        PickConfig(
            contact="gentle", bruise_force=50.0
        ).validate()  # above hard_contact_force: the gentle rule would be looser
    assert not PickConfig().living and PickConfig(branches="compliant").living


def test_compliant_scenes_are_the_rigid_ones() -> None:
    """The same seed draws the same scene on both models: the sampler sees the cladodes at rest."""
    rigid, soft = make(), make(branches="compliant")
    for seed in range(4):
        rigid.reset(seed=seed)
        soft.reset(seed=seed)
        np.testing.assert_array_equal(rigid.scene.q_goal, soft.scene.q_goal)
        for a, b in zip(rigid.scene.layout.branches, soft.scene.layout.branches, strict=True):
            np.testing.assert_array_equal(a.start, b.start)
            np.testing.assert_array_equal(a.direction, b.direction)
        np.testing.assert_array_equal(rigid.scene.cut_point, soft.scene.cut_point)
        assert rigid.scene.occlusion == soft.scene.occlusion


def test_cladodes_hold_their_pose_in_calm_air() -> None:
    """Gravity is compensated: the sampled pose is the rest pose, and calm air leaves it there."""
    env = make(branches="compliant")
    env.reset(seed=1)
    for _ in range(30):
        env.step(np.zeros(6))
    assert tip_displacement(env).max() < 1e-3
    cur = env.handles.current_layout(env.data)
    np.testing.assert_allclose(cur.fruit.cut_point, env.scene.layout.fruit.cut_point, atol=1e-3)


def test_mass_and_springs_follow_the_cladode() -> None:
    env = make(branches="compliant")
    env.reset(seed=2)
    m, h = env.model, env.handles
    for b, br in enumerate(env.scene.layout.branches):
        mass = C.cladode_mass(br.length, br.wing_width, WING_THICKNESS)
        assert m.body_mass[h.branch_body[b]] == pytest.approx(mass)
        k, c = C.sway_spring(mass, br.length)
        np.testing.assert_allclose(m.jnt_stiffness[h.sway_joints[b]], k)
        np.testing.assert_allclose(m.dof_damping[h.sway_dadr[b]], c)
    assert 0.15 <= C.fruit_mass(0.045, 0.11) <= 0.6  # a dragon fruit weighs 150-600 g


def test_a_released_cladode_sways_at_its_design_frequency() -> None:
    """Deflect a background cladode and let go: it rings down at about SWAY_HZ (the rod-on-a-hinge
    model; the hinge armature and the wings' spread lower it a little)."""
    env = make(branches="compliant")
    env.reset(seed=2)
    h, d, m = env.handles, env.data, env.model
    b = len(env.scene.layout.branches) - 1  # a background one: no fruit on it
    qadr = h.sway_qadr[b, 0]
    d.qpos[qadr] = 0.1
    angles = []
    for _ in range(2000):  # 8 s at 4 ms
        mujoco.mj_step(m, d)
        angles.append(d.qpos[qadr])
    a = np.array(angles)
    crossings = np.flatnonzero((a[:-1] > 0) & (a[1:] <= 0))
    period = np.mean(np.diff(crossings)) * m.opt.timestep
    assert 1 / period == pytest.approx(C.SWAY_HZ, rel=0.15)
    assert abs(a[-250:]).max() < 0.3 * 0.1  # damped: rings down


def test_the_arm_pushes_a_cladode_aside_and_it_springs_back() -> None:
    """Heavy scene 4: the straight approach runs through an occluding cladode. Rigid, the arm is
    stopped by a hard contact; compliant, it pushes the cladode tens of cm aside, and once the arm
    has gone back the cladode returns to within a few mm of its pose."""
    rigid = make(max_steps=300, max_episode_steps=300)
    rigid.reset(seed=4, options={"bucket": "heavy"})
    for _ in range(60):
        *_, term, _, info = rigid.step(toward(rigid, rigid.scene.q_goal))
        if term:
            break
    assert info["hard_collision"]

    env = make(branches="compliant", max_steps=300, max_episode_steps=300)
    env.reset(seed=4, options={"bucket": "heavy"})
    pushed = 0.0
    for k in range(200):
        q = env.scene.q_goal if k < 60 else env.scene.q_start
        *_, term, _, info = env.step(toward(env, q))
        assert not term
        pushed = max(pushed, tip_displacement(env)[1:].max())
    assert info["contact_steps"] > 10 and pushed > 0.1
    assert tip_displacement(env).max() < 5e-3


@pytest.mark.parametrize("wind", ["breeze", "windy"])
def test_wind_is_seeded_and_carries_the_fruit(wind: str) -> None:
    a, b = make(branches="compliant", wind=wind), make(branches="compliant", wind=wind)
    a.reset(seed=5)
    b.reset(seed=5)
    moved = []
    for _ in range(40):
        a.step(np.zeros(6))
        b.step(np.zeros(6))
        np.testing.assert_array_equal(a.data.qpos, b.data.qpos)  # the same seed sways the same way
        # the true cut pose is where the fruit body is now
        np.testing.assert_allclose(a.true_target.point, a.data.xpos[a.handles.fruit_body] - BASE)
        moved.append(np.linalg.norm(a.true_target.point - a.scene.cut_point))
    assert max(moved) > 2e-3
    c = make(branches="compliant", wind=wind)
    c.reset(seed=6)
    c.step(np.zeros(6))
    for _ in range(20):
        c.step(np.zeros(6))
    assert not np.array_equal(c.data.qpos[6:], a.data.qpos[6:])


def test_stronger_presets_sway_more() -> None:
    rms = {}
    for wind in ("calm", "breeze", "windy"):
        env = make(branches="compliant", wind=wind)
        tips = []
        for seed in range(2):
            env.reset(seed=seed)
            for _ in range(60):
                env.step(np.zeros(6))
                tips.append(tip_displacement(env))
        rms[wind] = float(np.sqrt(np.mean(np.concatenate(tips) ** 2)))
    assert rms["calm"] < 1e-4 < rms["breeze"] < rms["windy"]


def test_the_camera_reports_the_fruit_where_the_wind_took_it() -> None:
    """The camera's target follows the true cut pose (its own bias and jitter on top), and its IK
    joints put the TCP on the reported pose."""
    from envs.robot import kinematics as K
    from envs.target import pose_errors

    env = make(branches="compliant", wind="windy", vision={"jitter": 0.0, "dropout": 0.0})
    env.reset(seed=5)
    bias = env.camera_target.point - env.true_target.point
    far = 0.0
    for _ in range(60):
        env.step(np.zeros(6))
        far = max(far, float(np.linalg.norm(env.true_target.point - env.scene.cut_point)))
        np.testing.assert_allclose(env.camera_target.point - env.true_target.point, bias, atol=1e-9)
        pos, axis, roll = pose_errors(K.fk_unchecked(env.camera_target.q), env.camera_target)
        assert pos < 1e-6 and axis < 1e-6
    assert far > 5e-3  # the fruit did move
