"""DragonFruitPick-v0 on the real MuJoCo scene: API conformance, determinism, task semantics."""

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs  # noqa: F401  (registers the id)
from envs.config import PickConfig, VisionConfig
from envs.picking import DragonFruitPickEnv
from envs.robot import kinematics as K
from envs.robot import params as P

# A cut pose in front of the robot, slightly to the side: the fruit points back at the robot.
Q_GOAL = np.array([0.15, 0.35, 0.2, 0.7, -0.9, 0.0])


def perfect_env(**kw) -> DragonFruitPickEnv:
    return DragonFruitPickEnv(PickConfig(vision=VisionConfig.perfect(), **kw))


def scripted_action(env: DragonFruitPickEnv) -> np.ndarray:
    """Straight line in joint space toward the camera's IK goal, all joints in proportion."""
    delta = env.camera_target.q - env.q_cmd
    scale = np.max(np.abs(delta) / env._step_size)
    return delta / env._step_size / max(scale, 1.0)


def run(env, scene, policy=scripted_action, max_steps=200):
    env.reset(seed=0, options={"scene": scene})
    infos = []
    for _ in range(max_steps):
        _, r, term, trunc, info = env.step(policy(env))
        infos.append((r, info))
        if term or trunc:
            break
    return infos


def clear_scene(env):
    return env.sampler.compose(P.Q_PRE_PICK, Q_GOAL, [], np.random.default_rng(0))


def corridor_scene(env):
    return env.sampler.corridor_scene(P.Q_PRE_PICK, Q_GOAL)


def test_gymnasium_check_env():
    env = gym.make("DragonFruitPick-v0")
    gym_check_env(env.unwrapped, skip_render_check=True)


def test_sb3_check_env():
    sb3_check_env(DragonFruitPickEnv(), warn=True)


def test_same_seed_same_episode_bitwise_and_seeds_differ():
    def rollout(seed):
        env = DragonFruitPickEnv()
        env.action_space.seed(seed)
        out = []
        for k in range(3):
            obs, _ = env.reset(seed=seed + k)
            out.append(obs)
            for _ in range(50 if k == 0 else 5):
                obs, *_ = env.step(env.action_space.sample())
                out.append(obs)
        return np.stack(out)

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)


def test_hand_built_scenes_buckets():
    env = perfect_env()
    assert clear_scene(env).occlusion.bucket == "none"
    scene = corridor_scene(env)
    assert scene.occlusion.bucket == "heavy" and scene.occlusion.path > 0


def test_straight_scripted_approach_succeeds_on_clear_scene():
    env = perfect_env()
    infos = run(env, clear_scene(env))
    r, info = infos[-1]
    assert info["is_success"], info
    assert info["position_error"] <= env.config.position_tolerance
    assert not any(i["collision"] for _, i in infos)
    assert info["energy"] > 0 and np.all(info["peak_torque"] > 0)


def test_branch_on_the_corridor_is_touched():
    env = perfect_env()
    infos = run(env, corridor_scene(env))
    assert any(i["collision"] for _, i in infos)
    assert not infos[-1][1]["is_success"]


def test_reward_is_sum_of_terms_and_every_key_is_there():
    env = DragonFruitPickEnv()
    env.reset(seed=3)
    for _ in range(20):
        _, r, term, trunc, info = env.step(env.action_space.sample())
        assert isinstance(r, float)
        assert r == pytest.approx(sum(info["reward_terms"].values()), abs=1e-12)
        for key in (
            "is_success",
            "occlusion",
            "occlusion_bucket",
            "collision",
            "position_error",
            "axis_error",
            "roll_error",
            "energy",
            "peak_torque",
        ):
            assert key in info
        assert isinstance(info["is_success"], bool) and isinstance(info["occlusion_bucket"], str)
        if term or trunc:
            break


def test_reward_higher_at_cut_pose_than_5cm_away():
    env = perfect_env()
    scene = clear_scene(env)
    g = K.fk(scene.q_goal)
    off = K.solve_ik(g[:3, 3] - 0.05 * g[:3, 2], g[:3, :3]).closest(scene.q_goal)

    def first_reward(q_start):
        env.reset(seed=0, options={"scene": dataclasses.replace(scene, q_start=q_start)})
        return env.step(np.zeros(6))[1]

    at, away = first_reward(scene.q_goal), first_reward(off)
    assert at > away
    # and the potential alone (without the success bonus) also prefers the cut pose
    env.reset(seed=0, options={"scene": dataclasses.replace(scene, q_start=scene.q_goal)})
    phi_at = env._phi()
    env.reset(seed=0, options={"scene": dataclasses.replace(scene, q_start=off)})
    assert phi_at > env._phi()


