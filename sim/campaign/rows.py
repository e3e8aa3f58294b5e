"""A campaign's results table, ``DIR/results.parquet``: one flat row per record, with units.

Rebuilt from the run records at the end of every session; its schema metadata holds the
scenario sha256, the package version and each column's unit.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from sim.atomic import atomic_write_bytes
from sim.harness.judge import FailureMode

PACKAGE = "lunar-hda-testbed"
# DESIGN.md section 5, in its order; parquet gets one bool column per mode.
FAILURE_MODES = tuple(FailureMode)  # the order of the report's columns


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
