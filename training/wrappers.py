"""Environment construction for training: the residual-over-planner wrapper and episode monitoring."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

from envs.picking import JOINT_WEIGHT, DragonFruitPickEnv
from envs.task import OBS_BOUND
from policies.residual import ResidualComposer, ResidualSpec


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
    the planner's path (same weight), so the shaping no longer pulls the correction toward branches.
    `penalty` adds a reward term -penalty * |correction|^2 per step."""

    def __init__(
        self, env: gym.Env, spec: ResidualSpec, seed: int = 0, path_shaping: bool = False, penalty: float = 0.0
    ):
        super().__init__(env)
        self.composer = ResidualComposer(spec, seed=seed)
        self.path_shaping, self.penalty = path_shaping, float(penalty)
        self.observation_space = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (spec.obs_dim,), np.float32)

    def _to_go(self) -> float | None:
        path = self.composer.planner.path
        return path_to_go(np.array(path), self.env.unwrapped.q) if self.path_shaping and len(path) > 1 else None

    def reset(self, **kwargs):
        """Reset the env and plan the follower's path (a seeded episode plans the same one); the
        observation gets the planner's features."""
        obs, info = self.env.reset(**kwargs)
        if kwargs.get("seed") is not None:  # a seeded episode (evaluation) plans the same path every time
            self.composer.planner.set_episode_seed(kwargs["seed"])
        self.composer.reset(self.env.unwrapped)
        self._left = self._to_go()
        return self.composer.augment(obs), info

    def step(self, action):
        """Apply the correction over the follower's action; with path_shaping, progress is measured
        along the planned path; minus the penalty."""
        residual = np.clip(np.asarray(action, float), -1.0, 1.0)
        obs, reward, terminated, truncated, info = self.env.step(self.composer.compose(residual))
        info = {**info, "planned": self.composer.stats().get("planned", False)}
        terms = dict(info["reward_terms"])
        left = self._to_go()
        if left is not None and self._left is not None:
            terms["progress"] = self.env.unwrapped.config.reward.progress * (self._left - left)
        if self.penalty:
            terms["residual"] = -self.penalty * float(residual @ residual)
        if terms != info["reward_terms"]:
            reward = float(sum(terms.values()))
            info["reward_terms"] = terms
        self._left = left
        return self.composer.augment(obs), reward, terminated, truncated, info


def make_env(
    env_config,
    spec: ResidualSpec | None,
    seed: int,
    monitor: bool = True,
    path_shaping: bool = False,
    penalty: float = 0.0,
) -> gym.Env:
    """One training environment, seeded (a residual one when `spec` is given); Monitor records
    success and bucket per episode."""
    env: gym.Env = DragonFruitPickEnv(env_config)
    if spec is not None:
        env = ResidualWrapper(env, spec, seed=seed, path_shaping=path_shaping, penalty=penalty)
    if monitor:
        env = Monitor(env, info_keywords=("is_success", "occlusion_bucket", "collision"))
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env
