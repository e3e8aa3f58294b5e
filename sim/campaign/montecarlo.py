"""Monte Carlo campaigns: dispersed runs, resumable results, comparison of selectors.

A campaign flies ``n_runs`` dispersed runs of one scenario (for each selector when
comparing selectors) and keeps everything in one folder ``DIR``:

- ``DIR/campaign.json``: the scenario (and its sha256), ``n_runs``, ``seed``,
  ``selectors`` and ``run_fn``. A campaign started again on the same ``DIR`` skips the
  runs that are already there; one made from a different scenario, seed, selector list
  or run function is refused (`InputError`).
- ``DIR/.lock``: one campaign per folder at a time. A campaign holds an exclusive
  ``fcntl.flock`` on it for its whole life (the file names the holder: pid, host, start
  time); a second campaign on the folder is refused (`InputError`, exit 2). The lock
  goes with the process, however it ends. (``flock`` is local: two machines sharing
  ``DIR`` over NFS are not kept apart.)
- ``DIR/runs/<run_index>.json`` (no selectors given) or
  ``DIR/runs/<selector>-<run_index>.json`` (``selectors=[...]``): one record per run,
  written atomically by the campaign process when the run ends. Record ``index`` is
  ``run_index`` without selectors and ``selector_position * n_runs + run_index`` with
  them, so it is unique.
- ``DIR/runs/<name>/run.rrd``: the run's recording, kept as ``record`` says:
  ``failures`` (the default) keeps failed runs' recordings only, ``all`` every one,
  ``none`` records nothing. A kept recording is named in the record (``recording``,
  relative to ``DIR``). Each attempt flies into its own hidden folder
  ``DIR/runs/.<name>.<random>.tmp/`` (``run_fn``'s ``out_dir``), which the campaign
  process makes ``DIR/runs/<name>/`` when kept and removes otherwise.
- ``DIR/results.parquet``: one flat row per record, rebuilt from the run files; its
  schema metadata holds the scenario sha256, the package version and each column's unit.
- ``DIR/report.html``: the self-contained report (`sim.campaign.report.write_report`).

Resuming. Every record found is checked (`record_problem`): its shape (keys and types)
and that it belongs to this campaign (scenario sha256, seed, index, selector, run seeds
and dispersed values as this campaign draws them). One that fails is moved to
``DIR/runs/.invalid/`` and its run flown again; it never reaches the results. A run
that failed has ``sim_error`` and an ``error_class``:

- ``run``: the run function raised: the run's own outcome for its seed (a numerical
  failure, a bug that this world triggers). Kept on resume, like a landing failure;
  ``retry_errors`` (``lander mc --retry-errors``) flies it again.
- ``input``: the run function raised `InputError` (say, a model file that does not
  load) or the run's dispersed values are out of range. Flown again on resume.
- ``infrastructure``: not the run's doing: its worker process died, the worker could
  not set the run up (import, spec), or the machine failed it (``MemoryError``,
  ``OSError``: memory, disk, file handles). Flown again on resume.

A record without ``error_class`` (written before there was one) counts as
infrastructure. A campaign whose first runs (three, or all when fewer) all fail with
the same input error stops with that error (exit 2).

Stopping. SIGINT and SIGTERM stop a campaign cleanly: queued runs are cancelled, the
worker processes killed, attempt folders removed, and `CampaignInterrupted` raised
(``lander mc`` prints how to resume and exits 130 or 143). Worker processes also die
with the campaign process when it is killed (`sim.campaign.executors.die_with_parent`).

Budgets. ``n_runs`` is at most `MAX_RUNS` per selector; dispersions are drawn run by
run as runs are queued (never all at once), and at most two runs per worker wait in
the queue. Local workers (``workers``, ``dask_local``) are capped at the CPU count
(`sim.campaign.executors.usable_cpus`; said on stderr). Reading a campaign (`load_campaign`, the report) costs memory for the
records present only, whatever ``n_runs`` says.

Pre-flight (`preflight`): before anything is written, the dispersions (every uniform
range at both ends, the first `PREFLIGHT_RUNS` runs' draws), the files the scenario
names (`sim.scenario.check_files`), the run function and the HDA selector (built once,
which loads its model) are checked; bad input raises `InputError`.

Each run's dispersions come from the campaign seed and the run index alone (the
``dispersion`` stream of `sim.seeding.run_streams`), so the same run index gets the same
dispersed world under every selector, alone or inside a campaign, on any executor.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import copy
import fcntl
import importlib
import json
import os
import re
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from sim.atomic import TMP_SUFFIX, atomic_write_bytes, atomic_write_json, temp_name
from sim.campaign.executors import (
    InProcessExecutor,
    make_executor,
    one_thread_per_library,
    usable_cpus,
    worker_slots,
)
from sim.campaign.stats import success_table
from sim.errors import InputError
from sim.harness.judge import FailureMode
from sim.scenario import ScenarioSpec, check_files, updated
from sim.seeding import run_streams

DEFAULT_RUN_FN = "sim.harness.runner:run_one"
# Run functions by their names before `sim` was split into packages (2026-12).
LEGACY_RUN_FNS = {"sim.runner:run_one": DEFAULT_RUN_FN}
RECORD_SCHEMA_VERSION = 1
SELECTORS = ("ils", "oracle", "hda")
# Which runs keep their recording (``run_campaign(record=...)``, ``lander mc --record``).
RECORD_MODES = ("failures", "all", "none")
# Why a run is ``sim_error`` (the module docstring says which are flown again).
ERROR_CLASSES = ("run", "input", "infrastructure")
PACKAGE = "lunar-hda-testbed"
# The most runs per selector a campaign may plan (``lander mc -n``).
MAX_RUNS = 1_000_000
# Pre-flight draws the dispersions of this many first runs.
PREFLIGHT_RUNS = 1000
# A campaign stops when its first runs (this many, or all when fewer) fail with one input error.
INPUT_ERROR_STOP_RUNS = 3
LOCK_NAME = ".lock"
INVALID_DIR = ".invalid"
# Invalid records named one by one on stderr; the rest are counted.
_INVALID_NOTES = 10
# Longest scenario-name part of a default campaign folder name.
_SLUG_MAX_CHARS = 64
# The signals that stop a campaign cleanly, and the exit status each gives.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
# DESIGN.md section 5, in its order; parquet gets one bool column per mode.
FAILURE_MODES = tuple(FailureMode)  # the order of the report's columns
# Seeds drawn for per-run terrains stay below 2**32 so they read well in tables.
_TERRAIN_SEED_LIMIT = 2**32

# Where each dispersion lands in the run spec, to name the dispersion key when a
# dispersed value is out of the spec's range.
_DISPERSION_TARGETS = {
    ("approach", "position_m"): "dispersions.position_sigma_m",
    ("approach", "velocity_mps"): "dispersions.velocity_sigma_mps",
    ("navigation", "position_bias_m"): "dispersions.nav_position_bias_sigma_m",
    ("navigation", "position_noise_m"): "dispersions.nav_position_noise_m",
    ("lighting", "sun_elevation_deg"): "dispersions.sun_elevation_deg",
    ("lighting", "sun_azimuth_deg"): "dispersions.sun_azimuth_deg",
    ("terrain", "rocks"): "dispersions.rock_abundance_k",
    ("terrain", "craters"): "dispersions.crater_density_scale",
    ("lander", "thrust_max_N"): "dispersions.thrust_error_sigma",
    ("lander", "isp_s"): "dispersions.isp_error_sigma",
    ("lander", "dry_mass_kg"): "dispersions.mass_error_sigma_kg",
    ("hda", "latency_s"): "dispersions.hda_latency_s",
}
# The uniform dispersions: (dispersions key, value key).
_UNIFORM = (
    "sun_elevation_deg",
    "sun_azimuth_deg",
    "rock_abundance_k",
    "crater_density_scale",
    "hda_latency_s",
)


# Wall-clock fields of a record and of `sim.harness.runner` summaries (latency_s is handled
# apart: it is wall-clock only when measured).
_WALL_KEYS = frozenset({"wall_s", "wall_timings_s", "compute_s", "max_solve_s"})


class CampaignInterrupted(KeyboardInterrupt):
    """A campaign stopped by SIGINT or SIGTERM, cleanly (nothing partial left).

    Attributes:
        signum: the signal.
        exit_status: 128 + signum (130 for SIGINT, 143 for SIGTERM).
        recorded: records present when it stopped (set by `run_campaign`).
        planned: records the campaign plans.
    """

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.exit_status = 128 + self.signum
        self.recorded: int | None = None
        self.planned: int | None = None
        super().__init__(f"stopped by {signal.Signals(self.signum).name}")


class RunsInputError(InputError):
    """The first runs of a campaign all failed with the same input error (exit 2)."""

    def __init__(self, error: str, runs: int):
        self.error = " ".join(str(error).split())
        self.runs = runs
        super().__init__("", "", self.error)

    def __str__(self) -> str:
        return f"{self.error} (the first {self.runs} runs all failed with it)"


def _note(message: str) -> None:
    """One line for the person running the campaign (stderr)."""
    print(f"lander: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- dispersions
def _uniform(u: float, bounds: tuple[float, float]) -> float:
    low, high = bounds
    return float(low + u * (high - low))


def check_dispersions(spec: ScenarioSpec) -> None:
    """Reject dispersion ranges that are reversed (low above high).

    Raises:
        InputError: naming the dispersion key.
    """
    d = spec.dispersions
    for key in _UNIFORM:
        bounds = getattr(d, key)
        if bounds is not None and bounds[0] > bounds[1]:
            raise InputError(
                spec.name, f"dispersions.{key}", f"range low {bounds[0]} is above high {bounds[1]}"
            )


def dispersion_values(
    spec: ScenarioSpec, campaign_seed: int, index: int
) -> tuple[dict[str, Any], int | None]:
    """The dispersed values of run ``index`` and its terrain seed (cheap: no spec built).

    Sigmas are 1-sigma Gaussian, ranges uniform. Offsets (``*_offset_*``, ``*_bias_*``,
    ``mass_error_kg``) add to the scenario's nominal values; thrust and Isp errors are
    relative.

    Returns:
        (values, terrain_seed): the values flat, only the dispersions that are on; the
        terrain seed (None: the terrain of ``campaign_seed``, shared by all runs of a
        'fixed'-terrain campaign).
    """
    d = spec.dispersions
    rng = run_streams(campaign_seed, index).dispersion
    # Every variate is drawn, in a fixed order, whether or not its dispersion is on, so
    # switching one dispersion on or off never changes the values of another.
    z_position = rng.standard_normal(3)
    z_velocity = rng.standard_normal(3)
    z_nav_bias = rng.standard_normal(3)
    u_sun_elevation, u_sun_azimuth, u_rocks, u_craters, u_latency = rng.random(5)
    z_thrust, z_isp, z_mass = rng.standard_normal(3)
    terrain_draw = int(rng.integers(0, _TERRAIN_SEED_LIMIT))

    values: dict[str, Any] = {}
    axes = ("x", "y", "z")
    if any(s > 0 for s in d.position_sigma_m):
        for a, s, z in zip(axes, d.position_sigma_m, z_position, strict=True):
            values[f"position_offset_{a}_m"] = float(s * z)
    if any(s > 0 for s in d.velocity_sigma_mps):
        for a, s, z in zip(axes, d.velocity_sigma_mps, z_velocity, strict=True):
            values[f"velocity_offset_{a}_mps"] = float(s * z)
    if d.nav_position_bias_sigma_m > 0:
        for a, z in zip(axes, z_nav_bias, strict=True):
            values[f"nav_position_bias_{a}_m"] = float(d.nav_position_bias_sigma_m * z)
    if d.nav_position_noise_m is not None:
        # A level, not a draw: the noise itself comes from the run's navigation stream.
        values["nav_position_noise_m"] = float(d.nav_position_noise_m)
    uniform = {
        "sun_elevation_deg": u_sun_elevation,
        "sun_azimuth_deg": u_sun_azimuth,
        "rock_abundance_k": u_rocks,
        "crater_density_scale": u_craters,
    }
    for key, u in uniform.items():
        if getattr(d, key) is not None:
            values[key] = _uniform(u, getattr(d, key))
    # Vehicle errors belong to the truth only: guidance keeps flying the nominal vehicle.
    # They reach the run function as ``truth`` (see `truth_of`), not through the spec.
    if d.thrust_error_sigma > 0:
        values["thrust_error"] = float(d.thrust_error_sigma * z_thrust)
    if d.isp_error_sigma > 0:
        values["isp_error"] = float(d.isp_error_sigma * z_isp)
    if d.mass_error_sigma_kg > 0:
        values["mass_error_kg"] = float(d.mass_error_sigma_kg * z_mass)
    if d.hda_latency_s is not None:
        values["hda_latency_s"] = _uniform(u_latency, d.hda_latency_s)
    terrain_seed = None
    if d.terrain_seed == "per_run":
        terrain_seed = terrain_draw
        values["terrain_seed"] = terrain_seed
    return values, terrain_seed


def apply_dispersion(
    spec: ScenarioSpec, campaign_seed: int, values: dict[str, Any], where: str
) -> ScenarioSpec:
    """The spec to fly with dispersed ``values`` (from `dispersion_values`).

    Args:
        where: names the values in an error (``"run 7"``).

    Raises:
        InputError: naming the dispersion key, when a value falls outside what the spec
            allows.
    """
    data = spec.model_dump()
    data["seed"] = int(campaign_seed)
    axes = ("x", "y", "z")

    def shifted(nominal, prefix, unit):
        return tuple(v + values[f"{prefix}_{a}_{unit}"] for v, a in zip(nominal, axes, strict=True))

    if "position_offset_x_m" in values:
        data["approach"]["position_m"] = shifted(spec.approach.position_m, "position_offset", "m")
    if "velocity_offset_x_mps" in values:
        data["approach"]["velocity_mps"] = shifted(
            spec.approach.velocity_mps, "velocity_offset", "mps"
        )
    if "nav_position_bias_x_m" in values:
        data["navigation"]["position_bias_m"] = shifted(
            spec.navigation.position_bias_m, "nav_position_bias", "m"
        )
    if "nav_position_noise_m" in values:
        data["navigation"]["position_noise_m"] = values["nav_position_noise_m"]
    if "sun_elevation_deg" in values:
        data["lighting"]["sun_elevation_deg"] = values["sun_elevation_deg"]
    if "sun_azimuth_deg" in values:
        data["lighting"]["sun_azimuth_deg"] = values["sun_azimuth_deg"]
    if "rock_abundance_k" in values:
        data["terrain"]["rocks"]["abundance_k"] = values["rock_abundance_k"]
    if "crater_density_scale" in values:
        data["terrain"]["craters"]["density_scale"] = values["crater_density_scale"]
    if "hda_latency_s" in values:
        data["hda"]["latency_s"] = values["hda_latency_s"]
    try:
        return ScenarioSpec.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = tuple(str(x) for x in err["loc"])
        key = next(
            (k for target, k in _DISPERSION_TARGETS.items() if loc[: len(target)] == target),
            "dispersions",
        )
        raise InputError(
            spec.name, key, f"{where}: dispersed {'.'.join(loc)}: {err['msg']}"
        ) from None


def check_dispersion_ranges(spec: ScenarioSpec) -> None:
    """Check that each uniform dispersion range is flyable at both of its ends.

    Raises:
        InputError: naming the dispersion key whose range end the spec does not allow.
    """
    check_dispersions(spec)
    for key in _UNIFORM:
        bounds = getattr(spec.dispersions, key)
        for end in bounds or ():
            apply_dispersion(spec, spec.seed, {key: float(end)}, f"range end {end}")


def sample_run(
    spec: ScenarioSpec, campaign_seed: int, index: int
) -> tuple[ScenarioSpec, dict[str, Any], int | None]:
    """The dispersed spec of run ``index`` of a campaign seeded with ``campaign_seed``.

    Errors are applied to the world's vehicle (the spec's ``lander`` section stays the
    nominal one, the errors go to the run as its truth, `truth_of`).

    Returns:
        (run_spec, values, terrain_seed): the spec to fly (``run_fn(run_spec, index,
        terrain_seed=terrain_seed)``), the dispersed values (`dispersion_values`), and the
        run's terrain seed.

    Raises:
        InputError: when a dispersed value falls outside what the spec allows.
    """
    values, terrain_seed = dispersion_values(spec, campaign_seed, index)
    return apply_dispersion(spec, campaign_seed, values, f"run {index}"), values, terrain_seed


# --------------------------------------------------------------------------- one run
def truth_of(spec: ScenarioSpec, values: dict) -> dict:
    """The run's truth/belief differences (``sim.harness.runner.run_one``'s ``truth``)."""
    truth = {}
    if "thrust_error" in values:
        truth["thrust_scale"] = 1.0 + values["thrust_error"]
    if "isp_error" in values:
        truth["isp_s"] = spec.lander.isp_s * (1.0 + values["isp_error"])
    if "mass_error_kg" in values:
        truth["mass_offset_kg"] = values["mass_error_kg"]
    return truth


# --------------------------------------------------------------------------- one run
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
    (module docstring) and traceback, so a failing run never stops a campaign. The run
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
        _failed(record, "infrastructure", traceback.format_exc())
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
            _failed(record, "input", str(e))
        except (MemoryError, OSError):
            _failed(record, "infrastructure", traceback.format_exc())
        except Exception:  # noqa: BLE001 - any other failure of a run is that run's sim_error
            _failed(record, "run", traceback.format_exc())
    record["wall_s"] = time.perf_counter() - start_s
    record.setdefault("recording", None)
    problem = record_problem(record)
    if problem is not None:
        _failed(record, "run", f"the run function returned a malformed summary: {problem}")
    return record


def _failed(record: dict, error_class: str, error: str) -> None:
    record.update(
        success=False,
        failure_modes=["sim_error"],
        summary=None,
        error=error,
        error_class=error_class,
    )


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


# --------------------------------------------------------------------------- records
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


def _is(value, types: tuple[type, ...]) -> bool:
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
    ``run_seed``'s keys, the schema version, ``error_class``), that outcome, summary and error agree, and, given
    ``expected``, that the record belongs to the campaign: each key of ``expected``
    (the campaign's record head for this run, see `record_head`) must be equal.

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
        if not _is(record[key], types):
            return f"{key} is a {type(record[key]).__name__}"
    for key, types in OPTIONAL_RECORD_FIELDS.items():
        if key in record and not _is(record[key], types):
            return f"{key} is a {type(record[key]).__name__}"
    if record["schema_version"] != RECORD_SCHEMA_VERSION:
        return f"schema_version {record['schema_version']}, not {RECORD_SCHEMA_VERSION}"
    for key, types in _RUN_SEED_FIELDS.items():
        if not _is(record["run_seed"].get(key, ...), types):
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
    elif summary is not None or record["success"] or record["failure_modes"] != ["sim_error"]:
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
        index: the record index (`_plan`).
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


def _flown_again(record: dict, retry_errors: bool) -> bool:
    """Whether a valid record's run is flown again on resume (module docstring)."""
    if record["error"] is None:
        return False
    return retry_errors or record.get("error_class") != "run"


