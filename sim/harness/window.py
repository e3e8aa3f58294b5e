"""The imaging window alone: the frames the HDA would get, without flying to touchdown.

For HDA studies and tests that need rendered frames with navigation poses and truth but
not the rest of the flight (`lander bench hda`, the SfM-against-truth tests).
"""

from __future__ import annotations

import numpy as np

from guidance.attitude import AttitudeController
from guidance.controller import approach_hold
from hda.types import Frame
from sim.harness.runner import flight_physics, vehicle_params
from sim.harness.sensors import camera_mount, frame_times_s, nav_camera_pose
from sim.scenario import ScenarioSpec
from sim.world.build import Built, build
from sim.world.camera import Camera, camera_pose
from sim.world.labels import TruthLabeller


def render_imaging_window(
    spec: ScenarioSpec,
    run_index: int = 0,
    terrain_seed: int | None = None,
    truth: dict | None = None,
) -> tuple[list, Built, np.ndarray]:
    """The imaging window's frames of a scenario, flown open loop as the closed loop flies
    it: the same control steps (`Physics.advance` at the control rate) and navigation
    draws, so the frames are those of `lander run` / `lander mc` bit for bit.

    Args:
        spec: the scenario (for a campaign's run, its dispersed spec).
        run_index, terrain_seed: the run's index and terrain seed (`sim.world.build.build`;
            a campaign's run ``i`` has index ``i`` and the terrain seed it drew).
        truth: the run's truth dispersions (`sim.campaign.dispersions.truth_of`; None: none).

    Returns the HDA frames (RGB, K, navigation pose, truth labels), the built world,
    whose terrain is the truth to compare the HDA's products with, and the frames'
    navigation error (the mean of navigation minus true camera position, m; as
    `CameraSensor.nav_offset_W`): what the HDA places from the frames is off by it.
    """
    built = build(spec, run_index, terrain_seed)
    physics, nav = flight_physics(spec, built, truth)
    cam = Camera(built.world)
    lab = TruthLabeller.for_scenario(built.terrain, spec)
    R_BC, r_BC = camera_mount(physics, cam)
    att = AttitudeController(vehicle_params(spec))
    frames, offsets = [], []
    shots = frame_times_s(spec)
    dt_s = 1.0 / spec.guidance.control_hz
    while True:  # one control step a turn, as `sim.harness.loop.fly`
        n = nav.estimate(physics)
        while shots and physics.time_s >= shots[0] - 1e-9:
            shots.pop(0)
            f = cam.render(physics.data, physics.time_s)
            pose = nav_camera_pose(n, R_BC, r_BC)
            offsets.append(pose.r_W - camera_pose(built.world, physics.data).r_W)
            frames.append(
                Frame(
                    f.rgb,
                    f.K,
                    pose.R_WC,
                    pose.r_W,
                    f.t_s,
                    lab.label(f, built.world.rock_geom_to_rock),
                )
            )
        if not shots:
            break
        physics.advance(approach_hold(n, att, att.vehicle.gravity_mps2), dt_s)
    cam.close()
    return frames, built, np.mean(offsets, axis=0)
