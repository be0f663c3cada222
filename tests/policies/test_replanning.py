"""RRT-Connect that re-plans when what the camera sees changes (issue 16, item 6: baselines that get
the same information), on the real env with real OMPL: still world, a branch moved by hand in front
of the live camera, the windy living orchard, enclosed scenes."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import envs  # noqa: F401 - registers the ids
from envs.camera import rodrigues
from envs.picking import DragonFruitPickV1Env
from envs.scene.orchard import Layout
from policies.base import seed_episode
from policies.planner import (
    CHANGE_MOVE,
    CHANGE_TURN,
    CHECK_COST,
    MARGIN,
    RETRY_STEPS,
    ReplanningRRTPolicy,
    RRTConnectPolicy,
    layout_changed,
    target_changed,
)
from policies.registry import make_policy
from policies.seen_scene import SeenScene


class _Seen:
    """A view offering only a fixed seen layout (what SeenScene.load reads)."""

    def __init__(self, layout: Layout):
        self.layout = layout

    def seen_layout(self) -> Layout:
        return self.layout


def _episode(env, policy, seed: int, options=None, steps: int = 1000):
    """(actions, joint targets before each action, info) of one episode of `policy`."""
    obs, info = env.reset(seed=seed, options=options)
    seed_episode(policy, seed)
    policy.reset(env)
    acts, q_cmds = [], []
    for _ in range(steps):
        q_cmds.append(env.q_cmd.copy())
        acts.append(policy.act(obs))
        obs, _, term, trunc, info = env.step(acts[-1])
        if term or trunc:
            break
    return np.array(acts), np.array(q_cmds), info


def _hold(checks: int, dt: float = 0.1) -> int:
    return int(np.ceil(checks * CHECK_COST / dt - 1e-9))


def test_registry_and_change_thresholds():
    assert make_policy("rrt_connect_replan").name == "rrt_connect_replan"
    env = DragonFruitPickV1Env()
    env.reset(seed=4, options={"bucket": "heavy"})
    lay, cam = env.seen_layout(), env.camera_target
    br = lay.branches[1]
    for shift, changed in ((0.9 * CHANGE_MOVE, False), (1.1 * CHANGE_MOVE, True)):
        moved = dataclasses.replace(br, start=br.start + [0.0, shift, 0.0])
        other = Layout(lay.fruit, lay.row_x, tuple(moved if b is br else b for b in lay.branches))
        assert layout_changed(lay, other) is changed
        assert target_changed(cam, dataclasses.replace(cam, point=cam.point + [shift, 0.0, 0.0])) is changed
    assert layout_changed(lay, Layout(lay.fruit, lay.row_x, lay.branches[:-1]))
    for turn, changed in ((0.9 * CHANGE_TURN, False), (1.1 * CHANGE_TURN, True)):
        for field in ("approach", "roll_ref"):
            v = getattr(cam, field)
            axis = np.cross(v, [0.0, 0.0, 1.0] if abs(v[2]) < 0.9 else [1.0, 0.0, 0.0])
            turned = rodrigues(turn * axis / np.linalg.norm(axis)) @ v
            assert target_changed(cam, dataclasses.replace(cam, **{field: turned})) is changed


@pytest.mark.parametrize("seed, bucket", [(0, "heavy"), (2, "heavy"), (7, None)])
def test_still_world_never_replans_and_acts_as_rrt_connect_after_paying_the_plan(seed, bucket):
    """v1's defaults (rigid, calm, detection at reset): the same path as rrt_connect, held for the
    first plan's time, then rrt_connect's actions bit for bit (the arm is at rest while it holds)."""
    options = {"bucket": bucket} if bucket else None
    ref, pol = RRTConnectPolicy(), ReplanningRRTPolicy()
    a, _, ia = _episode(DragonFruitPickV1Env(), ref, seed, options)
    b, q_cmds, ib = _episode(DragonFruitPickV1Env(), pol, seed, options)
    st = pol.stats()
    assert st["planned"] and np.array_equal(np.array(pol.path), np.array(ref.path))
    assert st["replans"] == st["kept"] == st["goal_updates"] == 0 and len(pol.log) == 1
    h = _hold(st["checks"])
    assert pol.log[0] == (0, 0, st["checks"], h, True) and st["hold_steps"] == h >= 1
    assert not np.any(b[:h]) and np.array_equal(q_cmds[h], q_cmds[0])
    assert np.array_equal(b[h:], a[: len(b) - h])
    assert ia["is_success"] == ib["is_success"]


def _blocking_layout(env, pol, branch: int) -> Layout:
    """The true layout with `branch` hung vertically through link 5 at the joint-space middle of the
    remaining path: clear of the arm now and of the goal, across the path, seen by the camera."""
    rest = [env.q_cmd.copy()] + pol.path[pol._i :]
    seg = [float(np.max(np.abs(b - a))) for a, b in zip(rest, rest[1:])]
    half, acc = sum(seg) / 2, 0.0
    for a, b, s in zip(rest, rest[1:], seg):
        if acc + s >= half:
            qm = a + (b - a) * (half - acc) / s
            break
        acc += s
    scene = SeenScene()
    scene.data.qpos[:6] = qm
    mujoco.mj_kinematics(scene.model, scene.data)
    link5 = scene.data.xpos[mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_BODY, "link5")]
    lay = env.scene.layout
    br = lay.branches[branch]
    up = np.array([0.0, 0.0, 1.0])
    moved = dataclasses.replace(br, start=link5 - up * br.length / 2, direction=up, wing0=np.array([0.0, 1.0, 0.0]))
    out = Layout(lay.fruit, lay.row_x, tuple(moved if i == branch else b for i, b in enumerate(lay.branches)))
    seen = Layout(lay.fruit, lay.row_x, tuple(b for i, b in enumerate(out.branches) if env._memory.ever[i]))
    scene.load(_Seen(seen))
    assert scene.keeps_clear(rest[0], MARGIN) and scene.keeps_clear(rest[-1], MARGIN)
    assert not all(scene.segment_clear(a, b, 0.0) for a, b in zip(rest, rest[1:]))
    return out


def test_a_branch_moved_across_the_path_is_replanned_around_after_paying_the_plan():
    """Live camera, heavy scene 3: after 4 steps a seen cladode is moved by hand (SceneHandles.apply)
    across the rest of the path. Once the camera reports it (one frame late) the policy re-plans
    from the joint target, which then stays put for exactly ceil(checks * CHECK_COST / dt) steps;
    the new path keeps clear of the new seen layout, and the arm follows it to the fruit."""
    env = DragonFruitPickV1Env(detection="live")
    pol = ReplanningRRTPolicy()
    obs, _ = env.reset(seed=3, options={"bucket": "heavy"})
    seed_episode(pol, 3)
    pol.reset(env)
    for _ in range(4):
        obs, *_ = env.step(pol.act(obs))
    assert pol.stats()["replans"] == 0 and pol.path
    assert env._memory.ever[1]
    moved = _blocking_layout(env, pol, 1)
    env.handles.apply(env.data, moved)
    acts, q_cmds, replanned, touched = [], [], None, False
    for k in range(env.config.max_steps):
        seen, n_log = env.seen_layout(), len(pol.log)
        q_cmds.append(env.q_cmd.copy())
        acts.append(pol.act(obs))
        if len(pol.log) > n_log and replanned is None:
            replanned, seen_then = k, seen
            slot = [int(b) for b in np.flatnonzero(env._memory.ever)].index(1)  # pool branch 1 in it
            path = [p.copy() for p in pol.path]
        obs, _, term, trunc, info = env.step(acts[-1])
        touched |= info["collision"]
        if term or trunc:
            break
    assert info["is_success"] and not touched  # around the moved cladode to the fruit
    assert replanned is not None and replanned <= 3  # the move is reported a frame late
    assert seen_then.branches[slot] is moved.branches[1]
    step, k_plan, checks, hold, found = pol.log[-1]
    st = pol.stats()
    assert k_plan == st["replans"] == 1 and found and hold == _hold(checks) >= 1
    assert st["hold_steps"] == pol.log[0][3] + hold and st["checks_total"] == st["checks"] + checks
    # the joint target stays put for exactly `hold` steps from the re-plan, then moves on
    r = replanned
    assert not np.any(acts[r : r + hold]) and np.any(acts[r + hold])
    assert all(np.array_equal(q_cmds[r + i], q_cmds[r]) for i in range(hold + 1))
    assert not np.array_equal(q_cmds[r + hold + 1], q_cmds[r])
    # the new path starts at the joint target and keeps clear of the branches seen when it was planned
    scene = SeenScene()
    scene.load(_Seen(seen_then))
    assert np.max(np.abs(path[0] - q_cmds[r])) <= 1e-4
    assert scene.keeps_clear(path[0], 0.0)
    assert all(scene.segment_clear(a, b, 0.0) for a, b in zip(path, path[1:]))


LIVING_SEED = 2  # a living episode with a re-plan that finds no path (the arm near a swaying cladode) and one that does


def test_same_seed_same_replanning_episode():
    """The windy living orchard: two runs of a seed give the same actions and plans, also when the
    policy (and OMPL) ran another episode in between."""
    env = gym.make("DragonFruitPick-v1", preset="living").unwrapped
    pol = ReplanningRRTPolicy()
    a, _, ia = _episode(env, pol, LIVING_SEED)
    log = list(pol.log)
    assert pol.stats()["replans"] >= 2 and any(not f for *_, f in log) and all(f for *_, f in log[:1] + log[-1:])
    _episode(env, pol, 5)
    b, _, ib = _episode(gym.make("DragonFruitPick-v1", preset="living").unwrapped, pol, LIVING_SEED)
    assert a.shape == b.shape and np.array_equal(a, b) and pol.log == log
    assert ia["is_success"] == ib["is_success"]
    # each failed plan is tried again RETRY_STEPS after it at the soonest, and every plan paid its time
    for (s0, _, c0, h0, f0), (s1, *_) in zip(log, log[1:]):
        assert s1 - s0 >= (h0 if f0 else max(h0, RETRY_STEPS))
    assert all(h == _hold(c) for _, _, c, h, _ in log)


@pytest.mark.parametrize("seed", [0, 1])
def test_enclosed_scene_finds_no_path_and_holds(seed):
    """preset="living" in calm air, an enclosed scene: no collision-free path, so every plan fails;
    the arm holds all episode (the joint target never moves), trying again every RETRY_STEPS steps,
    until the episode times out."""
    env = gym.make("DragonFruitPick-v1", preset="living", wind="calm").unwrapped
    pol = ReplanningRRTPolicy()
    acts, q_cmds, info = _episode(env, pol, seed, {"bucket": "enclosed"})
    st = pol.stats()
    assert info["occlusion_bucket"] == "enclosed" and not info["is_success"]
    assert len(acts) == env.config.max_steps and not st["planned"] and not st["unreachable"]
    assert not np.any(acts) and np.array_equal(q_cmds[-1], q_cmds[0]) and np.array_equal(env.q_cmd, q_cmds[0])
    steps = [s for s, *_ in pol.log]
    assert steps == list(range(0, env.config.max_steps, RETRY_STEPS))
    assert st["failed_replans"] == st["replans"] == len(steps) - 1 and not any(f for *_, f in pol.log)