# --------------------------------------------------------------------------- files
def run_name(selector: str | None, run_index: int) -> str:
    """File stem of a run's record: ``<run_index>`` or ``<selector>-<run_index>``."""
    return f"{run_index}" if selector is None else f"{selector}-{run_index}"


def campaign_folder_name(scenario_name: str) -> str:
    """The default campaign folder's name, ``mc-<slug>``, safe for any scenario name.

    The slug keeps ``[A-Za-z0-9_.-]`` (any other run of characters becomes one ``_``),
    never holds ``..``, starts and ends with a letter or digit, and is at most 64
    characters; an empty one is ``scenario``. It holds no path separator, so the folder
    stays where it is put (``out/``).
    """
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", scenario_name)
    slug = re.sub(r"\.{2,}", ".", slug).strip("._-")
    slug = slug[:_SLUG_MAX_CHARS].strip("._-")
    return f"mc-{slug or 'scenario'}"


def _read_json(path: Path):
    """A file's JSON value; None when it cannot be read or parsed."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _plan(n_runs: int, selectors: tuple[str, ...] | None) -> Iterator[tuple[str | None, int, int]]:
    """(selector, run_index, record index), run-major so a partial campaign stays paired.

    A generator: a campaign's plan is never held in memory.
    """
    if selectors is None:
        yield from ((None, i, i) for i in range(n_runs))
        return
    for i in range(n_runs):
        for k, s in enumerate(selectors):
            yield s, i, k * n_runs + i


_RUN_INDEX = re.compile(r"0|[1-9][0-9]*")


def _parse_name(stem: str, n_runs: int, selectors: tuple[str, ...] | None):
    """(selector, run_index, index, selector position) of a planned run's file stem, or None."""
    if selectors is None:
        selector, digits = None, stem
    else:
        selector, sep, digits = stem.rpartition("-")
        if not sep or selector not in selectors:
            return None
    if not _RUN_INDEX.fullmatch(digits) or int(digits) >= n_runs:
        return None
    run_index = int(digits)
    position = 0 if selectors is None else selectors.index(selector)
    return selector, run_index, position * n_runs + run_index, position


