"""Running (or resuming) a Monte Carlo campaign: dispersed runs of one scenario, per selector.

A campaign flies ``n_runs`` dispersed runs of one scenario (for each selector when
comparing selectors, the same runs under each) into one folder (`sim.campaign.store`),
each run as a task (`sim.campaign.worker`) on an executor (`sim.campaign.executors`).
Started again on the same folder, it skips the runs already there and flies the rest.
A campaign whose first runs (three, or all when fewer) all fail with the same input
error stops with that error (`RunsInputError`, exit 2). SIGINT and SIGTERM stop it
cleanly (`sim.campaign.signals`).

Budgets. ``n_runs`` is at most `MAX_RUNS` per selector; dispersions are drawn run by
run as runs are queued (never all at once), and at most two runs per worker wait in
the queue. Local workers (``workers``, ``dask_local``) are capped at the CPU count
(`sim.campaign.executors.usable_cpus`; said on stderr).

Pre-flight (`preflight`): before anything is written, the dispersions (every uniform
range at both ends, the first `PREFLIGHT_RUNS` runs' draws), the files the scenario
names (`sim.scenario.check_files`), the run function and the HDA selector (built once,
which loads its model) are checked; bad input raises `InputError`.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from sim.atomic import atomic_write_json
from sim.campaign.dispatch import fly_tasks
from sim.campaign.dispersions import check_dispersion_ranges, sample_run
from sim.campaign.executors import RunExecutor, executor_for, usable_cpus
from sim.campaign.progress import Progress, note
from sim.campaign.records import ErrorClass, run_name
from sim.campaign.report import write_report
from sim.campaign.rows import write_parquet
from sim.campaign.signals import CampaignInterrupted, StopSignals, stop_on_signals
from sim.campaign.stats import success_table
from sim.campaign.store import (
    campaign_lock,
    campaign_meta,
    load_campaign,
    make_campaign_folder,
    planned_runs,
    prepare_folder,
    present_runs,
    remove_temps,
)
from sim.campaign.worker import DEFAULT_RUN_FN, keep_or_drop, make_task, resolve_run_fn
from sim.errors import InputError
from sim.scenario import ScenarioSpec, check_files, updated
from sim.selectors import SELECTORS

# Which runs keep their recording (``run_campaign(record=...)``, ``lander mc --record``).
RECORD_MODES = ("failures", "all", "none")
# The most runs per selector a campaign may plan (``lander mc -n``).
MAX_RUNS = 1_000_000
# Pre-flight draws the dispersions of this many first runs.
PREFLIGHT_RUNS = 1000
# A campaign stops when its first runs (this many, or all when fewer) fail with one input error.
INPUT_ERROR_STOP_RUNS = 3


class RunsInputError(InputError):
    """The first runs of a campaign all failed with the same input error (exit 2)."""

    def __init__(self, error: str, runs: int):
        self.error = " ".join(str(error).split())
        self.runs = runs
        super().__init__("", "", self.error)

    def __str__(self) -> str:
        return f"{self.error} (the first {self.runs} runs all failed with it)"


class _InputErrorStop:
    """Stops a campaign whose first ``runs`` runs all fail with one input error."""

    def __init__(self, runs: int):
        self.runs = runs
        self.errors: list[str | None] = []

    def check(self, record: dict) -> None:
        """Count a run that ended; raise `RunsInputError` when the first runs all failed alike."""
        if len(self.errors) >= self.runs:
            return
        self.errors.append(
            record["error"] if record.get("error_class") == ErrorClass.INPUT else None
        )
        first = self.errors[0]
        if len(self.errors) == self.runs and first is not None:
            if all(e == first for e in self.errors):
                raise RunsInputError(first.splitlines()[0], self.runs)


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


@dataclass(frozen=True)
class _Campaign:
    """A campaign's fixed parts: its scenario, ``campaign.json``, folder and options."""

    spec: ScenarioSpec
    meta: dict
    out_dir: Path
    selectors: tuple[str, ...] | None
    record: str

    @property
    def runs_dir(self) -> Path:
        return self.out_dir / "runs"

    @property
    def table_selectors(self) -> tuple[str, ...]:
        """The selectors flown (the scenario's own when none were given)."""
        return self.selectors if self.selectors is not None else (self.spec.hda.selector,)

    @property
    def planned(self) -> int:
        """The records the campaign plans."""
        return self.meta["n_runs"] * len(self.table_selectors)

    def tasks(self, skip: set[str]) -> Iterator[dict]:
        """The tasks of the planned runs not in ``skip``, each made as it is queued."""
        m = self.meta
        return (
            make_task(
                self.spec,
                m["scenario_sha256"],
                m["seed"],
                selector,
                run_index,
                index,
                m["run_fn"],
                self.runs_dir,
                self.record,
            )
            for selector, run_index, index in planned_runs(m["n_runs"], self.selectors)
            if run_name(selector, run_index) not in skip
        )


