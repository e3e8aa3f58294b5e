"""Monte Carlo campaigns: dispersed runs, resumable results, comparison of selectors.

A campaign flies ``n_runs`` dispersed runs of one scenario (for each selector when
comparing selectors) and keeps everything in one folder ``DIR``:

- ``DIR/campaign.json``: the scenario (and its sha256), ``n_runs``, ``seed``,
  ``selectors`` and ``run_fn``. A campaign started again on the same ``DIR`` skips the
  runs that are already there; one made from a different scenario, seed, selector list
  or run function is refused (`InputError`).
- ``DIR/runs/<run_index>.json`` (no selectors given) or
  ``DIR/runs/<selector>-<run_index>.json`` (``selectors=[...]``): one record per run,
  written atomically when the run ends. Record ``index`` is ``run_index`` without
  selectors and ``selector_position * n_runs + run_index`` with them, so it is unique.
- ``DIR/runs/<name>/run.rrd``: the run's recording, kept as ``record`` says:
  ``failures`` (the default) keeps failed runs' recordings only, ``all`` every one,
  ``none`` records nothing. A kept recording is named in the record (``recording``,
  relative to ``DIR``). Each attempt flies into its own hidden folder
  ``DIR/runs/.<name>.<random>.tmp/`` (``run_fn``'s ``out_dir``), which becomes
  ``DIR/runs/<name>/`` when kept and is removed otherwise, so campaigns resumed at the
  same time on one ``DIR`` never write to the same file.
- ``DIR/results.parquet``: one flat row per record, rebuilt from the run files; its
  schema metadata holds the scenario sha256, the package version and each column's unit.
- ``DIR/report.html``: the self-contained report (`sim.report.write_report`).

Each run's dispersions come from the campaign seed and the run index alone (the
``dispersion`` stream of `sim.seeding.run_streams`), so the same run index gets the same
dispersed world under every selector, alone or inside a campaign, on any executor.
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import importlib
import json
import os
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from sim.atomic import TMP_SUFFIX, atomic_write_bytes, atomic_write_json, temp_name
from sim.errors import InputError
from sim.executors import make_executor
from sim.scenario import ScenarioSpec, updated
from sim.seeding import run_streams
from sim.stats import success_table

DEFAULT_RUN_FN = "sim.runner:run_one"
RECORD_SCHEMA_VERSION = 1
SELECTORS = ("ils", "oracle", "hda")
# Which runs keep their recording (``run_campaign(record=...)``, ``lander mc --record``).
RECORD_MODES = ("failures", "all", "none")
PACKAGE = "lunar-hda-testbed"
# Temporary files and attempt folders untouched for this long belong to a dead campaign.
_STALE_TEMP_AGE_S = 3600.0
# DESIGN.md section 5, in its order; parquet gets one bool column per mode.
FAILURE_MODES = (
    "tipped_over",
    "hard_landing",
    "lateral_speed",
    "hazard_under_footprint",
    "slope_exceeded",
    "missed_site",
    "fuel_exhausted",
    "guidance_failed",
    "no_safe_site",
    "timeout",
    "unknown_terrain",
    "sim_error",
)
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


# Wall-clock fields of a record and of `sim.runner` summaries (latency_s is handled
# apart: it is wall-clock only when measured).
_WALL_KEYS = frozenset({"wall_s", "wall_timings_s", "compute_s", "max_solve_s"})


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
    for key in (
        "sun_elevation_deg",
        "sun_azimuth_deg",
        "rock_abundance_k",
        "crater_density_scale",
        "hda_latency_s",
    ):
        bounds = getattr(d, key)
        if bounds is not None and bounds[0] > bounds[1]:
            raise InputError(
                spec.name, f"dispersions.{key}", f"range low {bounds[0]} is above high {bounds[1]}"
            )


def sample_run(
    spec: ScenarioSpec, campaign_seed: int, index: int
) -> tuple[ScenarioSpec, dict[str, Any], int | None]:
    """The dispersed spec of run ``index`` of a campaign seeded with ``campaign_seed``.

    Sigmas are 1-sigma Gaussian, ranges uniform. Offsets add to the scenario's nominal
    values (approach state, navigation bias, dry mass); thrust and Isp errors are
    relative (``thrust_max_N * (1 + error)``). Errors are applied to the world's vehicle
    (the spec's ``lander`` section) and recorded; what guidance believes is the
    runner's business.

    Args:
        spec: the campaign's scenario.
        campaign_seed: the campaign seed; it becomes the run spec's ``seed``.
        index: the run index.

    Returns:
        (run_spec, values, terrain_seed): the spec to fly (``run_fn(run_spec, index,
        terrain_seed=terrain_seed)``), the dispersed values (flat, only the dispersions
        that are on), and the run's terrain seed (None: the terrain of ``campaign_seed``,
        shared by all runs of a 'fixed'-terrain campaign).

    Raises:
        InputError: when a dispersed value falls outside what the spec allows.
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

    data = spec.model_dump()
    data["seed"] = int(campaign_seed)
    values: dict[str, Any] = {}
    axes = ("x", "y", "z")

    if any(s > 0 for s in d.position_sigma_m):
        offset = [float(s * z) for s, z in zip(d.position_sigma_m, z_position, strict=True)]
        data["approach"]["position_m"] = tuple(
            p + o for p, o in zip(spec.approach.position_m, offset, strict=True)
        )
        values.update({f"position_offset_{a}_m": o for a, o in zip(axes, offset, strict=True)})
    if any(s > 0 for s in d.velocity_sigma_mps):
        offset = [float(s * z) for s, z in zip(d.velocity_sigma_mps, z_velocity, strict=True)]
        data["approach"]["velocity_mps"] = tuple(
            v + o for v, o in zip(spec.approach.velocity_mps, offset, strict=True)
        )
        values.update({f"velocity_offset_{a}_mps": o for a, o in zip(axes, offset, strict=True)})
    if d.nav_position_bias_sigma_m > 0:
        bias = [float(d.nav_position_bias_sigma_m * z) for z in z_nav_bias]
        data["navigation"]["position_bias_m"] = tuple(
            b0 + b for b0, b in zip(spec.navigation.position_bias_m, bias, strict=True)
        )
        values.update({f"nav_position_bias_{a}_m": b for a, b in zip(axes, bias, strict=True)})
    if d.nav_position_noise_m is not None:
        # A level, not a draw: the noise itself comes from the run's navigation stream.
        data["navigation"]["position_noise_m"] = float(d.nav_position_noise_m)
        values["nav_position_noise_m"] = float(d.nav_position_noise_m)
    if d.sun_elevation_deg is not None:
        values["sun_elevation_deg"] = _uniform(u_sun_elevation, d.sun_elevation_deg)
        data["lighting"]["sun_elevation_deg"] = values["sun_elevation_deg"]
    if d.sun_azimuth_deg is not None:
        values["sun_azimuth_deg"] = _uniform(u_sun_azimuth, d.sun_azimuth_deg)
        data["lighting"]["sun_azimuth_deg"] = values["sun_azimuth_deg"]
    if d.rock_abundance_k is not None:
        values["rock_abundance_k"] = _uniform(u_rocks, d.rock_abundance_k)
        data["terrain"]["rocks"]["abundance_k"] = values["rock_abundance_k"]
    if d.crater_density_scale is not None:
        values["crater_density_scale"] = _uniform(u_craters, d.crater_density_scale)
        data["terrain"]["craters"]["density_scale"] = values["crater_density_scale"]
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
        data["hda"]["latency_s"] = values["hda_latency_s"]
    terrain_seed = None
    if d.terrain_seed == "per_run":
        terrain_seed = terrain_draw
        values["terrain_seed"] = terrain_seed

    try:
        run_spec = ScenarioSpec.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = tuple(str(x) for x in err["loc"])
        key = next(
            (k for target, k in _DISPERSION_TARGETS.items() if loc[: len(target)] == target),
            "dispersions",
        )
        raise InputError(
            spec.name, key, f"run {index}: dispersed {'.'.join(loc)}: {err['msg']}"
        ) from None
    return run_spec, values, terrain_seed


