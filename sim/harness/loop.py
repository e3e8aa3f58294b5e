"""The closed loop: physics -> navigation -> camera -> site selection -> guidance -> physics.

`fly` is the control diagram of the testbed and nothing else; each block has one job:

- `Physics.advance` (sim.world.physics) steps the world for one control period, with
  collision detection only near the ground, and reports first contact;
- `Navigation.estimate` gives the state guidance and the HDA believe;
- `CameraSensor` (sim.harness.sensors) takes the imaging window's shots;
- `HdaLink` (sim.harness.link) runs the site selection when the window closes and hands
  the site to guidance after the selection's latency;
- `Pilot` (sim.harness.pilot) is guidance: approach hold, divert, engine off once landed;
- `LandingTask` (sim.harness.task) notes touchdown, settling and the end of the run.

Simulation time is the only clock: the lander keeps flying while the selection's latency
elapses. This module does not touch MuJoCo (an import-linter contract says so).
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from sim.harness.judge import Touchdown
from sim.harness.link import HdaLink
from sim.harness.navigation import Navigation
from sim.harness.pilot import Pilot
from sim.harness.sensors import CameraSensor
from sim.harness.task import LandingTask
from sim.scenario import ScenarioSpec
from sim.selectors import Selection
from sim.world.physics import Physics


@dataclass
class FlightResult:
    """What happened in one flight (the judge and the summary read it)."""

    touchdown: Touchdown | None = None
    selection: Selection | None = None
    site_W: np.ndarray | None = None  # the site flown to (None: kept the ILS)
    # The frames' navigation error: what a selector reading them places is off by it.
    nav_offset_W: np.ndarray = field(default_factory=lambda: np.zeros(3))
    selection_applied_s: float | None = None
    latency_s: float | None = None
    latency_source: str = ""
    frames_taken: int = 0
    frames_delivered: int = 0
    events: list[dict] = field(default_factory=list)
    timed_out: bool = False
    timings_s: dict = field(default_factory=dict)
    milestones_wall: dict = field(default_factory=dict)  # name -> time.perf_counter()


def fly(
    spec: ScenarioSpec,
    physics: Physics,
    navigation: Navigation,
    camera: CameraSensor,
    link: HdaLink,
    pilot: Pilot,
    task: LandingTask,
    recorder,
) -> FlightResult:
    """Fly one approach to touchdown and settling: the control diagram of the testbed."""
    dt_s = 1.0 / spec.guidance.control_hz
    clock = _Stopwatch()
    while not task.over(physics):
        nav = navigation.estimate(physics)
        camera.sense(nav)
        link.update(physics.time_s, nav, camera, pilot)
        cmd = pilot.command(nav, physics.time_s)
        with clock("physics_s"):
            touched = physics.advance(cmd, dt_s, watch_touchdown=not task.landed)
            task.observe(physics, touched, lambda: pilot.touchdown(navigation.estimate(physics)))
        with clock("recording_s"):
            recorder.log_state(physics.time_s, physics, cmd, pilot.controller, navigation.error_W)
    camera.finish()  # the last frames' truth, still rendering, reaches the recorder
    return FlightResult(
        touchdown=task.result(physics),
        selection=link.selection,
        site_W=link.site_W,
        nav_offset_W=camera.nav_offset_W,
        selection_applied_s=link.applied_s,
        latency_s=link.latency_s,
        latency_source=link.latency_source,
        frames_taken=camera.taken,
        frames_delivered=camera.delivered,
        events=task.events,
        timed_out=task.timed_out,
        timings_s={**camera.wall_s, **link.wall_s, **pilot.wall_s, **clock.totals},
        milestones_wall={
            "frames": camera.frames_ready_wall,
            "selection": link.selection_done_wall,
            "flight": time.perf_counter(),
        },
    )


class _Stopwatch:
    """Wall time per stage (for `lander bench loop`): ``with clock("physics_s"): ...``."""

    def __init__(self):
        self.totals: dict[str, float] = {}

    @contextmanager
    def __call__(self, key: str):
        t0 = time.perf_counter()
        yield
        self.totals[key] = self.totals.get(key, 0.0) + time.perf_counter() - t0
