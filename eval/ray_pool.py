"""Episodes on Ray (the optional `ray` extra): the tasks of eval/pool.py run on actors that each build
their environment and policy once, like the pool's workers, on this machine or across a cluster.

Every episode is one task on whichever actor is free; the records come back in task order and are the
same as a local run's, since an episode depends on its seeds only (eval/episodes.py). Ray is imported
here only, so a project without the extra runs everything else. The nodes of a cluster import the
project's modules themselves: each needs the same install (`pip install -e '.[ray]'`).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from types import ModuleType

from eval.records import EpisodeRecord

#: `--ray` without an address: start a local Ray instance (or attach to the one RAY_ADDRESS names).
LOCAL = "local"
INSTALL_HINT = "pip install -e '.[ray]'"


class RayUnavailableError(RuntimeError):
    """Ray is not installed; the message names the extra that installs it."""


def require_ray() -> ModuleType:
    """The `ray` module, or RayUnavailableError naming the install command."""
    try:
        import ray
    except ImportError as e:
        raise RayUnavailableError(f"--ray needs Ray, the ray extra ({e}): {INSTALL_HINT}") from None
    return ray


@contextlib.contextmanager
def connected(address: str | None = LOCAL) -> Iterator[ModuleType]:
    """Ray, initialized for the block: `LOCAL` (or None) starts a local instance, any other value is
    ray.init's address (`auto`, `ray://head:10001`, `head:6379`). An instance this process already
    has is used as it is and left running; one started here is shut down at the end."""
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    ray.init(address=None if address in (None, LOCAL) else address)
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus() -> int:
    """The CPUs of the Ray cluster this process is connected to (at least 1)."""
    ray = require_ray()
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def actor_count(workers: int | None, tasks: int) -> int:
    """How many actors run `tasks` tasks: `workers`, or one per CPU of the cluster, at most one per task."""
    n = cluster_cpus() if workers is None else int(workers)
    if n < 1:
        raise ValueError(f"workers must be >= 1, got {n}")
    return max(1, min(n, tasks))


class EpisodeActor:
    """A Ray actor's state: one EpisodeRunner, built when the actor starts (ray.remote wraps it)."""

    def __init__(self, spec: str, mix, cycle: bool, world=None):
        from eval.episodes import EpisodeRunner

        self.runner = EpisodeRunner(spec, mix, cycle, world=world)

    def run(self, position: int, task: tuple) -> tuple[int, EpisodeRecord]:
        """Task `position` of the list, the arguments of `EpisodeRunner.run`, and its record."""
        return position, self.runner.run(*task)


def run_tasks(
    spec: str,
    tasks: list[tuple],
    mix: str | None = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    desc: str | None = None,
    world=None,
) -> list[EpisodeRecord]:
    """Run each task (the arguments of `EpisodeRunner.run`) on Ray actors of one CPU each and return
    the records in task order. workers: the number of actors (default: the cluster's CPUs); world: the
    env config's world (eval.episodes.env_config). Ray must be initialized (`connected`)."""
    from tqdm import tqdm

    ray = require_ray()
    from ray.util import ActorPool

    if not tasks:
        return []
    n = actor_count(workers, len(tasks))
    remote = ray.remote(num_cpus=1)(EpisodeActor)
    actors = [remote.remote(spec, mix, cycle, world) for _ in range(n)]
    out: list[EpisodeRecord | None] = [None] * len(tasks)
    bar = tqdm(
        total=len(tasks), desc=desc or spec, unit="ep", disable=not progress, file=sys.stderr, dynamic_ncols=True
    )
    try:
        jobs = ActorPool(actors).map_unordered(lambda a, pt: a.run.remote(*pt), list(enumerate(tasks)))
        for pos, rec in jobs:
            out[pos] = rec
            bar.update()
    except ray.exceptions.RayActorError as e:
        raise RuntimeError(f"a Ray actor could not build its environment and policy or died: {e}") from e
    finally:
        bar.close()
        for a in actors:
            ray.kill(a)
    return out  # type: ignore[return-value]
