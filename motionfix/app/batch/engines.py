"""Engines run :func:`~motionfix.app.batch.tasks.clean_clip` over a batch's clips and hand every outcome to the parent.

An engine's :meth:`run` calls ``commit(task, outcome)`` in the calling process exactly once per task, in completion
order; the caller writes the outputs and the manifest. Engines:

* :class:`LocalEngine` (default): a :class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` start method), one clip
  per task, BLAS/OpenMP single-threaded in the workers. A clip past the time limit has its worker killed and is
  recorded as ``timeout``. When a worker dies (killed, or a crash in native code) the pool is rebuilt and the clips it
  was running are run again; when several were running, they are rerun one at a time so that a clip that kills its
  worker every time is found, and after ``max_attempts`` deaths it is recorded as ``worker_lost``.
* :class:`RayEngine`: the same function as Ray tasks (``num_cpus=1``), on a cluster at ``address`` or on a local
  cluster started for the run; Ray reruns tasks whose worker died (``max_retries``), ``ray.cancel(force=True)``
  enforces the time limit.
* :class:`SerialEngine`: in the calling process, one clip after another (debugging; no time limit).
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import multiprocessing as mp
import os
import signal
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Sequence

from motionfix.errors import MotionfixError

from .tasks import ClipOutcome, ClipTask, clean_clip

__all__ = ["Engine", "LocalEngine", "RayEngine", "SerialEngine", "WorkerStartError", "make_engine", "THREAD_ENV",
           "ENGINES"]

#: Environment of worker processes: one thread for OpenMP/BLAS (one clip per core is faster than threaded solves).
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "NUMEXPR_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1"}

Commit = Callable[[ClipTask, ClipOutcome], None]

#: Seconds between checks of running clips' time limits.
POLL_S = 0.25
#: Process pools in a row that may break before any clip starts in them before the run gives up (a spawn that
#: fails every time, e.g. a script without a ``__main__`` guard, would otherwise respawn workers forever).
MAX_IDLE_POOLS = 3


class WorkerStartError(MotionfixError, RuntimeError):
    """The local engine's worker processes cannot start (nothing was cleaned by them)."""


def _default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


@contextlib.contextmanager
def _environment(env: dict[str, str]):
    """Set ``env`` in ``os.environ`` for the block (processes started in it inherit it), then restore."""
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _limit_threads() -> None:
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    threadpool_limits(1)


def _timeout_outcome(task: ClipTask, limit: float, seconds: float, attempts: int = 1) -> ClipOutcome:
    return ClipOutcome.failure("timeout", f"{task.input}: still running after {limit:g} s (per-clip time limit); "
                               "its worker was killed", seconds=seconds, attempts=attempts)


class Engine:
    """Base class: ``run(tasks, commit)``; ``name`` is recorded in the manifest."""

    name = "engine"
    workers: int = 1

    def run(self, tasks: Sequence[ClipTask], commit: Commit) -> None:
        raise NotImplementedError


class SerialEngine(Engine):
    """Clean the clips one by one in this process (no time limit: for debugging and profiling)."""

    name = "serial"

    def __init__(self, workers: int | None = None, *, time_limit: float | None = None, **_):
        self.workers = 1

    def run(self, tasks: Sequence[ClipTask], commit: Commit) -> None:
        for task in tasks:
            commit(task, clean_clip(task))


# ---- local process pool ------------------------------------------------------------------------------------------
_started_queue = None  # in a worker process: where it reports which clip it starts


def _init_worker(queue, modules: tuple[str, ...] = ()) -> None:
    global _started_queue
    _started_queue = queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the workers
    _limit_threads()
    from motionfix.allocator import keep_freed_memory

    keep_freed_memory()  # the workers' own processes: as the command line's
    _warm(modules)


def _warm(modules: Sequence[str]) -> None:
    """Import what every clip needs once per worker, so that a clip's time limit does not count the imports."""
    import importlib

    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            pass  # reported per clip, with the clip's name, when the clip needs it


def _run_in_worker(task: ClipTask) -> ClipOutcome:
    _started_queue.put((task.index, os.getpid()))
    return clean_clip(task)


@dataclasses.dataclass
class _Running:
    pid: int
    since: float  # time.monotonic() in the parent when the start was seen


