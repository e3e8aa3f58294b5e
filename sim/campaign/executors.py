"""Where campaign runs execute: a registry of ways, each opening a `concurrent.futures.Executor`.

Each way registers under a name (`EXECUTORS`, `make_executor`); `executor_for` picks one
from ``lander mc``'s options:

- ``local`` (``workers >= 1``, default 1): local worker processes, started with 'spawn',
  one run per process, so each run starts from a fresh interpreter (its own EGL context,
  no state leaking between runs) and memory stays flat over long campaigns; the cost
  is one interpreter start and import per run. Workers die with the campaign process
  (`die_with_parent`) and ignore SIGINT, from their first instruction on (the
  campaign stops them, see `LocalProcesses.open`).
- ``in-process`` (``workers == 0``): in the calling process, one run after the other, for
  debugging (breakpoints work). Records are the same as with worker processes.
- ``dask-scheduler`` (``scheduler='tcp://HOST:PORT'``): an existing dask.distributed cluster.
- ``dask-local`` (``dask_local=K``): a dask LocalCluster of K single-threaded worker
  processes on the loopback interface only, with no dashboard and no HTTP routes (dask's
  scheduler always opens an HTTP server; it gets a random loopback port and serves
  nothing). dask's own workers exit when their parent goes away.

Every path runs with one thread per numeric library (`one_thread_per_library`: BLAS,
OpenMP, OpenCV, Mesa's llvmpipe), set before the libraries load where a process is
fresh and at run time where they are loaded, so that the same run gives the same
record on every executor. onnxruntime sessions name their thread count themselves
(`hda.network.make_session`), the same everywhere. (A worker of a shared dask cluster
keeps these settings after it flew a run.)

dask is an optional extra, imported only when asked for.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import ctypes
import multiprocessing
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import ClassVar

DASK_INSTALL_HINT = "dask is not installed: pip install -e '.[dask]'"

# Libraries that start a thread per core on their own: Mesa's llvmpipe rasteriser, BLAS,
# OpenMP, OpenCV. With several workers on a machine of as many cores they only fight each
# other, and a BLAS reduction split over threads may round differently.
THREAD_ENV = (
    "LP_NUM_THREADS",
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENCV_FOR_THREADS_NUM",
)
# OpenBLAS builds name their setter differently (numpy's and scipy's wheels prefix it).
_OPENBLAS_SETTERS = (
    ("openblas_set_num_threads", "openblas_get_num_threads"),
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
)
# How often a worker's watchdog looks for its parent [s].
WATCHDOG_PERIOD_S = 0.5
_PR_SET_PDEATHSIG = 1


class InProcessExecutor(cf.Executor):
    """Runs each submitted call at once, in this process; returns finished futures.

    An ``Exception`` is handed to the future; anything else (KeyboardInterrupt, a
    campaign's stop signal) propagates to the caller at once.
    """

    def submit(self, fn, /, *args, **kwargs) -> cf.Future:
        future: cf.Future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as e:  # noqa: BLE001 - hand every failure to the caller's future
            future.set_exception(e)
        return future


def _import_dask_distributed():
    try:
        import distributed
    except ImportError as e:
        raise ImportError(DASK_INSTALL_HINT) from e
    return distributed


# --------------------------------------------------------------------------- threads
def _openblas_libraries() -> list[str]:
    """Paths of the OpenBLAS libraries loaded in this process (Linux; [] elsewhere)."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as f:
            maps = f.read()
    except OSError:
        return []
    paths = re.findall(r"(/\S*openblas\S*\.so\S*)", maps, flags=re.IGNORECASE)
    return sorted(set(paths))


def _openblas_threads(n: int | None) -> dict[str, int]:
    """Set (``n``) or only read (None) each loaded OpenBLAS's thread count.

    Returns:
        library path -> the count it had before.
    """
    before = {}
    for path in _openblas_libraries():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for setter, getter in _OPENBLAS_SETTERS:
            if hasattr(lib, setter) and hasattr(lib, getter):
                before[path] = int(getattr(lib, getter)())
                if n is not None:
                    getattr(lib, setter)(int(n))
                break
    return before


def one_thread_per_library() -> dict:
    """One thread for every numeric library of this process; returns what it replaced.

    Sets the environment variables of `THREAD_ENV` to 1 (read by libraries loaded from
    now on) and the thread count of those already loaded: OpenBLAS (numpy's, scipy's)
    and OpenCV. Give the result to `restore_threads` to undo it.
    """
    previous = {
        "env": {name: os.environ.get(name) for name in THREAD_ENV},
        "openblas": _openblas_threads(1),
        "cv2": None,
    }
    for name in THREAD_ENV:
        os.environ[name] = "1"
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        previous["cv2"] = cv2.getNumThreads()
        cv2.setNumThreads(1)
    return previous


def restore_threads(previous: dict) -> None:
    """Undo `one_thread_per_library` (``previous`` is what it returned)."""
    for name, value in previous["env"].items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    for path, n in previous["openblas"].items():
        lib = ctypes.CDLL(path)
        for setter, _ in _OPENBLAS_SETTERS:
            if hasattr(lib, setter):
                getattr(lib, setter)(n)
                break
    cv2 = sys.modules.get("cv2")
    if cv2 is not None and previous["cv2"] is not None:
        cv2.setNumThreads(previous["cv2"])


# --------------------------------------------------------------------------- workers
def _watch_parent(parent_pid: int, period_s: float) -> None:
    while True:
        time.sleep(period_s)
        if os.getppid() != parent_pid:
            os._exit(1)


def die_with_parent(parent_pid: int, period_s: float = WATCHDOG_PERIOD_S) -> None:
    """Make this process exit when process ``parent_pid`` (its parent) goes away.

    On Linux the kernel kills it (``prctl(PR_SET_PDEATHSIG, SIGKILL)``); everywhere a
    daemon thread checks ``os.getppid()`` every ``period_s`` and exits when it changed.
    A parent already gone by now ends this process at once.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)
    threading.Thread(
        target=_watch_parent, args=(parent_pid, period_s), name="parent-watchdog", daemon=True
    ).start()


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


class _SpawnProcess(multiprocessing.context.SpawnProcess):
    """A spawned process that starts with SIGINT and SIGTERM blocked (`init_worker`
    unblocks them), so that a Ctrl-C reaching a worker while it starts up leaves no
    traceback: the campaign process handles it and kills its workers."""

    def start(self):
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            super().start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


class _SpawnContext(multiprocessing.context.SpawnContext):
    Process = _SpawnProcess


def init_worker(parent_pid: int) -> None:
    """Worker process initializer: die with the campaign, leave SIGINT to it, one thread.

    Runs before the run's modules are imported, so the thread settings reach libraries
    that read them only when they load.
    """
    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
    one_thread_per_library()


def kill_workers(pool: cf.ProcessPoolExecutor) -> None:
    """SIGKILL every worker process of ``pool`` and wait for them to be gone."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for p in processes:
        with contextlib.suppress(Exception):
            p.kill()
    for p in processes:
        with contextlib.suppress(Exception):
            p.join(timeout=10)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


# --------------------------------------------------------------------------- registry
class RunExecutor:
    """A way of executing a campaign's runs, registered under `name` (`EXECUTORS`).

    Attributes:
        name: its name in the registry.
        retries_lost_runs: whether runs lost with a dead worker are flown again alone.
            A dying local worker breaks the whole pool, failing innocent queued runs
            too; dask retries a task on a fresh worker itself and fails only the guilty
            one; in-process, nothing dies but the campaign.
    """

    name: ClassVar[str]
    retries_lost_runs: ClassVar[bool] = False

    @property
    def parallel(self) -> int:
        """Runs flown at the same time as far as known before it opens (for the ETA)."""
        return 1

    def open(self) -> contextlib.AbstractContextManager[cf.Executor]:
        """Open the executor; closes it (and anything it started) when the block ends.

        Leaving the block with an exception (a stop signal included) stops its runs at
        once instead of waiting for them; queued runs are cancelled.
        """
        raise NotImplementedError

    def slots(self, executor: cf.Executor) -> int:
        """How many runs the open ``executor`` flies at once (for the queue depth)."""
        return 1


# Name -> the class of each registered way of executing runs.
EXECUTORS: dict[str, type[RunExecutor]] = {}


def register(cls: type[RunExecutor]) -> type[RunExecutor]:
    """Class decorator: register ``cls`` in `EXECUTORS` under ``cls.name``."""
    EXECUTORS[cls.name] = cls
    return cls


def make_executor(name: str, **options) -> RunExecutor:
    """The registered way of executing runs called ``name``, made with ``options``.

    Raises:
        ValueError: for an unknown name (the message lists the registered ones) or
            out-of-range options.
    """
    if name not in EXECUTORS:
        raise ValueError(f"unknown executor {name!r}; registered: {', '.join(EXECUTORS)}")
    return EXECUTORS[name](**options)


def executor_for(
    workers: int = 1, scheduler: str | None = None, dask_local: int | None = None
) -> RunExecutor:
    """The way of executing runs that ``lander mc``'s options select.

    Args:
        workers: local worker processes (0: run in this process).
        scheduler: address of a running dask scheduler, e.g. ``tcp://10.0.0.5:8786``.
        dask_local: start a dask LocalCluster with this many worker processes.

    Raises:
        ValueError: for contradictory or out-of-range arguments.
    """
    if scheduler and dask_local:
        raise ValueError("give either scheduler or dask_local, not both")
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    if dask_local is not None:
        return make_executor("dask-local", workers=dask_local)
    if scheduler:
        return make_executor("dask-scheduler", address=scheduler)
    if workers == 0:
        return make_executor("in-process")
    return make_executor("local", workers=workers)


@register
@dataclass(frozen=True)
class InProcess(RunExecutor):
    """In the calling process, one run after the other, one thread per library."""

    name: ClassVar[str] = "in-process"

    @contextmanager
    def open(self) -> Iterator[cf.Executor]:
        previous = one_thread_per_library()
        try:
            yield InProcessExecutor()
        finally:
            restore_threads(previous)


@register
@dataclass(frozen=True)
class LocalProcesses(RunExecutor):
    """Local worker processes, one run each (`init_worker` sets each one up)."""

    name: ClassVar[str] = "local"
    retries_lost_runs: ClassVar[bool] = True
    workers: int = 1

    def __post_init__(self):
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")

    @property
    def parallel(self) -> int:
        return self.workers

    def slots(self, executor: cf.Executor) -> int:
        return self.workers

    @contextmanager
    def open(self) -> Iterator[cf.Executor]:
        pool = cf.ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=_SpawnContext(),
            initializer=init_worker,
            initargs=(os.getpid(),),
            # One run per process. Also: on CPython 3.11-3.13 a value above 1 can deadlock
            # the pool once a worker retires (cpython gh-115634); 1 is not affected.
            max_tasks_per_child=1,
        )
        try:
            yield pool
        except BaseException:
            kill_workers(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _dask_slots(executor: cf.Executor) -> int:
    """The worker threads of a dask ClientExecutor's cluster (it may grow while it runs)."""
    try:
        return max(1, sum(executor._client.nthreads().values()))
    except Exception:  # noqa: BLE001 - a scheduler that does not answer: guess
        return 1


@contextmanager
def _client_executor(distributed, address) -> Iterator[cf.Executor]:
    """An executor on a dask client of ``address`` (a cluster or a scheduler address)."""
    client = distributed.Client(address)
    try:
        # pure=False: every submission is its own task, even a resubmitted one.
        executor = client.get_executor(pure=False)
        try:
            yield executor
        except BaseException:
            with contextlib.suppress(Exception):
                executor.shutdown(wait=False)  # cancels what has not finished
            raise
    finally:
        client.close()


@register
@dataclass(frozen=True)
class DaskScheduler(RunExecutor):
    """A running dask.distributed cluster, by its scheduler's address."""

    name: ClassVar[str] = "dask-scheduler"
    address: str

    def slots(self, executor: cf.Executor) -> int:
        return _dask_slots(executor)

    @contextmanager
    def open(self) -> Iterator[cf.Executor]:
        with _client_executor(_import_dask_distributed(), self.address) as executor:
            yield executor


@register
@dataclass(frozen=True)
class DaskLocal(RunExecutor):
    """A dask LocalCluster of single-threaded worker processes, on loopback only."""

    name: ClassVar[str] = "dask-local"
    workers: int = 1

    def __post_init__(self):
        if self.workers < 1:
            raise ValueError(f"dask_local must be >= 1, got {self.workers}")

    @property
    def parallel(self) -> int:
        return self.workers

    def slots(self, executor: cf.Executor) -> int:
        return _dask_slots(executor)

    @contextmanager
    def open(self) -> Iterator[cf.Executor]:
        distributed = _import_dask_distributed()
        import dask

        # Loopback only, nothing on 8787: no dashboard, and the HTTP server the
        # scheduler opens anyway gets a random port and no routes.
        with dask.config.set(
            {"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}
        ):
            cluster = distributed.LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                host="127.0.0.1",
            )
        try:
            with _client_executor(distributed, cluster) as executor:
                yield executor
        finally:
            cluster.close()
