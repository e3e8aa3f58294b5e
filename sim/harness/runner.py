"""One run, end to end: build the world, fly the loop, judge, summarise, record.

`run_one` is what `lander run` and every Monte Carlo worker call. It returns the
summary (DESIGN.md section 6) as a plain dict; `run_cli` also writes ``summary.json``
and ``run.rrd`` atomically and turns an internal error into a ``sim_error`` summary.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

from guidance.controller import Controller
from guidance.divert import DivertPlanner, PlannerConfig
from guidance.vehicle import VehicleParams
from sim.atomic import atomic_write_json
from sim.errors import InputError
from sim.harness.link import HdaLink
from sim.harness.loop import FlightResult, fly
from sim.harness.navigation import Navigation
from sim.harness.pilot import Pilot
from sim.harness.sensors import CameraSensor, camera_mount
from sim.harness.summary import ErrorSummary, summarise
from sim.harness.task import LandingTask
from sim.scenario import ScenarioSpec
from sim.selectors import SELECTORS, make_selector
from sim.world.build import build
from sim.world.labels import TruthLabeller
from sim.world.model import lander_inertia_kgm2
from sim.world.physics import Physics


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
    """Fly one run and return its summary (`RunSummary.to_dict`).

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
    recording = bool(spec.sim.record and out_dir is not None)
    # The camera is made with the world: its heightfield upload runs on its own thread
    # while the rest of the run is set up.
    needs_frames = SELECTORS.lookup(spec.hda.selector).needs_frames
    built = build(spec, run_index, terrain_seed, camera=needs_frames or recording)
    built_wall = time.perf_counter()
    camera = built.camera
    try:
        physics, navigation = flight_physics(spec, built, truth)
        selector = make_selector(spec, built.terrain)
        controller = make_controller(spec)
        result, recording_s = _fly_recorded(
            spec, run_index, out_dir if recording else None, built, physics, navigation, camera,
            selector, controller,
        )  # fmt: skip
    finally:
        if camera is not None:
            camera.close()
    summary = summarise(
        spec, run_index, terrain_seed, built, physics, controller, result, navigation
    )
    summary.wall_timings_s = {
        "terrain_s": built.terrain_s,
        "world_s": built.world_s,
        "renderer_s": built.renderer_s,
        "renderer_upload_s": camera.busy_s["upload_s"] if camera is not None else 0.0,
        **result.timings_s,
        "recording_close_s": recording_s,
        **_milestones_s(
            wall0,
            {
                "world": built_wall,
                "heightfields": camera.uploaded_wall if camera is not None else None,
                **result.milestones_wall,
            },
        ),
    }
    summary.wall_s = time.perf_counter() - wall0
    return summary.to_dict()


def _milestones_s(wall0: float, stamps: dict[str, float | None]) -> dict[str, float]:
    """The run's critical path as times since it started (``<name>_at_s``): the world
    built, the heightfields uploaded (on the render thread), the frames in the HDA's
    hands, the selection made, the flight over. Stages overlap, so these say what waited
    for what, where the ``_s`` durations cannot."""
    return {f"{k}_at_s": v - wall0 for k, v in stamps.items() if v is not None}


def flight_physics(spec: ScenarioSpec, built, truth: dict | None = None):
    """The run's (Physics, Navigation): the world as it flies, with the truth's
    dispersions (``thrust_scale``, ``isp_s``, ``mass_offset_kg``; `run_one`), and the
    navigation guidance and the camera poses believe (guidance's mass is the nominal)."""
    truth = truth or {}
    physics = Physics(
        built.world,
        thrust_scale=spec.faults.thrust_scale * truth.get("thrust_scale", 1.0),
        isp_s=truth.get("isp_s"),
        mass_offset_kg=truth.get("mass_offset_kg", 0.0),
    )
    navigation = Navigation(
        spec.navigation, spec.faults, built.streams.navigation, -truth.get("mass_offset_kg", 0.0)
    )
    return physics, navigation


def make_controller(spec: ScenarioSpec) -> Controller:
    """Divert guidance for the scenario's nominal vehicle (the planner keeps a reserve)."""
    vehicle = vehicle_params(spec)
    planner = DivertPlanner(
        planning_vehicle(spec, vehicle), PlannerConfig(n_nodes=spec.guidance.n_nodes)
    )
    return Controller(
        vehicle,
        replan_hz=spec.guidance.replan_hz,
        planner=planner,
        min_replan_tf_s=spec.guidance.freeze_replan_s,
    )


class NullRecorder:
    """Records nothing (recording disabled)."""

    def log_static(self, *a, **k):
        """No-op."""

    def log_frame(self, *a, **k):
        """No-op."""

    def log_selection(self, *a, **k):
        """No-op."""

    def log_state(self, *a, **k):
        """No-op."""

    def close(self) -> Path | None:
        """No-op."""
        return None


def _fly_recorded(
    spec, run_index, out_dir, built, physics, navigation, camera, selector, controller
) -> tuple[FlightResult, float]:
    """Wire the loop's blocks and fly, recording into out_dir (None: no recording).

    Anything that stops the run before the recording is complete (an error, Ctrl-C,
    SIGTERM as `sim.cli.app.Terminated`) drops its partial file. Returns the flight and the
    wall time of closing the recording."""
    recorder = NullRecorder()
    try:
        if out_dir is not None:
            # Imported here: rerun takes 0.4 to 0.7 s to import, which only a recorded run
            # pays, and by now the camera's heightfield upload runs beside it.
            from sim.harness.recording import Recorder

            Path(out_dir).mkdir(parents=True, exist_ok=True)
            recorder = Recorder(
                Path(out_dir) / "run.rrd",
                f"{spec.name}-{spec.seed}-{run_index}",
                spec.sim.record_hz,
            )
            recorder.log_static(built, camera.K, *camera_mount(physics, camera))
        # Truth labels where something reads them: the recording, or perfect perception.
        labelled = camera is not None and (out_dir is not None or selector.needs_labels)
        labeller = TruthLabeller.for_scenario(built.terrain, spec) if labelled else None
        task = LandingTask(spec, events=[])
        sensor = CameraSensor(
            spec, physics, camera, labeller, recorder, task.events, selector.needs_labels
        )
        link = HdaLink(spec, selector, sensor.window_end_s, recorder, task.events)
        pilot = Pilot(controller, sensor.window_end_s, spec.lander.com_height_m)
        result = fly(spec, physics, navigation, sensor, link, pilot, task, recorder)
        t0 = time.perf_counter()
        recorder.close()
        return result, time.perf_counter() - t0
    except BaseException:
        if not isinstance(recorder, NullRecorder):
            recorder.abort()
        raise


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
        atomic_write_json(out_dir / "summary.json", ErrorSummary.of(spec, 0, exc).to_dict())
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
