"""Environment construction for training: the residual-over-planner wrapper and episode monitoring."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

from envs.picking import JOINT_WEIGHT, DragonFruitPickEnv
from policies.residual import AUG_DIM, ResidualComposer


def path_to_go(path: np.ndarray, q: np.ndarray) -> float:
    """Weighted joint-space length of `path` still ahead of q (q projected onto its nearest piece)."""
    a, b = path[:-1] * JOINT_WEIGHT, path[1:] * JOINT_WEIGHT
    x = q * JOINT_WEIGHT
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", x - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0.0, 1.0)
    foot = a + t[:, None] * d
    k = int(np.argmin(np.linalg.norm(x - foot, axis=1)))
    seg = np.linalg.norm(d, axis=1)
    return float(np.linalg.norm(x - foot[k]) + (1.0 - t[k]) * seg[k] + seg[k + 1 :].sum())


class ResidualWrapper(gym.Wrapper):
    """The agent's action is a correction added to the RRT-Connect follower's (policies.residual).

    With `path_shaping`, the environment's straight-line progress term is replaced by progress along
    the planner's path (same weight), so the shaping no longer pulls the correction toward branches."""

    def __init__(self, env: gym.Env, scale: float, seed: int = 0, path_shaping: bool = False):
        super().__init__(env)
        self.composer = ResidualComposer(scale=scale, seed=seed)
        self.path_shaping = path_shaping
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (AUG_DIM,), np.float32)

    def _to_go(self) -> float | None:
        path = self.composer.planner.path
        return path_to_go(np.array(path), self.env.unwrapped.q) if self.path_shaping and len(path) > 1 else None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.composer.reset(self.env.unwrapped)
        self._left = self._to_go()
        return self.composer.augment(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(self.composer.compose(np.asarray(action, float)))
        info = {**info, "planned": self.composer.stats().get("planned", False)}
        left = self._to_go()
        if left is not None and self._left is not None:
            terms = dict(info["reward_terms"])
            w = self.env.unwrapped.config.reward.progress
            terms["progress"] = w * (self._left - left)
            reward = float(sum(terms.values()))
            info["reward_terms"] = terms
        self._left = left
        return self.composer.augment(obs), reward, terminated, truncated, info


def make_env(env_config, residual: bool, scale: float, seed: int, monitor: bool = True, path_shaping: bool = False) -> gym.Env:
    """One training environment, seeded; Monitor records success and bucket per episode."""
    env: gym.Env = DragonFruitPickEnv(env_config)
    if residual:
        env = ResidualWrapper(env, scale, seed=seed, path_shaping=path_shaping)
    if monitor:
        env = Monitor(env, info_keywords=("is_success", "occlusion_bucket", "collision"))
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env
