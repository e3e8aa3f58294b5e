"""Golden outputs: the shipped scenarios' summaries and a small campaign's records, stored.

What a run produces must not change when the code is reorganised: each case below flies
a shipped scenario (the selection latency fixed, so the wall clock does not move the
divert) and compares its summary, wall-clock fields aside, with the file stored under
`tests/loop/golden/` byte for byte (canonical JSON). A change of behaviour that is meant
updates the files in its own commit, saying why:

    LANDER_UPDATE_GOLDEN=1 pytest tests/loop/test_golden.py

The scenario's hash is left out: it hashes the resolved specification, which grows when a
setting becomes reachable from scenario files, without any change in what is flown.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tests.loop.conftest import strip_wall_clock

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("LANDER_UPDATE_GOLDEN") == "1"
FIXED_LATENCY = "hda.latency_s=2.0"

RUNS = {
    "nominal": ("scenarios/nominal.yaml", []),
    "hazardous-ils": ("scenarios/hazardous.yaml", ["hda.selector=ils"]),
    "hazardous-oracle": ("scenarios/hazardous.yaml", ["hda.selector=oracle"]),
    "hazardous-hda-labels": (
        "scenarios/hazardous.yaml",
        ["hda.selector=hda", "hda.detector=labels"],
    ),
    "hazardous-hda-network": (
        "scenarios/hazardous.yaml",
        ["hda.selector=hda", "hda.detector=network"],
    ),
}


def canonical(obj) -> str:
    return json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n"


def _without_hashes(obj):
    if isinstance(obj, dict):
        return {
            k: _without_hashes(v) for k, v in obj.items() if k not in ("sha256", "scenario_sha256")
        }
    if isinstance(obj, list):
        return [_without_hashes(v) for v in obj]
    return obj


def compare(name: str, obj) -> None:
    """Assert obj equals the stored golden file (or store it when updating)."""
    text = canonical(_without_hashes(obj))
    path = GOLDEN / f"{name}.json"
    if UPDATE:
        GOLDEN.mkdir(exist_ok=True)
        path.write_text(text)
        return
    assert path.is_file(), f"{path}: no golden file (make it with LANDER_UPDATE_GOLDEN=1)"
    want = path.read_text()
    if text != want:
        import difflib

        diff = "".join(
            list(
                difflib.unified_diff(want.splitlines(True), text.splitlines(True), "golden", "now")
            )[:60]
        )
        pytest.fail(f"{name}: output differs from {path}:\n{diff}")


@pytest.mark.parametrize("name", sorted(RUNS))
def test_shipped_scenario_summary_is_unchanged(name):
    from sim.harness.runner import run_one
    from sim.scenario import load_scenario

    path, overrides = RUNS[name]
    spec = load_scenario(path, [*overrides, FIXED_LATENCY, "sim.record=false"])
    summary = run_one(spec)
    assert summary["hda"]["latency_source"] == "scenario"
    compare(name, strip_wall_clock(summary))


def test_campaign_records_are_unchanged(tmp_path):
    from sim.campaign.records import comparable_record
    from sim.campaign.run import run_campaign
    from sim.campaign.store import load_campaign
    from sim.scenario import load_scenario

    spec = load_scenario("scenarios/hazardous.yaml", [FIXED_LATENCY])
    run_campaign(
        spec,
        2,
        seed=7,
        out_dir=tmp_path / "mc",
        workers=0,
        selectors=["ils", "oracle", "hda"],
        progress=False,
        report=False,
        record="none",
    )
    _, records = load_campaign(tmp_path / "mc")
    assert len(records) == 6
    rows = sorted(
        (comparable_record(r) for r in records), key=lambda r: (r["selector"], r["run_index"])
    )
    compare("campaign-hazardous-2x3", [strip_wall_clock(r) for r in rows])