def _present(runs_dir: Path, n_runs: int, selectors: tuple[str, ...] | None) -> list[tuple]:
    """The planned runs that have a record file: (selector, run_index, index, path), in plan order.

    Costs memory for the files present only.
    """
    found = []
    try:
        entries = os.scandir(runs_dir)
    except (FileNotFoundError, NotADirectoryError):
        return []
    with entries:
        for entry in entries:
            if entry.name.startswith(".") or not entry.name.endswith(".json"):
                continue
            parsed = _parse_name(entry.name[: -len(".json")], n_runs, selectors)
            if parsed is not None:
                selector, run_index, index, position = parsed
                found.append(((run_index, position), selector, run_index, index, Path(entry.path)))
    found.sort(key=lambda item: item[0])
    return [item[1:] for item in found]


def _meta_problem(meta) -> str | None:
    if not isinstance(meta, dict):
        return "missing, unreadable or not a JSON object"
    for key, types in (
        ("n_runs", (int,)),
        ("seed", (int,)),
        ("scenario_sha256", (str,)),
        ("selectors", (list, _NONE)),
    ):
        if not _is(meta.get(key, ...), types):
            return f"{key} missing or of the wrong type"
    if meta["selectors"] is not None and not all(s in SELECTORS for s in meta["selectors"]):
        return "selectors holds an unknown selector"
    return None


