"""Episodes of one policy in this process or in a pool of spawned workers, each of which builds its
environment and policy once; the records do not depend on how many workers ran them (eval/episodes.py).
`ray=True` runs the same tasks on Ray actors instead (eval/ray_pool.py)."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import sys
from collections.abc import Iterator

from eval.episodes import EpisodeRunner, episode_seed
from eval.records import EpisodeRecord

_WORKER: EpisodeRunner | BaseException | None = None


def _init_worker(spec: str, mix: str, cycle: bool) -> None:
    """Pool initializer: build this process's env and policy once. An error is kept and raised by the
    first task (an initializer that raises makes the Pool respawn workers forever)."""
    global _WORKER
    try:
        _WORKER = EpisodeRunner(spec, mix, cycle)
    except BaseException as e:  # noqa: BLE001
        _WORKER = e


def _work(task: tuple) -> EpisodeRecord:
    if isinstance(_WORKER, BaseException):
        raise RuntimeError(f"worker could not build its environment and policy: {_WORKER!r}") from _WORKER
    return _WORKER.run(*task)


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Spawned workers start with one BLAS / OpenMP thread each (they are already one per core)."""
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in keys}
    for k in keys:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_episodes(
    spec: str,
    episodes: int,
    seed: int = 0,
    mix: str = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    desc: str | None = None,
    ray: bool = False,
) -> list[EpisodeRecord]:
    """Run `episodes` episodes of policy `spec`; records in episode order. workers=None: all cores;
    1: in this process; more: a 'spawn' Pool whose workers each build one env and policy. ray: on
    Ray actors instead (workers of them; None: one per CPU of the cluster), Ray already initialized."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    tasks = [(i, episode_seed(seed, i)) for i in range(episodes)]
    out = run_tasks(spec, tasks, mix, workers, cycle, progress, desc, ray)
    out.sort(key=lambda r: r.index)
    return out


def run_tasks(
    spec: str,
    tasks: list[tuple],
    mix: str = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    desc: str | None = None,
    ray: bool = False,
) -> list[EpisodeRecord]:
    """Run each task, the arguments of `EpisodeRunner.run`, and return the records in the order they
    finished (workers and ray as in `run_episodes`; on Ray in task order)."""
    from tqdm import tqdm

    if ray:
        from eval import ray_pool

        return ray_pool.run_tasks(spec, tasks, mix, workers, cycle, progress, desc)

    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if not tasks:
        return []
    workers = min(workers, len(tasks))
    bar = tqdm(
        total=len(tasks), desc=desc or spec, unit="ep", disable=not progress, file=sys.stderr, dynamic_ncols=True
    )
    out: list[EpisodeRecord] = []
    try:
        if workers == 1:
            runner = EpisodeRunner(spec, mix, cycle)
            for t in tasks:
                out.append(runner.run(*t))
                bar.update()
        else:
            ctx = mp.get_context("spawn")
            chunk = max(1, min(8, len(tasks) // (workers * 8)))
            with _single_threaded_children():
                pool = ctx.Pool(workers, initializer=_init_worker, initargs=(spec, mix, cycle))
            with pool:
                for rec in pool.imap_unordered(_work, tasks, chunksize=chunk):
                    out.append(rec)
                    bar.update()
    finally:
        bar.close()
    return out
