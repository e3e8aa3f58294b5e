"""Shared pytest set-up: the --runslow flag (slow tests are skipped unless asked for)."""

import os

import pytest

import sim  # noqa: F401  (first: it pins OpenBLAS's kernels before numpy loads)

if not os.environ.get("MUJOCO_GL"):  # unset or empty: EGL (set but empty fails in MuJoCo)
    os.environ["MUJOCO_GL"] = "egl"


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run slow tests")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip_slow = pytest.mark.skip(reason="slow: pass --runslow to run")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)