def _read_meta(out_dir: Path) -> dict:
    path = out_dir / "campaign.json"
    meta = _read_json(path)
    problem = _meta_problem(meta)
    if problem is not None:
        raise InputError(str(path), "", f"no campaign here: {problem}")
    return meta


def _meta_spec(meta: dict) -> ScenarioSpec | None:
    """The campaign's scenario from its ``campaign.json``; None when it cannot be rebuilt."""
    try:
        spec = ScenarioSpec.model_validate(meta.get("scenario"))
    except (ValidationError, TypeError, ValueError):
        return None
    return spec if spec.sha256() == meta["scenario_sha256"] else None


def _expected(spec: ScenarioSpec | None, meta: dict, selector, run_index: int, index: int) -> dict:
    """The record head a run of this campaign must have (less without the scenario)."""
    if spec is not None:
        return record_head(spec, meta["seed"], selector, run_index, index, meta["scenario_sha256"])
    expected = {
        "index": index,
        "run_index": run_index,
        "campaign_seed": meta["seed"],
        "scenario_sha256": meta["scenario_sha256"],
    }
    if selector is not None:
        expected["selector"] = selector
    return expected


def load_campaign(out_dir: str | Path, spec: ScenarioSpec | None = None) -> tuple[dict, list[dict]]:
    """Read a campaign folder: its ``campaign.json`` and the valid records of its planned runs.

    Records that fail `record_problem` against the campaign are left out. Costs memory
    for the records present only.

    Args:
        out_dir: the campaign folder.
        spec: the campaign's scenario (default: rebuilt from ``campaign.json``); it lets
            the dispersed values and run seeds of each record be checked too.

    Returns:
        (meta, records): records in plan order, only those that exist and are valid.

    Raises:
        InputError: when ``out_dir`` holds no campaign.
    """
    out_dir = Path(out_dir)
    meta = _read_meta(out_dir)
    if spec is None:
        spec = _meta_spec(meta)
    selectors = tuple(meta["selectors"]) if meta["selectors"] is not None else None
    records = []
    for selector, run_index, index, path in _present(out_dir / "runs", meta["n_runs"], selectors):
        record = _read_json(path)
        expected = _expected(spec, meta, selector, run_index, index)
        if record_problem(record, expected, run_name(selector, run_index)) is None:
            records.append(record)
    return meta, records


def _check_meta(out_dir: Path, meta: dict) -> bool:
    """Refuse a folder holding another campaign; True when ``campaign.json`` needs writing.

    Raises:
        InputError: naming ``campaign.json`` and the key that differs.
    """
    path = out_dir / "campaign.json"
    if not path.exists():
        return True
    old = _read_json(path)
    if _meta_problem(old) is not None:
        raise InputError(
            str(path), "", "this folder holds something that is not a campaign; use another"
        )
    if old.get("scenario_sha256") != meta["scenario_sha256"]:
        raise InputError(
            str(path),
            "scenario_sha256",
            f"this folder holds a campaign of another scenario "
            f"({str(old.get('scenario_sha256'))[:12]}, not {meta['scenario_sha256'][:12]}); "
            "use another output folder",
        )
    if old.get("run_fn") in LEGACY_RUN_FNS:  # a campaign started before `sim` had packages
        old = {**old, "run_fn": LEGACY_RUN_FNS[old["run_fn"]]}
    for key in ("seed", "selectors", "run_fn"):
        if old.get(key) != meta[key]:
            raise InputError(
                str(path),
                key,
                f"this folder holds a campaign with {key} {old.get(key)!r}, not {meta[key]!r}; "
                "use another output folder",
            )
    # n_runs may change between sessions: the campaign then grows, or reports its first n.
    return old != meta


# --------------------------------------------------------------------------- lock
def _holder(path: Path) -> str:
    """Who holds a campaign lock, from the lock file (best effort)."""
    info = _read_json(path)
    if not isinstance(info, dict):
        return "another process"
    return f"pid {info.get('pid')} on host {info.get('host')} since {info.get('started')}"


