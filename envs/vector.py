"""DragonFruitPick-v0 as a batched Gymnasium VectorEnv: N environments stepped in one call.

Each step runs every sub-environment's Python part (the joint target, the segment's setpoints, then
contacts, camera, reward and observation) in turn, and their physics, one mujoco.rollout per
sub-environment, on `num_threads` threads: a rollout releases the GIL, so the physics of several
sub-environments runs at once. The sub-environments are DragonFruitPickEnv themselves, so each gives
exactly the episodes the single environment gives for the same seed. Autoreset follows Gymnasium
1.x (`autoreset_mode`, next-step by default); `gym.make_vec("DragonFruitPick-v0", num_envs=N,
vectorization_mode="vector_entry_point")` builds one.
"""

from __future__ import annotations

import os
import threading
from collections import deque
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.config import PickConfig
from envs.picking import DragonFruitPickEnv, DragonFruitPickV1Env
from envs.robot import params as P
from envs.robot.controller import LowerController, Period


class _Job:
    """One controller's period to run; `done` is set once it has run (`error` if it raised)."""

    __slots__ = ("ctrl", "period", "taken", "done", "error")

    def __init__(self, ctrl: LowerController, period: Period):
        self.ctrl, self.period, self.taken = ctrl, period, False
        self.done = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self.ctrl.run(self.period)
        except BaseException as e:  # noqa: BLE001 -- re-raised by the thread that waits for it
            self.error = e
        self.done.set()


class PhysicsThreads:
    """`num_threads - 1` worker threads that run controllers' rollout periods as they are submitted,
    while the calling thread goes on with the Python part of the other sub-environments (a rollout
    releases the GIL). The caller runs a job itself if no worker has taken it when it waits for it,
    so one thread (no workers) runs everything in turn."""

    def __init__(self, num_threads: int):
        if num_threads < 1:
            raise ValueError(f"num_threads = {num_threads}, expected >= 1")
        self.num_threads = num_threads
        self._queue: deque[_Job] = deque()
        self._cond = threading.Condition()
        self._closed = False
        self._threads = [
            threading.Thread(target=self._worker, daemon=True, name=f"dragonpick-physics-{k + 1}")
            for k in range(num_threads - 1)
        ]
        for t in self._threads:
            t.start()

    def _take(self) -> _Job | None:
        """The oldest job nobody has taken (under the lock)."""
        while self._queue:
            job = self._queue.popleft()
            if not job.taken:
                job.taken = True
                return job
        return None

    def _worker(self) -> None:
        while True:
            with self._cond:
                job = self._take()
                while job is None and not self._closed:
                    self._cond.wait()
                    job = self._take()
            if job is None:
                return
            job.run()

    def submit(self, ctrl: LowerController, period: Period) -> _Job:
        """Queue one period's rollout; a worker starts it at once if one is free."""
        if self._closed:
            raise RuntimeError("PhysicsThreads.submit after close()")
        job = _Job(ctrl, period)
        if self._threads:
            with self._cond:
                self._queue.append(job)
                self._cond.notify()
        return job

    def wait(self, job: _Job) -> None:
        """Return once `job` has run (running it here if no worker took it); re-raise its error."""
        if not job.taken:
            with self._cond:
                mine = not job.taken
                job.taken = True
            if mine:
                job.run()
        job.done.wait()
        if job.error is not None:
            raise job.error

    def settle(self, job: _Job) -> None:
        """After an error in the batch it belonged to: a job nobody took never runs, one that runs
        is waited for (its own error dropped)."""
        with self._cond:
            untaken, job.taken = not job.taken, True
        if untaken:
            job.done.set()
        job.done.wait()

    def close(self) -> None:
        """Stop the worker threads."""
        if not self._closed:
            with self._cond:
                self._closed = True
                self._cond.notify_all()
            for t in self._threads:
                t.join()


def _stack_infos(infos: list[dict[str, Any] | None]) -> dict[str, Any]:
    """Gymnasium's vector info layout: per key an array over the sub-environments (a dict of them for
    dict values) and a `_key` mask of those that have it (None: a sub-environment without info)."""
    out: dict[str, Any] = {}
    keys = dict.fromkeys(k for info in infos if info for k in info)
    for key in keys:
        mask = np.array([info is not None and key in info for info in infos])
        values = [info[key] if m else None for info, m in zip(infos, mask)]  # type: ignore[index]
        first = next(v for v in values if v is not None)
        if isinstance(first, dict):
            out[key] = _stack_infos([v if v else None for v in values])
        elif isinstance(first, np.ndarray):
            out[key] = np.stack([v if v is not None else np.zeros_like(first) for v in values])
        elif isinstance(first, (bool, np.bool_)):
            out[key] = np.array([bool(v) for v in values])
        elif isinstance(first, (int, float, np.number)):
            out[key] = np.array([v if v is not None else 0 for v in values])
        else:
            out[key] = np.array(values, dtype=object)
        out[f"_{key}"] = mask
    return out


