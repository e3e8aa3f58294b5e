"""A campaign's run records: their fields, their checks, and their failed form.

A record is one run's JSON file, ``DIR/runs/<name>.json`` (`sim.campaign.store`): the
head the campaign fixes before the run flies (`record_head`: indices, seeds, dispersed
values) and the outcome (``success``, ``failure_modes``, the run's ``summary``, or an
``error``). A run that failed has ``sim_error`` and an ``error_class`` (`ErrorClass`):

- ``run``: the run function raised: the run's own outcome for its seed (a numerical
  failure, a bug that this world triggers). Kept on resume, like a landing failure;
  ``retry_errors`` (``lander mc --retry-errors``) flies it again.
- ``input``: the run function raised `InputError` (say, a model file that does not
  load) or the run's dispersed values are out of range. Flown again on resume.
- ``infrastructure``: not the run's doing: its worker process died, the worker could
  not set the run up (import, spec), or the machine failed it (``MemoryError``,
  ``OSError``: memory, disk, file handles). Flown again on resume.

A record without ``error_class`` (written before there was one) counts as
infrastructure.
"""

from __future__ import annotations

import re
from enum import StrEnum

from sim.campaign.dispersions import dispersion_values
from sim.harness.judge import FailureMode
from sim.scenario import ScenarioSpec

RECORD_SCHEMA_VERSION = 1


class ErrorClass(StrEnum):
    """Why a run is ``sim_error`` (the module docstring says which are flown again)."""

    RUN = "run"
    INPUT = "input"
    INFRASTRUCTURE = "infrastructure"


ERROR_CLASSES = tuple(ErrorClass)

_NONE = type(None)
# A record's keys and their JSON types; then those that older records lack (a kept
# recording was not named before ``recording``; ``error_class`` is newer still).
RECORD_FIELDS: dict[str, tuple[type, ...]] = {
    "schema_version": (int,),
    "index": (int,),
    "run_index": (int,),
    "selector": (str,),
    "campaign_seed": (int,),
    "scenario_sha256": (str,),
    "run_seed": (dict,),
    "dispersion": (dict,),
    "hda_latency_measured": (bool,),
    "success": (bool,),
    "failure_modes": (list,),
    "summary": (dict, _NONE),
    "error": (str, _NONE),
    "wall_s": (int, float, _NONE),
}
OPTIONAL_RECORD_FIELDS: dict[str, tuple[type, ...]] = {
    "recording": (str, _NONE),
    "error_class": (str, _NONE),
}
_RUN_SEED_FIELDS = {"seed": (int,), "run_index": (int,), "terrain_seed": (int, _NONE)}
_RECORDING_PATTERN = re.compile(r"runs/([A-Za-z0-9_-]+)/[A-Za-z0-9_-][A-Za-z0-9_.-]*\.rrd")


def is_json_type(value, types: tuple[type, ...]) -> bool:
    """``isinstance`` where a bool is not an int (JSON's true is no number)."""
    if isinstance(value, bool):
        return bool in types
    return isinstance(value, types)


