"""RRT-Connect baseline on real scenes: around a branch that blocks the straight path."""

import numpy as np
import pytest

from envs.config import PickConfig, VisionConfig
from envs.picking import DragonFruitPickEnv
from envs.robot import params as P
from envs.robot import trapezoid
from policies.planner import RRTConnectPolicy, path_time
from policies.scripted import ScriptedPolicy

Q_GOAL = np.array([0.15, 0.35, 0.2, 0.7, -0.9, 0.0])


def corridor_scene(env):
    return env.sampler.corridor_scene(P.Q_PRE_PICK, Q_GOAL)


def episode(env, policy, scene):
    obs, _ = env.reset(seed=0, options={"scene": scene})
    policy.reset(env)
    contacts = False
    while True:
        obs, _, term, trunc, info = env.step(policy.act(obs))
        contacts |= info["collision"]
        if term or trunc:
            return info, contacts


def test_rrt_connect_goes_around_the_branch_the_scripted_path_hits():
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect(), max_steps=200))
    scene = corridor_scene(env)
    assert scene.occlusion.bucket == "heavy"
    info, _ = episode(env, ScriptedPolicy(), scene)
    assert info["collision"] and not info["is_success"]
    planner = RRTConnectPolicy()
    info, contacts = episode(env, planner, scene)
    st = planner.stats()
    assert st["planned"] and st["waypoints"] >= 3 and st["planning_time"] > 0
    # rest to rest at every corner: the detour takes longer than the straight line would
    pieces = [trapezoid.plan(a, b).duration for a, b in zip(planner.path, planner.path[1:])]
    assert st["path_time"] == path_time(planner.path) == sum(pieces)
    assert st["path_time"] > trapezoid.plan(planner.path[0], planner.path[-1]).duration
    assert info["is_success"] and not contacts
    # every waypoint and the straight pieces between them keep clear of the seen branches
    for wp in planner.path:
        assert planner.valid(wp)


def test_path_time_of_short_paths():
    assert path_time([]) == 0.0 and path_time([Q_GOAL]) == 0.0
    assert path_time([P.Q_PRE_PICK, Q_GOAL]) == trapezoid.plan(P.Q_PRE_PICK, Q_GOAL).duration > 0


def test_same_seed_same_path():
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect()))
    scene = corridor_scene(env)
    paths = []
    for _ in range(2):
        p = RRTConnectPolicy()
        env.reset(seed=0, options={"scene": scene})
        p.set_episode_seed(42)
        p.reset(env)
        paths.append(np.array(p.path))
    assert paths[0].shape == paths[1].shape and np.array_equal(paths[0], paths[1])


def test_segment_check_sees_the_branch_across_the_straight_line():
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect()))
    scene = corridor_scene(env)
    p = RRTConnectPolicy()
    env.reset(seed=0, options={"scene": scene})
    p.reset(env)
    assert not p.segment_clear(scene.q_start, scene.q_goal, 0.0)
    assert all(p.segment_clear(a, b, 0.0) for a, b in zip(p.path[:-1], p.path[1:]))


def test_checked_corners_pass_sooner_and_stay_clear():
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect(), max_steps=200))
    scene = corridor_scene(env)
    first_pass = {}
    for name in ("strict", "checked"):
        p = RRTConnectPolicy.with_corners(name, seed=7)
        p.set_episode_seed(7)
        obs, _ = env.reset(seed=0, options={"scene": scene})
        p.reset(env)
        assert len(p.path) >= 3
        contacts = False
        while True:
            obs, _, term, trunc, info = env.step(p.act(obs))
            contacts |= info["collision"]
            if p._i > 1 and name not in first_pass:
                first_pass[name] = env.steps
            if term or trunc:
                break
        assert info["is_success"] and not contacts, name
    assert first_pass["checked"] < first_pass["strict"]


def test_more_attempts_keep_the_fastest_path():
    """Episode 285 of the default-mix report (seed 1): one attempt plans a 19 s detour (a timeout)."""
    from eval.episodes import EpisodeRunner, episode_seed

    env = EpisodeRunner("scripted").env
    seed = episode_seed(1, 285)
    times = {}
    for plans in (1, 4):
        env.reset(seed=seed)
        p = RRTConnectPolicy.with_corners("strict", plans=plans)
        p.set_episode_seed(seed)
        p.reset(env)
        times[plans] = p.stats()["path_time"]
        assert p.stats()["planned"] and all(p.valid(q) for q in p.path)
    assert times[1] > 15.0 > times[4]  # the episode limit is 15 s
    assert RRTConnectPolicy.with_corners("checked", plans=4).name == "rrt_connect_checked_best4"
    with pytest.raises(ValueError, match="'plans' = 0, expected an integer in \\[1, 16\\]"):
        RRTConnectPolicy(plans=0)
