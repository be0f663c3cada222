"""DragonFruitPick-v0 as a batched Gymnasium VectorEnv: N environments stepped in one call.

Each step runs every sub-environment's Python part (the joint target, the segment's setpoints, then
contacts, camera, reward and observation) in turn, and their physics, one mujoco.rollout per
sub-environment, on `num_threads` threads: a rollout releases the GIL, so the physics of several
sub-environments runs at once. The sub-environments are DragonFruitPickEnv themselves, so each gives
exactly the episodes the single environment gives for the same seed. Autoreset follows Gymnasium
1.x (`autoreset_mode`, next-step by default); `gym.make_vec("DragonFruitPick-v0", num_envs=N,
vectorization_mode="vector_entry_point")` builds one.

Threads alone gave x1.01 with 2 threads against 1: ~57 % of a step is Python holding the GIL (and
a rollout's return waits for it). `workers=W` (W > 1) splits the sub-environments into W contiguous
chunks: chunk 0 stays in this process and each other chunk lives in a worker process ("spawn": the
env uses numba and threads, so no fork) that steps its whole chunk, physics on 1 thread, per message:
one pipe round trip per worker per vector step, while this process steps chunk 0 (with W worker
processes it would wait idle, and on 2 cores a third busy process only costs). Each chunk applies the
autoreset rule to its own sub-environments and stacks their infos; this process keeps the reset state,
checks every action before anything is sent and merges the chunks' infos, so the semantics are the same;
there is then no list of env objects (`envs` raises; `call`, `get_attr`, `set_attr` reach them). An
error in a chunk comes back naming the sub-environment and leaves the vector env unusable; close()
(or garbage collection, or the interpreter's exit) stops the workers. As with any "spawn" process, a
script that makes one runs its code under `if __name__ == "__main__":` (each worker imports the main
module).
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import os
import pickle
import signal
import threading
import time
import traceback
import weakref
from collections import deque
from collections.abc import Iterator, Sequence
from multiprocessing.connection import Connection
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


def _assemble(envs: list, resetting: Sequence[bool], results: list, same_step: bool, mark=None) -> list[tuple]:
    """Each sub-environment's (obs, reward, terminated, truncated, info, final) after a vector step: a
    resetting one is reset (reward 0), a stepped one has its step's results (None for a resetting one),
    and under SAME_STEP one that ended is reset at once, its last obs and info in final. `mark(k)` is
    called before sub-environment k's reset (a chunk names the one that raises)."""
    out = []
    for k, (env, rs, res) in enumerate(zip(envs, resetting, results)):
        if mark is not None:
            mark(k)
        if rs:
            obs, info = env.reset()
            out.append((obs, 0.0, False, False, info, None))
            continue
        obs, r, te, tr, info = res
        final = None
        if same_step and (te or tr):
            final = {"final_obs": obs, "final_info": info}
            obs, info = env.reset()
        out.append((obs, r, te, tr, info, final))
    return out


def _stack_rows(rows: list[tuple]) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The infos of _assemble's rows stacked, and their finals stacked (None where no row has one)."""
    finals = [row[5] for row in rows]
    return _stack_infos([row[4] for row in rows]), _stack_infos(finals) if any(f is not None for f in finals) else None


def _cut(info: dict[str, Any], keys: tuple[str, ...] | None) -> dict[str, Any]:
    """`info` with `keys` only (None: all of it)."""
    return info if keys is None else {k: info[k] for k in keys if k in info}


def _merge_stacked(parts: list[tuple[int, dict[str, Any] | None]]) -> dict[str, Any]:
    """What _stack_infos gives for the sub-environments of consecutive chunks, from each chunk's own:
    (its size, its _stack_infos, or None where none of its sub-environments has the info). Exact for
    this env's infos (Python bool, int, float, str, float64 arrays, dicts of them; no key starting with
    "_"); numpy scalars of other widths, a key both bool and int, or tuple values could differ."""
    keys = dict.fromkeys(k for _, d in parts if d for k in d if k[0] != "_")  # not the masks, first seen first
    out: dict[str, Any] = {}
    for key in keys:
        have = [(m, d if d is not None and key in d else None) for m, d in parts]
        like = next(d[key] for _, d in have if d is not None)
        if isinstance(like, dict):
            out[key] = _merge_stacked([(m, None if d is None else d[key]) for m, d in have])
        else:
            out[key] = np.concatenate([_blank(like, m) if d is None else d[key] for m, d in have])
        out[f"_{key}"] = np.concatenate([np.zeros(m, bool) if d is None else d[f"_{key}"] for m, d in have])
    return out