def _short(value, chars: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= chars else text[: chars - 3] + "..."


def record_problem(record, expected: dict | None = None, name: str | None = None) -> str | None:
    """What is wrong with a run record, in a few words; None when nothing is.

    Checks the shape (`RECORD_FIELDS` and `OPTIONAL_RECORD_FIELDS`: keys and types,
    ``run_seed``'s keys, the schema version, ``error_class``), that outcome, summary and
    error agree, and, given ``expected``, that the record belongs to the campaign: each
    key of ``expected`` (the campaign's record head for this run, see `record_head`)
    must be equal.

    Args:
        record: the record as read from JSON (anything).
        expected: the fields this campaign gives the run; None checks the shape only.
        name: the run's name (``3``, ``hda-3``): a kept recording must lie in its folder.
    """
    if not isinstance(record, dict):
        return f"not a JSON object ({type(record).__name__})"
    for key, types in RECORD_FIELDS.items():
        if key not in record:
            return f"no {key}"
        if not is_json_type(record[key], types):
            return f"{key} is a {type(record[key]).__name__}"
    for key, types in OPTIONAL_RECORD_FIELDS.items():
        if key in record and not is_json_type(record[key], types):
            return f"{key} is a {type(record[key]).__name__}"
    if record["schema_version"] != RECORD_SCHEMA_VERSION:
        return f"schema_version {record['schema_version']}, not {RECORD_SCHEMA_VERSION}"
    for key, types in _RUN_SEED_FIELDS.items():
        if not is_json_type(record["run_seed"].get(key, ...), types):
            return f"run_seed.{key} missing or of the wrong type"
    if not all(isinstance(m, str) for m in record["failure_modes"]):
        return "failure_modes holds a non-string"
    error_class = record.get("error_class")
    if error_class is not None and error_class not in ERROR_CLASSES:
        return f"error_class {_short(error_class)}"
    summary = record["summary"]
    if record["error"] is None:
        if summary is None or error_class is not None:
            return "neither a summary nor an error"
        if not isinstance(summary.get("success"), bool) or summary["success"] != record["success"]:
            return "success differs from the summary's"
        if summary.get("failure_modes", []) != record["failure_modes"]:
            return "failure_modes differ from the summary's"
    elif (
        summary is not None
        or record["success"]
        or record["failure_modes"] != [FailureMode.SIM_ERROR]
    ):
        return "an error with an outcome"
    recording = record.get("recording")
    if recording is not None:
        match = _RECORDING_PATTERN.fullmatch(recording)
        if match is None or (name is not None and match.group(1) != name):
            return f"recording {_short(recording)} is not in the run's folder"
    for key, want in (expected or {}).items():
        if record.get(key) != want:
            return (
                f"not from this campaign: {key} is {_short(record.get(key))}, "
                f"this campaign's is {_short(want)}"
            )
    return None


def run_name(selector: str | None, run_index: int) -> str:
    """File stem of a run's record: ``<run_index>`` or ``<selector>-<run_index>``."""
    return f"{run_index}" if selector is None else f"{selector}-{run_index}"


def record_head(
    spec: ScenarioSpec,
    seed: int,
    selector: str | None,
    run_index: int,
    index: int,
    sha256: str | None = None,
) -> dict:
    """The fields of run ``run_index``'s record that the campaign fixes before it flies.

    Args:
        spec: the campaign's scenario.
        seed: the campaign seed.
        selector: the selector flown (None: the scenario's own).
        run_index: the run index.
        index: the record index (`sim.campaign.store.planned_runs`).
        sha256: ``spec.sha256()`` when the caller has it already.
    """
    values, terrain_seed = dispersion_values(spec, seed, run_index)
    return {
        "schema_version": RECORD_SCHEMA_VERSION,
        "index": index,
        "run_index": run_index,
        "selector": selector or spec.hda.selector,
        "campaign_seed": int(seed),
        "scenario_sha256": sha256 or spec.sha256(),
        "run_seed": {"seed": int(seed), "run_index": run_index, "terrain_seed": terrain_seed},
        "dispersion": values,
        "hda_latency_measured": spec.hda.latency_s is None and "hda_latency_s" not in values,
    }


def flown_again(record: dict, retry_errors: bool) -> bool:
    """Whether a valid record's run is flown again on resume (module docstring)."""
    if record["error"] is None:
        return False
    return retry_errors or record.get("error_class") != ErrorClass.RUN


def mark_failed(record: dict, error_class: ErrorClass, error: str) -> None:
    """Make ``record`` the ``sim_error`` record of a run that failed with ``error``."""
    record.update(
        success=False,
        failure_modes=[FailureMode.SIM_ERROR],
        summary=None,
        error=error,
        error_class=error_class,
    )


# Wall-clock fields of a record and of `sim.harness.runner` summaries (latency_s is handled
# apart: it is wall-clock only when measured).
_WALL_KEYS = frozenset({"wall_s", "wall_timings_s", "compute_s", "max_solve_s"})


def comparable_record(record: dict) -> dict:
    """The record without wall-clock fields, for comparing runs across executors/restarts.

    Drops ``wall_s``, every key ending in ``_wall_s``, ``guidance.max_solve_s``, and
    ``hda.latency_s`` when it was measured (not fixed by the scenario or a dispersion).
    """

    def strip(node):
        if isinstance(node, dict):
            return {
                k: strip(v)
                for k, v in node.items()
                if k not in _WALL_KEYS and not k.endswith("_wall_s")
            }
        if isinstance(node, list):
            return [strip(v) for v in node]
        return node

    out = strip(record)
    summary = out.get("summary") or {}
    if isinstance(summary.get("guidance"), dict):
        summary["guidance"].pop("max_solve_s", None)
    if record.get("hda_latency_measured") and isinstance(summary.get("hda"), dict):
        summary["hda"].pop("latency_s", None)
    return out