class DragonFruitPickVectorEnv(VectorEnv):
    """`num_envs` DragonFruitPickEnv stepped in one call, their physics on `num_threads` threads.

    `config`: a PickConfig or dict for every sub-environment (each validated as the single env does);
    keyword `fields` update it, as gym.make_vec passes them. `max_episode_steps` other than the
    spec's (which gym.make_vec passes when none is given) sets `max_steps`; a third value of
    `max_steps` beside it is a ValueError.
    `num_threads`: threads for the physics (default: the machine's cores, at most num_envs).
    `autoreset_mode`: Gymnasium's AutoresetMode (or its value): NEXT_STEP (default) resets a done
    sub-environment on the following step; SAME_STEP resets it at once and puts its last observation
    and info in `infos["final_obs"]`, `infos["final_info"]`; DISABLED leaves resets to the caller
    (`reset(options={"reset_mask": mask})`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}
    #: the sub-environments' class (its version)
    env_class: type[DragonFruitPickEnv] = DragonFruitPickEnv

    def __init__(
        self,
        num_envs: int,
        config: PickConfig | dict | None = None,
        num_threads: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        **fields: Any,
    ):
        config = PickConfig.with_fields(config, fields)
        # gym.make_vec passes the spec's max_episode_steps (the default max_steps) unless it is given:
        # only another value is the caller's, and it must agree with a max_steps the caller set
        if max_episode_steps is not None and max_episode_steps != PickConfig.max_steps:
            if config.max_steps not in (PickConfig.max_steps, max_episode_steps):
                raise ValueError(
                    f"max_episode_steps = {max_episode_steps!r} and config field 'max_steps' = {config.max_steps} "
                    "disagree: give one"
                )
            config = PickConfig.with_fields(config, {"max_steps": max_episode_steps})
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}, expected an integer >= 1")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode = {autoreset_mode!r}, expected one of {[m.value for m in AutoresetMode]}"
            ) from None
        if num_threads is None:
            num_threads = min(int(num_envs), os.cpu_count() or 1)
        if not isinstance(num_threads, (int, np.integer)) or isinstance(num_threads, bool) or num_threads < 1:
            raise ValueError(f"num_threads = {num_threads!r}, expected an integer >= 1")
        self.num_envs = int(num_envs)
        self.envs = [self.env_class(config, render_mode=render_mode) for _ in range(self.num_envs)]
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.num_threads = int(num_threads)
        self._threads = PhysicsThreads(self.num_threads)
        self._obs = np.zeros((self.num_envs, *self.single_observation_space.shape), np.float32)
        self._rewards = np.zeros(self.num_envs)
        self._terminated = np.zeros(self.num_envs, bool)
        self._truncated = np.zeros(self.num_envs, bool)
        self._autoreset = np.zeros(self.num_envs, bool)
        self._was_reset = False

    # -- Gymnasium API ------------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset the sub-environments (seed: None, an int s for seeds s, s+1, ..., or one per
        sub-environment). `options` go to each; `options["reset_mask"]` resets only those."""
        self._check_open()
        n = self.num_envs
        seeds = [None] * n if seed is None else [seed + i for i in range(n)] if isinstance(seed, int) else list(seed)
        if len(seeds) != n:
            raise ValueError(f"{len(seeds)} seeds for {n} sub-environments, expected {n}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"reset_mask {mask!r}, expected a boolean array of shape ({n},) with a True")
        infos: list[dict[str, Any] | None] = [None] * n
        for i in np.flatnonzero(mask):
            self._obs[i], infos[i] = self.envs[i].reset(seed=seeds[i], options=options or None)
        self._terminated[mask] = self._truncated[mask] = self._autoreset[mask] = False
        self._was_reset = True
        return self._obs.copy(), _stack_infos(infos)

    def step(self, actions):
        """Step every sub-environment (NEXT_STEP: one that ended last step is reset instead)."""
        self._check_open()
        if not self._was_reset:
            raise RuntimeError("DragonFruitPickVectorEnv: call reset() before step()")
        actions = self._check_actions(actions)
        n = self.num_envs
        resetting = self._autoreset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(n, bool)
        if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset.any():
            i = int(np.flatnonzero(self._autoreset)[0])
            raise RuntimeError(f"sub-environment {i} ended: reset it (options={{'reset_mask': ...}}) before step()")
        stepping = [int(i) for i in np.flatnonzero(~resetting)]
        results = dict(zip(stepping, self._step_some(stepping, actions[stepping])))
        infos: list[dict[str, Any]] = [{}] * n
        finals: list[dict[str, Any] | None] = [None] * n
        for i, env in enumerate(self.envs):
            if resetting[i]:
                self._obs[i], infos[i] = env.reset()
                self._rewards[i], self._terminated[i], self._truncated[i] = 0.0, False, False
                continue
            obs, r, te, tr, info = results[i]
            self._rewards[i], self._terminated[i], self._truncated[i] = r, te, tr
            if self.autoreset_mode == AutoresetMode.SAME_STEP and (te or tr):
                finals[i] = {"final_obs": obs, "final_info": info}
                obs, info = env.reset()
            self._obs[i], infos[i] = obs, info
        self._autoreset = self._terminated | self._truncated
        out = _stack_infos(infos)
        if any(f is not None for f in finals):
            out.update(_stack_infos(finals))
        return self._obs.copy(), self._rewards.copy(), self._terminated.copy(), self._truncated.copy(), out

    def step_envs(self, indices: list[int], actions: np.ndarray) -> list[tuple]:
        """Step only the sub-environments `indices` (one action row each), with no autoreset: each
        one's (obs, reward, terminated, truncated, info) as its own step() returns them. For callers
        that run their own episodes per sub-environment (the evaluation's batch, eval/batch.py)."""
        self._check_open()
        idx = [int(i) for i in indices]
        if len(set(idx)) != len(idx) or any(not 0 <= i < self.num_envs for i in idx):
            raise ValueError(f"indices {idx}: expected distinct sub-environments in 0..{self.num_envs - 1}")
        a = np.asarray(actions, dtype=float)
        if a.shape != (len(idx), P.N_JOINTS) or not np.isfinite(a).all():
            raise ValueError(f"actions {a.shape}, expected ({len(idx)}, {P.N_JOINTS}) finite values")
        not_reset = [i for i in idx if self.envs[i]._episode is None]
        if not_reset:
            raise RuntimeError(f"sub-environments {not_reset} were never reset: reset them before step_envs()")
        return self._step_some(idx, a)

    def _step_some(self, indices: list[int], actions: np.ndarray) -> list[tuple]:
        """Step sub-environments `indices` (actions checked): each one's Python part in turn on this
        thread, its physics submitted to the workers as soon as its setpoints are ready, so that the
        rollouts run while this thread does the next sub-environment's Python."""
        envs = [self.envs[i] for i in indices]
        jobs = []
        try:
            for env, a in zip(envs, actions):
                p = env._begin_step(a)
                jobs.append((p, None if p is None else self._threads.submit(env.controller, p)))
            out = []
            for env, (p, job) in zip(envs, jobs):
                if job is not None:
                    self._threads.wait(job)
                out.append(env._end_step(p))
        except BaseException:
            for _, job in jobs:  # no rollout may still run on a sub-environment once this returns
                if job is not None:
                    self._threads.settle(job)
            raise
        return out

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every sub-environment's frame (rgb_array)."""
        if self.render_mode is None:
            return None
        return tuple(env.render() for env in self.envs)

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the physics threads and close the sub-environments."""
        self._threads.close()
        for env in self.envs:
            env.close()

    # -- helpers ------------------------------------------------------------------------------------
    def set_mix(self, mix: dict[str, float] | str) -> None:
        """Change every sub-environment's occlusion mix for its future resets (a curriculum)."""
        for env in self.envs:
            env.set_mix(mix)

    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError("DragonFruitPickVectorEnv is closed")

    def _check_actions(self, actions: Any) -> np.ndarray:
        """All actions checked before any sub-environment moves: shape (num_envs, 6), finite."""
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.num_envs, P.N_JOINTS):
            raise ValueError(f"actions have shape {a.shape}, expected ({self.num_envs}, {P.N_JOINTS})")
        bad = ~np.isfinite(a)
        if bad.any():
            i, j = (int(x) for x in np.argwhere(bad)[0])
            raise ValueError(
                f"actions[{i}, {j}] (sub-environment {i}, {P.JOINT_NAMES[j]}) is {a[i, j]}, "
                "expected a finite number in [-1, 1]; no sub-environment was stepped"
            )
        return a


class DragonFruitPickV1VectorEnv(DragonFruitPickVectorEnv):
    """DragonFruitPick-v1 batched: DragonFruitPickVectorEnv over DragonFruitPickV1Env."""

    env_class = DragonFruitPickV1Env


#: The batched env class of each version.
VECTOR_CLASSES: dict[str, type[DragonFruitPickVectorEnv]] = {
    "v0": DragonFruitPickVectorEnv,
    "v1": DragonFruitPickV1VectorEnv,
}
