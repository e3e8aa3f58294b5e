"""Flying a campaign's tasks on an executor: a short queue, and lost runs flown again.

Tasks are drawn from their generator only as the queue has room (at most two per worker
slot wait), so a campaign's dispersions are never drawn all at once. Runs lost with a
dead worker are flown again alone where the executor asks for it
(`sim.campaign.executors.RunExecutor.retries_lost_runs`), so only the run that kills its
worker is blamed.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
from collections.abc import Iterator

from sim.campaign.executors import InProcessExecutor, RunExecutor, make_executor
from sim.campaign.worker import execute_run, fresh_attempt, worker_died_record


def _drain(executor, tasks: Iterator[dict], depth, finish, lost: list, critical) -> bool:
    """Fly tasks on ``executor``, at most ``depth()`` queued at once; True when it broke.

    ``depth`` is asked again whenever runs end (a dask cluster may grow).

    Runs whose future failed (their worker died) go to ``lost`` with the exception. A
    broken local pool fails every run it held; then no more are submitted to it.
    Submitting (which may start a worker) is a ``critical`` section, except in-process,
    where submitting flies the run.
    """
    in_flight: dict[cf.Future, dict] = {}
    broken = False
    in_process = isinstance(executor, InProcessExecutor)
    while True:
        most = depth()
        while not broken and len(in_flight) < most:
            task = next(tasks, None)
            if task is None:
                break
            if "failed" in task:
                finish(task, task["failed"])
                continue
            try:
                with contextlib.nullcontext() if in_process else critical():
                    in_flight[executor.submit(execute_run, task)] = task
            except cf.BrokenExecutor as e:
                lost.append((task, e))
                broken = True
        if not in_flight:
            return broken
        done, _ = cf.wait(in_flight, return_when=cf.FIRST_COMPLETED)
        for future in done:
            task = in_flight.pop(future)
            try:
                record = future.result()
            except Exception as e:  # noqa: BLE001 - the worker died, not the run
                broken = broken or isinstance(e, cf.BrokenExecutor)
                lost.append((task, e))
                continue
            finish(task, record)


def fly_tasks(tasks: Iterator[dict], finish, how: RunExecutor, critical) -> None:
    """Fly every task on ``how``, each record handed to ``finish(task, record)`` as its run ends.

    ``critical`` makes a block that stop signals do not cut
    (`sim.campaign.signals.StopSignals.critical`).
    """
    lost: list[tuple[dict, BaseException]] = []
    while True:
        with how.open() as executor:

            def depth(executor=executor):
                return 2 * how.slots(executor)

            if not _drain(executor, tasks, depth, finish, lost, critical):
                break
    # A dying local worker breaks the whole pool, failing innocent queued runs too:
    # fly each lost run again alone, so only the run that kills its worker is blamed.
    # (dask retries a task on a fresh worker itself and fails only the guilty one.)
    for task, exc in lost:
        if not how.retries_lost_runs:
            finish(task, worker_died_record(task, exc))
            continue
        task = fresh_attempt(task)
        with make_executor("local", workers=1).open() as executor:
            try:
                with critical():
                    future = executor.submit(execute_run, task)
                record = future.result()
            except Exception as e:  # noqa: BLE001
                record = worker_died_record(task, e)
        finish(task, record)
