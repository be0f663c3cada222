"""rl-zoo3 on the picking env: the hyperparameter files of training/configs/rl_zoo3/ are valid for
their algorithms, and the documented command trains, saves and replays a model for each of them."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from rl_zoo3.utils import ALGOS
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import envs  # noqa: F401  (registers the env ids)
from training.config import TrainConfig

ROOT = Path(__file__).resolve().parents[2]
ZOO = ROOT / "training" / "configs" / "rl_zoo3"
FILES = sorted(ZOO.glob("*.yml"))
#: rl-zoo3's own keys (ExperimentManager._preprocess_hyperparams takes them out before the algorithm's)
ZOO_KEYS = {
    "n_timesteps",
    "n_envs",
    "normalize",
    "monitor_kwargs",
    "env_kwargs",
    "env_wrapper",
    "vec_env_wrapper",
    "frame_stack",
    "callback",
    "noise_type",
    "noise_std",
}
#: a few hundred steps, small rollouts and an early start of the updates, short episodes
SMOKE = {
    "ppo": ["n_envs:2", "n_steps:64", "batch_size:64", "n_epochs:2"],
    "a2c": ["n_envs:2"],
    "sac": ["learning_starts:200", "buffer_size:1000", "batch_size:64"],
    "td3": ["learning_starts:200", "buffer_size:1000", "batch_size:64"],
}
ENV_KWARGS = "config:{'max_steps': 50}"


def _entries(path: Path) -> dict:
    with open(path) as f:
        return yaml.safe_load(f)


def test_the_supported_algorithms_have_a_file_each():
    assert {p.stem for p in FILES} == set(SMOKE)


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_hyperparameters_are_valid_for_their_algorithm(path):
    algo = ALGOS[path.stem]
    entries = _entries(path)
    assert set(entries) == {"DragonFruitPick-v0", "DragonFruitPick-v1"}
    for env_id, params in entries.items():
        assert env_id in gym.registry
        assert params["policy"] == "MlpPolicy" and int(params["n_timesteps"]) > 0
        normalize = eval(params["normalize"])
        monitor = eval(params["monitor_kwargs"])
        vec = VecNormalize(
            DummyVecEnv([lambda: Monitor(gym.make(env_id), **monitor)] * params.get("n_envs", 1)), **normalize
        )
        kwargs = {k: v for k, v in params.items() if k not in ZOO_KEYS}
        kwargs["policy_kwargs"] = eval(kwargs["policy_kwargs"])
        if "buffer_size" in kwargs:
            kwargs["buffer_size"] = 1000  # the key is checked, not its memory
        if "noise_type" in params:
            noise = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
            kwargs["action_noise"] = noise[params["noise_type"]](np.zeros(6), params["noise_std"] * np.ones(6))
        model = algo(env=vec, device="cpu", **kwargs)  # TypeError for a key the algorithm does not take
        assert model.policy.action_space.shape == (6,)
        vec.close()


def test_ppo_matches_the_plain_ppo_config():
    ppo = TrainConfig.from_yaml(ROOT / "training" / "configs" / "ppo_plain_v1.yaml").ppo
    params = _entries(ZOO / "ppo.yml")["DragonFruitPick-v0"]
    for k in ("n_steps", "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda", "clip_range", "ent_coef"):
        assert params[k] == getattr(ppo, k), k
    assert eval(params["policy_kwargs"]) == {"net_arch": ppo.net_arch, "log_std_init": ppo.log_std_init}


def _zoo(*args: str) -> subprocess.CompletedProcess:
    """python -m rl_zoo3.<args> from the repository root, on the CPU with one torch thread (the small
    networks train several times faster so on 2 busy cores than with torch's default of 2)."""
    cmd = [sys.executable, "-m", *args, "--num-threads", "1", "--device", "cpu"]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240, check=False)


@pytest.mark.parametrize("algo", sorted(SMOKE))
def test_train_command_saves_a_model_that_acts(algo, tmp_path):
    env_id = "DragonFruitPick-v0"
    # the documented command, with a few hundred steps and a log folder of the test's own
    train = _zoo(
        "rl_zoo3.train",
        "--algo", algo, "--env", env_id, "--gym-packages", "envs",
        "--conf-file", f"training/configs/rl_zoo3/{algo}.yml", "-f", str(tmp_path),
        "-n", "300", "--seed", "0", "--eval-freq", "200", "--eval-episodes", "1",
        "--env-kwargs", ENV_KWARGS, "--hyperparams", *SMOKE[algo],
    )  # fmt: skip
    assert train.returncode == 0, train.stdout[-2000:] + train.stderr[-4000:]
    run = tmp_path / algo / f"{env_id}_1"
    assert (run / "best_model.zip").is_file()  # the evaluation ran
    model = ALGOS[algo].load(run / f"{env_id}.zip", device="cpu")
    vec = VecNormalize.load(str(run / env_id / "vecnormalize.pkl"), DummyVecEnv([lambda: gym.make(env_id)]))
    obs, _ = gym.make(env_id).reset(seed=0)
    action, _ = model.predict(vec.normalize_obs(obs), deterministic=True)
    assert action.shape == (6,) and np.all(np.abs(action) <= 1.0)
    if algo == "ppo":  # rl-zoo3's replay of the saved run, its normalization and env kwargs
        enjoy = _zoo(
            "rl_zoo3.enjoy",
            "--algo", algo, "--env", env_id, "--gym-packages", "envs", "-f", str(tmp_path),
            "--exp-id", "1", "-n", "60", "--no-render", "--deterministic",
        )  # fmt: skip
        assert enjoy.returncode == 0, enjoy.stdout[-2000:] + enjoy.stderr[-4000:]
        assert "Loading running average" in enjoy.stdout and "Episode Length 50" in enjoy.stdout
