"""How fast campaigns fly on each executor (``lander bench mc``)."""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sim.campaign.run import run_campaign
from sim.campaign.worker import DEFAULT_RUN_FN
from sim.scenario import ScenarioSpec


def bench_mc(
    scenario_spec: ScenarioSpec,
    n_runs: int = 4,
    seed: int = 0,
    run_fn: str = DEFAULT_RUN_FN,
    out_root: str | Path | None = None,
    configs: Iterable[str] = ("local-1-one-core", "local-1", "local-2", "dask-local-2"),
) -> dict:
    """Runs per minute of a small campaign on each executor (startup included).

    Each configuration runs a fresh campaign of ``n_runs`` (no report) in its own
    temporary folder (under ``out_root`` when given; removed afterwards). A dask configuration is skipped
    with its reason when dask is not installed. ``local-1-one-core`` is one local worker
    held to one CPU (its processes inherit the affinity): a run also renders on a thread
    of its own, so one unpinned worker already uses more than one core, and the
    one-core rate is what a worker adds.

    Returns:
        ``{"n_runs", "seed", "run_fn", "configs": {name: {"wall_s", "runs_per_min",
        "success_rate"} or {"skipped": reason}}}``.
    """
    settings = {
        "local-1-one-core": {"workers": 1},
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
                with _one_cpu(name.endswith("-one-core")):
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


@contextmanager
def _one_cpu(pin: bool) -> Iterator[None]:
    """Hold this process (and the workers it starts) to one CPU while pinned."""
    if not pin or not hasattr(os, "sched_setaffinity"):
        yield
        return
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cpus)})
    try:
        yield
    finally:
        os.sched_setaffinity(0, cpus)
