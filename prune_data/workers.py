"""Worker processes that end with the command that started them, and an ordered parallel map.

Gives :func:`die_with_parent`, the initializer of every process pool of the toolchain
(``synth --workers``, ``prune-eval run --workers``, ``dataset build --workers``): a worker asks
the kernel to kill it when its parent dies (Linux ``PR_SET_PDEATHSIG``) and watches its parent's
pid, so a killed command never leaves workers behind that hold memory and keep computing.

Gives :func:`ordered_map`: a function over argument tuples, in local worker processes or on a
Ray cluster (``executor="ray"``, the engine ``prune-eval run --executor ray`` uses), yielding
the results in the order of the inputs with a bounded number in flight, so that the output
of a parallel run is the output of the sequential one and memory holds a few results, not all.

Usage::

    ProcessPoolExecutor(max_workers=2, mp_context=spawn, initializer=die_with_parent)
    for result in ordered_map(label_one, [(a, b), (c, d)], workers=2, executor="ray"):
        ...
"""

from __future__ import annotations

import collections
import ctypes
import enum
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence

from prune_data.extras import require

PR_SET_PDEATHSIG = 1
POLL_S = 0.5


def _watch(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(POLL_S)


def die_with_parent() -> None:
    """Make this (worker) process exit when the process that started it is gone."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass  # the watcher below still ends it
    if os.getppid() != parent or parent == 1:
        os._exit(1)  # the parent died before the request above took effect
    threading.Thread(target=_watch, args=(parent,), name="die-with-parent", daemon=True).start()


class Executor(str, enum.Enum):
    """Where :func:`ordered_map` runs its calls."""

    LOCAL = "local"  # worker processes of this machine
    RAY = "ray"  # Ray tasks: a local Ray instance, or the cluster at ``ray_address``


THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def machine() -> str:
    """CPU model, core count and Python, e.g. 'Intel Xeon ... x2, Linux, Python 3.11.7': what runs and
    benchmarks record of the machine they ran on."""
    import platform
    from pathlib import Path

    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model} x{os.cpu_count()}, {platform.system()}, Python {platform.python_version()}"


def thread_env(workers: int) -> dict[str, str]:
    """Thread limits for one of ``workers`` workers sharing this machine's cores.

    N workers with every library's default thread count would each start a thread per core;
    the cores are shared out instead (at least one each).
    """
    n = str(max(1, (os.cpu_count() or 1) // workers))
    return {k: n for k in THREAD_VARIABLES}


def _init_worker(env: dict[str, str]) -> None:
    os.environ.update(env)  # before the task's modules load their thread pools
    die_with_parent()


class WorkerDiedError(RuntimeError):
    """A worker process ended without answering (killed, or out of memory)."""


def _noop() -> None:
    return None


class _Workers:
    """Worker processes, or a local Ray instance, started by a thread of their own that lives until
    :meth:`close`.

    Both die with the thread that started them, not only with the process: ``die_with_parent``
    and Ray's fate sharing (its GCS and raylet) use ``PR_SET_PDEATHSIG``, which fires when the
    parent *thread* ends. The map's results may be pulled by a thread that ends sooner (Lance
    pulls a build's rows in its own threads: a block build lost its Ray node mid-way), so no
    caller's thread may be theirs.
    """

    def __init__(self, executor: Executor, workers: int, ray_address: str | None) -> None:
        self.executor, self.workers, self.ray_address = executor, workers, ray_address
        self.pool = None
        self._ready, self._stop = threading.Event(), threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="prune-workers", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise self._error

    def _run(self) -> None:
        started_ray = False
        try:
            if self.executor is Executor.RAY:
                import logging

                import ray

                if not ray.is_initialized():
                    started_ray = True
                    if self.ray_address:
                        ray.init(address=self.ray_address, log_to_driver=False, logging_level=logging.ERROR)
                    else:
                        # Ray runs its workers at niceness 15: beside any other work on the machine they
                        # would get its leftovers, and a local instance's workers are this command's own work
                        ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False,
                                 logging_level=logging.ERROR, runtime_env={"env_vars": thread_env(self.workers)},
                                 _system_config={"worker_niceness": 0})
            else:
                import multiprocessing as mp
                from concurrent.futures import ProcessPoolExecutor, wait

                self.pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                                initializer=_init_worker, initargs=(thread_env(self.workers),))
                # a pool spawns its processes in the submitting thread, one per submit while it has
                # fewer than max_workers: spawn them all here
                wait([self.pool.submit(_noop) for _ in range(self.workers)])
        except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._stop.wait()
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
        if started_ray:
            import ray

            ray.shutdown()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


def ordered_map(fn: Callable, args: Sequence[tuple], *, workers: int = 1, executor: Executor | str = Executor.LOCAL,
                ray_address: str | None = None, in_flight: int | None = None) -> Iterator:
    """``fn(*a)`` for each ``a`` of ``args``, yielded in that order.

    Parameters
    ----------
    fn : a module-level function (it is sent to the workers by reference).
    workers : calls at once; 1 with ``local`` runs them in this process.
    executor : ``local`` (spawned worker processes) or ``ray``. With ``ray`` and no
        ``ray_address`` a local Ray instance of ``workers`` CPUs is started and shut down again.
    in_flight : calls submitted and not yet yielded, at most [default: 3 per worker]; bounds the
        results held while an earlier, slower one is awaited.

    Any thread may pull the results, and another may go on (see :class:`_Workers`). An exception
    raised by ``fn`` is raised here (the first in input order); a worker that dies raises
    :class:`WorkerDiedError`.
    """
    executor = Executor(executor)
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if executor is Executor.LOCAL and workers == 1:
        for a in args:
            yield fn(*a)
        return
    if executor is Executor.RAY:
        require("ray", "--executor ray")
    in_flight = in_flight or 3 * workers
    pool = _Workers(executor, workers, ray_address)
    try:
        if executor is Executor.RAY:
            yield from _ray_map(fn, args, in_flight)
        else:
            yield from _pool_map(pool.pool, fn, args, in_flight)
    finally:
        pool.close()


def _pool_map(pool, fn: Callable, args: Sequence[tuple], in_flight: int) -> Iterator:
    from concurrent.futures.process import BrokenProcessPool

    pending: collections.deque = collections.deque()
    try:
        for a in args:
            pending.append(pool.submit(fn, *a))
            if len(pending) >= in_flight:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    except BrokenProcessPool as exc:
        raise WorkerDiedError("a worker process died (killed, or out of memory)") from exc
    finally:
        for f in pending:
            f.cancel()


def _ray_call(fn: Callable, *a):
    return fn(*a)


def _ray_map(fn: Callable, args: Sequence[tuple], in_flight: int) -> Iterator:
    import ray

    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_call)
    pending: collections.deque = collections.deque()
    try:
        for a in args:
            pending.append(remote.remote(fn, *a))
            if len(pending) >= in_flight:
                yield _ray_get(ray, pending.popleft())
        while pending:
            yield _ray_get(ray, pending.popleft())
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)


def _ray_get(ray, ref):
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        raise (exc.cause or exc) from None
    except ray.exceptions.RayError as exc:  # a worker, the node or the object store gone
        raise WorkerDiedError(f"a Ray worker or node died ({type(exc).__name__})") from exc
