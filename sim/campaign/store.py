"""A campaign's folder: its files, its lock, reading it back, and resuming it.

A campaign keeps everything in one folder ``DIR``:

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

Resuming. Every record found is checked (`sim.campaign.records.record_problem`): its
shape (keys and types) and that it belongs to this campaign (scenario sha256, seed,
index, selector, run seeds and dispersed values as this campaign draws them). One that
fails is moved to ``DIR/runs/.invalid/`` and its run flown again; it never reaches the
results. Runs whose record says they are to be flown again (their error class,
`sim.campaign.records.flown_again`) are flown again too.

Reading a campaign (`load_campaign`, the report) costs memory for the records present
only, whatever ``n_runs`` says.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

from pydantic import ValidationError

from sim.atomic import TMP_SUFFIX, atomic_write_json
from sim.campaign.progress import note
from sim.campaign.records import (
    RECORD_SCHEMA_VERSION,
    flown_again,
    is_json_type,
    record_head,
    record_problem,
    run_name,
)
from sim.campaign.worker import LEGACY_RUN_FNS
from sim.errors import InputError
from sim.scenario import ScenarioSpec
from sim.selectors import SELECTORS

LOCK_NAME = ".lock"
INVALID_DIR = ".invalid"
# Invalid records named one by one on stderr; the rest are counted.
_INVALID_NOTES = 10
# Longest scenario-name part of a default campaign folder name.
_SLUG_MAX_CHARS = 64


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


def planned_runs(
    n_runs: int, selectors: tuple[str, ...] | None
) -> Iterator[tuple[str | None, int, int]]:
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


def present_runs(runs_dir: Path, n_runs: int, selectors: tuple[str, ...] | None) -> list[tuple]:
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
        ("selectors", (list, type(None))),
    ):
        if not is_json_type(meta.get(key, ...), types):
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
    for selector, run_index, index, path in present_runs(
        out_dir / "runs", meta["n_runs"], selectors
    ):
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
        note(f"{path}: invalid record ({problem}); moved to {invalid}/, its run is flown again")


def campaign_meta(
    spec: ScenarioSpec, n_runs: int, seed: int, selectors: tuple[str, ...] | None, run_fn: str
) -> dict:
    """What ``campaign.json`` holds for a campaign of these arguments."""
    return {
        "schema_version": RECORD_SCHEMA_VERSION,
        "scenario_name": spec.name,
        "scenario_sha256": spec.sha256(),
        "n_runs": int(n_runs),
        "seed": int(seed),
        "selectors": list(selectors) if selectors is not None else None,
        "run_fn": run_fn,
        "scenario": spec.model_dump(mode="json"),
    }


def make_campaign_folder(out_dir: Path, meta: dict) -> bool:
    """Make the campaign folder, refusing one that holds another campaign; True when made.

    Raises:
        InputError: ``out_dir`` is a file, holds another campaign, or cannot be made.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(str(out_dir), "", "is not a folder")
    _check_meta(out_dir, meta)  # reading only: refused before anything is written
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(str(out_dir), "", f"cannot make this folder: {e.strerror or e}") from None
    return created


def prepare_folder(
    out_dir: Path,
    spec: ScenarioSpec,
    meta: dict,
    selectors: tuple[str, ...] | None,
    retry_errors: bool,
) -> tuple[set[str], dict]:
    """Ready a locked campaign folder to fly into.

    Writes ``campaign.json`` when it changed, makes ``runs/``, removes the temporaries
    of earlier sessions (`remove_temps`) and checks the records there (module docstring).

    Returns:
        (skip, counts): the names of the runs not to fly again, and selector ->
        [successes, runs] of their records.
    """
    if _check_meta(out_dir, meta):
        atomic_write_json(out_dir / "campaign.json", meta)
    runs_dir = out_dir / "runs"
    runs_dir.mkdir(exist_ok=True)
    remove_temps(out_dir)
    return _runs_to_skip(runs_dir, spec, meta, selectors, retry_errors)


def _runs_to_skip(
    runs_dir: Path,
    spec: ScenarioSpec,
    meta: dict,
    selectors: tuple[str, ...] | None,
    retry_errors: bool,
) -> tuple[set[str], dict]:
    """Check the records there: the runs to skip, and their success counts per selector.

    Invalid records are moved aside (`_move_aside`); runs whose record says they are to
    be flown again (`flown_again`) are not skipped.
    """
    skip: set[str] = set()
    counts: dict[str, list[int]] = {}
    invalid = 0
    for selector, run_index, index, path in present_runs(runs_dir, meta["n_runs"], selectors):
        name = run_name(selector, run_index)
        record = _read_json(path)
        problem = record_problem(record, _expected(spec, meta, selector, run_index, index), name)
        if problem is not None:
            _move_aside(path, problem, invalid)
            invalid += 1
            continue
        if flown_again(record, retry_errors):
            continue
        skip.add(name)
        c = counts.setdefault(record["selector"], [0, 0])
        c[0] += record["success"]
        c[1] += 1
    if invalid > _INVALID_NOTES:
        note(f"{invalid} invalid records in all moved to {runs_dir / INVALID_DIR}/")
    return skip, counts
