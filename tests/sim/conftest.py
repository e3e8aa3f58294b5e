"""Small worlds for the world/physics/camera tests (flat or sparse, small images)."""

import pytest

from sim.scenario import load_scenario

FLAT = [
    "terrain.fine_extent_m=40",
    "terrain.extent_m=200",
    "terrain.rms_slope_deg=0",
    "terrain.rocks.abundance_k=0",
    "terrain.craters.density_scale=0",
    "camera.width_px=320",
    "camera.height_px=240",
]


def small_spec(*overrides):
    """A scenario with a small, flat terrain and a 320 x 240 camera, plus overrides."""
    return load_scenario(None, [*FLAT, *overrides])


@pytest.fixture
def flat_spec():
    return small_spec
