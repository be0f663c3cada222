"""Episodes of one policy run several at a time on the batched environment (envs.vector): each
sub-environment has its own EpisodeRunner and policy, the sub-environments' physics runs on threads.
The records are those of EpisodeRunner.run one by one, since a sub-environment gives exactly the
single environment's episodes (tests/eval/test_batch.py)."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator

import numpy as np

from eval.episodes import EpisodeRunner, check_policy_world, env_config, world_env_version
from eval.records import EpisodeRecord

#: Episodes in flight per process (python -m eval's default): physics threads have work to share.
DEFAULT_BATCH = 4


class BatchRunner:
    """`num_envs` episodes of policy `spec` at a time (a DragonFruitPickVectorEnv, `num_threads` for
    its physics; default one per core); `world`: the env config's world (eval.episodes.env_config)."""

    def __init__(
        self,
        spec: str,
        mix: str | None = "default",
        cycle: bool = False,
        num_envs: int = DEFAULT_BATCH,
        num_threads=None,
        world=None,
    ):
        from envs.vector import VECTOR_CLASSES
        from policies.registry import make_policy

        policies = [make_policy(spec) for _ in range(num_envs)]
        config = env_config(mix, world)
        check_policy_world(policies[0], spec, config, world)
        version = world_env_version(policies[0], config)
        self.vec = VECTOR_CLASSES[version](num_envs, config, num_threads=num_threads)
        self.runners = [EpisodeRunner(spec, mix, cycle, env=e, policy=p) for e, p in zip(self.vec.envs, policies)]

    def run(
        self, tasks: list[tuple], done: Callable[[EpisodeRecord], None] | None = None
    ) -> Iterator[tuple[int, EpisodeRecord]]:
        """(position in `tasks`, record) of each task (EpisodeRunner.run's arguments) as its episode
        ends; `done` is called with each record as well (a progress bar)."""
        queue = deque(enumerate(tasks))
        obs: dict[int, np.ndarray] = {}
        position: dict[int, int] = {}

        def start(slot: int) -> None:
            position[slot], task = queue.popleft()
            obs[slot] = self.runners[slot].begin(*task)

        for slot in range(len(self.runners)):
            if queue:
                start(slot)
        while obs:
            slots = list(obs)
            actions = np.array([self.runners[k].act(obs[k]) for k in slots], dtype=float)
            for k, result in zip(slots, self.vec.step_envs(slots, actions)):
                runner = self.runners[k]
                obs[k] = runner.observe(*result)
                if runner.done:
                    rec = runner.finish()
                    if done is not None:
                        done(rec)
                    yield position[k], rec
                    if queue:
                        start(k)
                    else:
                        del obs[k]

    def close(self) -> None:
        """Stop the physics threads."""
        self.vec.close()
