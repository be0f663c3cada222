"""DragonFruitPick-v1 with detection="live": the camera detects every control step from its mount
(the arm occludes as well as the branches), one frame late; the observation holds each cladode as
last seen and how many steps ago that was (OBS_LAYOUT_LIVE)."""

import dataclasses

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs.camera import MAX_AGE, Frame
from envs.detections import N_NEAREST, LayoutArrays, detection_features
from envs.observation import OBS_DIM, OBS_DIM_LIVE, OBS_DIM_V1, OBS_LAYOUT_LIVE, obs_slice
from envs.picking import DragonFruitPickV1Env
from envs.robot import kinematics as K
from envs.scene.occlusion import view_fraction
from envs.scene.orchard import Layout
from envs.scene.sampler import BASE
from envs.task import OBS_BOUND
from envs.view import straight

WINDY = {"detection": "live", "branches": "compliant", "wind": "windy"}


def _ages(obs: np.ndarray) -> np.ndarray:
    return obs[obs_slice("branch_age", OBS_LAYOUT_LIVE)]


def _capture(env: DragonFruitPickV1Env) -> Frame:
    """The camera's frame of the geometry as it is now (a step or reset leaves kinematics current)."""
    return env.camera.capture(env.handles.current_layout(env.data))


def _expected(env: DragonFruitPickV1Env, layout: Layout, ages: np.ndarray) -> np.ndarray:
    """The live observation's detection part and ages for `layout` seen with `ages`, from scratch."""
    tcp = K.fk_unchecked(env.q)[:3, 3]
    arm = np.vstack([env.data.geom_xpos[env.observer.clear_geoms] - BASE, tcp])
    out = np.zeros(OBS_DIM_V1 - OBS_DIM)
    slots = detection_features(LayoutArrays(layout), arm, tcp, out).copy()
    age = np.array([min(ages[s], MAX_AGE) / MAX_AGE if s >= 0 else 1.0 for s in slots])
    return np.clip(np.r_[out, age], -OBS_BOUND, OBS_BOUND).astype(np.float32)


def test_reset_detection_unchanged_by_the_live_camera_code():
    """Camera.detect (the reset detection) is the live ray test with only branches occluding."""
    env = DragonFruitPickV1Env()
    for seed in range(6):
        env.reset(seed=seed)
        lay = env.scene.layout
        seen = env.camera.sees(lay, arm=False)
        assert np.array_equal(env.camera.detect(lay), env.handles.branch_geoms[: len(seen)][seen].ravel())
        assert np.array_equal(env._episode.visible, env.camera.detect(lay))
        assert env.camera.view_occlusion(lay.fruit, arm=False) == view_fraction(
            env.model, env.data, env.data.cam_xpos[env.camera.cam_id], lay.fruit
        )


def test_live_observation_shape_layout_and_space():
    env = DragonFruitPickV1Env(detection="live")
    assert env.observation_space.shape == (OBS_DIM_LIVE,) == (171 + N_NEAREST,)
    assert sum(size for _, size, *_ in OBS_LAYOUT_LIVE) == OBS_DIM_LIVE
    assert OBS_LAYOUT_LIVE[-1][0] == "branch_age" and len(OBS_LAYOUT_LIVE[-1]) == 5
    obs, _ = env.reset(seed=3)
    assert obs.shape == (177,) and env.observation_space.contains(obs)
    n_seen = int(env._memory.ever.sum())
    assert np.array_equal(_ages(obs), [0.0] * min(n_seen, N_NEAREST) + [1.0] * (N_NEAREST - min(n_seen, N_NEAREST)))
    obs, *_ = env.step(np.zeros(6))
    assert env.observation_space.contains(obs)
    with pytest.raises(ValueError, match="DragonFruitPick-v1"):
        gym.make("DragonFruitPick-v0", detection="live")


