"""An SB3 VecEnv over the batched DragonFruitPickVectorEnv (envs.vector), plain or residual.

`BatchedVecEnv(n, config, num_threads=2)` steps n DragonFruitPickEnv in one call, their physics on
`num_threads` threads, and returns what SB3's DummyVecEnv of the same single environments returns:
obs, float32 rewards, dones and a list of per-env info dicts, with `terminal_observation` and
`TimeLimit.truncated` (truncated and not terminated, on every step as DummyVecEnv sets it); a done
sub-environment is reset in the same step (seedless, as DummyVecEnv does). `residual=spec` gives
each sub-environment a training.wrappers.ResidualStep, the per-env logic of ResidualWrapper: the
correction is composed before the batched step, the observation augmented after it, and the
follower plans once per episode at its reset. Wrap it in SB3's VecMonitor for episode statistics.

The vector env runs in its DISABLED autoreset mode and the adapter resets done sub-environments
itself: the residual must augment the terminal observation with the episode's last state before
the reset plans the next one (SAME_STEP would reset first). The episodes are the same either way.

A step runs through the vector env's step_envs, which hands back each sub-environment's own
results, so no Gymnasium vector infos are stacked only to be split again (that cost 46 us per env
step). Infos are cut to `info_keys` (default INFO_KEYS: is_success, occlusion_bucket, collision,
what VecMonitor's info keywords, SB3's success buffer and training.callbacks read) plus the two
keys above; `info_keys=None` keeps every key, the residual's reward_terms then with its path
shaping and penalty. ResidualWrapper's extra `planned` key is not given: training does not read it.

`workers=W` (W > 1) steps the sub-environments in W chunks, this process and W - 1 worker processes
(envs.vector: the Python part of a step then runs in parallel, which threads cannot do under the GIL);
the infos are cut to `info_keys` in each chunk. The residual needs the env objects in this process (its planner reads
them), so it takes workers = 1; get_attr, set_attr and env_method reach the workers' envs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from envs.config import PickConfig
from envs.vector import VECTOR_CLASSES
from policies.residual import ResidualSpec
from training.wrappers import MONITOR_KEYS, ResidualStep

#: The info keys kept by default: make_env's Monitor keywords, which SB3 and training.callbacks read.
INFO_KEYS = MONITOR_KEYS


def _item(values: Any, i: int) -> Any:
    """Sub-environment i's value from a Gymnasium vector info entry, as the single env gives it."""
    if isinstance(values, dict):
        return {k: _item(v, i) for k, v in values.items() if k[0] != "_" and values[f"_{k}"][i]}
    if values.dtype == object:
        return values[i]
    if values.ndim > 1:
        return values[i].copy()
    return values[i].item()


def per_env_infos(infos: dict[str, Any], indices: Sequence[int], keys: Sequence[str] | None) -> list[dict[str, Any]]:
    """Gymnasium vector infos (an array and a `_key` mask per key) as one dict per sub-environment
    in `indices`, with `keys` only (None: all)."""
    keys = [k for k in infos if k[0] != "_"] if keys is None else [k for k in keys if k in infos]
    return [{k: _item(infos[k], i) for k in keys if infos[f"_{k}"][i]} for i in indices]