def _blank(like: np.ndarray, m: int) -> np.ndarray:
    """What _stack_infos puts for m sub-environments without a key whose stacked values are like `like`."""
    return np.full(m, None, object) if like.dtype == object else np.zeros((m, *like.shape[1:]), like.dtype)


# -- worker processes (workers > 1) -------------------------------------------------------------------
@contextlib.contextmanager
def single_threaded_children() -> Iterator[None]:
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


class _Chunk:
    """A chunk's sub-environments (in a worker process, or chunk 0 in this one), global indices `first`,
    first + 1, ...; `at` is the one being worked on (an error names it). Each method is one message's work
    (_serve, _Workers._here)."""

    def __init__(
        self, env_class: type[DragonFruitPickEnv], config: PickConfig, render_mode: str | None, first: int, count: int
    ):
        self.first, self.at = first, first
        self.untouched = False  # the op running has changed nothing yet (call's lookups)
        self.envs: list[DragonFruitPickEnv] = []
        for k in range(count):
            self.at = first + k
            self.envs.append(env_class(config, render_mode=render_mode))

    def spaces(self) -> tuple:
        return self.envs[0].observation_space, self.envs[0].action_space

    def reset(self, todo: list[tuple[int, int | None]], options: dict[str, Any] | None) -> list[tuple]:
        """Reset local sub-environments k with their seeds: each one's (obs, info)."""
        out = []
        for k, seed in todo:
            self.at = self.first + k
            out.append(self.envs[k].reset(seed=seed, options=options))
        return out

    def step_all(self, resetting: list[bool], actions: np.ndarray, same_step: bool) -> tuple:
        """One vector step of the whole chunk (DragonFruitPickVectorEnv.step's rule, _assemble): obs
        [float32 rows], rewards, terminated, truncated, the infos stacked (_stack_infos: less to
        pickle, and this process stacks them, not the parent) and the finals stacked, or None."""
        results = []
        for k, (env, rs, a) in enumerate(zip(self.envs, resetting, actions)):
            self.at = self.first + k
            results.append(None if rs else env.step(a))
        rows = _assemble(self.envs, resetting, results, same_step, lambda k: setattr(self, "at", self.first + k))
        obs = np.array([r[0] for r in rows], np.float32)
        rewards = np.array([float(r[1]) for r in rows])
        terminated, truncated = np.array([bool(r[2]) for r in rows]), np.array([bool(r[3]) for r in rows])
        return obs, rewards, terminated, truncated, *_stack_rows(rows)

    def step(self, steps: list[int], actions: np.ndarray, keys: tuple[str, ...] | None) -> tuple:
        """Step `steps` (local indices, one action row each), no reset: obs [float32 rows], rewards,
        terminated, truncated, infos (cut to `keys` unless None)."""
        m = len(steps)
        obs = np.empty((m, *self.envs[0].observation_space.shape), np.float32)
        rewards, terminated, truncated = np.empty(m), np.empty(m, bool), np.empty(m, bool)
        infos = []
        for j, (k, a) in enumerate(zip(steps, actions)):
            self.at = self.first + k
            obs[j], rewards[j], terminated[j], truncated[j], info = self.envs[k].step(a)
            infos.append(_cut(info, keys))
        return obs, rewards, terminated, truncated, infos

    def call(self, locals_: list[int], name: str, args: tuple, kwargs: dict) -> list[Any]:
        """Method `name` of the local sub-environments `locals_`, their results; all looked up first, so
        that a missing one changes nothing (`untouched`: the caller's error, not the chunk's)."""
        methods = []
        self.untouched = True
        for k in locals_:
            self.at = self.first + k
            methods.append(getattr(self.envs[k], name))
        self.untouched = False
        out = []
        for k, method in zip(locals_, methods):
            self.at = self.first + k
            out.append(method(*args, **kwargs))
        return out

    def get_attr(self, locals_: list[int], name: str) -> list[Any]:
        """Attribute `name` of the local sub-environments `locals_`."""
        out = []
        for k in locals_:
            self.at = self.first + k
            out.append(getattr(self.envs[k], name))
        return out

    def set_attr(self, locals_: list[int], name: str, value: Any) -> None:
        """Set attribute `name` of the local sub-environments `locals_` to `value`."""
        for k in locals_:
            self.at = self.first + k
            setattr(self.envs[k], name, value)

    def render(self) -> list[Any]:
        """Every local sub-environment's frame."""
        return self.call(list(range(len(self.envs))), "render", (), {})

    def close(self) -> None:
        """Close the local sub-environments."""
        for k, env in enumerate(self.envs):
            self.at = self.first + k
            env.close()


