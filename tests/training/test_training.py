"""Training smoke run on the real environment: learns a little, saves, loads, resumes, fails fast."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from envs.config import PickConfig
from policies.learned import load_policy
from policies.residual import ResidualSpec
from training.config import TrainConfig
from training.train import main, train
from training.wrappers import make_env

SMOKE = {
    "name": "smoke",
    "total_steps": 2048,
    "n_envs": 2,
    "vec_env": "dummy",
    "eval_every": 1_000_000,
    "eval_episodes": 0,
    "checkpoint_every": 1024,
    "ppo": {"n_steps": 512, "batch_size": 128, "n_epochs": 2},
    "env": {"max_steps": 60},
}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    summary = train(TrainConfig.from_dict(SMOKE), out)
    return out, summary


def test_smoke_run_saves_policy_and_learning_signals(run_dir):
    out, summary = run_dir
    assert summary["steps"] == 2048
    assert (out / "checkpoints" / "latest.zip").exists() and (out / "policy.npz").exists()
    assert any((out / "tb").rglob("events.out.tfevents*"))
    model = PPO.load(out / "checkpoints" / "latest.zip", device="cpu")
    # PPO updated the policy: the log-std moved away from its initial value
    assert not np.allclose(model.policy.log_std.detach().numpy(), TrainConfig.from_dict(SMOKE).ppo.log_std_init)


def test_exported_policy_gives_the_same_actions_as_sb3(run_dir):
    out, _ = run_dir
    model = PPO.load(out / "checkpoints" / "latest.zip", device="cpu")
    env_fn = lambda: make_env(PickConfig(max_steps=60), ResidualSpec(scale=0.3), 5, monitor=False)  # noqa: E731
    vec = VecNormalize.load(str(out / "checkpoints" / "vecnormalize.pkl"), DummyVecEnv([env_fn]))
    policy = load_policy(out / "policy.npz")
    env = env_fn()
    obs, _ = env.reset(seed=3)
    for _ in range(10):
        sb3, _ = model.predict(vec.normalize_obs(obs), deterministic=True)
        ours = policy.mlp(obs)
        assert np.allclose(np.clip(sb3, -1, 1), np.clip(ours, -1, 1), atol=1e-5)
        obs, *_ = env.step(sb3)


def test_resume_continues_the_step_count(run_dir, tmp_path):
    out, _ = run_dir
    cfg = tmp_path / "smoke.yaml"
    cfg.write_text(json.dumps({**SMOKE, "eval_every": 512, "eval_episodes": 1}))  # JSON is YAML
    before = json.loads((out / "summary.json").read_text())["wall_s"]
    assert main(["--config", str(cfg), "--out", str(out), "--resume", "--total-steps", "3072"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["started_at_steps"] == 2048 and summary["steps"] == 3072
    # the learning curve's wall time goes on from the first part's
    rows = (out / "learning_curve.csv").read_text().splitlines()[1:]
    walls = [float(r.split(",")[1]) for r in rows]
    assert walls and all(w >= before for w in walls) and walls[-1] <= summary["wall_s"] + 1.0
    # a run already at its total exports its policy without learning
    assert main(["--config", str(cfg), "--out", str(out), "--resume", "--total-steps", "3072"]) == 0
    again = json.loads((out / "summary.json").read_text())
    assert again["steps"] == again["final_eval"]["steps"] == 3072 and load_policy(out / "policy.npz").kind == "residual"


@pytest.mark.parametrize(
    "patch, match",
    [
        ({"ppo": {"learning_rate": -1}}, "ppo.learning_rate"),
        ({"n_envs": 0}, "n_envs"),
        ({"env": {"max_steps": 0}}, "max_steps"),
        ({"curriculum": {"start": 0.9, "end": 0.5}}, "curriculum.start"),
        ({"gamma": 0.9}, "unknown training config field 'gamma'"),
        ({"residual_corners": "sharp"}, "residual_corners"),
        ({"residual_shield": 0.5}, "residual_shield"),
        ({"residual_lookahead": "yes"}, "residual_lookahead"),
        ({"residual_plans": 0}, "residual_plans"),
        ({"vec_env": "ray"}, "vec_env"),
        ({"threads": 0}, "threads"),
    ],
)
def test_bad_config_fails_before_training_naming_the_field(tmp_path, capsys, patch, match):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(json.dumps({**SMOKE, **patch}))
    t = time.perf_counter()
    assert main(["--config", str(cfg), "--out", str(tmp_path / "never")]) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "never").exists() and time.perf_counter() - t < 30


def _ignore_sigint():  # what a shell does to a command it starts in the background
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("signum, background", [(signal.SIGINT, False), (signal.SIGTERM, False), (signal.SIGINT, True)])
def test_ctrl_c_or_sigterm_saves_a_checkpoint(tmp_path, signum, background):
    cfg = tmp_path / "long.yaml"
    cfg.write_text(json.dumps({**SMOKE, "total_steps": 10_000_000, "checkpoint_every": 10_000_000}))
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "training", "--config", str(cfg), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=Path(__file__).resolve().parents[2],
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        preexec_fn=_ignore_sigint if background else None,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "tb").exists():
        time.sleep(0.5)
    time.sleep(5)  # into the first rollout
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err.decode()[-2000:]
    assert (out / "checkpoints" / "latest.zip").exists()
    assert json.loads((out / "summary.json").read_text())["interrupted"] is True


def test_report_ships_the_policy_with_a_model_card(run_dir, tmp_path):
    from policies.learned import load_policy as load
    from training.report import main as report

    out, _ = run_dir
    assert report(["--run", str(out), "--zoo", str(tmp_path / "zoo"), "--note", "A smoke run."]) == 0
    dest = tmp_path / "zoo" / "smoke"
    card = (dest / "MODEL_CARD.md").read_text()
    assert "| steps |" in card and "machine" in card
    assert (
        "corners loose, shield off" in card
        and "planner attempts 1" in card
        and "straight-line progress" in card
        and "A smoke run." in card
    )
    assert load(dest / "policy.npz").kind == "residual"
    assert report(["--run", str(tmp_path / "nothing")]) == 2


def test_path_to_go_measures_the_path_left():
    from training.wrappers import path_to_go

    path = np.array([[0, 0.3, 0, 0, 0, 0], [1, 0.3, 0, 0, 0, 0], [1, 0.3, 1, 0, 0, 0]], float)
    assert path_to_go(path, path[0]) == pytest.approx(2.0)
    assert path_to_go(path, path[-1]) == pytest.approx(0.0)
    assert path_to_go(path, np.array([0.5, 0.3, 0, 0, 0, 0])) == pytest.approx(1.5)
    off = np.array([0.5, 0.3, 0, 0.1, 0, 0])  # 0.1 off the path counts as distance to it
    assert path_to_go(path, off) == pytest.approx(1.6)


def test_path_shaping_replaces_the_progress_term_and_keeps_the_sum():
    env = make_env(PickConfig(mix="heavy"), ResidualSpec(scale=0.3), 0, monitor=False, path_shaping=True)
    env.reset(seed=3)
    assert len(env.composer.planner.path) > 1
    for _ in range(10):
        _, r, term, trunc, info = env.step(np.zeros(6))
        assert r == pytest.approx(sum(info["reward_terms"].values()), abs=1e-12)
        assert info["reward_terms"]["progress"] >= -1e-9  # following the path never loses progress


def test_residual_penalty_is_a_reward_term_of_the_correction():
    env = make_env(PickConfig(), ResidualSpec.with_corners("strict", 0.5), 0, monitor=False, penalty=0.1)
    env.reset(seed=3)
    _, r, *_, info = env.step(np.full(6, 0.5))
    assert info["reward_terms"]["residual"] == pytest.approx(-0.1 * 6 * 0.25)
    assert r == pytest.approx(sum(info["reward_terms"].values()), abs=1e-12)
    _, _, *_, info = env.step(np.zeros(6))
    assert info["reward_terms"]["residual"] == 0.0


def test_a_seeded_reset_plans_the_same_path_whatever_ran_before():
    env = make_env(PickConfig(mix="heavy"), ResidualSpec(scale=0.3), 0, monitor=False)
    env.reset(seed=11)
    first = np.array(env.composer.planner.path)
    for s in (12, 13):  # other episodes move OMPL's generator on
        env.reset(seed=s)
    env.reset(seed=11)
    assert np.array_equal(np.array(env.composer.planner.path), first)


def test_training_into_a_folder_with_a_run_needs_resume_or_force(run_dir, tmp_path, capsys, monkeypatch):
    out, _ = run_dir
    cfg = tmp_path / "smoke.yaml"
    cfg.write_text(json.dumps(SMOKE))
    policy_before = (out / "policy.npz").read_bytes()
    assert main(["--config", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "--resume" in err and "--force" in err
    assert (out / "policy.npz").read_bytes() == policy_before  # nothing overwritten
    # --force starts over: the old run is deleted before training begins
    old = tmp_path / "old_run"
    (old / "tb" / "ppo_1").mkdir(parents=True)
    (old / "summary.json").write_text("{}")
    seen = {}

    def fake_train(cfg, out, resume=False, total_steps=None, config_file=None):
        seen["left"] = sorted(p.name for p in out.iterdir()) if out.exists() else []
        return {"name": cfg.name, "steps": 0, "wall_s": 0.0, "final_eval": {}, "policy": "", "interrupted": False}

    monkeypatch.setattr("training.train.train", fake_train)
    assert main(["--config", str(cfg), "--out", str(old), "--force"]) == 0
    assert seen["left"] == [] and "deleting the run" in capsys.readouterr().err


@pytest.mark.parametrize("text", ["", "# nothing set yet\n", "{}\n"])
def test_an_empty_config_file_is_refused(tmp_path, capsys, text):
    """An empty config (no text, only comments, or an empty mapping) started a full default run."""
    cfg = tmp_path / "empty.yaml"
    cfg.write_text(text)
    assert main(["--config", str(cfg), "--out", str(tmp_path / "never")]) == 2
    assert "empty" in capsys.readouterr().err and not (tmp_path / "never").exists()


def test_total_steps_are_whole_rollouts():
    """--total-steps 3000 trained 4096 steps without a word and the progress bar ran past its end:
    the run's total is now the step count PPO reaches (and the CLI says so)."""
    from training.train import whole_rollouts

    assert whole_rollouts(3000, 0, 2048) == 4096
    assert whole_rollouts(4096, 0, 2048) == 4096
    assert whole_rollouts(3072, 2048, 512) == 3072 and whole_rollouts(3000, 2048, 512) == 3072
    assert whole_rollouts(2048, 3072, 512) == 2048  # already past it: nothing to learn
