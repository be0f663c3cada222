"""python -m eval.view renders a policy's episode: the one the evaluation runs on that env seed."""

import json
import subprocess
import sys

import imageio.v3 as iio


def test_a_policy_episode_to_mp4_is_the_evaluated_episode(tmp_path):
    code = (
        "import json, sys\n"
        "from eval.episodes import EpisodeRunner\n"
        "r = EpisodeRunner('rrt_connect', 'default').run(0, 7, {'bucket': 'heavy'})\n"
        "print(json.dumps([r.steps, r.success]))\n"
    )
    want = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    args = ["--policy", "rrt_connect", "--seed", "7", "--bucket", "heavy", "--out", str(tmp_path), "--fps", "20"]
    out = subprocess.run([sys.executable, "-m", "eval.view", *args], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("rrt_connect, seed 7:") and f"success {want[1]}" in out.stdout
    frames = list(iio.imiter(tmp_path / "episode.mp4"))
    assert len(frames) == want[0] + 1  # the start and one frame per control step
    assert frames[0].shape == (480, 640, 3) and frames[0].std() > 5


def test_bad_policy_and_options_are_one_line_and_exit_2(tmp_path):
    for args, needle in (
        (["--policy", "nosuch"], "unknown policy 'nosuch'"),
        (["--policy", "scripted", "--fps", "0"], "--fps 0"),
        (["--policy", "scripted", "--mix", "nope"], "config field 'mix' = 'nope'"),
        ([], "the following arguments are required: --policy"),
    ):
        out = subprocess.run(
            [sys.executable, "-m", "eval.view", *args, "--out", str(tmp_path)], capture_output=True, text=True
        )
        err = out.stderr.strip()
        assert out.returncode == 2 and needle in err and "Traceback" not in err, err
    assert not (tmp_path / "scene.png").exists()
    bad = tmp_path / "never"
    subprocess.run([sys.executable, "-m", "eval.view", "--policy", "nosuch", "--out", str(bad)], capture_output=True)
    assert not bad.exists()  # the folder is made only for good input


def test_envs_view_points_a_policy_to_eval_view(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "envs.view", "--policy", "ppo_best4", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2 and "python -m eval.view --policy ppo_best4" in out.stderr