def _error_reply(at: int, e: BaseException, local: bool = False) -> tuple:
    """("error", sub-environment, "Type: text", the chunk's traceback, the exception: itself in this
    process (`local`), else a copy if it pickles)."""
    try:
        exc: BaseException | None = e if local else pickle.loads(pickle.dumps(e))
    except Exception:  # noqa: BLE001 -- an exception that does not travel: its text does
        exc = None
    return "error", at, f"{type(e).__name__}: {e}", traceback.format_exc(), exc


def _classified(chunk: _Chunk, op: str, reply: tuple) -> tuple:
    """An error reply as "raise" (the caller's error, the chunk usable) where the op changed nothing:
    an attribute read, or a call whose method lookup failed; else as it is (the chunk unusable)."""
    return ("raise", *reply[1:]) if op == "get_attr" or (op == "call" and chunk.untouched) else reply


def _answer(chunk: _Chunk, op: str, args: tuple, local: bool = False) -> tuple:
    """The reply to message (op, args): ("ok", result), or an error reply (_error_reply, _classified).
    In a worker a KeyboardInterrupt or SystemExit is answered too; in this process (`local`, chunk 0)
    it is raised, and an exception is kept as it is."""
    try:
        return "ok", getattr(chunk, op)(*args)
    except Exception as e:  # noqa: BLE001 -- sent to the parent
        return _classified(chunk, op, _error_reply(chunk.at, e, local))
    except BaseException as e:
        if local:
            raise
        return _error_reply(chunk.at, e)


def _serve(
    conn: Connection, env_class: type, config: PickConfig, render_mode: str | None, first: int, count: int
) -> None:
    """A worker process's loop: build the chunk, then answer (op, args) messages with ("ok", result)
    or an error reply, until "close" or the parent goes away. Ctrl-C is the parent's to handle."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        chunk = _Chunk(env_class, config, render_mode, first, count)
    except BaseException as e:  # noqa: BLE001 -- sent to the parent
        conn.send(_error_reply(first, e))
        return
    conn.send(("ok", chunk.spaces()))
    while True:
        try:
            op, args = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        reply = _answer(chunk, op, args)
        try:
            conn.send(reply)
        except Exception as e:  # noqa: BLE001 -- a result that does not pickle
            try:
                conn.send(_classified(chunk, op, _error_reply(chunk.at, e)))
            except OSError:  # the parent is gone
                return
        if op == "close":
            return


def _stop(procs: list, conns: list[Connection], local: list) -> None:
    """Stop worker processes ("close" to each, then terminate and kill any still alive after 5 s) and
    close the chunk held in this process (`local`: empty, or that one chunk)."""
    for conn in conns:
        try:
            conn.send(("close", ()))
        except Exception:  # noqa: BLE001, S110 -- a worker already gone
            pass
    for chunk in local:
        chunk.close()
    local.clear()
    deadline = time.monotonic() + 5.0
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.is_alive():
            p.terminate()
            p.join(1.0)
        if p.is_alive():
            p.kill()
            p.join()
    for conn in conns:
        conn.close()


class WorkerError(RuntimeError):
    """An exception in a chunk (a worker process, or chunk 0 here), raised in this process: `index` is the
    sub-environment it named, `remote_traceback` the chunk's traceback."""

    def __init__(self, message: str, index: int | None, remote_traceback: str = ""):
        super().__init__(message)
        self.index, self.remote_traceback = index, remote_traceback