@contextmanager
def campaign_lock(out_dir: Path) -> Iterator[None]:
    """Hold ``out_dir/.lock`` (an exclusive ``flock``) for the life of the block.

    The lock file names the holder (JSON: ``pid``, ``host``, ``started``). The lock is
    the kernel's: it goes when the holder's process ends, however it ends.

    Raises:
        InputError: when another process holds it (one line naming the holder).
    """
    path = Path(out_dir) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o666)
    except OSError as e:
        raise InputError(str(path), "", f"cannot open the lock: {e.strerror or e}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(
                str(path),
                "",
                f"this campaign folder is in use by {_holder(path)}; "
                "wait for it to end or use another --out",
            ) from None
        holder = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(holder) + "\n").encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
    finally:
        os.close(fd)


class _StopSignals:
    """SIGINT and SIGTERM as `CampaignInterrupted`, held back inside `critical` sections.

    The first signal raises (at once, or when the critical section it came in ends);
    later ones are ignored while the campaign cleans up.
    """

    def __init__(self):
        self.pending: int | None = None
        self.depth = 0

    def handle(self, signum, frame) -> None:
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_IGN)
        if self.depth:
            self.pending = signum
            return
        raise CampaignInterrupted(signum)

    @contextmanager
    def critical(self) -> Iterator[None]:
        """A block that a stop signal never cuts in two (starting a worker, keeping a run)."""
        self.depth += 1
        try:
            yield
        finally:
            self.depth -= 1
        if not self.depth and self.pending is not None:
            raise CampaignInterrupted(self.pending)


@contextmanager
def _stop_on_signals() -> Iterator[_StopSignals]:
    """Install `_StopSignals` for SIGINT and SIGTERM (main thread only)."""
    stop = _StopSignals()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {s: signal.signal(s, stop.handle) for s in STOP_SIGNALS}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)


def remove_temps(out_dir: Path) -> None:
    """Remove the temporary files and attempt folders in a campaign folder.

    Call it holding the folder's lock: then none of them belongs to a live campaign.
    """
    out_dir = Path(out_dir)
    patterns = [
        (out_dir / "runs", f".*{TMP_SUFFIX}"),
        *((out_dir, f".{name}.*{TMP_SUFFIX}") for name in ("campaign.json", "results.parquet")),
        (out_dir, f".report.html.*{TMP_SUFFIX}"),
    ]
    for folder, pattern in patterns:
        for tmp in folder.glob(pattern):
            if tmp.is_dir() and not tmp.is_symlink():
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                tmp.unlink(missing_ok=True)


def _move_aside(path: Path, problem: str, noted: int) -> None:
    """Move an invalid record to ``runs/.invalid/`` and say so (the first few times)."""
    invalid = path.parent / INVALID_DIR
    invalid.mkdir(exist_ok=True)
    os.replace(path, invalid / f"{path.name}.{time.time_ns()}")
    if noted < _INVALID_NOTES:
        _note(f"{path}: invalid record ({problem}); moved to {invalid}/, its run is flown again")


# --------------------------------------------------------------------------- rows
def record_row(record: dict, failure_modes: Iterable[str] = FAILURE_MODES) -> dict:
    """One flat parquet row of a record (missing values are None)."""
    summary = record.get("summary") or {}
    touchdown = summary.get("touchdown") or {}
    site = summary.get("site") or {}
    hda = summary.get("hda") or {}
    guidance = summary.get("guidance") or {}
    position = list(touchdown.get("position_m") or []) + [None, None, None]
    modes = list(record.get("failure_modes") or [])
    row = {
        "record_index": record["index"],
        "run_index": record["run_index"],
        "selector": record.get("selector"),
        "campaign_seed": record["campaign_seed"],
        "terrain_seed": record["run_seed"].get("terrain_seed"),
        "success": bool(record.get("success")),
        "failure_modes": ",".join(modes),
    }
    for mode in failure_modes:
        row[f"fm_{mode}"] = mode in modes
    row.update(
        {
            "touchdown_x_m": position[0],
            "touchdown_y_m": position[1],
            "touchdown_time_s": touchdown.get("time_s"),
            "vertical_speed_mps": touchdown.get("vertical_speed_mps"),
            "horizontal_speed_mps": touchdown.get("horizontal_speed_mps"),
            "tilt_deg": touchdown.get("tilt_deg"),
            "miss_distance_m": site.get("miss_distance_m"),
            "distance_from_ils_m": site.get("distance_from_ils_m"),
            "truly_safe": site.get("truly_safe"),
            "fuel_used_kg": guidance.get("fuel_used_kg"),
            "hda_latency_s": hda.get("latency_s"),
            "wall_s": record.get("wall_s"),
            "recording": record.get("recording"),
        }
    )
    for key, value in (record.get("dispersion") or {}).items():
        row[f"disp_{key}"] = value
    return row


# Column name endings and their units (SI; degrees only in _deg columns).
_UNIT_SUFFIXES = (("_mps", "m/s"), ("_deg", "deg"), ("_kg", "kg"), ("_m", "m"), ("_s", "s"))


def column_unit(name: str) -> str:
    """The unit of a results column, from its name's ending; ``""`` when it has none."""
    return next((unit for suffix, unit in _UNIT_SUFFIXES if name.endswith(suffix)), "")


def package_version() -> str:
    """The installed version of this package (``"unknown"`` when it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(PACKAGE)
    except PackageNotFoundError:
        return "unknown"


def write_parquet(records: list[dict], path: Path, meta: dict | None = None) -> None:
    """Write ``results.parquet`` (one row per record, no index column) atomically.

    The schema metadata holds ``scenario_name``, ``scenario_sha256``, ``seed``,
    ``n_runs`` (from the campaign's ``meta``), ``package_version`` and ``units`` (JSON:
    column -> unit, ``""`` for columns without one).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    seen = {m for r in records for m in r.get("failure_modes") or []}
    modes = list(FAILURE_MODES) + sorted(seen - set(FAILURE_MODES))
    rows = [record_row(r, modes) for r in records]
    table = (
        pa.Table.from_pylist(rows) if rows else pa.table({"record_index": pa.array([], pa.int64())})
    )
    meta = meta or {}
    metadata = {
        "scenario_name": str(meta.get("scenario_name", "")),
        "scenario_sha256": str(meta.get("scenario_sha256", "")),
        "seed": json.dumps(meta.get("seed")),
        "n_runs": json.dumps(meta.get("n_runs")),
        "package_version": package_version(),
        "units": json.dumps({name: column_unit(name) for name in table.column_names}),
    }
    table = table.replace_schema_metadata(metadata)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(path, sink.getvalue().to_pybytes())


