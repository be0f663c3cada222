"""Environment construction for training: the residual-over-planner wrapper and episode monitoring."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

from envs.picking import DragonFruitPickEnv
from policies.residual import AUG_DIM, ResidualComposer


class ResidualWrapper(gym.Wrapper):
    """The agent's action is a correction added to the RRT-Connect follower's (policies.residual)."""

    def __init__(self, env: gym.Env, scale: float, seed: int = 0):
        super().__init__(env)
        self.composer = ResidualComposer(scale=scale, seed=seed)
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (AUG_DIM,), np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.composer.reset(self.env.unwrapped)
        return self.composer.augment(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(self.composer.compose(np.asarray(action, float)))
        info = {**info, "planned": self.composer.stats().get("planned", False)}
        return self.composer.augment(obs), reward, terminated, truncated, info


def make_env(env_config, residual: bool, scale: float, seed: int, monitor: bool = True) -> gym.Env:
    """One training environment, seeded; Monitor records success and bucket per episode."""
    env: gym.Env = DragonFruitPickEnv(env_config)
    if residual:
        env = ResidualWrapper(env, scale, seed=seed)
    if monitor:
        env = Monitor(env, info_keywords=("is_success", "occlusion_bucket", "collision"))
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env
