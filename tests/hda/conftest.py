"""Shared synthetic frames for the hda tests (built once per session: ray-casting costs
about a second per 1024 px frame)."""

import pytest

from tests.hda.synthetic import approach_frames, make_terrain


@pytest.fixture(scope="session")
def terrain():
    return make_terrain(seed=3, n_rocks=150)


@pytest.fixture(scope="session")
def approach(terrain):
    frames, _ = approach_frames(terrain, seed=3, n_frames=3, dt_s=1.5, width_px=1024)
    return frames