class BatchedVecEnv(VecEnv):
    """SB3 VecEnv over DragonFruitPickVectorEnv (module docstring).

    `seeds`: one per sub-environment; each is reset once with its seed at construction, as
    training.wrappers.make_env does, and seeds its residual planner. `residual`, `path_shaping`,
    `penalty`: ResidualStep's. `info_keys`: the info keys kept (None: all). `num_threads`,
    `render_mode`, `workers`: the vector env's (workers > 1 without a residual: module docstring);
    `version`: the env version (envs.vector.VECTOR_CLASSES).
    """

    def __init__(
        self,
        num_envs: int,
        config: PickConfig | dict | None = None,
        num_threads: int | None = None,
        residual: ResidualSpec | None = None,
        seeds: Sequence[int] | None = None,
        path_shaping: bool = False,
        penalty: float = 0.0,
        info_keys: Sequence[str] | None = INFO_KEYS,
        render_mode: str | None = None,
        version: str = "v0",
        workers: int = 1,
    ):
        if seeds is not None and len(seeds) != num_envs:
            raise ValueError(f"{len(seeds)} seeds for {num_envs} sub-environments")
        if residual is not None and workers != 1:
            raise ValueError(
                f"residual with workers = {workers!r}: the residual's planner reads the env objects, which "
                "are split over worker processes with workers > 1: use workers=1 (threads) for a residual run"
            )
        self.vec = VECTOR_CLASSES[version](
            num_envs,
            config,
            num_threads,
            autoreset_mode=AutoresetMode.DISABLED,
            render_mode=render_mode,
            workers=workers,
        )
        self.residual = (
            None
            if residual is None
            else [
                ResidualStep(
                    residual, seed=0 if seeds is None else int(seeds[i]), path_shaping=path_shaping, penalty=penalty
                )
                for i in range(num_envs)
            ]
        )
        self.info_keys = None if info_keys is None else tuple(info_keys)
        obs_space = self.vec.single_observation_space if residual is None else self.residual[0].observation_space
        super().__init__(num_envs, obs_space, self.vec.single_action_space)
        self._obs = np.zeros((num_envs, *obs_space.shape), np.float32)
        self._all = list(range(num_envs))
        self._actions: np.ndarray | None = None
        if seeds is not None:
            self._reset([int(s) for s in seeds], [{}] * num_envs)
            self.action_space.seed(int(seeds[0]))

    @property
    def envs(self) -> list:
        """The sub-environments themselves (the vector env's `envs`: workers = 1 only)."""
        return self.vec.envs

    # -- SB3 VecEnv API -------------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Reset every sub-environment with the seeds of seed() and the options of set_options()
        (then forgotten, as in DummyVecEnv); reset_infos holds their infos."""
        obs = self._reset(self._seeds, self._options)
        self._reset_seeds()
        self._reset_options()
        return obs

    def _reset(self, seeds: Sequence[int | None], options: Sequence[dict]) -> np.ndarray:
        n = self.num_envs
        groups = [(np.ones(n, bool), options[0])] if all(o == options[0] for o in options) else []
        if not groups:  # different options per sub-environment: one reset each
            groups = [(np.arange(n) == i, options[i]) for i in range(n)]
        for mask, opts in groups:
            obs, infos = self.vec.reset(seed=list(seeds), options={**opts, "reset_mask": mask})
            idx = np.flatnonzero(mask)
            for i, info in zip(idx, per_env_infos(infos, idx, self.info_keys)):
                self.reset_infos[i] = info
                self._obs[i] = (
                    obs[i] if self.residual is None else self.residual[i].reset(self.envs[i], obs[i], seeds[i])
                )
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        """Keep the actions for step_wait()."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """One batched step; a done sub-environment is reset at once (its last observation in its
        info's terminal_observation)."""
        actions, res = self._actions, self.residual
        if res is not None:
            actions = np.stack([r.action(a) for r, a in zip(res, actions)])
        # per-env results: no vector infos to stack and split; the residual's reward reads reward_terms
        steps = self.vec.step_envs(self._all, actions, info_keys=self.info_keys if res is None else None)
        rewards = np.array([st[1] for st in steps])
        terminated = np.array([st[2] for st in steps])
        truncated = np.array([st[3] for st in steps])
        dones = terminated | truncated
        keys = None if res is None else self.info_keys  # step_envs cut them already without a residual
        infos = [dict(st[4]) if keys is None else {k: st[4][k] for k in keys if k in st[4]} for st in steps]
        if res is None:
            for i, st in enumerate(steps):
                self._obs[i] = st[0]
        else:
            for i, r in enumerate(res):
                if r.changes_reward:
                    rewards[i], env_terms = r.reward(self.envs[i], rewards[i], dict(steps[i][4]["reward_terms"]))
                    if "reward_terms" in infos[i]:
                        infos[i]["reward_terms"] = env_terms
                self._obs[i] = r.augment(steps[i][0])
        for i, info in enumerate(infos):
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        if dones.any():
            done = np.flatnonzero(dones)
            for i in done:
                infos[i]["terminal_observation"] = self._obs[i].copy()
            obs, rinfos = self.vec.reset(options={"reset_mask": dones})
            for i, info in zip(done, per_env_infos(rinfos, done, self.info_keys)):
                self.reset_infos[i] = info
                self._obs[i] = obs[i] if res is None else res[i].reset(self.envs[i], obs[i])
        return self._obs.copy(), rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        """Stop the physics threads (or the worker processes) and close the sub-environments."""
        self.vec.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Every sub-environment's frame (render_mode rgb_array)."""
        frames = self.vec.render()
        return [None] * self.num_envs if frames is None else list(frames)

    def _target(self, i: int, name: str) -> Any:
        """Where sub-environment i's attribute lives: its ResidualStep (as a ResidualWrapper would
        answer) or the environment."""
        if hasattr(self.residual[i], name):  # called with a residual only (get_attr, set_attr, env_method)
            return self.residual[i]
        return self.envs[i]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of each chosen sub-environment."""
        if self.residual is None:
            return list(self.vec.get_attr(attr_name, indices=list(self._get_indices(indices))))
        return [getattr(self._target(i, attr_name), attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the attribute on each chosen sub-environment."""
        if self.residual is None:
            self.vec.set_attr(attr_name, value, indices=list(self._get_indices(indices)))
            return
        for i in self._get_indices(indices):
            setattr(self._target(i, attr_name), attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call the method of each chosen sub-environment (e.g. set_mix, a curriculum)."""
        if self.residual is None:
            idx = list(self._get_indices(indices))
            return list(self.vec.call(method_name, *method_args, indices=idx, **method_kwargs))
        return [
            getattr(self._target(i, method_name), method_name)(*method_args, **method_kwargs)
            for i in self._get_indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """False: the sub-environments are bare DragonFruitPickEnv (VecMonitor does the monitoring)."""
        return [False for _ in self._get_indices(indices)]