def test_default_mix_gives_25_percent_obstructed():
    env = DragonFruitPickEnv()
    buckets = []
    for i in range(1000):
        _, info = env.reset(seed=10_000 + i)
        buckets.append(info["occlusion_bucket"])
        assert 0.0 <= info["occlusion"] <= 1.0
    obstructed = np.mean([b != "none" for b in buckets])
    assert 0.21 <= obstructed <= 0.29, obstructed


def test_requested_heavy_mix():
    env = DragonFruitPickEnv(PickConfig(mix="heavy"))
    buckets = [env.reset(seed=i)[1]["occlusion_bucket"] for i in range(60)]
    assert np.mean([b == "heavy" for b in buckets]) > 0.9


def test_nan_action_raises_and_out_of_range_is_clipped():
    env = perfect_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action\[2\] \(j3\) is nan"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0]))
    env.reset(seed=1)
    env.step(np.full(6, 50.0))
    q_big = env.q_cmd.copy()
    env.reset(seed=1)
    env.step(np.ones(6))
    assert np.array_equal(q_big, env.q_cmd)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"control_dt": 0.0}, "control_dt"),
        ({"control_dt": 0.105}, "whole multiple"),
        ({"max_steps": 0}, r"max_steps.*\[1, 100000\]"),
        ({"position_tolerance": -1}, r"position_tolerance.*\(0, 0.2\]"),
        ({"mix": "foggy"}, "mix"),
        ({"mix": {"none": 0.5, "heavy": 0.2}}, "sum to 0.7"),
        ({"action_step": (0.1,) * 5}, "action_step"),
        ({"vision": {"dropout": 2.0}}, r"vision.dropout.*\[0, 0.9\]"),
        ({"vision": {"dropout_max": 1.5}}, r"vision.dropout_max.*\[0, 1\]"),
        ({"reward": {"potential_joint": -0.5}}, r"reward.potential_joint.*\[0, 1000.0\]"),
        ({"speed": 3}, "unknown config field 'speed'"),
    ],
)
def test_invalid_config_names_field_and_range(kw, match):
    with pytest.raises(ValueError, match=match):
        PickConfig.from_dict(kw)