def test_the_arm_hides_a_branch_and_its_age_counts_up():
    """Seed 10's straight approach in the wind passes the arm between the camera and branch 1: unseen
    by the live camera (the branches alone would not hide it), its age counts up every step while its
    features hold the pose last seen (it sways on meanwhile), and it is back at age 0 once the arm
    has passed."""
    env = DragonFruitPickV1Env(**WINDY)
    env.reset(seed=10)
    mem, b = env._memory, 1
    ages, hidden_by_arm, held = [], 0, None
    for _ in range(80):
        obs, _, term, trunc, _ = env.step(straight(env))
        ages.append(int(mem.age[b]))
        now = _capture(env)
        if not now.seen[b] and env.camera.sees(now.layout, arm=False)[b]:
            hidden_by_arm += 1
        assert env.contacts.seen_branch is mem.ever and mem.ever[b]
        slot = [int(x) for x in np.flatnonzero(mem.ever)].index(b)  # branch b's index in the seen layout
        assert mem.layout().branches[slot] is mem.last[b]
        if ages[-1] > 0:
            held = mem.last[b] if held is None else held
            assert mem.last[b] is held  # the pose last seen, not where it is now
            assert not np.allclose(held.direction, now.layout.branches[b].direction, atol=1e-6)
            at = np.flatnonzero(env.observer._arrays.slots == slot)
            assert len(at) == 1 and _ages(obs)[at[0]] == min(ages[-1], MAX_AGE) / MAX_AGE
            s = obs[obs_slice(f"branch{at[0]}", OBS_LAYOUT_LIVE)]
            np.testing.assert_allclose(s[7:10], held.start - BASE, atol=1e-6)
            np.testing.assert_allclose(s[10:13], held.end() - BASE, atol=1e-6)
        elif held is not None:
            assert mem.last[b] is not held  # seen again: where it is now (a frame ago)
        if term or trunc:
            break
    assert hidden_by_arm >= 3 and max(ages) >= 3
    grew = [k for k in range(1, len(ages)) if ages[k] > 0]
    assert all(ages[k] == ages[k - 1] + 1 for k in grew)  # one step older per step while hidden
    assert ages[-1] == 0 and held is not None  # seen again


def test_a_branch_moved_behind_another_keeps_its_last_seen_pose():
    """Move branch b by hand (SceneHandles.apply) to where branch c hides it from the camera: its
    features stay at the pose last seen while its age counts up; moved back, it is seen again."""
    env = DragonFruitPickV1Env(detection="live")
    env.reset(seed=4)
    lay = env.scene.layout
    cam = env.data.cam_xpos[env.camera.cam_id].copy()
    mem = env._memory
    b, c = 1, 2
    assert mem.ever[b] and mem.ever[c]
    behind = dataclasses.replace(
        lay.branches[c], start=cam + 1.5 * (lay.branches[c].start - cam), length=1.5 * lay.branches[c].length
    )
    moved = Layout(lay.fruit, lay.row_x, tuple(behind if i == b else br for i, br in enumerate(lay.branches)))
    env.handles.apply(env.data, moved)
    want_ages = []
    for k in range(5):
        obs, *_ = env.step(np.zeros(6))
        # one frame late: the first step after the move still delivers the frame from before it
        want_ages.append(0 if k == 0 else k)
        assert mem.age[b] == want_ages[-1]
        assert mem.last[b] is lay.branches[b]  # held at the pose last seen
        seen = mem.layout()
        np.testing.assert_array_equal(obs[OBS_DIM:], _expected(env, seen, mem.layout_ages()))
        assert not _capture(env).seen[b] and env.camera.sees(moved, arm=False)[c]
    env.handles.apply(env.data, lay)
    env.step(np.zeros(6))
    assert mem.age[b] == 5  # the frame delivered was captured before it came back
    env.step(np.zeros(6))
    assert mem.age[b] == 0 and mem.last[b] is lay.branches[b]


