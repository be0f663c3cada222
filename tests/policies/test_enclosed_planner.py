"""The RRT-Connect baseline, given an oracle camera (every branch detected), finds no path into an
enclosed scene (issue 16, item 5: checked on the scenes the env generates)."""

from __future__ import annotations

import gymnasium as gym
import pytest

import envs  # noqa: F401 - registers the ids
from policies.planner import RRTConnectPolicy


@pytest.mark.parametrize("seed", [0, 3])
def test_rrt_connect_with_an_oracle_camera_finds_no_path(seed: int) -> None:
    env = gym.make("DragonFruitPick-v1", preset="living", wind="calm").unwrapped
    env.reset(seed=seed, options={"bucket": "enclosed", "detect_all": True})
    assert len(env.seen_layout().branches) == len(env.scene.layout.branches)  # the oracle sees them all
    planner = RRTConnectPolicy(seed=seed)
    planner.reset(env)
    stats = planner.stats()
    assert not stats["unreachable"] and not stats["planned"], stats
    # the same planner does find a path in a heavy scene of the same world
    env.reset(seed=seed, options={"bucket": "heavy", "detect_all": True})
    planner.reset(env)
    assert planner.stats()["planned"]
