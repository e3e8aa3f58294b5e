"""Fake run functions for campaign tests (same signature as `sim.harness.runner.run_one`).

They return a deterministic summary computed from the (dispersed) spec and the run's
seeds, with a DESIGN.md section 6 shape, and, like `sim.harness.runner.run_one`, write a (tiny,
fake) ``run.rrd`` into ``out_dir`` when given one, so campaign code can be tested
without the closed loop. Imported by worker processes as ``fake_runs:<name>``, so this folder must be
on ``sys.path`` (pytest puts it there; spawned workers inherit the parent's path).
"""

from __future__ import annotations

import os
import socket
import sys
import time
from pathlib import Path

from sim.errors import InputError
from sim.seeding import run_streams

_SUCCESS_PROBABILITY = {"ils": 0.4, "oracle": 0.95, "hda": 0.8}


def fast_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """A deterministic summary: success and touchdown from the run's seeds and spec."""
    start_s = time.perf_counter()
    rng = run_streams(spec.seed, run_index, terrain_seed).misc
    u, miss_m, fuel_kg = rng.random(), rng.gamma(2.0, 1.5), rng.normal(150.0, 10.0)
    p = _SUCCESS_PROBABILITY[spec.hda.selector]
    # Low sun and many rocks make landing harder, so the report has trends to show.
    p *= min(1.0, spec.lighting.sun_elevation_deg / 20.0) * (1.0 - spec.terrain.rocks.abundance_k)
    success = bool(u < p)
    modes = (
        []
        if success
        else (["hazard_under_footprint"] if u < 0.9 else ["tipped_over", "hard_landing"])
    )
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "run.rrd").write_bytes(f"fake recording of run {run_index}".encode())
    x0, y0, _ = spec.approach.position_m
    latency_s = (
        spec.hda.latency_s if spec.hda.latency_s is not None else time.perf_counter() - start_s
    )
    return {
        "schema_version": 1,
        "scenario": {"name": spec.name, "sha256": spec.sha256()},
        "seed": spec.seed,
        "success": success,
        "failure_modes": modes,
        "touchdown": {
            "time_s": 60.0 + u,
            "position_m": [(x0 + 400.0) * 0.01 + miss_m * (u - 0.5), y0 * 0.01 + miss_m * 0.3, 0.0],
            "vertical_speed_mps": 1.0 + u,
            "horizontal_speed_mps": 0.5 * u,
            "tilt_deg": 10.0 * u,
        },
        "site": {
            "selected_m": [0.0, 0.0, 0.0],
            "miss_distance_m": float(miss_m),
            "distance_from_ils_m": 0.0,
            # Not the same as success (a landing needs only the lander's footprint, and
            # a landing can fail on a safe site): every third site is not truly safe.
            "truly_safe": run_index % 3 != 1,
        },
        "hda": {"latency_s": float(latency_s), "frames": 3},
        "guidance": {
            "fuel_used_kg": float(fuel_kg),
            "replans": 2,
            "max_solve_s": time.perf_counter() - start_s,
        },
        "terrain_seed": terrain_seed,
        "wall_s": time.perf_counter() - start_s,
    }


def slow_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """`fast_run` after a short sleep, so a campaign can be killed midway."""
    time.sleep(0.4)
    return fast_run(spec, run_index, out_dir, terrain_seed)


def raising_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """`fast_run`, except that run 2 raises."""
    if run_index == 2:
        raise RuntimeError("forced failure of run 2")
    return fast_run(spec, run_index, out_dir, terrain_seed)


def crashing_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """`fast_run`, except that run 1 kills its worker process (like a segfault would)."""
    if run_index == 1:
        os._exit(3)
    return fast_run(spec, run_index, out_dir, terrain_seed)


def out_dir_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """`fast_run`, its summary naming the ``out_dir`` it was given."""
    summary = fast_run(spec, run_index, out_dir, terrain_seed)
    summary["out_dir"] = None if out_dir is None else str(out_dir)
    return summary


def short_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """`fast_run` after 0.1 s, so that campaigns can be killed at any point cheaply."""
    time.sleep(0.1)
    return fast_run(spec, run_index, out_dir, terrain_seed)


# Run index -> exception class that `failing_run` raises (set it in-process, workers=0).
FAILURES: dict[int, type] = {}


def failing_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """`fast_run`, except that the runs named in `FAILURES` raise their exception."""
    if run_index in FAILURES:
        error = FAILURES[run_index]
        if error is InputError:
            raise InputError(
                "model.onnx", "hda.model_path", f"forced input error of run {run_index}"
            )
        raise error(f"forced {error.__name__} of run {run_index}")
    return fast_run(spec, run_index, out_dir, terrain_seed)


def input_error_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """Always raises the same `InputError`, as a run with an unusable model file would."""
    raise InputError("garbage.onnx", "hda.model_path", "cannot load hazard model garbage.onnx")


def _port_open(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def environment_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """`fast_run`, its summary also telling what the run saw: thread settings, port 8787."""
    import cv2

    from sim.campaign.executors import THREAD_ENV, _openblas_threads

    summary = fast_run(spec, run_index, out_dir, terrain_seed)
    summary["environment"] = {
        "port_8787_open": _port_open(8787),
        "cv2_threads": cv2.getNumThreads(),
        "openblas_threads": sorted(set(_openblas_threads(None).values())),
        "env": {name: os.environ.get(name) for name in THREAD_ENV},
        "numpy_loaded": "numpy" in sys.modules,
    }
    return summary


def sleepy_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """Marks its attempt folder (``started``), then sleeps for a minute: a long run."""
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        # Written then renamed: a reader that globs ``started`` never sees it empty.
        marker = Path(out_dir) / "started"
        marker.with_name("started.part").write_text(str(os.getpid()))
        marker.with_name("started.part").replace(marker)
    time.sleep(60.0)
    return fast_run(spec, run_index, out_dir, terrain_seed)


def one_cpu_run(spec, run_index=0, out_dir=None, terrain_seed=None, truth=None) -> dict:
    """`fast_run` that lands only when its process may run on one CPU alone."""
    summary = fast_run(spec, run_index, out_dir, terrain_seed, truth)
    summary["success"] = len(os.sched_getaffinity(0)) == 1
    return summary