def _checked_arguments(
    n_runs: int, seed: int, workers: int, record: str, selectors: Iterable[str] | None
) -> tuple[str, ...] | None:
    """The selectors as a tuple (None: the scenario's own), once the arguments are checked.

    Raises:
        InputError: naming the option that is out of range.
    """
    if not 1 <= n_runs <= MAX_RUNS:
        raise InputError("-n", "n_runs", f"must be from 1 to {MAX_RUNS}, got {n_runs}")
    if seed < 0:
        raise InputError("--seed", "seed", f"must be at least 0, got {seed}")
    if workers < 0:
        raise InputError("--workers", "workers", f"must be at least 0, got {workers}")
    if record not in RECORD_MODES:
        raise InputError("--record", record, f"want one of {', '.join(RECORD_MODES)}")
    if selectors is None:
        return None
    selectors = tuple(selectors)
    bad = [s for s in selectors if s not in SELECTORS]
    if bad or not selectors or len(set(selectors)) != len(selectors):
        raise InputError(
            "selectors", ",".join(selectors), f"want distinct names from {', '.join(SELECTORS)}"
        )
    return selectors


def _capped(option: str, value: int | None) -> int | None:
    """``value`` at most the CPU count (`usable_cpus`); says so on stderr when it caps."""
    cpus = usable_cpus()
    if value is not None and value > cpus:
        note(f"{option} {value} capped at {cpus}, the CPU count")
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
        from sim.selectors import (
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
    selectors = _checked_arguments(n_runs, seed, workers, record, selectors)
    workers = _capped("--workers", workers)
    how = executor_for(workers, scheduler, _capped("--dask-local", dask_local))
    preflight(spec, n_runs, seed, selectors, run_fn, scenario_file)
    start_s = time.perf_counter()
    meta = campaign_meta(spec, n_runs, seed, selectors, run_fn)
    campaign = _Campaign(spec, meta, Path(out_dir), selectors, record)
    created = make_campaign_folder(campaign.out_dir, meta)
    with campaign_lock(campaign.out_dir), stop_on_signals() as stop_signals:
        try:
            skip, counts = prepare_folder(campaign.out_dir, spec, meta, selectors, retry_errors)
            _fly(campaign, skip, counts, how, progress, stop_signals)
            result = _results(campaign, len(skip), start_s, report)
        except BaseException as e:
            _clean_up(campaign, e, created)
            raise
    return result


def _keeps_recording(record: dict, mode: str) -> bool:
    """Whether a run's recording is kept (`RECORD_MODES`); never for input or machine errors."""
    if record.get("error_class") in (ErrorClass.INPUT, ErrorClass.INFRASTRUCTURE):
        return False
    return mode == "all" or (mode == "failures" and not record["success"])


def _fly(
    c: _Campaign,
    skip: set[str],
    counts: dict,
    how: RunExecutor,
    progress: bool,
    stop_signals: StopSignals,
) -> None:
    """Fly the planned runs not in ``skip``, keeping each run's folder and record as it ends."""
    bar = Progress(progress, c.planned, counts, c.table_selectors, how.parallel)
    stop = _InputErrorStop(min(INPUT_ERROR_STOP_RUNS, c.planned - len(skip)))

    def finish(task: dict, rec: dict) -> None:
        keep = _keeps_recording(rec, c.record)
        attempt = Path(task["attempt_dir"]) if task.get("attempt_dir") else None
        with stop_signals.critical():  # the run's folder and its record go together
            rec["recording"] = keep_or_drop(attempt, Path(task["run_dir"]), keep)
            atomic_write_json(c.runs_dir / f"{task['name']}.json", rec)
        bar.add(rec)
        stop.check(rec)

    try:
        fly_tasks(c.tasks(skip), finish, how, stop_signals.critical)
    finally:
        bar.close()


def _results(c: _Campaign, resumed_runs: int, start_s: float, report: bool) -> CampaignResult:
    """Rebuild ``results.parquet`` from the records; write the report when asked."""
    meta, records = load_campaign(c.out_dir, c.spec)
    write_parquet(records, c.out_dir / "results.parquet", meta)
    result = CampaignResult(
        out_dir=c.out_dir,
        scenario_name=c.spec.name,
        n_runs=c.meta["n_runs"],
        seed=c.meta["seed"],
        selectors=tuple(c.table_selectors),
        records=records,
        resumed_runs=resumed_runs,
        wall_s=time.perf_counter() - start_s,
        table=success_table(records, c.table_selectors),
    )
    if report:
        result.report_path = write_report(c.out_dir)
    return result


def _clean_up(c: _Campaign, error: BaseException, created: bool) -> None:
    """After a session that raised ``error``: nothing partial stays, bad input leaves nothing."""
    remove_temps(c.out_dir)  # the workers are gone: nothing partial stays
    if isinstance(error, CampaignInterrupted):
        error.recorded = len(present_runs(c.runs_dir, c.meta["n_runs"], c.selectors))
        error.planned = c.planned
    elif isinstance(error, InputError) and created:
        shutil.rmtree(c.out_dir, ignore_errors=True)  # bad input leaves nothing


def format_summary(result: CampaignResult) -> str:
    """Success rate with its 95 % Wilson interval, and a failure-mode table, per selector."""
    lines = [
        f"campaign {result.scenario_name}: {result.n_runs} runs per selector, seed {result.seed}"
        f" -> {result.out_dir}"
    ]
    name_w = max([10, *(len(row["selector"]) + 2 for row in result.table)])
    lines.append(
        f"{'selector':<{name_w}}{'runs':>6}{'success':>9}{'rate':>8}  95% Wilson interval"
        "   site truly safe (95% Wilson)"
    )
    for row in result.table:
        rate = f"{100 * row['rate']:.1f}%" if row["rate"] is not None else "-"
        wilson = f"[{100 * row['low']:.1f}%, {100 * row['high']:.1f}%]"
        safe = (
            f"{row['truly_safe']:>4} [{100 * row['safe_low']:.1f}%, {100 * row['safe_high']:.1f}%]"
        )
        lines.append(
            f"{row['selector']:<{name_w}}{row['n']:>6}{row['successes']:>9}{rate:>8}"
            f"  {wilson:<19}   {safe}"
        )
    modes = sorted({m for row in result.table for m in row["failure_counts"]})
    if modes:
        width = max(len("failure mode"), *(len(m) for m in modes)) + 2
        lines.append("")
        col = [max(8, len(s) + 2) for s in result.selectors]
        head = "".join(f"{s:>{w}}" for s, w in zip(result.selectors, col, strict=True))
        lines.append(f"{'failure mode':<{width}}" + head)
        for mode in modes:
            counts = "".join(
                f"{row['failure_counts'].get(mode, 0):>{w}}"
                for row, w in zip(result.table, col, strict=True)
            )
            lines.append(f"{mode:<{width}}{counts}")
    else:
        lines.append("no failures")
    return "\n".join(lines)