# --------------------------------------------------------------------------- campaign
@dataclass
class CampaignResult:
    """What a campaign produced (the files in ``out_dir`` hold the same)."""

    out_dir: Path
    scenario_name: str
    n_runs: int
    seed: int
    selectors: tuple[str, ...]
    records: list[dict]
    resumed_runs: int = 0
    wall_s: float = 0.0
    report_path: Path | None = None
    table: list[dict] = field(default_factory=list)


def eta_s(elapsed_s: float, completed: int, remaining: int, parallel: int) -> float | None:
    """Seconds left to fly ``remaining`` runs, from the mean run time so far.

    ``completed`` runs ended in ``elapsed_s`` on ``parallel`` workers. While no more
    runs than workers have ended, they flew side by side, each taking about
    ``elapsed_s``; later each worker has flown ``completed / parallel`` runs in
    ``elapsed_s``. The remaining runs share the workers the same way.

    Returns:
        None until a run has ended (no estimate yet); 0.0 when nothing remains.
    """
    if remaining <= 0:
        return 0.0
    if completed < 1:
        return None
    parallel = max(1, parallel)
    mean_run_s = elapsed_s * min(completed, parallel) / completed
    return remaining * mean_run_s / min(parallel, remaining)


class Eta:
    """A steady time to go: re-estimated as each run ends, counting down in between.

    Args:
        remaining: runs this session has to fly.
        parallel: runs flown at the same time (the number of workers).
        start_s: when the session started (a `time.monotonic` reading).
    """

    def __init__(self, remaining: int, parallel: int, start_s: float):
        self.remaining = remaining
        self.parallel = parallel
        self.start_s = start_s
        self.completed = 0
        self.finish_s: float | None = start_s if remaining <= 0 else None

    def run_ended(self, now_s: float) -> None:
        """Count one ended run and re-estimate the finish time."""
        self.completed += 1
        self.remaining = max(0, self.remaining - 1)
        left_s = eta_s(now_s - self.start_s, self.completed, self.remaining, self.parallel)
        self.finish_s = None if left_s is None else now_s + left_s

    def left_s(self, now_s: float) -> float | None:
        """Seconds to go at ``now_s`` (None before the first run ended)."""
        return None if self.finish_s is None else max(0.0, self.finish_s - now_s)


def format_eta(left_s: float | None) -> str:
    """``ETA h:mm:ss``, or ``ETA --`` while there is no estimate."""
    if left_s is None:
        return "ETA --"
    total_s = int(round(left_s))
    return f"ETA {total_s // 3600}:{total_s // 60 % 60:02d}:{total_s % 60:02d}"


class _Progress:
    """A rich progress bar with a steady ETA and running success rates.

    Silent when off or when stderr is not a terminal.

    Args:
        counts: selector -> [successes, runs] of the records already there.
    """

    def __init__(self, enabled: bool, total: int, counts: dict, selectors, parallel: int):
        self.selectors = selectors
        self.counts = {s: [0, 0] for s in selectors}  # selector -> [successes, runs]
        for s, (k, n) in counts.items():
            c = self.counts.setdefault(s, [0, 0])
            c[0] += k
            c[1] += n
        done = sum(n for _, n in counts.values())
        self.eta = Eta(total - done, parallel, time.monotonic())
        self.bar = None
        if enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                ProgressColumn,
                TextColumn,
                TimeElapsedColumn,
            )
            from rich.text import Text

            eta = self.eta

            class EtaColumn(ProgressColumn):
                def render(self, task):
                    return Text(
                        format_eta(eta.left_s(time.monotonic())), style="progress.remaining"
                    )

            self.bar = Progress(
                TextColumn("runs"),
                BarColumn(bar_width=20),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                EtaColumn(),
                TextColumn("{task.fields[rates]}"),
                console=Console(file=sys.stderr),
            )
            self.task = self.bar.add_task("runs", total=total, completed=done, rates=self._rates())
            self.bar.start()

    def _count(self, record):
        c = self.counts.setdefault(record.get("selector"), [0, 0])
        c[0] += bool(record.get("success"))
        c[1] += 1

    def _rates(self) -> str:
        rates = [f"{s} {100 * k / n:.0f}%" if n else f"{s} -" for s, (k, n) in self.counts.items()]
        return "success " + " ".join(rates)

    def add(self, record):
        self._count(record)
        self.eta.run_ended(time.monotonic())
        if self.bar is not None:
            self.bar.update(self.task, advance=1, rates=self._rates())

    def close(self):
        if self.bar is not None:
            self.bar.stop()


def _worker_died_record(task: dict, exc: BaseException) -> dict:
    record = copy.deepcopy(task["record"])
    _failed(record, "infrastructure", f"worker process died: {exc!r}")
    record.update(wall_s=None, recording=None)
    return record


class _InputErrorStop:
    """Stops a campaign whose first ``runs`` runs all fail with one input error."""

    def __init__(self, runs: int):
        self.runs = runs
        self.errors: list[str | None] = []

    def check(self, record: dict) -> None:
        if len(self.errors) >= self.runs:
            return
        self.errors.append(record["error"] if record.get("error_class") == "input" else None)
        first = self.errors[0]
        if len(self.errors) == self.runs and first is not None:
            if all(e == first for e in self.errors):
                raise RunsInputError(first.splitlines()[0], self.runs)