class _Workers:
    """`workers` contiguous chunks of the sub-environments: chunk 0 in this process, each other chunk k
    in worker process k (procs[k - 1]). exchange() sends each worker concerned its message, does chunk
    0's work here meanwhile (so that this process's core works too), then collects every reply."""

    def __init__(self, env_class: type, config: PickConfig, render_mode: str | None, num_envs: int, workers: int):
        ctx = multiprocessing.get_context("spawn")
        sizes = [num_envs // workers + (k < num_envs % workers) for k in range(workers)]
        starts = np.cumsum([0, *sizes[:-1]]).tolist()
        self.chunks = [range(s, s + n) for s, n in zip(starts, sizes)]
        self.procs: list = []
        self.conns: list[Connection] = []
        self._local: list[_Chunk] = []  # chunk 0, once built
        #: why the workers are unusable (an error in one, or an exchange cut short), else None
        self.broken: str | None = None
        self._finalizer = weakref.finalize(self, _stop, self.procs, self.conns, self._local)
        # chunk 0 first: a bad config raises here, as in-process, before any worker starts
        self._local.append(_Chunk(env_class, config, render_mode, 0, len(self.chunks[0])))
        try:
            for k, chunk in enumerate(self.chunks[1:], start=1):
                mine, theirs = ctx.Pipe()
                p = ctx.Process(
                    target=_serve,
                    args=(theirs, env_class, config, render_mode, chunk.start, len(chunk)),
                    name=f"dragonpick-worker-{k}",
                    daemon=True,
                )
                with single_threaded_children():
                    p.start()
                theirs.close()
                self.procs.append(p)
                self.conns.append(mine)
            self.spaces = self.exchange({0: ("spaces", ()), **dict.fromkeys(range(1, workers))}, building=True)[0]
        except BaseException:
            self.close()
            raise

    def split(self, idx: list[int]) -> list[list[int]]:
        """The positions in `idx` of each chunk's sub-environments, chunk by chunk."""
        rows: list[list[int]] = [[] for _ in self.chunks]
        for pos, i in enumerate(idx):
            rows[next(k for k, c in enumerate(self.chunks) if i in c)].append(pos)
        return rows

    def exchange(self, messages: dict[int, tuple | None], building: bool = False) -> dict[int, Any]:
        """Send each worker k its message (None: only receive), do chunk 0's here, then wait for every
        reply: {k: result}. An error in any chunk (after all replies are in) raises WorkerError and
        marks them broken."""
        if self.broken is not None:
            raise RuntimeError(self.broken)
        out: dict[int, Any] = {}
        errors: list[tuple] = []
        raised: tuple | None = None
        try:
            sent = []
            for k, msg in messages.items():
                if k == 0:
                    continue
                if msg is not None:
                    try:
                        self.conns[k - 1].send(msg)
                    except OSError:
                        errors.append((k, *self._died(k)[1:]))
                        continue
                sent.append(k)
            replies = [(0, self._here(*messages[0]))] if messages.get(0) is not None else []
            replies += [(k, self._receive(k)) for k in sent]
            for k, reply in replies:
                if reply[0] == "ok":
                    out[k] = reply[1]
                elif reply[0] == "raise":
                    raised = raised or reply
                else:
                    errors.append((k, *reply[1:]))
        except BaseException:
            self.broken = (
                "DragonFruitPickVectorEnv: interrupted while its workers were busy: it is unusable, close() it"
            )
            raise
        if errors:
            k, at, text, tb, exc = errors[0]
            where = "this process" if k == 0 else f"worker process {k}"
            if at is None:
                message = f"{where} {text}"
            else:
                message = f"sub-environment {at} raised {text} ({'building it ' if building else ''}in {where})"
            self.broken = (
                f"DragonFruitPickVectorEnv is unusable after an error in one of its chunks: {message}; close() it"
            )
            err = WorkerError(f"{message}; the vector env is unusable now: close() it", at, tb)
            if building and isinstance(exc, Exception):  # the constructor's own error, as in-process
                raise exc from err
            if len(errors) > 1:
                err.add_note(f"{len(errors) - 1} more chunk(s) raised too")
            raise err from exc
        if raised is not None:
            _, at, text, tb, exc = raised
            if isinstance(exc, Exception):
                raise exc from WorkerError(f"sub-environment {at} raised {text}", at, tb)
            raise RuntimeError(f"sub-environment {at} raised {text}")
        return out

    def _here(self, op: str, args: tuple) -> tuple:
        """Chunk 0's work, answered as a worker answers (_serve); Ctrl-C raises here."""
        return _answer(self._local[0], op, args, local=True)

    def _receive(self, k: int) -> tuple:
        """Worker k's reply, or a "died" error if its process ended without one."""
        conn, proc = self.conns[k - 1], self.procs[k - 1]
        try:
            while not conn.poll(0.5):
                if not proc.is_alive():
                    return self._died(k)
            return conn.recv()
        except (EOFError, OSError):
            return self._died(k)

    def _died(self, k: int) -> tuple:
        """The error reply for worker k's process ending without a reply."""
        proc, chunk = self.procs[k - 1], self.chunks[k]
        proc.join(1.0)
        text = f"(sub-environments {list(chunk)}) ended without a reply, exit code {proc.exitcode}"
        return "error", None, text, "", None

    def close(self) -> None:
        """Stop the worker processes and close chunk 0 (idempotent)."""
        self.broken = self.broken or "DragonFruitPickVectorEnv is closed"
        self._finalizer()


class DragonFruitPickVectorEnv(VectorEnv):
    """`num_envs` DragonFruitPickEnv stepped in one call, their physics on `num_threads` threads.

    `config`: a PickConfig or dict for every sub-environment (each validated as the single env does);
    keyword `fields` update it, as gym.make_vec passes them. `max_episode_steps` other than the
    spec's (which gym.make_vec passes when none is given) sets `max_steps`; a third value of
    `max_steps` beside it is a ValueError.
    `num_threads`: threads for the physics (default: the machine's cores, at most num_envs).
    `workers`: 1 (default) steps every sub-environment in this process; W > 1 splits them into W
    contiguous chunks, the first stepped here and each other in a worker process, on 1 physics thread
    each (the module docstring: the Python part then runs in parallel); num_threads must then be unset or 1.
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
        workers: int = 1,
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
        if not isinstance(workers, (int, np.integer)) or isinstance(workers, bool) or not 1 <= workers <= num_envs:
            raise ValueError(
                f"workers = {workers!r}, expected an integer from 1 (in this process) to num_envs = {num_envs} "
                "(chunks of the sub-environments, this process stepping one and a worker process each other)"
            )
        if workers > 1 and num_threads not in (None, 1):
            raise ValueError(
                f"num_threads = {num_threads!r} with workers = {workers}: each chunk's physics runs on 1 "
                "thread (one core each): leave num_threads unset or 1"
            )
        if num_threads is None:
            num_threads = 1 if workers > 1 else min(int(num_envs), os.cpu_count() or 1)
        if not isinstance(num_threads, (int, np.integer)) or isinstance(num_threads, bool) or num_threads < 1:
            raise ValueError(f"num_threads = {num_threads!r}, expected an integer >= 1")
        self.num_envs = int(num_envs)
        #: chunks of the sub-environments, each on its own core: this process and workers - 1 worker
        #: processes (1: all in this process, `envs`)
        self.workers = int(workers)
        self._config = config
        self._envs: list[DragonFruitPickEnv] | None = None
        self._workers: _Workers | None = None
        self._threads: PhysicsThreads | None = None
        if self.workers == 1:
            self._envs = [self.env_class(config, render_mode=render_mode) for _ in range(self.num_envs)]
            self.single_observation_space = self._envs[0].observation_space
            self.single_action_space = self._envs[0].action_space
        else:
            self._workers = _Workers(self.env_class, config, render_mode, self.num_envs, self.workers)
            self.single_observation_space, self.single_action_space = self._workers.spaces
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        #: physics threads (of each chunk where workers > 1: then 1)
        self.num_threads = int(num_threads)
        if self.workers == 1:
            self._threads = PhysicsThreads(self.num_threads)
        self._obs = np.zeros((self.num_envs, *self.single_observation_space.shape), np.float32)
        self._rewards = np.zeros(self.num_envs)
        self._terminated = np.zeros(self.num_envs, bool)
        self._truncated = np.zeros(self.num_envs, bool)
        self._autoreset = np.zeros(self.num_envs, bool)
        self._ever_reset = np.zeros(self.num_envs, bool)  # per sub-environment (step_envs' check)
        self._was_reset = False

    @property
    def envs(self) -> list[DragonFruitPickEnv]:
        """The sub-environments themselves: in this process with workers = 1 only (RuntimeError else)."""
        if self._envs is None:
            raise RuntimeError(
                f"DragonFruitPickVectorEnv(workers={self.workers}): the sub-environments are split over "
                f"{self.workers - 1} worker process(es) and this one, with no list of env objects; use call(), "
                "get_attr() and set_attr(), or workers=1 for code that needs the env objects (eval.batch, the residual)"
            )
        return self._envs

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
        if self._workers is None:
            for i in np.flatnonzero(mask):
                self._obs[i], infos[i] = self.envs[i].reset(seed=seeds[i], options=options or None)
        else:
            chunks = self._workers.chunks
            todo = [[(i - c.start, seeds[i]) for i in c if mask[i]] for c in chunks]
            replies = self._workers.exchange({k: ("reset", (t, options or None)) for k, t in enumerate(todo) if t})
            for k, results in replies.items():
                for (j, _), (obs, info) in zip(todo[k], results):
                    self._obs[chunks[k].start + j], infos[chunks[k].start + j] = obs, info
        self._ever_reset |= mask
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
        same = self.autoreset_mode == AutoresetMode.SAME_STEP
        if self._workers is None:
            infos, finals = self._step_here(actions, resetting, same)
        else:
            infos, finals = self._step_workers(actions, resetting, same)
        self._autoreset = self._terminated | self._truncated
        if finals is not None:
            infos.update(finals)
        return self._obs.copy(), self._rewards.copy(), self._terminated.copy(), self._truncated.copy(), infos

    def _step_here(self, actions: np.ndarray, resetting: np.ndarray, same: bool) -> tuple[dict, dict | None]:
        """step() in this process: the results into the arrays; (the infos, the finals or None) stacked."""
        stepping = [int(i) for i in np.flatnonzero(~resetting)]
        results = dict(zip(stepping, self._step_some(stepping, actions[stepping])))
        rows = _assemble(self.envs, resetting, [results.get(i) for i in range(self.num_envs)], same)
        for i, (obs, r, te, tr, _, _) in enumerate(rows):
            self._obs[i], self._rewards[i], self._terminated[i], self._truncated[i] = obs, r, te, tr
        return _stack_rows(rows)

    def _step_workers(self, actions: np.ndarray, resetting: np.ndarray, same: bool) -> tuple[dict, dict | None]:
        """step() on the chunks, one message each (_Chunk.step_all: each resets, steps and stacks its
        own); their stacked infos and finals merged."""
        chunks = self._workers.chunks
        replies = self._workers.exchange(
            {
                k: ("step_all", (list(resetting[c.start : c.stop]), actions[c.start : c.stop], same))
                for k, c in enumerate(chunks)
            }
        )
        parts, finals = [], []
        for k, c in enumerate(chunks):
            obs, rewards, terminated, truncated, infos, fin = replies[k]
            sl = slice(c.start, c.stop)
            self._obs[sl], self._rewards[sl] = obs, rewards
            self._terminated[sl], self._truncated[sl] = terminated, truncated
            parts.append((len(c), infos))
            finals.append((len(c), fin))
        merged = _merge_stacked(finals) if any(f is not None for _, f in finals) else None
        return _merge_stacked(parts), merged

    def step_envs(
        self, indices: Sequence[int], actions: np.ndarray, info_keys: Sequence[str] | None = None
    ) -> list[tuple]:
        """Step only the sub-environments `indices` (one action row each), with no autoreset: each
        one's (obs, reward, terminated, truncated, info) as its own step() returns them, the info cut
        to `info_keys` unless None (less to pickle from the workers). For callers that run their own
        episodes per sub-environment (the evaluation's batch, eval/batch.py; training.sb3_vec)."""
        self._check_open()
        idx = [int(i) for i in indices]
        if len(set(idx)) != len(idx) or any(not 0 <= i < self.num_envs for i in idx):
            raise ValueError(f"indices {idx}: expected distinct sub-environments in 0..{self.num_envs - 1}")
        a = np.asarray(actions, dtype=float)
        if a.shape != (len(idx), P.N_JOINTS) or not np.isfinite(a).all():
            raise ValueError(f"actions {a.shape}, expected ({len(idx)}, {P.N_JOINTS}) finite values")
        if self._workers is None:
            not_reset = [i for i in idx if self.envs[i]._episode is None]
        else:
            not_reset = [i for i in idx if not self._ever_reset[i]]
        if not_reset:
            raise RuntimeError(f"sub-environments {not_reset} were never reset: reset them before step_envs()")
        if self._workers is not None:
            return self._step_envs_workers(idx, a, info_keys)
        keys = None if info_keys is None else tuple(info_keys)
        return [(o, r, te, tr, _cut(info, keys)) for o, r, te, tr, info in self._step_some(idx, a)]

    def _step_envs_workers(self, idx: list[int], actions: np.ndarray, info_keys: Sequence[str] | None) -> list[tuple]:
        """step_envs() on the chunks, one message to each chunk concerned."""
        keys = None if info_keys is None else tuple(info_keys)
        chunks = self._workers.chunks
        rows = self._workers.split(idx)
        replies = self._workers.exchange(
            {k: ("step", ([idx[p] - chunks[k].start for p in r], actions[r], keys)) for k, r in enumerate(rows) if r}
        )
        out: list[tuple | None] = [None] * len(idx)
        for k, (obs, rewards, terminated, truncated, infos) in replies.items():
            for m, pos in enumerate(rows[k]):
                out[pos] = (obs[m], float(rewards[m]), bool(terminated[m]), bool(truncated[m]), infos[m])
        return out  # type: ignore[return-value]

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
        if self._workers is not None:
            self._check_open()
            replies = self._workers.exchange(dict.fromkeys(range(self.workers), ("render", ())))
            return tuple(frame for k in range(self.workers) for frame in replies[k])
        return tuple(env.render() for env in self.envs)

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the physics threads and close the sub-environments (stop the worker processes)."""
        if self._workers is not None:
            self._workers.close()
            return
        self._threads.close()
        for env in self.envs:
            env.close()

    # -- helpers ------------------------------------------------------------------------------------
    def set_mix(self, mix: dict[str, float] | str) -> None:
        """Change every sub-environment's occlusion mix for its future resets (a curriculum)."""
        if self._workers is not None:
            self._check_open()
            dataclasses.replace(self._config, mix=mix).validate()  # a bad mix: ValueError here, nothing sent
            self._on_envs(None, "call", "set_mix", (mix,), {})
            return
        for env in self.envs:
            env.set_mix(mix)

    def call(self, name: str, *args: Any, indices: Sequence[int] | None = None, **kwargs: Any) -> tuple:
        """Each sub-environment's method `name` called with the arguments (indices: those only), its
        results; with workers > 1 the arguments and results travel pickled."""
        return self._on_envs(indices, "call", name, args, kwargs)

    def get_attr(self, name: str, indices: Sequence[int] | None = None) -> tuple:
        """Each sub-environment's attribute `name` (indices: those only); AttributeError if missing."""
        return self._on_envs(indices, "get_attr", name)

    def set_attr(self, name: str, value: Any, indices: Sequence[int] | None = None) -> None:
        """Set attribute `name` to `value` on each sub-environment (indices: those only)."""
        self._on_envs(indices, "set_attr", name, value)

    def _on_envs(self, indices: Sequence[int] | None, op: str, name: str, *rest: Any) -> tuple:
        """call / get_attr / set_attr on the sub-environments `indices` (None: all), in order."""
        self._check_open()
        idx = list(range(self.num_envs)) if indices is None else [int(i) for i in indices]
        if any(not 0 <= i < self.num_envs for i in idx):
            raise ValueError(f"indices {idx}: expected sub-environments in 0..{self.num_envs - 1}")
        if self._workers is None:
            envs = self.envs
            if op == "call":
                args, kwargs = rest
                return tuple(getattr(envs[i], name)(*args, **kwargs) for i in idx)
            if op == "get_attr":
                return tuple(getattr(envs[i], name) for i in idx)
            for i in idx:
                setattr(envs[i], name, rest[0])
            return ()
        chunks = self._workers.chunks
        rows = self._workers.split(idx)
        replies = self._workers.exchange(
            {k: (op, ([idx[p] - chunks[k].start for p in r], name, *rest)) for k, r in enumerate(rows) if r}
        )
        if op == "call" and name == "reset":  # step_envs' check: these were reset
            self._ever_reset[idx] = True
        if op == "set_attr":
            return ()
        out: list[Any] = [None] * len(idx)
        for k, values in replies.items():
            for pos, v in zip(rows[k], values):
                out[pos] = v
        return tuple(out)

    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError("DragonFruitPickVectorEnv is closed")
        if self._workers is not None and self._workers.broken is not None:
            raise RuntimeError(self._workers.broken)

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
