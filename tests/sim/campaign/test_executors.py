"""The registry of executors: every registered way of executing runs flies the same records."""

from __future__ import annotations

import contextlib

import pytest

from sim.campaign.executors import EXECUTORS, executor_for, make_executor
from sim.campaign.records import comparable_record
from sim.campaign.run import run_campaign
from sim.scenario import load_scenario

# How ``run_campaign`` (and ``lander mc``) asks for each registered executor; None: the
# address of a dask cluster that the test starts.
OPTIONS = {
    "in-process": {"workers": 0},
    "local": {"workers": 2},
    "dask-local": {"dask_local": 2},
    "dask-scheduler": None,
}
KWARGS = {"selectors": ["ils", "hda"], "run_fn": "fake_runs:fast_run", "progress": False}


@pytest.fixture(scope="module")
def spec():
    return load_scenario(
        None,
        [
            "name=executors",
            "dispersions.position_sigma_m=[5.0, 5.0, 2.0]",
            "dispersions.sun_elevation_deg=[10.0, 40.0]",
            "dispersions.terrain_seed=per_run",
        ],
    )


@pytest.fixture(scope="module")
def reference(spec, tmp_path_factory) -> list[dict]:
    """The records of the campaign flown in this process, wall-clock fields aside."""
    out = tmp_path_factory.mktemp("reference") / "mc"
    result = run_campaign(spec, 3, 5, out, workers=0, report=False, **KWARGS)
    return [comparable_record(r) for r in result.records]


def test_every_registered_executor_is_tested_here():
    assert set(OPTIONS) == set(EXECUTORS)


@pytest.mark.parametrize("name", sorted(EXECUTORS))
def test_every_registered_executor_flies_the_same_records(name, spec, reference, tmp_path):
    with contextlib.ExitStack() as stack:
        options = OPTIONS[name]
        if name.startswith("dask"):
            distributed = pytest.importorskip(
                "distributed", reason="dask.distributed is not installed (pip install -e '.[dask]')"
            )
        if options is None:
            cluster = stack.enter_context(
                distributed.LocalCluster(
                    n_workers=1,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    host="127.0.0.1",
                )
            )
            options = {"scheduler": cluster.scheduler_address}
        assert executor_for(**options).name == name
        result = run_campaign(spec, 3, 5, tmp_path / name, report=False, **options, **KWARGS)
    assert [comparable_record(r) for r in result.records] == reference


def test_an_unknown_executor_is_an_error_naming_the_registered_ones():
    with pytest.raises(ValueError, match="unknown executor 'gpu'") as info:
        make_executor("gpu")
    assert all(name in str(info.value) for name in EXECUTORS)


def test_contradictory_or_out_of_range_executor_options_are_refused():
    with pytest.raises(ValueError, match="not both"):
        executor_for(scheduler="tcp://127.0.0.1:8786", dask_local=2)
    with pytest.raises(ValueError, match="workers must be >= 0"):
        executor_for(workers=-1)
    with pytest.raises(ValueError, match="dask_local must be >= 1"):
        executor_for(dask_local=0)
    assert executor_for(workers=3).parallel == 3
    assert executor_for(scheduler="tcp://127.0.0.1:8786").parallel == 1
