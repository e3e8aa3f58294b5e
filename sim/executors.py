"""Where campaign runs execute, behind one `concurrent.futures.Executor` interface.

- ``workers >= 1`` (default 1): local worker processes, started with 'spawn', one
  run per process, so each run starts from a fresh interpreter (its own EGL context,
  no state leaking between runs) and memory stays flat over long campaigns; the cost
  is one interpreter start and import per run.
- ``workers == 0``: in the calling process, one run after the other, for debugging
  (breakpoints work). Records are the same as with worker processes.
- ``scheduler='tcp://HOST:PORT'``: an existing dask.distributed cluster.
- ``dask_local=K``: a dask LocalCluster of K single-threaded worker processes on the
  loopback interface only (no dashboard).

dask is an optional extra, imported only when asked for.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
from collections.abc import Iterator
from contextlib import contextmanager

DASK_INSTALL_HINT = "dask is not installed: pip install -e '.[dask]'"


class InProcessExecutor(cf.Executor):
    """Runs each submitted call at once, in this process; returns finished futures."""

    def submit(self, fn, /, *args, **kwargs) -> cf.Future:
        future: cf.Future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as e:  # noqa: BLE001 - hand every failure to the caller's future
            future.set_exception(e)
        return future


def _import_dask_distributed():
    try:
        import distributed
    except ImportError as e:
        raise ImportError(DASK_INSTALL_HINT) from e
    return distributed


def describe(workers: int = 1, scheduler: str | None = None, dask_local: int | None = None) -> str:
    """One-line description of the executor these arguments select (for logs)."""
    if scheduler:
        return f"dask scheduler {scheduler}"
    if dask_local:
        return f"dask LocalCluster, {dask_local} workers"
    if workers == 0:
        return "in-process"
    return f"{workers} local worker process{'es' if workers != 1 else ''}"


# Libraries that start a thread per core on their own: Mesa's llvmpipe rasteriser, BLAS,
# OpenMP. With several workers on a machine of as many cores they only fight each other.
_THREAD_ENV = ("LP_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def one_core_per_worker() -> None:
    """Worker initializer: one thread per library, so K workers use K cores, not K^2."""
    for name in _THREAD_ENV:
        os.environ.setdefault(name, "1")


@contextmanager
def make_executor(
    workers: int = 1,
    scheduler: str | None = None,
    dask_local: int | None = None,
) -> Iterator[cf.Executor]:
    """Open an executor for campaign runs; closes it (and any cluster it started) on exit.

    Args:
        workers: local worker processes (0: run in this process).
        scheduler: address of a running dask scheduler, e.g. ``tcp://10.0.0.5:8786``.
        dask_local: start a dask LocalCluster with this many worker processes.

    Raises:
        ValueError: for contradictory or out-of-range arguments.
        ImportError: when dask is asked for and not installed (names the install command).
    """
    if scheduler and dask_local:
        raise ValueError("give either scheduler or dask_local, not both")
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    if dask_local is not None and dask_local < 1:
        raise ValueError(f"dask_local must be >= 1, got {dask_local}")

    if scheduler or dask_local:
        distributed = _import_dask_distributed()
        cluster = None
        if dask_local:
            # Loopback only: the cluster must not listen on any outward interface.
            cluster = distributed.LocalCluster(
                n_workers=dask_local,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                host="127.0.0.1",
            )
        client = distributed.Client(cluster if cluster is not None else scheduler)
        try:
            # pure=False: every submission is its own task, even a resubmitted one.
            yield client.get_executor(pure=False)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return

    if workers == 0:
        yield InProcessExecutor()
        return

    pool = cf.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=one_core_per_worker if workers > 1 else None,
        # One run per process. Also: on CPython 3.11-3.13 a value above 1 can deadlock
        # the pool once a worker retires (cpython gh-115634); 1 is not affected.
        max_tasks_per_child=1,
    )
    try:
        yield pool
    finally:
        # cancel_futures: on Ctrl-C do not sit through the queued runs.
        pool.shutdown(wait=True, cancel_futures=True)
