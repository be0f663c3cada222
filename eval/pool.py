"""Episodes of one policy in this process or in a pool of spawned workers, each of which builds its
environments and policies once and runs `batch` episodes at a time on the batched env (eval/batch.py;
batch 1: one by one); the records do not depend on how many workers ran them or on the batch
(eval/episodes.py). `ray=True` runs the same tasks on Ray actors instead (eval/ray_pool.py)."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys

from envs.vector import single_threaded_children
from eval.batch import DEFAULT_BATCH, BatchRunner
from eval.episodes import EpisodeRunner, episode_seed
from eval.records import EpisodeRecord

_WORKER: EpisodeRunner | BatchRunner | BaseException | None = None


def _runner(spec: str, mix, cycle: bool, batch: int, threads: int | None, world=None) -> EpisodeRunner | BatchRunner:
    if batch == 1:
        return EpisodeRunner(spec, mix, cycle, world=world)
    return BatchRunner(spec, mix, cycle, batch, threads, world=world)


def _init_worker(spec: str, mix, cycle: bool, batch: int, world=None) -> None:
    """Pool initializer: build this process's envs and policies once (physics on one thread: the
    pool has a process per core). An error is kept and raised by the first task (an initializer that
    raises makes the Pool respawn workers forever)."""
    global _WORKER
    try:
        _WORKER = _runner(spec, mix, cycle, batch, 1, world)
    except BaseException as e:  # noqa: BLE001
        _WORKER = e


def _work(chunk: list[tuple]) -> list[EpisodeRecord]:
    if isinstance(_WORKER, BaseException):
        raise RuntimeError(f"worker could not build its environment and policy: {_WORKER!r}") from _WORKER
    return _run(_WORKER, chunk)


def _run(runner: EpisodeRunner | BatchRunner, tasks: list[tuple], done=None) -> list[EpisodeRecord]:
    """The records of `tasks`, in task order."""
    if isinstance(runner, BatchRunner):
        return [rec for _, rec in sorted(runner.run(tasks, done), key=lambda pr: pr[0])]
    out = []
    for t in tasks:
        out.append(runner.run(*t))
        if done is not None:
            done(out[-1])
    return out


def run_episodes(
    spec: str,
    episodes: int,
    seed: int = 0,
    mix: str | None = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    desc: str | None = None,
    ray: bool = False,
    batch: int = DEFAULT_BATCH,
    world=None,
) -> list[EpisodeRecord]:
    """Run `episodes` episodes of policy `spec`; records in episode order. workers=None: all cores;
    1: in this process; more: a 'spawn' Pool whose workers each build their envs and policies once.
    batch: episodes at a time per process on the batched env (1: one by one). ray: on Ray actors
    instead (workers of them; None: one per CPU of the cluster; one episode per task), Ray already
    initialized. world: the env config's world (an eval.episodes.World or its name; mix on top,
    None: the world's own mix, eval.episodes.env_config)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    tasks = [(i, episode_seed(seed, i)) for i in range(episodes)]
    out = run_tasks(spec, tasks, mix, workers, cycle, progress, desc, ray, batch, world)
    out.sort(key=lambda r: r.index)
    return out


def run_tasks(
    spec: str,
    tasks: list[tuple],
    mix: str | None = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    desc: str | None = None,
    ray: bool = False,
    batch: int = DEFAULT_BATCH,
    world=None,
) -> list[EpisodeRecord]:
    """Run each task, the arguments of `EpisodeRunner.run`, and return the records in task order
    (workers, ray, batch and world as in `run_episodes`)."""
    from tqdm import tqdm

    if ray:
        from eval import ray_pool

        return ray_pool.run_tasks(spec, tasks, mix, workers, cycle, progress, desc, world)

    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    if not tasks:
        return []
    workers = min(workers, len(tasks))
    bar = tqdm(
        total=len(tasks), desc=desc or spec, unit="ep", disable=not progress, file=sys.stderr, dynamic_ncols=True
    )
    out: list[EpisodeRecord] = []
    try:
        if workers == 1:
            runner = _runner(spec, mix, cycle, min(batch, len(tasks)), None, world)
            try:
                out = _run(runner, tasks, lambda _: bar.update())
            finally:
                if isinstance(runner, BatchRunner):
                    runner.close()
        else:
            ctx = mp.get_context("spawn")
            per = batch * max(1, min(4, len(tasks) // (workers * batch * 4)))  # episodes per task of a worker
            chunks = [tasks[i : i + per] for i in range(0, len(tasks), per)]
            with single_threaded_children():
                pool = ctx.Pool(workers, initializer=_init_worker, initargs=(spec, mix, cycle, batch, world))
            with pool:
                for recs in pool.imap(_work, chunks):  # chunks in task order
                    out.extend(recs)
                    bar.update(len(recs))
    finally:
        bar.close()
    return out