def test_config_from_yaml(tmp_path):
    path = tmp_path / "env.yaml"
    path.write_text("max_steps: 40\nvision:\n  dropout: 0.0\nmix: heavy\n")
    cfg = PickConfig.from_yaml(path)
    assert cfg.max_steps == 40 and cfg.vision.dropout == 0.0 and cfg.mix_weights == {"heavy": 1.0}
    path.write_text("max_steps: [1, 2\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        PickConfig.from_yaml(path)


def test_privileged_state_is_kept_apart():
    env = DragonFruitPickEnv()
    obs, _ = env.reset(seed=0)
    priv = env.privileged_observation()
    assert env.observation_space.contains(obs)
    assert np.allclose(priv[:3], env.scene.cut_point, atol=1e-6)


def test_rgb_array_render_headless():
    # In a child process: Mesa's llvmpipe and the LLVM inside triton (imported by torch's optimizers
    # later in this test session) crash when Mesa is loaded first (README, "Rendering").
    code = (
        "import envs; from envs.picking import DragonFruitPickEnv; "
        "e = DragonFruitPickEnv(render_mode='rgb_array'); e.reset(seed=0); img = e.render(); e.close(); "
        "print(img.shape, img.dtype, float(img.std()))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    shape, dtype, std = out.stdout.strip().rsplit(" ", 2)[0], out.stdout.split()[-2], float(out.stdout.split()[-1])
    assert shape.startswith("(480, 640, 3)") and dtype == "uint8" and std > 5


def test_view_cli_writes_png_and_mp4(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "envs.view", "--seed", "3", "--bucket", "heavy", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "scene.png").stat().st_size > 10_000 and (tmp_path / "episode.mp4").stat().st_size > 10_000
    assert "heavy" in out.stdout


def test_human_rendering_without_a_display_raises_a_clear_error(tmp_path):
    """It used to end Python (GLFW could not initialize, exit 1, no exception) and write MUJOCO_LOG.TXT."""
    code = (
        "from envs.picking import DragonFruitPickEnv\n"
        "env = DragonFruitPickEnv(render_mode='human')\n"
        "env.reset(seed=0)\n"
        "try:\n    env.render()\nexcept RuntimeError as e:\n    print('RAISED', e)\n"
    )
    bare = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    run = [sys.executable, "-c", code]
    out = subprocess.run(run, capture_output=True, text=True, timeout=120, cwd=tmp_path, env=bare)
    assert out.returncode == 0 and "RAISED render_mode='human' needs a display" in out.stdout, out.stderr[-2000:]
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_human_rendering_on_a_display_that_cannot_be_opened_raises_a_clear_error(tmp_path):
    """DISPLAY set but no X server behind it (a stale DISPLAY, ssh without X forwarding) also ended
    Python inside the viewer's thread (exit 1, no exception, MUJOCO_LOG.TXT)."""
    code = (
        "from envs.picking import DragonFruitPickEnv\n"
        "env = DragonFruitPickEnv(render_mode='human')\n"
        "env.reset(seed=0)\n"
        "try:\n    env.render()\nexcept RuntimeError as e:\n    print('RAISED', e)\n"
    )
    display = ":4917"  # no X server listens there
    assert not Path(f"/tmp/.X11-unix/X{display[1:]}").exists()
    env = {k: v for k, v in os.environ.items() if k != "WAYLAND_DISPLAY"} | {"DISPLAY": display}
    run = [sys.executable, "-c", code]
    out = subprocess.run(run, capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    assert out.returncode == 0 and "RAISED render_mode='human' could not open a window" in out.stdout, (
        out.stdout + out.stderr[-2000:]
    )
    assert f"DISPLAY={display}" in out.stdout
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


@pytest.mark.parametrize(
    "bad, needle",
    [
        (["--seed", "-1"], "--seed -1"),
        (["--fps", "0"], "--fps 0"),
        (["--out", "/proc/forbidden"], "--out /proc/forbidden: cannot create the folder"),
    ],
)
def test_view_cli_refuses_bad_options_in_one_line(tmp_path, bad, needle):
    out = subprocess.run(
        [sys.executable, "-m", "envs.view", "--out", str(tmp_path), *bad], capture_output=True, text=True, timeout=120
    )
    err = out.stderr.strip()
    assert out.returncode == 2 and needle in err and "Traceback" not in err, err
    assert not (tmp_path / "scene.png").exists()


def test_every_episode_attribute_exists_after_init_and_state_needs_a_reset():
    env = DragonFruitPickEnv()
    before = set(vars(env))
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step(np.zeros(6))
    for name in (
        "q_cmd",
        "scene",
        "true_target",
        "steps",
        "energy",
        "peak_torque",
        "contact_steps",
        "contact_unseen",
        "stem_hidden",
        "camera_target",
    ):
        with pytest.raises(RuntimeError, match=rf"call reset\(\) before reading {name}"):
            getattr(env, name)
    with pytest.raises(RuntimeError, match="call reset"):
        env.seen_layout()
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    env.privileged_observation()
    gym_own = {"_np_random", "_np_random_seed"}  # gymnasium.Env sets its generator on the first reset
    assert set(vars(env)) - gym_own == before, set(vars(env)) ^ before  # reset and step add no attribute of ours


def test_potential_weights_come_from_the_config():
    env = perfect_env()
    scene = clear_scene(env)
    env.reset(seed=0, options={"scene": scene})
    phi = env._phi()
    heavy = perfect_env(
        reward=dataclasses.replace(
            env.config.reward, potential_position=4.0, potential_axis=0.6, potential_roll=0.6, potential_joint=1.0
        )
    )
    heavy.reset(seed=0, options={"scene": scene})
    assert phi < 0 and heavy._phi() == pytest.approx(2 * phi, rel=1e-12)


def test_camera_dropout_grows_with_occlusion_up_to_its_cap():
    env = DragonFruitPickEnv(PickConfig(vision=VisionConfig(dropout=0.3, dropout_occlusion_gain=2.0, dropout_max=0.5)))
    env.reset(seed=0)
    cam, rng = env.camera, np.random.default_rng(0)

    def rate(view):
        drops = 0
        for _ in range(2000):
            cam.step(rng, view)
            drops += cam.valid == 0.0
        return drops / 2000

    assert abs(rate(0.0) - 0.3) < 0.04 and abs(rate(1.0) - 0.5) < 0.04  # 0.3 * 3 = 0.9, capped at 0.5
    assert cam.age == 0 or cam.valid == 0.0
