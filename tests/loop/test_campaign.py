"""Monte Carlo campaigns with the real closed loop (the fake-run tests are in tests/sim)."""

import json

import pyarrow.parquet as pq
import pytest

from sim.campaign.records import comparable_record
from sim.campaign.store import load_campaign
from sim.cli import main

LOW_RES = ["--set", "camera.width_px=320", "--set", "camera.height_px=240"]


def test_six_run_benign_campaign(tmp_path, capsys):
    out = tmp_path / "mc"
    args = [
        "mc",
        "run",
        "scenarios/benign.yaml",
        "-n",
        "6",
        "--seed",
        "3",
        "--workers",
        "2",
        "--out",
        str(out),
        "--record",
        "all",
        *LOW_RES,
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "95 %" in printed or "Wilson" in printed
    records = [json.loads(p.read_text()) for p in sorted(out.glob("runs/*.json"))]
    assert len(records) == 6
    assert all("sim_error" not in r["failure_modes"] for r in records)
    # --record all: every run keeps its recording, moved out of its attempt folder and
    # named by its record (tests/sim has --record failures, the default).
    kept = sorted(str(p.relative_to(out)) for p in out.glob("runs/*/run.rrd"))
    assert kept == sorted(f"runs/{r['run_index']}/run.rrd" for r in records)
    assert sorted(r["recording"] for r in records) == kept
    assert not list((out / "runs").glob(".*"))  # no attempt folders left
    assert pq.read_table(out / "results.parquet").num_rows == 6
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 3
    # Rerunning the same command resumes: nothing is flown again, nothing duplicated.
    assert main(args) == 0
    assert len(sorted(out.glob("runs/*.json"))) == 6


def test_every_executor_gives_byte_identical_records(tmp_path, capsys):
    # In-process, local worker processes and dask: one thread per library everywhere,
    # so the same runs give the same bytes (wall-clock fields aside).
    pytest.importorskip("distributed", reason="dask.distributed is not installed")
    tiny = ["--set", "camera.width_px=160", "--set", "camera.height_px=120"]
    base = ["mc", "run", "scenarios/benign.yaml", *tiny, "-n", "2", "--selectors", "ils"]
    executors = {
        "in-process": ["--workers", "0"],
        "workers-2": ["--workers", "2"],
        "dask-local-2": ["--dask-local", "2"],
    }
    texts = {}
    for name, how in executors.items():
        out = tmp_path / name
        assert main([*base, *how, "--out", str(out)]) == 0
        _, records = load_campaign(out)
        assert [r["error"] for r in records] == [None, None]
        texts[name] = [json.dumps(comparable_record(r), sort_keys=True) for r in records]
    capsys.readouterr()
    assert texts["workers-2"] == texts["in-process"]
    assert texts["dask-local-2"] == texts["in-process"]


@pytest.mark.slow
def test_oracle_beats_blind_landing_on_hazardous(tmp_path, capsys):
    out = tmp_path / "mc"
    args = [
        "mc",
        "run",
        "scenarios/hazardous.yaml",
        "-n",
        "20",
        "--selectors",
        "ils,oracle",
        "--workers",
        "2",
        "--out",
        str(out),
        *LOW_RES,
    ]
    assert main(args) == 0
    print(capsys.readouterr().out)
    rows = pq.read_table(out / "results.parquet").to_pylist()
    rate = {
        s: sum(r["success"] for r in rows if r["selector"] == s) / 20 for s in ("ils", "oracle")
    }
    assert rate["oracle"] >= rate["ils"] + 0.5
