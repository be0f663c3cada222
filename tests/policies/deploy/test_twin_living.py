"""The twin moves too (issue 16, item 8): the emulator runs the living orchard, and for the same seed
its cladodes sway as DragonFruitPick-v1's do, the true cut pose following the fruit, from the
episode's start (its first segment; before it the twin holds its reset state). Real MuJoCo; the
emulator's loop is driven by hand (poll at chosen wall times), its pty open but unused."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401 - registers the ids
from policies.deploy.emulator import Emulator, EmulatorConfig


@pytest.mark.parametrize("seed", [3, 8])
def test_the_twin_sways_as_the_env_does(seed: int) -> None:
    env = gym.make("DragonFruitPick-v1", preset="living").unwrapped
    env.reset(seed=seed)
    em = Emulator(EmulatorConfig(scene_seed=seed, world="living", env_version="v1"))
    try:
        np.testing.assert_array_equal(em.scene.q_goal, env.scene.q_goal)
        assert em.scene.bucket == env.scene.bucket
        sway = env.handles.sway_qadr.ravel()
        em.begin(0.0)
        em.poll(1.0)  # before the episode starts nothing moves: no wind, no camera frame
        assert np.abs(em.data.qpos[sway]).max() < 1e-12 and em.reports.latest()["frame"] == 0
        em.start_episode()  # as the first segment does
        t0 = em.steps
        moved = 0.0
        for k in range(1, 41):
            env.step(np.zeros(6))  # the arm holds at its start, as the idle twin does
            em.poll(1.0 + k * env.control_dt + 1e-9)
            assert em.steps - t0 == k * env.n_sub
            np.testing.assert_allclose(em.data.qpos[sway], env.data.qpos[sway], rtol=0, atol=1e-9)
            np.testing.assert_allclose(em.true_target.point, env.true_target.point, rtol=0, atol=1e-9)
            moved = max(moved, float(np.abs(env.data.qpos[sway]).max()))
        assert moved > 1e-3  # the wind did sway them
    finally:
        em.stop()


def test_a_still_twin_is_unchanged_and_a_bad_world_is_refused() -> None:
    em = Emulator(EmulatorConfig(scene_seed=1, mix="clear"))
    try:
        assert em.camera is None and em.reports.latest() is None and em.pick.branches == "rigid"
    finally:
        em.stop()
    with pytest.raises(ValueError, match="env_version='v1'"):
        EmulatorConfig(world="living").validate()
    with pytest.raises(ValueError, match="unknown world .nowhere.yaml."):
        EmulatorConfig(world="nowhere.yaml", env_version="v1").validate()


def test_the_cli_takes_a_world(capsys) -> None:
    from policies.deploy.emulator.__main__ import main

    assert main(["--scene-seed", "1", "--world", "living"]) == 2
    assert "set env_version='v1'" in capsys.readouterr().err
    assert main(["--scene-seed", "1", "--mix", "living"]) == 2  # enclosed scenes need the living fields
    assert "preset='living'" in capsys.readouterr().err


def test_the_twin_holds_the_envs_scene_for_any_mix() -> None:
    """eval.deploy_check hands the emulator the env config's very mix: with a world, "default" is the
    default mix (not the world's own, as None is), so both sides sample the same scene (seed 0 with
    --world living --mix default: the env's bucket is none, the world's own mix would give partial)."""
    from envs.config import PickConfig
    from eval.episodes import env_config

    for mix in (None, "default", "heavy"):
        pick = env_config(mix, "living")
        assert EmulatorConfig(world="living", mix=pick.mix, env_version="v1").validate().pick_config() == pick, mix
        assert EmulatorConfig(world="living", mix=mix, env_version="v1").pick_config().mix == pick.mix, mix
    assert EmulatorConfig().pick_config() == PickConfig()
    with pytest.raises(ValueError, match="mix = 'nowhere'"):
        EmulatorConfig(mix="nowhere").validate()
    pick = env_config("default", "living")
    env = gym.make("DragonFruitPick-v1", config=pick).unwrapped
    env.reset(seed=0)
    em = Emulator(EmulatorConfig(scene_seed=0, world="living", mix=pick.mix, env_version="v1"))
    try:
        assert em.scene.bucket == env.scene.bucket == "none" and em.pick.mix == "default"
        np.testing.assert_array_equal(em.scene.q_goal, env.scene.q_goal)
        assert em.reports.latest()["mix"] == "default"
    finally:
        em.stop()
