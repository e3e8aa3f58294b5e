"""Monte Carlo campaigns with fake run functions (tests/sim/campaign/fake_runs.py)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from sim.atomic import atomic_write_bytes
from sim.campaign.bench import bench_mc
from sim.campaign.dispersions import sample_run, truth_of
from sim.campaign.rows import package_version
from sim.campaign.run import format_summary, run_campaign
from sim.campaign.stats import wilson_interval
from sim.campaign.store import remove_temps
from sim.errors import InputError
from sim.scenario import ScenarioSpec, load_scenario

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]

DISPERSED = [
    "dispersions.position_sigma_m=[5.0, 5.0, 2.0]",
    "dispersions.velocity_sigma_mps=[0.3, 0.3, 0.2]",
    "dispersions.nav_position_bias_sigma_m=1.0",
    "dispersions.nav_position_noise_m=0.2",
    "dispersions.sun_elevation_deg=[10.0, 40.0]",
    "dispersions.sun_azimuth_deg=[90.0, 270.0]",
    "dispersions.terrain_seed=per_run",
    "dispersions.rock_abundance_k=[0.02, 0.1]",
    "dispersions.crater_density_scale=[0.5, 1.5]",
    "dispersions.thrust_error_sigma=0.02",
    "dispersions.isp_error_sigma=0.01",
    "dispersions.mass_error_sigma_kg=10.0",
    "dispersions.hda_latency_s=[2.0, 12.0]",
]


@pytest.fixture(scope="module")
def spec() -> ScenarioSpec:
    return load_scenario(None, ["name=mc-test", *DISPERSED])


def _run_files(out_dir: Path) -> list[str]:
    return sorted(p.name for p in (out_dir / "runs").glob("*.json"))


# --------------------------------------------------------------------------- dispersions
def test_dispersions_depend_only_on_seed_and_index_and_stay_in_range(spec):
    run_spec, values, terrain_seed = sample_run(spec, 7, 3)
    again = sample_run(spec, 7, 3)
    assert again[1] == values and again[2] == terrain_seed and again[0] == run_spec
    assert sample_run(spec, 7, 4)[1] != values
    assert sample_run(spec, 8, 3)[1] != values

    assert run_spec.seed == 7
    assert 10.0 <= values["sun_elevation_deg"] <= 40.0
    assert 90.0 <= values["sun_azimuth_deg"] <= 270.0
    assert 0.02 <= values["rock_abundance_k"] <= 0.1
    assert 0.5 <= values["crater_density_scale"] <= 1.5
    assert 2.0 <= values["hda_latency_s"] <= 12.0
    assert terrain_seed == values["terrain_seed"]
    # Applied to the run spec.
    assert run_spec.lighting.sun_elevation_deg == values["sun_elevation_deg"]
    assert run_spec.terrain.rocks.abundance_k == values["rock_abundance_k"]
    assert run_spec.terrain.craters.density_scale == values["crater_density_scale"]
    assert run_spec.hda.latency_s == values["hda_latency_s"]
    assert run_spec.navigation.position_noise_m == 0.2
    assert run_spec.approach.position_m[0] == pytest.approx(-400.0 + values["position_offset_x_m"])
    assert run_spec.approach.velocity_mps[2] == pytest.approx(
        -7.0 + values["velocity_offset_z_mps"]
    )
    # Vehicle errors stay out of the spec (guidance flies the nominal vehicle) and reach
    # the run as its truth.
    assert run_spec.lander == spec.lander
    truth = truth_of(spec, values)
    assert truth["thrust_scale"] == pytest.approx(1 + values["thrust_error"])
    assert truth["isp_s"] == pytest.approx(320.0 * (1 + values["isp_error"]))
    assert truth["mass_offset_kg"] == pytest.approx(values["mass_error_kg"])

    # Turning one dispersion off leaves the others' values alone.
    fewer = load_scenario(None, ["name=mc-test", *DISPERSED[1:]])
    _, fewer_values, _ = sample_run(fewer, 7, 3)
    assert "position_offset_x_m" not in fewer_values
    assert all(fewer_values[k] == v for k, v in values.items() if not k.startswith("position_"))

    # No dispersions: nothing varies, the terrain is the campaign seed's.
    plain_spec, plain_values, plain_terrain = sample_run(ScenarioSpec(), 5, 2)
    assert plain_values == {} and plain_terrain is None
    assert plain_spec == ScenarioSpec(seed=5)


def test_impossible_dispersion_is_an_input_error():
    bad = load_scenario(None, ["dispersions.sun_elevation_deg=[50.0, 120.0]"])
    with pytest.raises(InputError, match="dispersions.sun_elevation_deg"):
        for i in range(20):
            sample_run(bad, 0, i)
    with pytest.raises(InputError, match="dispersions.rock_abundance_k"):
        run_campaign(
            load_scenario(None, ["dispersions.rock_abundance_k=[0.2, 0.1]"]),
            2,
            0,
            Path("/nonexistent/never-made"),
            run_fn="fake_runs:fast_run",
        )


# --------------------------------------------------------------------------- campaigns
def test_six_run_campaign_writes_records_parquet_report_and_summary(spec, tmp_path):
    out = tmp_path / "mc"
    result = run_campaign(spec, 6, 11, out, workers=0, run_fn="fake_runs:fast_run", progress=False)

    assert _run_files(out) == sorted(f"{i}.json" for i in range(6))
    assert len(result.records) == 6
    for i, record in enumerate(result.records):
        assert record["index"] == i and record["campaign_seed"] == 11
        assert record["dispersion"] == sample_run(spec, 11, i)[1]
        assert record["run_seed"]["terrain_seed"] == record["dispersion"]["terrain_seed"]

    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 6
    columns = set(table.column_names)
    for col in (
        "selector",
        "success",
        "failure_modes",
        "fm_sim_error",
        "fm_hazard_under_footprint",
        "miss_distance_m",
        "fuel_used_kg",
        "hda_latency_s",
        "wall_s",
        "disp_sun_elevation_deg",
        "disp_rock_abundance_k",
    ):
        assert col in columns
    assert table.column("success").to_pylist() == [r["success"] for r in result.records]

    page = (out / "report.html").read_text()
    assert result.report_path == out / "report.html"
    assert page.count("data:image/png;base64,") >= 6

    meta = json.loads((out / "campaign.json").read_text())
    assert meta["scenario_sha256"] == spec.sha256()
    assert (meta["n_runs"], meta["seed"], meta["selectors"]) == (6, 11, None)

    text = format_summary(result)
    k = sum(r["success"] for r in result.records)
    low, high = wilson_interval(k, 6)
    assert f"[{100 * low:.1f}%, {100 * high:.1f}%]" in text
    assert "ils" in text
    # The site-truth column: the runs whose summary says the selected site is truly safe.
    safe = sum(bool(r["summary"]["site"].get("truly_safe")) for r in result.records)
    (row,) = result.table
    assert row["truly_safe"] == safe != k  # site truth, not landing success
    assert (row["safe_low"], row["safe_high"]) == wilson_interval(safe, 6)
    assert "site truly safe" in text and "site truly safe" in page


def test_selectors_fly_the_same_dispersions_and_pair_up(spec, tmp_path):
    out = tmp_path / "cmp"
    result = run_campaign(
        spec,
        3,
        2,
        out,
        workers=0,
        selectors=["ils", "oracle", "hda"],
        run_fn="fake_runs:fast_run",
        progress=False,
        report=False,
    )
    assert _run_files(out) == sorted(
        f"{s}-{i}.json" for s in ("ils", "oracle", "hda") for i in range(3)
    )
    assert sorted(r["index"] for r in result.records) == list(range(9))
    for i in range(3):
        mine = [r for r in result.records if r["run_index"] == i]
        assert [r["selector"] for r in mine] == ["ils", "oracle", "hda"]
        assert all(r["dispersion"] == mine[0]["dispersion"] for r in mine)
    assert [row["selector"] for row in result.table] == ["ils", "oracle", "hda"]
    assert all(row["n"] == 3 for row in result.table)
    text = format_summary(result)
    assert "oracle" in text and "hda" in text


def test_a_raising_run_is_recorded_as_sim_error_and_the_rest_complete(spec, tmp_path):
    result = run_campaign(
        spec,
        4,
        0,
        tmp_path,
        workers=0,
        run_fn="fake_runs:raising_run",
        progress=False,
        report=False,
    )
    assert len(result.records) == 4
    bad = result.records[2]
    assert bad["success"] is False and bad["failure_modes"] == ["sim_error"]
    assert "forced failure of run 2" in bad["error"] and "Traceback" in bad["error"]
    assert all(r["summary"] is not None for i, r in enumerate(result.records) if i != 2)
    assert result.table[0]["failure_counts"]["sim_error"] == 1


def test_a_run_that_kills_its_worker_is_blamed_alone(spec, tmp_path):
    result = run_campaign(
        spec,
        4,
        0,
        tmp_path,
        workers=2,
        run_fn="fake_runs:crashing_run",
        progress=False,
        report=False,
    )
    assert [r["failure_modes"] == ["sim_error"] for r in result.records] == [
        False,
        True,
        False,
        False,
    ]
    assert "worker process died" in result.records[1]["error"]


def test_resuming_into_another_scenarios_folder_is_refused(spec, tmp_path):
    run_campaign(
        spec, 2, 0, tmp_path, workers=0, run_fn="fake_runs:fast_run", progress=False, report=False
    )
    other = spec.model_copy(update={"name": "another"})
    with pytest.raises(InputError, match="scenario_sha256") as info:
        run_campaign(other, 2, 0, tmp_path, workers=0, run_fn="fake_runs:fast_run", progress=False)
    assert "\n" not in str(info.value) and "campaign.json" in str(info.value)
    with pytest.raises(InputError, match="seed"):
        run_campaign(spec, 2, 1, tmp_path, workers=0, run_fn="fake_runs:fast_run", progress=False)


def test_bench_mc_reports_runs_per_minute(spec):
    result = bench_mc(
        spec, n_runs=2, run_fn="fake_runs:fast_run", configs=("local-1", "dask-local-2")
    )
    assert set(result["configs"]) == {"local-1", "dask-local-2"}
    local = result["configs"]["local-1"]
    assert local["runs_per_min"] > 0 and local["wall_s"] > 0
    dask = result["configs"]["dask-local-2"]
    assert "skipped" in dask or dask["runs_per_min"] > 0


@pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs CPU affinity and two CPUs",
)
def test_bench_mc_one_core_worker_runs_on_one_cpu_and_gives_the_cpus_back(spec):
    cpus = os.sched_getaffinity(0)
    result = bench_mc(
        spec, n_runs=2, run_fn="fake_runs:one_cpu_run", configs=("local-1-one-core", "local-1")
    )
    assert result["configs"]["local-1-one-core"]["success_rate"] == 1.0
    assert result["configs"]["local-1"]["success_rate"] == 0.0
    assert os.sched_getaffinity(0) == cpus


# --------------------------------------------------------------------------- recordings
def _recordings(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in out.glob("runs/*/*.rrd"))


def test_record_failures_keeps_only_the_failed_runs_recordings(spec, tmp_path):
    out = tmp_path / "mc"
    result = run_campaign(spec, 8, 4, out, workers=0, run_fn="fake_runs:fast_run", progress=False)
    failed = [r for r in result.records if not r["success"]]
    assert failed and len(failed) < len(result.records)
    assert _recordings(out) == sorted(f"runs/{r['run_index']}/run.rrd" for r in failed)
    for r in result.records:
        assert r["recording"] == (None if r["success"] else f"runs/{r['run_index']}/run.rrd")
    assert not list((out / "runs").glob(".*"))  # no attempt folders left
    page = (out / "report.html").read_text()
    for r in failed:
        assert f'href="runs/{r["run_index"]}/run.rrd"' in page
        assert f'href="runs/{r["run_index"]}.json"' in page
    assert "8 of 8 records present, " + str(len(failed)) + " recordings kept" in page
    columns = pq.read_table(out / "results.parquet").to_pydict()
    assert columns["recording"] == [r["recording"] for r in result.records]


def test_record_all_keeps_every_recording_and_none_records_nothing(spec, tmp_path):
    kwargs = {"workers": 0, "progress": False, "report": False}
    every = run_campaign(
        spec, 3, 4, tmp_path / "all", run_fn="fake_runs:fast_run", record="all", **kwargs
    )
    assert _recordings(tmp_path / "all") == [f"runs/{i}/run.rrd" for i in range(3)]
    assert [r["recording"] for r in every.records] == [f"runs/{i}/run.rrd" for i in range(3)]
    none = run_campaign(
        spec, 3, 4, tmp_path / "none", run_fn="fake_runs:out_dir_run", record="none", **kwargs
    )
    assert [r["summary"]["out_dir"] for r in none.records] == [None] * 3
    assert [r["recording"] for r in none.records] == [None] * 3
    assert sorted(p.name for p in (tmp_path / "none" / "runs").iterdir()) == [
        f"{i}.json" for i in range(3)
    ]
    with pytest.raises(InputError, match="--record"):
        run_campaign(
            spec, 3, 4, tmp_path / "bad", run_fn="fake_runs:fast_run", record="some", **kwargs
        )
    assert not (tmp_path / "bad").exists()


def test_each_attempt_flies_into_its_own_folder(spec, tmp_path):
    # Every attempt of a run gets a fresh hidden folder; the campaign process makes the
    # kept one the run's folder and removes the others.
    out = tmp_path / "mc"
    first = run_campaign(
        spec,
        1,
        0,
        out,
        workers=0,
        run_fn="fake_runs:out_dir_run",
        progress=False,
        report=False,
        record="all",
    )
    again = run_campaign(
        spec,
        1,
        0,
        out,
        workers=0,
        run_fn="fake_runs:out_dir_run",
        progress=False,
        report=False,
        record="all",
        retry_errors=True,
    )
    assert again.resumed_runs == 1  # a run that completed is never flown again
    (out / "runs" / "0.json").unlink()
    third = run_campaign(
        spec,
        1,
        0,
        out,
        workers=0,
        run_fn="fake_runs:out_dir_run",
        progress=False,
        report=False,
        record="all",
    )
    given = [r.records[0]["summary"]["out_dir"] for r in (first, third)]
    assert len(set(given)) == 2
    for d in map(Path, given):
        assert d.parent == out / "runs" and d.name.startswith(".0.") and d.name.endswith(".tmp")
        assert not d.exists()  # became runs/0 or was removed
    assert (out / "runs" / "0" / "run.rrd").is_file()
    assert third.records[0]["recording"] == "runs/0/run.rrd"


def test_temporaries_are_removed(tmp_path):
    (tmp_path / "runs").mkdir()
    temps = [tmp_path / "runs" / ".1.json.ab.tmp", tmp_path / ".campaign.json.cd.tmp"]
    folder = tmp_path / "runs" / ".3.ef.tmp"
    keep = [tmp_path / "runs" / "1.json", tmp_path / "campaign.json", tmp_path / "notes.tmp"]
    for f in temps + keep:
        f.write_text("x")
    folder.mkdir()
    (folder / "run.rrd").write_text("x")
    remove_temps(tmp_path)
    assert sorted(p for p in tmp_path.rglob("*") if p.is_file()) == sorted(keep)
    assert not folder.exists()


# --------------------------------------------------------------------------- outputs
def test_results_parquet_has_no_index_column_and_carries_its_metadata(spec, tmp_path):
    out = tmp_path / "mc"
    run_campaign(
        spec,
        3,
        2,
        out,
        workers=0,
        selectors=["ils", "hda"],
        run_fn="fake_runs:fast_run",
        progress=False,
        report=False,
    )
    table = pq.read_table(out / "results.parquet")
    names = table.column_names
    assert "index" not in names and not any(n.startswith("__index") for n in names)
    assert table.column("record_index").to_pylist() == [0, 3, 1, 4, 2, 5]
    metadata = {k.decode(): v.decode() for k, v in table.schema.metadata.items()}
    assert "pandas" not in metadata
    assert metadata["scenario_sha256"] == spec.sha256()
    assert metadata["scenario_name"] == "mc-test"
    assert metadata["package_version"] == package_version() != "unknown"
    units = json.loads(metadata["units"])
    assert set(units) == set(names)
    assert units["miss_distance_m"] == "m" and units["vertical_speed_mps"] == "m/s"
    assert units["fuel_used_kg"] == "kg" and units["tilt_deg"] == "deg"
    assert units["wall_s"] == "s" and units["disp_sun_elevation_deg"] == "deg"
    assert units["success"] == "" and units["disp_rock_abundance_k"] == ""


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_outputs_get_the_usual_permissions(spec, tmp_path, umask):
    old = os.umask(umask)
    try:
        atomic_write_bytes(tmp_path / "one.bin", b"x")
        out = tmp_path / "mc"
        run_campaign(spec, 2, 0, out, workers=0, run_fn="fake_runs:fast_run", progress=False)
    finally:
        os.umask(old)
    want = 0o666 & ~umask
    files = [
        tmp_path / "one.bin",
        out / "campaign.json",
        out / "results.parquet",
        out / "report.html",
    ]
    files += list(out.glob("runs/*.json"))
    assert {f.name: f.stat().st_mode & 0o777 for f in files} == {f.name: want for f in files}
    # No temporaries left; the lock file stays (empty: no holder).
    assert [p.relative_to(tmp_path) for p in tmp_path.rglob(".*")] == [Path("mc/.lock")]
    assert (out / ".lock").read_text() == ""


def test_a_dispersion_impossible_at_sampling_writes_nothing(tmp_path):
    bad = load_scenario(None, ["dispersions.sun_elevation_deg=[50.0, 120.0]"])
    with pytest.raises(InputError, match="dispersions.sun_elevation_deg"):
        run_campaign(
            bad, 20, 0, tmp_path / "mc", workers=0, run_fn="fake_runs:fast_run", progress=False
        )
    assert not (tmp_path / "mc").exists()


def test_summary_table_columns_fit_long_selector_names():
    from sim.campaign.run import CampaignResult

    row = {"n": 30, "successes": 30, "rate": 1.0, "low": 0.886, "high": 1.0}
    row |= {"truly_safe": 30, "safe_low": 0.886, "safe_high": 1.0}
    result = CampaignResult(
        scenario_name="s",
        n_runs=30,
        seed=0,
        out_dir="out",
        selectors=("oracle", "perfect_perception"),
        records=[],
        table=[
            {**row, "selector": "oracle", "failure_counts": {}},
            {**row, "selector": "perfect_perception", "failure_counts": {"timeout": 1}},
        ],
    )
    lines = format_summary(result).splitlines()
    header, oracle, perfect = lines[1:4]
    assert header.index("runs") + 4 == oracle.index("30") + 2 == perfect.index("30") + 2
    modes_head, timeout = lines[-2:]
    assert modes_head.endswith("perfect_perception") and timeout.endswith("1")
    assert len(modes_head) == len(timeout)