def truth_of(spec: ScenarioSpec, values: dict) -> dict:
    """The run's truth/belief differences (``sim.runner.run_one``'s ``truth``)."""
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
    module_name, sep, attr = run_fn.partition(":")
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

    Any exception of the run function is caught and recorded as ``sim_error`` with its
    traceback, so a failing run never stops a campaign. The run function writes into a
    fresh attempt folder next to the run's folder; `keep_or_drop` then keeps it as the
    run's folder (when ``record_mode`` says so) or removes it.

    Args:
        task: ``record`` (the record so far, without outcome), ``run_spec`` (the
            dispersed spec as JSON data), ``terrain_seed``, ``truth``, ``run_fn``,
            ``run_dir`` (the run's folder ``DIR/runs/<name>``) and ``record_mode``
            (one of `RECORD_MODES`).
    """
    record = copy.deepcopy(task["record"])
    run_dir = Path(task["run_dir"])
    mode = task.get("record_mode", "failures")
    attempt_dir = temp_name(run_dir) if mode != "none" else None
    start_s = time.perf_counter()
    try:
        run_spec = ScenarioSpec.model_validate(task["run_spec"])
        fn = resolve_run_fn(task["run_fn"])
        kwargs = {"truth": task["truth"]} if task.get("truth") else {}
        summary = fn(
            run_spec,
            run_index=record["run_index"],
            out_dir=attempt_dir,
            terrain_seed=task["terrain_seed"],
            **kwargs,
        )
        # A JSON round trip: the record must be plain data, and equal wherever it ran.
        summary = json.loads(json.dumps(summary, default=_plain))
        record["success"] = bool(summary["success"])
        record["failure_modes"] = list(summary.get("failure_modes", []))
        record["summary"] = summary
        record["error"] = None
    except Exception:  # noqa: BLE001 - any failure of a run is that run's sim_error
        record["success"] = False
        record["failure_modes"] = ["sim_error"]
        record["summary"] = None
        record["error"] = traceback.format_exc()
    record["wall_s"] = time.perf_counter() - start_s
    keep = mode == "all" or (mode == "failures" and not record["success"])
    record["recording"] = keep_or_drop(attempt_dir, run_dir, keep)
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


# --------------------------------------------------------------------------- files


def run_name(selector: str | None, run_index: int) -> str:
    """File stem of a run's record: ``<run_index>`` or ``<selector>-<run_index>``."""
    return f"{run_index}" if selector is None else f"{selector}-{run_index}"


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _plan(n_runs: int, selectors: tuple[str, ...] | None) -> list[tuple[str | None, int, int]]:
    """(selector, run_index, record index), run-major so a partial campaign stays paired."""
    if selectors is None:
        return [(None, i, i) for i in range(n_runs)]
    return [(s, i, k * n_runs + i) for i in range(n_runs) for k, s in enumerate(selectors)]


def load_campaign(out_dir: str | Path) -> tuple[dict, list[dict]]:
    """Read a campaign folder: its ``campaign.json`` and the records of its planned runs.

    Returns:
        (meta, records): records in plan order, only those that exist.

    Raises:
        InputError: when ``out_dir`` holds no campaign.
    """
    out_dir = Path(out_dir)
    meta = _read_json(out_dir / "campaign.json")
    if meta is None:
        raise InputError(
            str(out_dir / "campaign.json"), "", "no campaign here (missing or unreadable)"
        )
    selectors = tuple(meta["selectors"]) if meta.get("selectors") is not None else None
    records = []
    for selector, run_index, _ in _plan(meta["n_runs"], selectors):
        record = _read_json(out_dir / "runs" / f"{run_name(selector, run_index)}.json")
        if record is not None:
            records.append(record)
    return meta, records


def _check_meta(out_dir: Path, meta: dict) -> bool:
    """Refuse a folder holding another campaign; True when ``campaign.json`` needs writing.

    Raises:
        InputError: naming ``campaign.json`` and the key that differs.
    """
    path = out_dir / "campaign.json"
    old = _read_json(path) if path.exists() else None
    if old is None:
        return True
    if old.get("scenario_sha256") != meta["scenario_sha256"]:
        raise InputError(
            str(path),
            "scenario_sha256",
            f"this folder holds a campaign of another scenario "
            f"({str(old.get('scenario_sha256'))[:12]}, not {meta['scenario_sha256'][:12]}); "
            "use another output folder",
        )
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
    """

    def __init__(self, enabled: bool, total: int, done: list[dict], selectors, parallel: int):
        self.selectors = selectors
        self.counts = {s: [0, 0] for s in selectors}  # selector -> [successes, runs]
        for r in done:
            self._count(r)
        self.eta = Eta(total - len(done), parallel, time.monotonic())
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
            self.task = self.bar.add_task(
                "runs", total=total, completed=len(done), rates=self._rates()
            )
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
    record.update(
        success=False,
        failure_modes=["sim_error"],
        summary=None,
        error=f"worker process died: {exc!r}",
        wall_s=None,
        recording=None,
    )
    return record


def _age_s(path: Path, now_s: float) -> float:
    """Seconds since ``path`` (a file, or a folder and what it holds) last changed."""
    paths = [path, *path.iterdir()] if path.is_dir() else [path]
    return now_s - max(p.stat().st_mtime for p in paths)


def remove_stale_temps(runs_dir: Path, max_age_s: float = _STALE_TEMP_AGE_S) -> None:
    """Remove temporary files and attempt folders left by killed campaigns.

    Only those untouched for ``max_age_s``: a campaign running at the same time on the
    same folder keeps its own.
    """
    now_s = time.time()
    for tmp in runs_dir.glob(f".*{TMP_SUFFIX}"):
        try:
            if _age_s(tmp, now_s) < max_age_s:
                continue
            if tmp.is_dir():
                shutil.rmtree(tmp)
            else:
                tmp.unlink()
        except FileNotFoundError:  # its campaign finished it meanwhile
            continue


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
) -> CampaignResult:
    """Run (or resume) a Monte Carlo campaign into ``out_dir``.

    Bad input raises before anything is written.

    Args:
        spec: the scenario; its ``dispersions`` section says what varies.
        n_runs: runs per selector.
        seed: the campaign seed (run ``i`` is seeded from ``(seed, i)``).
        out_dir: the campaign folder (created; resumed when it holds this campaign).
        workers: local worker processes (0: in this process, for debugging).
        scheduler: a dask scheduler address (``tcp://HOST:PORT``) instead of local workers.
        dask_local: run on a loopback dask LocalCluster of this many workers instead.
        selectors: e.g. ``['ils', 'oracle', 'hda']`` to fly the same runs under each
            (sets ``hda.selector``); None flies the scenario's own selector.
        run_fn: ``"module:function"`` flying one run, called as
            ``fn(run_spec, run_index=i, out_dir=..., terrain_seed=...)`` -> summary dict.
        progress: show a progress bar on stderr (only when it is a terminal).
        report: write ``report.html`` at the end.
        record: which recordings to keep (`RECORD_MODES`): ``failures`` (failed runs
            only), ``all``, or ``none`` (``run_fn`` gets ``out_dir=None``).

    Returns:
        The campaign's records (all planned runs) and its success table.

    Raises:
        InputError: bad arguments, impossible dispersions, an unimportable ``run_fn``, or
            an ``out_dir`` that holds a different campaign.
    """
    if n_runs < 1:
        raise InputError("-n", "n_runs", f"must be at least 1, got {n_runs}")
    if seed < 0:
        raise InputError("--seed", "seed", f"must be at least 0, got {seed}")
    if record not in RECORD_MODES:
        raise InputError("--record", record, f"want one of {', '.join(RECORD_MODES)}")
    if selectors is not None:
        selectors = tuple(selectors)
        bad = [s for s in selectors if s not in SELECTORS]
        if bad or not selectors or len(set(selectors)) != len(selectors):
            raise InputError(
                "selectors", ",".join(selectors), f"want distinct names from {', '.join(SELECTORS)}"
            )
    check_dispersions(spec)
    resolve_run_fn(run_fn)  # fail here, not once per run in the workers
    start_s = time.perf_counter()
    out_dir = Path(out_dir)
    runs_dir = out_dir / "runs"
    meta = {
        "schema_version": RECORD_SCHEMA_VERSION,
        "scenario_name": spec.name,
        "scenario_sha256": spec.sha256(),
        "n_runs": int(n_runs),
        "seed": int(seed),
        "selectors": list(selectors) if selectors is not None else None,
        "run_fn": run_fn,
        "scenario": spec.model_dump(mode="json"),
    }
    meta_changed = _check_meta(out_dir, meta)

    # Plan (reading only): the runs already there, and every other run's dispersed
    # spec, which may still turn out impossible (InputError) before anything is written.
    done: dict[str, dict] = {}
    tasks: dict[str, dict] = {}
    samples: dict[int, tuple] = {}
    for selector, run_index, index in _plan(n_runs, selectors):
        name = run_name(selector, run_index)
        old = _read_json(runs_dir / f"{name}.json")
        if old is not None and old.get("index") == index:
            done[name] = old
            continue
        if run_index not in samples:
            samples[run_index] = sample_run(spec, seed, run_index)
        run_spec, values, terrain_seed = samples[run_index]
        if selector is not None:
            run_spec = updated(run_spec, {"hda": {"selector": selector}}, "--selectors")
        tasks[name] = {
            "record": {
                "schema_version": RECORD_SCHEMA_VERSION,
                "index": index,
                "run_index": run_index,
                "selector": run_spec.hda.selector,
                "campaign_seed": int(seed),
                "scenario_sha256": spec.sha256(),
                "run_seed": {
                    "seed": int(seed),
                    "run_index": run_index,
                    "terrain_seed": terrain_seed,
                },
                "dispersion": values,
                "hda_latency_measured": run_spec.hda.latency_s is None,
            },
            "run_spec": run_spec.model_dump(mode="json"),
            "terrain_seed": terrain_seed,
            "truth": truth_of(spec, values),
            "run_fn": run_fn,
            "run_dir": str(runs_dir / name),
            "record_mode": record,
        }

    runs_dir.mkdir(parents=True, exist_ok=True)
    if meta_changed:
        atomic_write_json(out_dir / "campaign.json", meta)
    remove_stale_temps(runs_dir)

    resumed_runs = len(done)
    table_selectors = selectors if selectors is not None else (spec.hda.selector,)
    parallel = dask_local or (max(1, workers) if not scheduler else 1)
    bar = _Progress(
        progress, len(done) + len(tasks), list(done.values()), table_selectors, parallel
    )

    def finish(name: str, record: dict) -> None:
        atomic_write_json(runs_dir / f"{name}.json", record)
        done[name] = record
        bar.add(record)

    try:
        lost: dict[str, BaseException] = {}
        if tasks:
            with make_executor(workers, scheduler, dask_local) as executor:
                futures = {executor.submit(execute_run, t): name for name, t in tasks.items()}
                for future in cf.as_completed(futures):
                    name = futures[future]
                    try:
                        finish(name, future.result())
                    except Exception as e:  # noqa: BLE001 - the worker died, not the run
                        lost[name] = e
        # A dying local worker breaks the whole pool, failing innocent queued runs too:
        # fly each lost run again alone, so only the run that kills its worker is blamed.
        # (dask retries a task on a fresh worker itself and fails only the guilty one.)
        for name, exc in lost.items():
            if scheduler or dask_local or workers == 0:
                finish(name, _worker_died_record(tasks[name], exc))
                continue
            with make_executor(workers=1) as executor:
                try:
                    finish(name, executor.submit(execute_run, tasks[name]).result())
                except Exception as e:  # noqa: BLE001
                    finish(name, _worker_died_record(tasks[name], e))
    finally:
        bar.close()

    meta, records = load_campaign(out_dir)
    write_parquet(records, out_dir / "results.parquet", meta)
    result = CampaignResult(
        out_dir=out_dir,
        scenario_name=spec.name,
        n_runs=n_runs,
        seed=seed,
        selectors=tuple(table_selectors),
        records=records,
        resumed_runs=resumed_runs,
        wall_s=time.perf_counter() - start_s,
        table=success_table(records, table_selectors),
    )
    if report:
        from sim.report import write_report

        result.report_path = write_report(out_dir)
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
