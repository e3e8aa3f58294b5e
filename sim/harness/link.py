"""The link between the HDA and guidance: when the selection runs, its latency, the hand-off.

When the imaging window closes, the selector gets the frames that arrived and the
reachability of sites from the current navigation state. Simulation time is the only
clock: the selection's wall time becomes a simulated latency (or the scenario fixes it),
and the lander keeps flying towards the ILS while it elapses. Then the site is handed to
guidance, unless the selection was late (over the HDA budget) or found no site; either
way the outcome is an event of the run.
"""

from __future__ import annotations

import time
from typing import Protocol

import numpy as np

from guidance.types import NavState
from hda.types import Frame
from sim.scenario import ScenarioSpec
from sim.selectors import Selection


class WindowFrames(Protocol):
    """The imaging window's frames as the camera delivers them (`CameraSensor`)."""

    nav_offset_W: np.ndarray  # the frames' navigation minus their true position [m]

    def frames(self) -> list[Frame]:
        """The window's frames (waits for those still rendering)."""
        ...


def selection_latency_s(spec: ScenarioSpec, selection: Selection) -> tuple[float, str]:
    """Simulated latency of a selection: fixed by the scenario, or the measured wall time."""
    extra = spec.faults.hda_extra_latency_s
    if spec.hda.latency_s is not None:
        return spec.hda.latency_s + extra, "scenario"
    return selection.compute_s + extra, "measured"


class HdaLink:
    """Runs the selector once the window has closed and hands its site over after the latency.

    Args:
        spec: the scenario (latency, budget).
        selector: the site selector (`sim.selectors`).
        window_end_s: when the imaging window closes.
        recorder: gets the selection.
        events: the run's event log.
    """

    def __init__(self, spec: ScenarioSpec, selector, window_end_s: float, recorder, events: list):
        self._spec, self._selector, self._recorder = spec, selector, recorder
        self._window_end_s, self._events = window_end_s, events
        self.selection: Selection | None = None
        self.latency_s: float | None = None
        self.latency_source = ""
        self.applied_s: float | None = None
        self.site_W: np.ndarray | None = None  # the site handed to guidance (None: the ILS)
        self._due_s: float | None = None
        self.wall_s = {"selection_s": 0.0}
        self.selection_done_wall: float | None = None  # perf_counter when it was made

    def update(self, t: float, nav: NavState, camera: WindowFrames, pilot) -> None:
        """Select when the window has closed; apply the selection when its latency is over.

        ``camera.frames()`` gives the window's frames; it is called once, when the window
        has closed (the camera may still be rendering until then).
        """
        if self.selection is None and t >= self._window_end_s - 1e-9:
            frames_now = camera.frames()
            t0 = time.perf_counter()
            self.selection = self._selector.select(frames_now, pilot.reachability(nav))
            self.selection_done_wall = time.perf_counter()
            self.wall_s["selection_s"] += self.selection_done_wall - t0
            self.latency_s, self.latency_source = selection_latency_s(self._spec, self.selection)
            self._due_s = t + self.latency_s
            # What a selector places from the frames lies off by their navigation error
            # in the truth; the recording draws it where it lies (the judge's rule).
            offset_W = camera.nav_offset_W if self._selector.needs_frames else np.zeros(3)
            self._recorder.log_selection(t, self.selection, offset_W)
        if self._due_s is not None and self.applied_s is None and t >= self._due_s:
            self.applied_s = t
            self._apply(t, pilot)

    def _apply(self, t: float, pilot) -> None:
        """Hand the selected site to guidance, or keep the ILS (late or no selection)."""
        sel = self.selection
        if self.latency_s > self._spec.hda.budget_s:
            self._events.append(
                {"t_s": t, "event": "selection_late", "latency_s": self.latency_s, "kept": "ils"}
            )
            return
        if sel.site_W is None:
            self._events.append({"t_s": t, "event": "no_site", "reason": sel.reason, "kept": "ils"})
            return
        self.site_W = np.asarray(sel.site_W, float)
        pilot.fly_to(self.site_W)
        self._events.append({"t_s": t, "event": "site_applied", "site_m": self.site_W.tolist()})
