"""Environment construction for training: the residual-over-planner wrapper and episode monitoring."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

from envs.picking import ENV_CLASSES, JOINT_WEIGHT, DragonFruitPickEnv
from envs.task import OBS_BOUND
from policies.residual import ResidualComposer, ResidualSpec

#: The episode facts Monitor records (its info keywords), and what training reads from infos.
MONITOR_KEYS = ("is_success", "occlusion_bucket", "collision")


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


class ResidualStep:
    """The residual's per-environment logic, written once for the single-env ResidualWrapper and the
    batched training env (training.sb3_vec): the agent's action is a correction added to the
    RRT-Connect follower's (policies.residual), planned once per episode at reset.

    With `path_shaping`, the environment's straight-line progress term is replaced by progress along
    the planner's path (same weight), so the shaping no longer pulls the correction toward branches.
    `penalty` adds a reward term -penalty * |correction|^2 per step. Per step: `action()` before the
    environment's step, `reward()` then `augment()` after it; `reset()` after the environment's."""

    def __init__(self, spec: ResidualSpec, seed: int = 0, path_shaping: bool = False, penalty: float = 0.0):
        self.composer = ResidualComposer(spec, seed=seed)
        self.path_shaping, self.penalty = path_shaping, float(penalty)
        self.observation_space = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (spec.obs_dim,), np.float32)
        self._left: float | None = None
        self._residual = np.zeros(6)

    @property
    def changes_reward(self) -> bool:
        """Whether reward() can change the environment's reward (path shaping or a penalty)."""
        return self.path_shaping or bool(self.penalty)

    def _to_go(self, env: DragonFruitPickEnv) -> float | None:
        path = self.composer.planner.path
        return path_to_go(np.array(path), env.q) if self.path_shaping and len(path) > 1 else None

    def reset(self, env: DragonFruitPickEnv, obs: np.ndarray, seed: int | None = None) -> np.ndarray:
        """After env.reset(seed=seed): plan the follower's path (a seeded episode plans the same one);
        the observation with the planner's features."""
        if seed is not None:  # a seeded episode (evaluation) plans the same path every time
            self.composer.planner.set_episode_seed(seed)
        self.composer.reset(env)
        self._left = self._to_go(env)
        return self.composer.augment(obs)

    def action(self, action: np.ndarray) -> np.ndarray:
        """The environment's action: the correction (clipped to [-1, 1]) over the follower's."""
        self._residual = np.clip(np.asarray(action, float), -1.0, 1.0)
        return self.composer.compose(self._residual)

    def reward(self, env: DragonFruitPickEnv, reward: float, terms: dict[str, float]) -> tuple[float, dict]:
        """After env.step: the reward and its terms, with path_shaping's progress along the planned
        path and minus the penalty (the environment's own when neither changes them)."""
        new = dict(terms)
        left = self._to_go(env)
        if left is not None and self._left is not None:
            new["progress"] = env.config.reward.progress * (self._left - left)
        if self.penalty:
            r = self._residual
            new["residual"] = -self.penalty * float(r @ r)
        self._left = left
        if new != terms:
            return float(sum(new.values())), new
        return reward, terms

    def augment(self, obs: np.ndarray) -> np.ndarray:
        """The observation with the planner's features (also fixes the next step's base action)."""
        return self.composer.augment(obs)

    def planned(self) -> bool:
        """Whether this episode's planning found a path."""
        return self.composer.stats().get("planned", False)


class ResidualWrapper(gym.Wrapper):
    """The agent's action is a correction added to the RRT-Connect follower's (policies.residual):
    ResidualStep over one environment. `path_shaping`, `penalty`: as there."""

    def __init__(
        self, env: gym.Env, spec: ResidualSpec, seed: int = 0, path_shaping: bool = False, penalty: float = 0.0
    ):
        super().__init__(env)
        self.residual = ResidualStep(spec, seed=seed, path_shaping=path_shaping, penalty=penalty)
        self.composer = self.residual.composer
        self.path_shaping, self.penalty = path_shaping, float(penalty)
        self.observation_space = self.residual.observation_space

    def reset(self, **kwargs):
        """Reset the env and plan the follower's path (a seeded episode plans the same one); the
        observation gets the planner's features."""
        obs, info = self.env.reset(**kwargs)
        return self.residual.reset(self.env.unwrapped, obs, kwargs.get("seed")), info

    def step(self, action):
        """Apply the correction over the follower's action; with path_shaping, progress is measured
        along the planned path; minus the penalty."""
        res = self.residual
        obs, reward, terminated, truncated, info = self.env.step(res.action(action))
        info = {**info, "planned": res.planned()}
        reward, info["reward_terms"] = res.reward(self.env.unwrapped, reward, info["reward_terms"])
        return res.augment(obs), reward, terminated, truncated, info


def make_env(
    env_config,
    spec: ResidualSpec | None,
    seed: int,
    monitor: bool = True,
    path_shaping: bool = False,
    penalty: float = 0.0,
    version: str = "v0",
) -> gym.Env:
    """One training environment of env `version`, seeded (a residual one when `spec` is given);
    Monitor records success and bucket per episode."""
    env: gym.Env = ENV_CLASSES[version](env_config)
    if spec is not None:
        env = ResidualWrapper(env, spec, seed=seed, path_shaping=path_shaping, penalty=penalty)
    if monitor:
        env = Monitor(env, info_keywords=MONITOR_KEYS)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env
