"""One run of a campaign as a task: what a worker needs, flying it, keeping its folder.

The campaign process makes each task when the run is queued (`make_task`: its record
head and dispersed spec); a worker flies it (`execute_run`) into a fresh hidden attempt
folder ``DIR/runs/.<name>.<random>.tmp/`` and returns its record; the campaign process
makes that folder the run's folder or removes it (`keep_or_drop`).
"""

from __future__ import annotations

import copy
import importlib
import json
import os
import shutil
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from sim.atomic import temp_name
from sim.campaign.dispersions import apply_dispersion, truth_of
from sim.campaign.executors import one_thread_per_library
from sim.campaign.records import ErrorClass, mark_failed, record_head, record_problem, run_name
from sim.errors import InputError
from sim.scenario import ScenarioSpec, updated

DEFAULT_RUN_FN = "sim.harness.runner:run_one"
# Run functions by their names before `sim` was split into packages (2026-12).
LEGACY_RUN_FNS = {"sim.runner:run_one": DEFAULT_RUN_FN}


def resolve_run_fn(run_fn: str) -> Callable[..., dict]:
    """Import a run function given as ``"module:function"``.

    Raises:
        InputError: when it cannot be imported.
    """
    module_name, sep, attr = LEGACY_RUN_FNS.get(run_fn, run_fn).partition(":")
    if not sep or not module_name or not attr:
        raise InputError("run_fn", run_fn, "expected 'module:function'")
    try:
        fn = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as e:
        raise InputError("run_fn", run_fn, f"cannot import: {e}") from None
    if not callable(fn):
        raise InputError("run_fn", run_fn, "is not callable")
    return fn


def _plain(value):
    """JSON fallback for numpy scalars and arrays in a run summary."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def execute_run(task: dict) -> dict:
    """Fly one run of a campaign and return its record (runs in a worker process).

    Any exception is caught and recorded as ``sim_error`` with its ``error_class``
    (`sim.campaign.records.ErrorClass`) and traceback, so a failing run never stops a campaign. The run
    function writes into the task's fresh attempt folder; the campaign process keeps it
    or removes it (`keep_or_drop`). Libraries run one thread each, on every executor.

    Args:
        task: ``record`` (the record so far, without outcome), ``run_spec`` (the
            dispersed spec as JSON data), ``terrain_seed``, ``truth``, ``run_fn`` and
            ``attempt_dir`` (None: record nothing).
    """
    one_thread_per_library()
    record = copy.deepcopy(task["record"])
    attempt_dir = Path(task["attempt_dir"]) if task.get("attempt_dir") else None
    start_s = time.perf_counter()
    try:
        run_spec = ScenarioSpec.model_validate(task["run_spec"])
        fn = resolve_run_fn(task["run_fn"])
    except Exception:  # noqa: BLE001 - this worker cannot set the run up: not the run's doing
        mark_failed(record, ErrorClass.INFRASTRUCTURE, traceback.format_exc())
    else:
        kwargs = {"truth": task["truth"]} if task.get("truth") else {}
        try:
            summary = fn(
                run_spec,
                run_index=record["run_index"],
                out_dir=attempt_dir,
                terrain_seed=task["terrain_seed"],
                **kwargs,
            )
            # A JSON round trip: the record must be plain data, and equal wherever it ran.
            summary = json.loads(json.dumps(summary, default=_plain))
            record.update(
                success=bool(summary["success"]),
                failure_modes=list(summary.get("failure_modes", [])),
                summary=summary,
                error=None,
                error_class=None,
            )
        except InputError as e:
            mark_failed(record, ErrorClass.INPUT, str(e))
        except (MemoryError, OSError):
            mark_failed(record, ErrorClass.INFRASTRUCTURE, traceback.format_exc())
        except Exception:  # noqa: BLE001 - any other failure of a run is that run's sim_error
            mark_failed(record, ErrorClass.RUN, traceback.format_exc())
    record["wall_s"] = time.perf_counter() - start_s
    record.setdefault("recording", None)
    problem = record_problem(record)
    if problem is not None:
        mark_failed(
            record, ErrorClass.RUN, f"the run function returned a malformed summary: {problem}"
        )
    return record


def keep_or_drop(attempt_dir: Path | None, run_dir: Path, keep: bool) -> str | None:
    """Make an attempt's folder the run's folder, or remove it; return the recording.

    A run's folder left by an earlier attempt is replaced (``keep``) or removed, so that
    ``DIR/runs/<name>/`` always belongs to the run's record.

    Returns:
        The kept recording (the folder's first ``*.rrd``) as a path relative to the
        campaign folder, ``runs/<name>/run.rrd``; None when nothing was kept.
    """
    made = attempt_dir is not None and attempt_dir.is_dir() and any(attempt_dir.iterdir())
    if run_dir.exists():
        shutil.rmtree(run_dir)
    if not (made and keep):
        if attempt_dir is not None:
            shutil.rmtree(attempt_dir, ignore_errors=True)
        return None
    os.replace(attempt_dir, run_dir)
    recordings = sorted(run_dir.glob("*.rrd"))
    return f"{run_dir.parent.name}/{run_dir.name}/{recordings[0].name}" if recordings else None


def worker_died_record(task: dict, exc: BaseException) -> dict:
    """The ``infrastructure`` error record of a task whose worker process died."""
    record = copy.deepcopy(task["record"])
    mark_failed(record, ErrorClass.INFRASTRUCTURE, f"worker process died: {exc!r}")
    record.update(wall_s=None, recording=None)
    return record


def make_task(
    spec: ScenarioSpec,
    sha256: str,
    seed: int,
    selector: str | None,
    run_index: int,
    index: int,
    run_fn: str,
    runs_dir: Path,
    mode: str,
) -> dict:
    """What a worker needs to fly one run (`execute_run`), drawn when it is queued.

    A run whose dispersed values the spec does not allow gets its ``input`` error
    record at once (``failed``) instead of a ``run_spec``.
    """
    name = run_name(selector, run_index)
    head = record_head(spec, seed, selector, run_index, index, sha256)
    run_dir = runs_dir / name
    task = {
        "name": name,
        "record": head,
        "run_fn": run_fn,
        "run_dir": str(run_dir),
        "attempt_dir": str(temp_name(run_dir)) if mode != "none" else None,
        "terrain_seed": head["run_seed"]["terrain_seed"],
        "truth": truth_of(spec, head["dispersion"]),
    }
    try:
        run_spec = apply_dispersion(spec, seed, head["dispersion"], f"run {run_index}")
    except InputError as e:
        failed = copy.deepcopy(head)
        mark_failed(failed, ErrorClass.INPUT, str(e))
        failed.update(wall_s=None, recording=None)
        task["failed"] = failed
        return task
    if selector is not None:
        run_spec = updated(run_spec, {"hda": {"selector": selector}}, "--selectors")
    task["run_spec"] = run_spec.model_dump(mode="json")
    return task


def fresh_attempt(task: dict) -> dict:
    """The task with a new attempt folder (the old one, a dead worker's, removed)."""
    if not task.get("attempt_dir"):
        return task
    shutil.rmtree(task["attempt_dir"], ignore_errors=True)
    return {**task, "attempt_dir": str(temp_name(Path(task["run_dir"])))}