class LocalEngine(Engine):
    """A process pool on this machine.

    Args:
        workers: worker processes (default: the CPUs this process may use).
        time_limit: seconds a clip may run before its worker is killed (``None``: no limit).
        max_attempts: times a clip is started before a dying worker is blamed on it (``worker_lost``).
        start_method: ``"spawn"`` or ``"forkserver"`` (never ``fork``: the parent may hold threads and solver state).
    """

    name = "local"

    def __init__(self, workers: int | None = None, *, time_limit: float | None = None, max_attempts: int = 3,
                 start_method: str = "spawn", **_):
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        if start_method not in ("spawn", "forkserver"):
            raise ValueError(f"start_method must be 'spawn' or 'forkserver', got {start_method!r}")
        if max_attempts < 1:
            raise ValueError(f"max_attempts must be at least 1, got {max_attempts}")
        self.workers = workers or _default_workers()
        self.time_limit = time_limit
        self.max_attempts = max_attempts
        self.start_method = start_method

    def run(self, tasks: Sequence[ClipTask], commit: Commit) -> None:
        ctx = mp.get_context(self.start_method)
        queue = ctx.SimpleQueue()
        pending: deque[ClipTask] = deque(tasks)
        isolate: deque[ClipTask] = deque()  # suspects of a worker death, run one at a time
        inflight: dict = {}  # future -> task
        running: dict[int, _Running] = {}  # task index -> its worker, for tasks that started
        attempts: dict[int, int] = {}  # task index -> times started
        killed: dict[int, float] = {}  # task index -> seconds it had run when its worker was killed
        executor = None
        idle_pools = 0  # pools in a row that broke before any clip started in them

        def drain():
            nonlocal idle_pools
            while not queue.empty():
                index, pid = queue.get()
                running[index] = _Running(pid, time.monotonic())
                attempts[index] = attempts.get(index, 0) + 1
                idle_pools = 0

        def finish(task: ClipTask, outcome: ClipOutcome):
            running.pop(task.index, None)
            commit(task, dataclasses.replace(outcome, attempts=attempts.get(task.index, 1)))

        def submit(task: ClipTask, queue_of: deque) -> bool:
            """Queue ``task`` in the pool; ``False`` (and the task back at the front of ``queue_of``) if the pool
            broke meanwhile (a worker died after its last clip finished: no future fails, the next submit does)."""
            try:
                inflight[executor.submit(_run_in_worker, task)] = task
                return True
            except BrokenProcessPool:
                queue_of.appendleft(task)
                return False

        try:
            with _environment(THREAD_ENV):
                while pending or isolate or inflight:
                    if executor is None:
                        executor = ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker,
                                                       initargs=(queue, _modules_of(tasks)))
                    pool_broken = False
                    if isolate:
                        if not inflight:
                            pool_broken = not submit(isolate.popleft(), isolate)
                    else:
                        # one clip queued behind each running one: a worker starts its next clip at once instead of
                        # waiting while the parent writes the last one's outputs (time limits start with the clip)
                        while pending and len(inflight) < 2 * self.workers and not pool_broken:
                            pool_broken = not submit(pending.popleft(), pending)
                    done, _ = wait(list(inflight), timeout=0 if pool_broken else POLL_S,
                                   return_when=FIRST_COMPLETED)
                    drain()
                    broken: list[ClipTask] = []
                    for fut in done:
                        task = inflight.pop(fut)
                        outcome = self._result(fut, task)
                        if outcome is None:
                            broken.append(task)
                        else:
                            finish(task, outcome)
                    if broken or pool_broken:
                        # The pool is dead: its other futures fail too. Collect them, rebuild, rerun what was lost.
                        rest, _ = wait(list(inflight), timeout=60)
                        for fut in list(inflight):
                            task = inflight.pop(fut)
                            outcome = self._result(fut, task) if fut in rest else None
                            if outcome is None:
                                broken.append(task)
                            else:
                                finish(task, outcome)
                        executor.shutdown(wait=True)
                        executor = None
                        drain()
                        if broken and not any(t.index in running for t in broken):
                            idle_pools += 1
                            if idle_pools >= MAX_IDLE_POOLS:
                                raise WorkerStartError(
                                    f"{self.workers} worker processes died {idle_pools} times in a row before "
                                    "starting any clip. A script that calls motionfix.batch.clean_many must guard "
                                    "its entry point with `if __name__ == \"__main__\":` (worker processes are "
                                    "spawned and import the main module); otherwise the workers cannot start here "
                                    "(memory, process limits)")
                        self._recover(broken, running, attempts, killed, pending, isolate, finish)
                    else:
                        self._enforce_time_limit(inflight, running, killed)
        except BaseException:
            # Ctrl-C, or the caller could not record an outcome: stop the clips that are running now.
            for task in inflight.values():
                r = running.get(task.index)
                if r is not None:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(r.pid, signal.SIGKILL)
            if executor is not None:
                executor.shutdown(wait=False, cancel_futures=True)
                executor = None
            raise
        finally:
            if executor is not None:
                executor.shutdown(wait=True)

    @staticmethod
    def _result(fut, task: ClipTask) -> ClipOutcome | None:
        """The future's outcome; ``None`` if its worker died."""
        try:
            return fut.result()
        except BrokenProcessPool:
            return None
        except Exception as e:  # e.g. an outcome that could not be sent back
            return ClipOutcome.failure("error", f"{task.input}: {type(e).__name__}: {e}")

    def _enforce_time_limit(self, inflight, running, killed) -> None:
        if self.time_limit is None:
            return
        now = time.monotonic()
        for task in inflight.values():
            r = running.get(task.index)
            if r is not None and task.index not in killed and now - r.since > self.time_limit:
                killed[task.index] = now - r.since
                with contextlib.suppress(ProcessLookupError):
                    os.kill(r.pid, signal.SIGKILL)

    def _recover(self, broken, running, attempts, killed, pending, isolate, finish) -> None:
        unexplained = []
        for task in broken:
            if task.index in killed:
                finish(task, _timeout_outcome(task, self.time_limit, killed.pop(task.index)))
            elif task.index not in running:
                pending.appendleft(task)  # it never started: nothing was lost
            else:
                running.pop(task.index)
                unexplained.append(task)
        for task in unexplained:
            n = attempts.get(task.index, 1)
            if n >= self.max_attempts:
                finish(task, ClipOutcome.failure(
                    "worker_lost", f"{task.input}: its worker process died in all {n} attempts to clean it "
                    "(killed by a signal, out of memory, or a crash in native code)"))
            elif len(unexplained) == 1:
                pending.appendleft(task)
            else:
                isolate.append(task)


