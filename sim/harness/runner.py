"""One run, end to end: build the world, fly the loop, judge, summarise, record.

`run_one` is what `lander run` and every Monte Carlo worker call. It returns the
summary (DESIGN.md section 6) as a plain dict; `run_cli` also writes ``summary.json``
and ``run.rrd`` atomically and turns an internal error into a ``sim_error`` summary.
"""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np

from guidance.controller import Controller
from guidance.divert import DivertPlanner, PlannerConfig
from guidance.vehicle import VehicleParams
from sim.atomic import atomic_write_json
from sim.errors import InputError
from sim.harness.judge import FailureMode, judge
from sim.harness.loop import FlightResult, camera_mount, fly
from sim.harness.navigation import Navigation
from sim.harness.recording import NullRecorder, Recorder
from sim.harness.selectors import make_selector
from sim.scenario import ScenarioSpec
from sim.world.build import build
from sim.world.camera import Camera
from sim.world.labels import TruthLabeller
from sim.world.model import lander_inertia_kgm2
from sim.world.physics import Physics

SCHEMA_VERSION = 1
# Keys whose values come from the wall clock (excluded from determinism comparisons);
# ``latency_s`` is one when the scenario lets the selector's wall time set it.
WALL_CLOCK_KEYS = ("wall_s", "wall_timings_s", "max_solve_s", "compute_s", "latency_s")


def vehicle_params(spec: ScenarioSpec) -> VehicleParams:
    """What guidance knows of the vehicle: the scenario's nominal lander."""
    lan, g = spec.lander, spec.guidance
    return VehicleParams(
        dry_mass_kg=lan.dry_mass_kg,
        propellant_kg=lan.propellant_kg,
        thrust_max_N=lan.thrust_max_N * lan.throttle_max,
        throttle_min=lan.throttle_min / lan.throttle_max,
        isp_s=lan.isp_s,
        max_tilt_deg=g.max_tilt_deg,
        glide_slope_deg=g.glide_slope_deg,
        max_speed_mps=g.max_speed_mps,
        torque_max_Nm=lan.torque_max_Nm,
        inertia_kgm2=tuple(
            float(v) for v in lander_inertia_kgm2(spec, lan.dry_mass_kg + lan.propellant_kg)
        ),
        h_term_m=g.h_term_m,
        v_td_mps=g.v_td_mps,
    )


def planning_vehicle(spec: ScenarioSpec, vehicle: VehicleParams) -> VehicleParams:
    """The vehicle the planner plans for: the top of the throttle range held in reserve.

    A fuel-optimal plan brakes at full thrust at the end; a controller following it
    then has no authority left for errors and the re-plans turn infeasible. The
    planner gets ``thrust_max * (1 - plan_thrust_margin)`` and a pointing cone
    ``plan_tilt_margin_deg`` narrower; the controller keeps the full envelope.
    """
    margin = spec.guidance.plan_thrust_margin
    t_max = vehicle.thrust_max_N * (1.0 - margin)
    return replace(
        vehicle,
        thrust_max_N=t_max,
        throttle_min=min(vehicle.thrust_min_N / t_max, 1.0),
        max_tilt_deg=vehicle.max_tilt_deg - spec.guidance.plan_tilt_margin_deg,
    )


