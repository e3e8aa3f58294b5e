"""Closed-loop runs shared by the loop tests (each run flies the whole approach)."""

from pathlib import Path

import pytest

from sim.harness.runner import run_cli, run_one
from sim.harness.summary import WALL_CLOCK_KEYS
from sim.scenario import load_scenario

SMALL_CAMERA = ["camera.width_px=320", "camera.height_px=240"]


def fly(scenario: str, *overrides: str, out: Path | None = None) -> dict:
    """Fly a scenario (no recording unless ``out`` is given) and return its summary."""
    spec = load_scenario(scenario, list(overrides))
    if out is None:
        return run_one(load_scenario(scenario, [*overrides, "sim.record=false"]))
    return run_cli(spec, out)


def strip_wall_clock(obj):
    """A summary without its wall-clock fields (for determinism comparisons)."""
    if isinstance(obj, dict):
        return {k: strip_wall_clock(v) for k, v in obj.items() if k not in WALL_CLOCK_KEYS}
    if isinstance(obj, list):
        return [strip_wall_clock(v) for v in obj]
    return obj


@pytest.fixture(scope="session")
def benign_recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("benign")
    return fly("scenarios/benign.yaml", *SMALL_CAMERA, out=out), out