# ---- Ray -----------------------------------------------------------------------------------------------------------
def _modules_of(tasks: Sequence[ClipTask]) -> tuple[str, ...]:
    """Modules the clips will import: the metrics, the report (if asked) and each cleaner's module."""
    mods = {"motionfix.metrics"} | {t.cleaner.partition(":")[0] for t in tasks}
    if any(t.report for t in tasks):
        mods.add("motionfix.report")
    return tuple(sorted(mods))


def _ray_task(task: ClipTask) -> ClipOutcome:
    _limit_threads()
    _warm(_modules_of([task]))
    return clean_clip(task)


class RayEngine(Engine):
    """Ray tasks on a cluster (``address``, e.g. ``"ray://head:10001"`` or ``"auto"``) or on a local cluster of
    ``workers`` CPUs started for the run and shut down after it.

    Args:
        workers: clips run at once (default: the cluster's CPUs).
        address: a running cluster; ``None`` starts a local one.
        time_limit: seconds a clip may run before its task is cancelled (worker killed).
        max_attempts: times Ray starts a clip whose worker died (``max_retries = max_attempts - 1``).

    The motionfix package (and the cleaner) must be importable on the cluster's workers.
    """

    name = "ray"

    def __init__(self, workers: int | None = None, *, address: str | None = None, time_limit: float | None = None,
                 max_attempts: int = 3, **_):
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.workers = workers
        self.address = address
        self.time_limit = time_limit
        self.max_attempts = max_attempts

    def run(self, tasks: Sequence[ClipTask], commit: Commit) -> None:
        try:
            import ray
        except ImportError:
            raise ImportError("the Ray engine needs ray: pip install 'motionfix[ray]'") from None
        started_here = not ray.is_initialized()
        if started_here:
            if self.address:
                ray.init(address=self.address, runtime_env={"env_vars": THREAD_ENV}, log_to_driver=False,
                         logging_level=logging.WARNING)
            else:
                with _environment(THREAD_ENV):  # the local raylet and its workers inherit it
                    # address="local": a new cluster even if this machine runs another one (``ray start``)
                    ray.init(address="local", num_cpus=self.workers or _default_workers(), include_dashboard=False,
                             log_to_driver=False, logging_level=logging.WARNING)
        try:
            capacity = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
            self.workers = capacity
            self._run(ray, tasks, commit, capacity)
        finally:
            if started_here:
                ray.shutdown()

    def _run(self, ray, tasks, commit, capacity) -> None:
        from ray.exceptions import RayError, TaskCancelledError

        remote = ray.remote(num_cpus=1, max_retries=self.max_attempts - 1)(_ray_task)
        pending = deque(tasks)
        inflight: dict = {}  # ref -> [task, submitted (monotonic), cancelled seconds or None]
        try:
            while pending or inflight:
                while pending and len(inflight) < capacity:
                    task = pending.popleft()
                    inflight[remote.remote(task)] = [task, time.monotonic(), None]
                ready, _ = ray.wait(list(inflight), num_returns=1, timeout=POLL_S)
                for ref in ready:
                    task, _, cancelled = inflight.pop(ref)
                    try:
                        outcome = ray.get(ref)
                    except TaskCancelledError:
                        outcome = _timeout_outcome(task, self.time_limit, cancelled or 0.0)
                    except RayError as e:
                        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                        outcome = ClipOutcome.failure(
                            "worker_lost", f"{task.input}: Ray task failed after {self.max_attempts} attempts: "
                            f"{type(e).__name__}: {first}", attempts=self.max_attempts)
                    commit(task, outcome)
                if self.time_limit is not None:
                    now = time.monotonic()
                    for ref, entry in inflight.items():
                        if entry[2] is None and now - entry[1] > self.time_limit:
                            entry[2] = now - entry[1]
                            ray.cancel(ref, force=True)
        except BaseException:
            for ref in inflight:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise


#: Engine names accepted by :func:`make_engine` and ``motionfix batch --engine``.
ENGINES = {"local": LocalEngine, "ray": RayEngine, "serial": SerialEngine}


def make_engine(engine: str | Engine = "local", **options) -> Engine:
    """An engine by name (``"local"``, ``"ray"``, ``"serial"``) with ``options`` (workers, time_limit, address, ...),
    or ``engine`` itself if it already is one."""
    if isinstance(engine, Engine):
        return engine
    try:
        cls = ENGINES[engine]
    except KeyError:
        raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}") from None
    return cls(**options)