def run_one(
    spec: ScenarioSpec,
    run_index: int = 0,
    out_dir: Path | None = None,
    terrain_seed: int | None = None,
    truth: dict | None = None,
) -> dict:
    """Fly one run and return its summary.

    Args:
        spec: the resolved scenario.
        run_index: index in a campaign (0 for a single run); seeds the run's streams.
        out_dir: where ``run.rrd`` goes when the scenario records (None: no recording).
        terrain_seed: terrain seed (default: the scenario seed).
        truth: values that differ between the truth and what guidance knows, from
            Monte Carlo dispersions: ``thrust_scale``, ``isp_s``, ``mass_offset_kg``.
    """
    wall0 = time.perf_counter()
    truth = truth or {}
    built = build(spec, run_index, terrain_seed)
    physics = Physics(
        built.world,
        thrust_scale=spec.faults.thrust_scale * truth.get("thrust_scale", 1.0),
        isp_s=truth.get("isp_s"),
        mass_offset_kg=truth.get("mass_offset_kg", 0.0),
    )
    navigation = Navigation(
        spec.navigation, spec.faults, built.streams.navigation, -truth.get("mass_offset_kg", 0.0)
    )
    needs_camera = spec.hda.selector == "hda" or (spec.sim.record and out_dir is not None)
    t0 = time.perf_counter()
    camera = Camera(built.world) if needs_camera else None
    renderer_s = time.perf_counter() - t0
    labeller = None
    if camera is not None:
        labeller = TruthLabeller.for_scenario(built.terrain, spec)
    selector = make_selector(spec, built.terrain)
    vehicle = vehicle_params(spec)
    planner = DivertPlanner(
        planning_vehicle(spec, vehicle), PlannerConfig(n_nodes=spec.guidance.n_nodes)
    )
    controller = Controller(
        vehicle,
        replan_hz=spec.guidance.replan_hz,
        planner=planner,
        min_replan_tf_s=spec.guidance.freeze_replan_s,
    )
    recorder = NullRecorder()
    # Anything that stops the run before the recording is complete (an error, Ctrl-C,
    # SIGTERM as `sim.cli.Terminated`) drops its partial file.
    try:
        if spec.sim.record and out_dir is not None:
            Path(out_dir).mkdir(parents=True, exist_ok=True)
            recorder = Recorder(
                Path(out_dir) / "run.rrd",
                f"{spec.name}-{spec.seed}-{run_index}",
                spec.sim.record_hz,
            )
            R_BC, r_BC = camera_mount(physics, camera)
            recorder.log_static(built, camera.K, R_BC, r_BC)
        result = fly(
            spec,
            physics,
            navigation,
            camera,
            labeller,
            selector,
            controller,
            recorder,
            built.world.rock_geom_to_rock,
        )
        t0 = time.perf_counter()
        recorder.close()
        recording_s = time.perf_counter() - t0
    except BaseException:
        if isinstance(recorder, Recorder):
            recorder.abort()
        raise
    finally:
        if camera is not None:
            camera.close()
    summary = summarise(
        spec, run_index, terrain_seed, built, physics, controller, result, navigation
    )
    summary["wall_timings_s"] = {
        "terrain_s": built.terrain_s,
        "world_s": built.world_s,
        "renderer_s": renderer_s,
        **result.timings_s,
        "recording_close_s": recording_s,
    }
    summary["wall_s"] = time.perf_counter() - wall0
    return summary


def summarise(
    spec, run_index, terrain_seed, built, physics, controller, result: FlightResult, navigation
) -> dict:
    """The summary dict of a flown run (DESIGN.md section 6)."""
    g = controller.summary()
    guidance_failed = bool(result.touchdown is None and g["fallbacks"])
    sel = result.selection
    no_site = sel is None or sel.site_W is None
    verdict = judge(
        spec,
        built.terrain,
        result.touchdown,
        result.site_W,
        fuel_exhausted=physics.fuel_exhausted,
        guidance_failed=guidance_failed,
        no_safe_site=no_site and spec.hda.selector != "ils",
        timed_out=result.timed_out,
    )
    td = result.touchdown
    site = result.site_W
    summary = {
        "schema_version": SCHEMA_VERSION,
        "scenario": {"name": spec.name, "sha256": spec.sha256()},
        "seed": spec.seed,
        "run_index": run_index,
        "terrain_seed": spec.seed if terrain_seed is None else terrain_seed,
        "success": verdict.success,
        "failure_modes": list(verdict.failure_modes),
        "touchdown": None
        if td is None
        else {
            "time_s": td.time_s,
            "position_m": _list(td.position_m),
            "final_position_m": _list(td.final_position_m),
            "vertical_speed_mps": td.vertical_speed_mps,
            "horizontal_speed_mps": td.horizontal_speed_mps,
            "tilt_deg": td.final_tilt_deg,
            "terrain_slope_deg": verdict.terrain_slope_deg,
            "max_hazard_height_m": verdict.max_hazard_height_m,
            "pads_touching": list(td.pads_touching),
            "other_parts_touched": list(td.other_parts_touched),
            "rocks_touched": list(td.rocks_touched),
        },
        "site": {
            "selector": spec.hda.selector,
            "selected_m": None if site is None else _list(site),
            "flown_to": "site" if site is not None else "ils",
            "miss_distance_m": verdict.miss_distance_m,
            "distance_from_ils_m": None if site is None else float(math.hypot(site[0], site[1])),
            "truly_safe": verdict.site_truly_safe,
        },
        "hda": {
            "latency_s": result.latency_s,
            "latency_source": result.latency_source,
            "budget_s": spec.hda.budget_s,
            "within_budget": None
            if result.latency_s is None
            else bool(result.latency_s <= spec.hda.budget_s),
            "compute_s": None if sel is None else sel.compute_s,
            "frames": {"taken": result.frames_taken, "delivered": result.frames_delivered},
            "reason": None if sel is None else sel.reason,
            "sites": [] if sel is None else sel.sites,
        },
        "guidance": {
            "fuel_used_kg": physics.propellant_used_kg,
            "fuel_left_kg": physics.propellant_kg,
            "replans": g["replans"],
            "max_solve_s": g["max_solve_s"],
            "fallbacks": g["fallbacks"],
        },
        "faults": {
            "drop_frames": list(spec.faults.drop_frames),
            "nav_bias_step_applied": navigation.bias_step_applied,
            "thrust_scale": spec.faults.thrust_scale,
            "hda_extra_latency_s": spec.faults.hda_extra_latency_s,
        },
        "events": result.events,
        "sim_time_s": physics.time_s,
    }
    return _plain(summary)