def test_one_frame_latency_against_direct_camera_calls():
    """The detections in the observation after step t are the camera's frame of the geometry at the
    end of step t-1 (after reset: of the reset geometry), re-derived here from direct Camera calls."""
    env = DragonFruitPickV1Env(**WINDY)
    obs, info = env.reset(seed=5)
    frame = _capture(env)
    last = {int(b): (frame.layout.branches[b], 0) for b in np.flatnonzero(frame.seen)}
    fruit = frame.layout.fruit

    def expected() -> np.ndarray:
        keys = sorted(last)
        layout = Layout(fruit, frame.layout.row_x, tuple(last[k][0] for k in keys))
        return _expected(env, layout, np.array([last[k][1] for k in keys]))

    np.testing.assert_array_equal(obs[OBS_DIM:], expected())
    views = []  # the fruit-view occlusion each step's dropout is drawn with (the real Camera.step runs)
    step = env.camera.step
    env.camera.step = lambda rng, view: (views.append(view), step(rng, view))[1]
    rng = np.random.default_rng(0)
    stale = 0
    for _ in range(40):
        obs, _, term, trunc, info = env.step(rng.uniform(-0.5, 0.5, 6))
        assert views[-1] == frame.view  # the delivered frame's, arm and branches counted
        last = {k: (br, age + 1) for k, (br, age) in last.items()}
        last.update({int(b): (frame.layout.branches[b], 0) for b in np.flatnonzero(frame.seen)})
        if info["camera_valid"]:
            fruit = frame.layout.fruit
        np.testing.assert_array_equal(obs[OBS_DIM:], expected())
        assert np.array_equal(
            env.contacts.seen_branch[: len(env.scene.layout.branches)],
            [k in last for k in range(len(env.scene.layout.branches))],
        )
        now = _capture(env)
        stale += any(
            not np.allclose(last[k][0].start, now.layout.branches[k].start)
            or not np.allclose(last[k][0].direction, now.layout.branches[k].direction)
            for k in last
        )
        frame = now
        if term or trunc:
            break
    assert stale > 10  # the wind moves the cladodes: a frame late is not now


def test_live_fruit_view_counts_the_arm():
    """The fruit view's occlusion, which drives the dropout, counts the arm's geoms in live mode: at the
    cut pose the bucket hides the fruit from the camera."""
    env = DragonFruitPickV1Env(detection="live")
    more = 0
    for seed in range(5):
        env.reset(seed=seed)
        fruit = env.scene.layout.fruit
        branches = env.camera.view_occlusion(fruit, arm=False)
        assert env.camera.view_occlusion(fruit) >= branches
        env.data.qpos[:6] = env.scene.q_goal
        mujoco.mj_kinematics(env.model, env.data)
        more += env.camera.view_occlusion(fruit) > branches
        assert env.camera.view_occlusion(fruit, arm=False) == branches
    assert more >= 3


def test_same_seed_same_live_episode():
    a, b = DragonFruitPickV1Env(**WINDY), DragonFruitPickV1Env(**WINDY)
    rng = np.random.default_rng(1)
    for seed in (0, 9):
        oa, _ = a.reset(seed=seed)
        ob, _ = b.reset(seed=seed)
        assert oa.tobytes() == ob.tobytes()
        for _ in range(40):
            act = rng.uniform(-1, 1, 6)
            oa, ra, ta, tra, _ = a.step(act)
            ob, rb, tb, trb, _ = b.step(act)
            assert oa.tobytes() == ob.tobytes() and (ra, ta, tra) == (rb, tb, trb)
            if ta or tra:
                break


def test_detect_all_is_an_oracle_live_camera():
    env = DragonFruitPickV1Env(detection="live")
    for seed in range(4):
        obs, _ = env.reset(seed=seed, options={"detect_all": True})
        n = len(env.scene.layout.branches)
        assert env._memory.ever[:n].all() and not env._memory.ever[n:].any()
        for _ in range(5):
            obs, *_ = env.step(straight(env))
            assert (env._memory.age == 0).all()


def test_live_through_make_vec():
    env = gym.make("DragonFruitPick-v1", **WINDY)
    obs, _ = env.reset(seed=2)
    vec = gym.make_vec(
        "DragonFruitPick-v1", num_envs=2, vectorization_mode="vector_entry_point", num_threads=1, **WINDY
    )
    vobs, _ = vec.reset(seed=2)
    assert vobs.shape == (2, OBS_DIM_LIVE) and np.array_equal(vobs[0], obs)
    for _ in range(10):
        act = np.random.default_rng(0).uniform(-1, 1, 6)
        obs, *_ = env.step(act)
        vobs, *_ = vec.step(np.stack([act, act]))
        assert np.array_equal(vobs[0], obs)
    vec.close()


def test_check_env_live():
    env = gym.make("DragonFruitPick-v1", **WINDY)
    check_env(env.unwrapped, skip_render_check=True)
