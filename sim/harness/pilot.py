"""Guidance as the closed loop sees it: what to command in each part of the flight.

During the imaging window the lander holds its approach (upright, thrust balancing its
weight, so it glides along the line of sight and the camera stays on the ILS). After it,
the controller flies towards the ILS until a site is handed over, then to the site; once
the lander has touched down, engine and attitude thrusters are off.
"""

from __future__ import annotations

import time

import numpy as np

from guidance.controller import Controller
from guidance.types import Command, NavState

_UP = np.array([0.0, 0.0, 1.0])


class Pilot:
    """The guidance block of the loop: `command(nav)`, `reachability(nav)`, `fly_to(site)`.

    Args:
        controller: the divert guidance and control.
        window_end_s: the end of the imaging window (approach hold before it).
        com_height_m: height of the centre of mass over the ground at touchdown (the
            controller's targets are COM positions).
    """

    def __init__(self, controller: Controller, window_end_s: float, com_height_m: float):
        self.controller = controller
        self._window_end_s = window_end_s
        self._com_up_m = np.array([0.0, 0.0, com_height_m])
        self.landed = False
        self.wall_s = {"guidance_s": 0.0}
        controller.set_target(self._com_up_m.copy())  # towards the ILS until a site arrives

    def command(self, nav: NavState, t: float) -> Command:
        """The command for this control step."""
        t0 = time.perf_counter()
        if self.landed:
            cmd = Command(0.0, _UP.copy(), np.zeros(3), "landed")  # engine and RCS off
        elif t < self._window_end_s - 1e-9:
            cmd = self.controller.hold(nav)
        else:
            cmd = self.controller.step(nav)
        self.wall_s["guidance_s"] += time.perf_counter() - t0
        return cmd

    def reachability(self, nav: NavState):
        """site_W -> (feasible, propellant_kg) from this state (for ranking sites)."""
        return self.controller.reachability(nav)

    def fly_to(self, site_W: np.ndarray) -> None:
        """Divert to a site on the ground."""
        self.controller.set_target(np.asarray(site_W, float) + self._com_up_m)

    def touchdown(self, nav: NavState) -> None:
        """The touchdown signal: the controller cuts the engine (latched)."""
        self.controller.step(nav, touchdown=True)
        self.landed = True