def _make_task(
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
        _failed(failed, "input", str(e))
        failed.update(wall_s=None, recording=None)
        task["failed"] = failed
        return task
    if selector is not None:
        run_spec = updated(run_spec, {"hda": {"selector": selector}}, "--selectors")
    task["run_spec"] = run_spec.model_dump(mode="json")
    return task


def _fresh_attempt(task: dict) -> dict:
    """The task with a new attempt folder (the old one, a dead worker's, removed)."""
    if not task.get("attempt_dir"):
        return task
    shutil.rmtree(task["attempt_dir"], ignore_errors=True)
    return {**task, "attempt_dir": str(temp_name(Path(task["run_dir"])))}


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


def _fly(tasks: Iterator[dict], finish, workers: int, scheduler, dask_local, critical) -> None:
    """Fly every task, each record handed to ``finish(task, record)`` as its run ends.

    ``critical`` makes a block that stop signals do not cut (`_StopSignals.critical`).
    """
    lost: list[tuple[dict, BaseException]] = []
    while True:
        with make_executor(workers, scheduler, dask_local) as executor:

            def depth(executor=executor):
                return 2 * worker_slots(executor, dask_local or workers)

            if not _drain(executor, tasks, depth, finish, lost, critical):
                break
    # A dying local worker breaks the whole pool, failing innocent queued runs too:
    # fly each lost run again alone, so only the run that kills its worker is blamed.
    # (dask retries a task on a fresh worker itself and fails only the guilty one.)
    for task, exc in lost:
        if scheduler or dask_local or workers == 0:
            finish(task, _worker_died_record(task, exc))
            continue
        task = _fresh_attempt(task)
        with make_executor(workers=1) as executor:
            try:
                with critical():
                    future = executor.submit(execute_run, task)
                record = future.result()
            except Exception as e:  # noqa: BLE001
                record = _worker_died_record(task, e)
        finish(task, record)


def _resume(
    runs_dir: Path,
    spec: ScenarioSpec,
    meta: dict,
    selectors: tuple[str, ...] | None,
    retry_errors: bool,
) -> tuple[set[str], dict]:
    """Check the records there: the runs to skip, and their success counts per selector.

    Invalid records are moved aside (`_move_aside`); runs whose record says they are to
    be flown again (`_flown_again`) are not skipped.
    """
    skip: set[str] = set()
    counts: dict[str, list[int]] = {}
    invalid = 0
    for selector, run_index, index, path in _present(runs_dir, meta["n_runs"], selectors):
        name = run_name(selector, run_index)
        record = _read_json(path)
        problem = record_problem(record, _expected(spec, meta, selector, run_index, index), name)
        if problem is not None:
            _move_aside(path, problem, invalid)
            invalid += 1
            continue
        if _flown_again(record, retry_errors):
            continue
        skip.add(name)
        c = counts.setdefault(record["selector"], [0, 0])
        c[0] += record["success"]
        c[1] += 1
    if invalid > _INVALID_NOTES:
        _note(f"{invalid} invalid records in all moved to {runs_dir / INVALID_DIR}/")
    return skip, counts


def _capped(option: str, value: int | None) -> int | None:
    """``value`` at most the CPU count (`usable_cpus`); says so on stderr when it caps."""
    cpus = usable_cpus()
    if value is not None and value > cpus:
        _note(f"{option} {value} capped at {cpus}, the CPU count")
        return cpus
    return value


def preflight(
    spec: ScenarioSpec,
    n_runs: int,
    seed: int,
    selectors: Iterable[str] | None = None,
    run_fn: str = DEFAULT_RUN_FN,
    scenario_file: str | None = None,
) -> None:
    """Check what a campaign's runs will load, before anything is written.

    The dispersions (reversed ranges, each uniform range at both ends, the draws of the
    first `PREFLIGHT_RUNS` runs), the files the scenario names (DEM, and whatever
    `sim.scenario.check_files` checks), the run function, and, when the HDA flies, its
    selector, built once (which loads its model).

    Args:
        scenario_file: names the scenario in errors (default: the scenario's name).

    Raises:
        InputError: one line naming the file and the key.
    """
    check_dispersion_ranges(spec)
    for index in range(min(n_runs, PREFLIGHT_RUNS)):
        sample_run(spec, seed, index)
    check_files(spec, scenario_file or spec.name)
    resolve_run_fn(run_fn)
    if "hda" in (tuple(selectors) if selectors is not None else (spec.hda.selector,)):
        from sim.harness.selectors import (
            HdaSelector,  # local: the flight software, only when it flies
        )

        hda_spec = spec
        if spec.hda.selector != "hda":
            hda_spec = updated(spec, {"hda": {"selector": "hda"}}, "--selectors")
        HdaSelector(hda_spec)


def run_campaign(
    spec: ScenarioSpec,
    n_runs: int,
    seed: int,
    out_dir: str | Path,
    workers: int = 1,
    scheduler: str | None = None,
    dask_local: int | None = None,
    selectors: Iterable[str] | None = None,
    run_fn: str = DEFAULT_RUN_FN,
    progress: bool = True,
    report: bool = True,
    record: str = "failures",
    retry_errors: bool = False,
    scenario_file: str | None = None,
) -> CampaignResult:
    """Run (or resume) a Monte Carlo campaign into ``out_dir``.

    Bad input raises before anything is written (`preflight`). The folder is locked for
    the campaign's life (`campaign_lock`); SIGINT and SIGTERM stop it cleanly
    (`CampaignInterrupted`).

    Args:
        spec: the scenario; its ``dispersions`` section says what varies.
        n_runs: runs per selector (1 to `MAX_RUNS`).
        seed: the campaign seed (run ``i`` is seeded from ``(seed, i)``).
        out_dir: the campaign folder (created; resumed when it holds this campaign).
        workers: local worker processes (0: in this process, for debugging); at most
            the CPU count.
        scheduler: a dask scheduler address (``tcp://HOST:PORT``) instead of local workers.
        dask_local: run on a loopback dask LocalCluster of this many workers instead
            (at most the CPU count).
        selectors: e.g. ``['ils', 'oracle', 'hda']`` to fly the same runs under each
            (sets ``hda.selector``); None flies the scenario's own selector.
        run_fn: ``"module:function"`` flying one run, called as
            ``fn(run_spec, run_index=i, out_dir=..., terrain_seed=...)`` -> summary dict.
        progress: show a progress bar on stderr (only when it is a terminal).
        report: write ``report.html`` at the end.
        record: which recordings to keep (`RECORD_MODES`): ``failures`` (failed runs
            only), ``all``, or ``none`` (``run_fn`` gets ``out_dir=None``).
        retry_errors: fly again every run recorded as ``sim_error``, those of class
            ``run`` too.
        scenario_file: names the scenario in pre-flight errors.

    Returns:
        The campaign's records (all planned runs) and its success table.

    Raises:
        InputError: bad arguments or input files, impossible dispersions, an
            unimportable ``run_fn``, an ``out_dir`` that holds a different campaign or
            is in use, or first runs that all fail with the same input error
            (`RunsInputError`).
        CampaignInterrupted: on SIGINT or SIGTERM.
    """
    if not 1 <= n_runs <= MAX_RUNS:
        raise InputError("-n", "n_runs", f"must be from 1 to {MAX_RUNS}, got {n_runs}")
    if seed < 0:
        raise InputError("--seed", "seed", f"must be at least 0, got {seed}")
    if workers < 0:
        raise InputError("--workers", "workers", f"must be at least 0, got {workers}")
    if record not in RECORD_MODES:
        raise InputError("--record", record, f"want one of {', '.join(RECORD_MODES)}")
    if selectors is not None:
        selectors = tuple(selectors)
        bad = [s for s in selectors if s not in SELECTORS]
        if bad or not selectors or len(set(selectors)) != len(selectors):
            raise InputError(
                "selectors", ",".join(selectors), f"want distinct names from {', '.join(SELECTORS)}"
            )
    workers = _capped("--workers", workers)
    dask_local = _capped("--dask-local", dask_local)
    preflight(spec, n_runs, seed, selectors, run_fn, scenario_file)
    start_s = time.perf_counter()
    out_dir = Path(out_dir)
    runs_dir = out_dir / "runs"
    sha256 = spec.sha256()
    meta = {
        "schema_version": RECORD_SCHEMA_VERSION,
        "scenario_name": spec.name,
        "scenario_sha256": sha256,
        "n_runs": int(n_runs),
        "seed": int(seed),
        "selectors": list(selectors) if selectors is not None else None,
        "run_fn": run_fn,
        "scenario": spec.model_dump(mode="json"),
    }
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(str(out_dir), "", "is not a folder")
    _check_meta(out_dir, meta)  # reading only: refused before anything is written
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(str(out_dir), "", f"cannot make this folder: {e.strerror or e}") from None
    table_selectors = selectors if selectors is not None else (spec.hda.selector,)
    planned = n_runs * len(table_selectors)
    parallel = dask_local or (max(1, workers) if not scheduler else 1)

    with campaign_lock(out_dir), _stop_on_signals() as stop_signals:
        try:
            if _check_meta(out_dir, meta):
                atomic_write_json(out_dir / "campaign.json", meta)
            runs_dir.mkdir(exist_ok=True)
            remove_temps(out_dir)
            skip, counts = _resume(runs_dir, spec, meta, selectors, retry_errors)
            bar = _Progress(progress, planned, counts, table_selectors, parallel)
            stop = _InputErrorStop(min(INPUT_ERROR_STOP_RUNS, planned - len(skip)))

            def finish(task: dict, rec: dict) -> None:
                keep = rec.get("error_class") not in ("input", "infrastructure") and (
                    record == "all" or (record == "failures" and not rec["success"])
                )
                attempt = Path(task["attempt_dir"]) if task.get("attempt_dir") else None
                with stop_signals.critical():  # the run's folder and its record go together
                    rec["recording"] = keep_or_drop(attempt, Path(task["run_dir"]), keep)
                    atomic_write_json(runs_dir / f"{task['name']}.json", rec)
                bar.add(rec)
                stop.check(rec)

            tasks = (
                _make_task(spec, sha256, seed, sel, i, index, run_fn, runs_dir, record)
                for sel, i, index in _plan(n_runs, selectors)
                if run_name(sel, i) not in skip
            )
            try:
                _fly(tasks, finish, workers, scheduler, dask_local, stop_signals.critical)
            finally:
                bar.close()

            meta, records = load_campaign(out_dir, spec)
            write_parquet(records, out_dir / "results.parquet", meta)
            result = CampaignResult(
                out_dir=out_dir,
                scenario_name=spec.name,
                n_runs=n_runs,
                seed=seed,
                selectors=tuple(table_selectors),
                records=records,
                resumed_runs=len(skip),
                wall_s=time.perf_counter() - start_s,
                table=success_table(records, table_selectors),
            )
            if report:
                from sim.campaign.report import write_report

                result.report_path = write_report(out_dir)
        except BaseException as e:
            remove_temps(out_dir)  # the workers are gone: nothing partial stays
            if isinstance(e, CampaignInterrupted):
                e.recorded = len(_present(runs_dir, n_runs, selectors))
                e.planned = planned
            elif isinstance(e, InputError) and created:
                shutil.rmtree(out_dir, ignore_errors=True)  # bad input leaves nothing
            raise
    return result


# --------------------------------------------------------------------------- summary
def format_summary(result: CampaignResult) -> str:
    """Success rate with its 95 % Wilson interval, and a failure-mode table, per selector."""
    lines = [
        f"campaign {result.scenario_name}: {result.n_runs} runs per selector, seed {result.seed}"
        f" -> {result.out_dir}"
    ]
    lines.append(f"{'selector':<10}{'runs':>6}{'success':>9}{'rate':>8}  95% Wilson interval")
    for row in result.table:
        rate = f"{100 * row['rate']:.1f}%" if row["rate"] is not None else "-"
        lines.append(
            f"{row['selector']:<10}{row['n']:>6}{row['successes']:>9}{rate:>8}"
            f"  [{100 * row['low']:.1f}%, {100 * row['high']:.1f}%]"
        )
    modes = sorted({m for row in result.table for m in row["failure_counts"]})
    if modes:
        width = max(len(m) for m in modes) + 2
        lines.append("")
        lines.append(f"{'failure mode':<{width}}" + "".join(f"{s:>8}" for s in result.selectors))
        for mode in modes:
            counts = "".join(f"{row['failure_counts'].get(mode, 0):>8}" for row in result.table)
            lines.append(f"{mode:<{width}}{counts}")
    else:
        lines.append("no failures")
    return "\n".join(lines)


# --------------------------------------------------------------------------- benchmark
def bench_mc(
    scenario_spec: ScenarioSpec,
    n_runs: int = 4,
    seed: int = 0,
    run_fn: str = DEFAULT_RUN_FN,
    out_root: str | Path | None = None,
    configs: Iterable[str] = ("local-1", "local-2", "dask-local-2"),
) -> dict:
    """Runs per minute of a small campaign on each executor (startup included).

    Each configuration runs a fresh campaign of ``n_runs`` (no report) in its own
    temporary folder (under ``out_root`` when given; removed afterwards). A dask configuration is skipped
    with its reason when dask is not installed.

    Returns:
        ``{"n_runs", "seed", "run_fn", "configs": {name: {"wall_s", "runs_per_min",
        "success_rate"} or {"skipped": reason}}}``.
    """
    settings = {
        "local-1": {"workers": 1},
        "local-2": {"workers": 2},
        "dask-local-2": {"dask_local": 2},
    }
    result: dict[str, Any] = {"n_runs": n_runs, "seed": seed, "run_fn": run_fn, "configs": {}}
    with tempfile.TemporaryDirectory(prefix="bench-mc-", dir=out_root) as tmp:
        root = Path(tmp)  # always fresh folders: a resumed campaign would time nothing
        for name in configs:
            kwargs = settings[name]
            try:
                start_s = time.perf_counter()
                campaign = run_campaign(
                    scenario_spec,
                    n_runs,
                    seed,
                    root / name,
                    run_fn=run_fn,
                    progress=False,
                    report=False,
                    **kwargs,
                )
                wall_s = time.perf_counter() - start_s
            except ImportError as e:
                result["configs"][name] = {"skipped": str(e)}
                continue
            k = sum(bool(r["success"]) for r in campaign.records)
            result["configs"][name] = {
                "wall_s": wall_s,
                "runs_per_min": 60.0 * n_runs / wall_s,
                "success_rate": k / n_runs,
            }
    return result
