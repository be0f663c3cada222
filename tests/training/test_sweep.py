"""Training seed sweeps (python -m training.sweep): one run per seed, the same runs on a local
in-process Ray instance as here one after another, sweep.json, and the exit status on bad input."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import ray

from policies.learned import load_policy
from training.sweep import main, parse_seeds

ROOT = Path(__file__).resolve().parents[2]
# the smallest run that still learns and evaluates: two rollouts of 128 steps, plain PPO, small nets
TINY = {
    "name": "tiny",
    "total_steps": 4096,  # the command line's --total-steps 256 wins
    "n_envs": 1,
    "residual": False,
    "eval_every": 1_000_000,
    "eval_episodes": 1,
    "checkpoint_every": 1_000_000,
    "ppo": {"n_steps": 128, "batch_size": 64, "n_epochs": 1, "net_arch": [32, 32]},
    "curriculum": {"enabled": False},
    "env": {"max_steps": 30},
}


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    path.write_text(json.dumps(TINY))  # JSON is YAML
    return path


@pytest.fixture(scope="module")
def sweeps(config, tmp_path_factory):
    base = tmp_path_factory.mktemp("sweep")
    common = ["--config", str(config), "--seeds", "0,1", "--total-steps", "256"]
    assert main([*common, "--out", str(base / "local")]) == 0
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        assert main([*common, "--out", str(base / "ray"), "--ray"]) == 0
    finally:
        ray.shutdown()
    return {k: json.loads((base / k / "sweep.json").read_text()) for k in ("local", "ray")} | {"dir": base}


def _result(run):
    """What a run learned: everything but its wall time and where it lies."""
    return {k: v for k, v in run.items() if k not in ("wall_s", "dir", "policy")} | {
        "final_eval": {k: v for k, v in run["final_eval"].items() if k != "wall_s"}
    }


def test_one_run_per_seed_with_its_summary(sweeps):
    res, base = sweeps["local"], sweeps["dir"]
    assert res["seeds"] == [0, 1] and res["backend"] == "local" and res["total_steps"] == 256
    for run, seed in zip(res["runs"], (0, 1)):
        d = base / "local" / f"seed_{seed}"
        summary = json.loads((d / "summary.json").read_text())
        assert run["seed"] == summary["seed"] == seed and run["steps"] == summary["steps"] == 256
        assert run["final_eval"] == summary["final_eval"] and "success_all" in run["final_eval"]
        assert Path(run["policy"]) == d / "policy.npz" and load_policy(d / "policy.npz").kind == "direct"
    assert res["runs"][0]["policy_sha256"] != res["runs"][1]["policy_sha256"]  # the seeds differ
    finals = [r["final_eval"]["success_all"] for r in res["runs"]]
    assert res["final_success_all"]["mean"] == pytest.approx(sum(finals) / 2)


def test_ray_gives_the_local_runs(sweeps):
    here, there, base = sweeps["local"], sweeps["ray"], sweeps["dir"]
    assert there["backend"] == "ray"
    assert [_result(r) for r in there["runs"]] == [_result(r) for r in here["runs"]]
    assert there["final_success_all"] == here["final_success_all"]
    for seed in (0, 1):  # the run directory came back, its summary naming the files where they are now
        d = base / "ray" / f"seed_{seed}"
        summary = json.loads((d / "summary.json").read_text())
        assert summary["policy"] == str(d / "policy.npz") and Path(summary["learning_curve"]).is_file()
        assert (d / "checkpoints" / "latest.zip").is_file() and (d / "tb").is_dir()


@pytest.mark.parametrize(
    "text, needle",
    [("", "comma-separated"), ("0,,1", "comma-separated"), ("0,x", "'x' is not an integer"),
     ("-1", "outside"), ("1,2,1", "repeated")],
)  # fmt: skip
def test_bad_seeds(text, needle):
    with pytest.raises(ValueError, match=needle):
        parse_seeds(text)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--seeds", "0,x"], "'x' is not an integer"),
        (["--seeds", "0", "--total-steps", "0"], "--total-steps 0"),
        (["--seeds", "0", "--config", "no/such.yaml"], "does not exist"),
    ],
)
def test_bad_input_exits_2(config, tmp_path, capsys, args, needle):
    argv = ["--config", str(config), "--out", str(tmp_path / "o"), *args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_a_sweep_does_not_overwrite_runs(sweeps, config, capsys):
    out = sweeps["dir"] / "local"
    assert main(["--config", str(config), "--seeds", "1,2", "--out", str(out)]) == 2
    assert "already holds runs (seed_1): --force" in capsys.readouterr().err


def test_ray_missing_is_a_one_line_error(config, tmp_path):
    code = (
        "import sys; sys.modules['ray'] = None\n"  # import ray raises ImportError
        "from training.sweep import main\n"
        f"sys.exit(main(['--config', {str(config)!r}, '--seeds', '0', '--out', {str(tmp_path / 'o')!r}, '--ray']))"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 2, (p.stdout, p.stderr)
    err = p.stderr.strip()
    assert "pip install -e '.[ray]'" in err and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "o").exists()