def _list(v) -> list[float]:
    return [float(x) for x in np.asarray(v).ravel()]


def _plain(obj):
    """Numpy scalars and arrays to JSON-ready Python values."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def error_summary(spec: ScenarioSpec, run_index: int, exc: BaseException) -> dict:
    """A summary for a run that raised: `sim_error` with its traceback."""
    return {
        "schema_version": SCHEMA_VERSION,
        "scenario": {"name": spec.name, "sha256": spec.sha256()},
        "seed": spec.seed,
        "run_index": run_index,
        "success": False,
        "failure_modes": [FailureMode.SIM_ERROR],
        "error": f"{type(exc).__name__}: {exc}",
        "traceback": "".join(traceback.format_exception(exc)),
    }


def run_cli(spec: ScenarioSpec, out_dir: Path, scenario_file: str | None = None) -> dict:
    """`lander run`: fly, then write ``summary.json`` (and ``run.rrd``) into ``out_dir``.

    Bad input found while building (e.g. an unusable model file) writes nothing; an
    internal error still writes a ``sim_error`` summary, then re-raises (exit 1).
    """
    out_dir = Path(out_dir)
    try:
        summary = run_one(spec, 0, out_dir)
    except InputError:
        raise
    except Exception as exc:
        out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out_dir / "summary.json", error_summary(spec, 0, exc))
        raise
    out_dir.mkdir(parents=True, exist_ok=True)
    if scenario_file:
        summary["scenario"]["file"] = str(scenario_file)
    atomic_write_json(out_dir / "summary.json", summary)
    return summary


def outcome_line(summary: dict) -> str:
    """One line: outcome, failure modes, touchdown numbers."""
    if summary.get("failure_modes") == ["sim_error"]:
        return f"SIM_ERROR: {summary.get('error')}"
    td = summary.get("touchdown") or {}
    site = summary.get("site") or {}
    head = (
        "LANDED" if summary["success"] else "FAILED (" + ", ".join(summary["failure_modes"]) + ")"
    )
    if not td:
        return f"{head}: no touchdown"
    miss = site.get("miss_distance_m")
    return (
        f"{head}: selector {site.get('selector')}, touchdown t={td['time_s']:.1f} s, "
        f"v_z={td['vertical_speed_mps']:.2f} m/s, v_h={td['horizontal_speed_mps']:.2f} m/s, "
        f"tilt={td['tilt_deg']:.1f} deg, miss={miss:.2f} m, "
        f"fuel={summary['guidance']['fuel_used_kg']:.1f} kg"
    )
