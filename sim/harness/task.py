"""The landing task: touchdown, settling and the end of the run.

Like a dm_control Task, it watches the physics after each control step: it records the
state at first contact (speeds are judged there), accumulates every part and rock
touched after it, ends the run once the lander has settled for ``success.settle_s`` (or
at ``sim.max_time_s``), and completes the touchdown record with the settled state.
"""

from __future__ import annotations

import math

from sim.harness.judge import Touchdown
from sim.scenario import ScenarioSpec
from sim.world.physics import Physics


class LandingTask:
    """Touchdown and settling bookkeeping of one run.

    Args:
        spec: the scenario (settling time, time limit).
        events: the run's event log, which the other blocks append to as well
            (touchdown is an event).
    """

    def __init__(self, spec: ScenarioSpec, events: list[dict]):
        self._settle_s = spec.success.settle_s
        self._max_time_s = spec.sim.max_time_s
        self.events = events
        self.touchdown: Touchdown | None = None
        self.touchdown_s: float | None = None
        self.timed_out = False

    @property
    def landed(self) -> bool:
        """Whether the lander has touched the ground."""
        return self.touchdown_s is not None

    def observe(self, physics: Physics, touched: bool, on_touchdown) -> None:
        """After a control step: note first contact (then call on_touchdown()), track contacts."""
        if touched and not self.landed:
            self.touchdown_s = physics.time_s
            self.touchdown = first_contact(physics)
            on_touchdown()
            self.events.append({"t_s": self.touchdown_s, "event": "touchdown"})
        if self.landed:
            self.touchdown = with_contacts(physics, self.touchdown)

    def over(self, physics: Physics) -> bool:
        """Whether the run ends now: settled after touchdown, or out of time."""
        if self.landed and physics.time_s >= self.touchdown_s + self._settle_s:
            return True
        self.timed_out = physics.time_s >= self._max_time_s
        return self.timed_out

    def result(self, physics: Physics) -> Touchdown | None:
        """The touchdown record completed with the state after settling (None: none)."""
        if self.touchdown is None:
            return None
        c = physics.contacts()
        return Touchdown(
            **{
                **self.touchdown.__dict__,
                "final_position_m": physics.r_W,
                "final_tilt_deg": physics.tilt_deg,
                "pads_touching": c.pads_touching,
            }
        )


def first_contact(physics: Physics) -> Touchdown:
    """The state at first contact (speeds judged here, settling filled in later)."""
    v = physics.v_W
    c = physics.contacts()
    return Touchdown(
        time_s=physics.time_s,
        position_m=physics.r_W,
        vertical_speed_mps=float(-v[2]),
        horizontal_speed_mps=float(math.hypot(v[0], v[1])),
        final_position_m=physics.r_W,
        final_tilt_deg=physics.tilt_deg,
        pads_touching=c.pads_touching,
        other_parts_touched=c.other_parts,
        rocks_touched=c.rocks_touched,
    )


def with_contacts(physics: Physics, td: Touchdown) -> Touchdown:
    """td with every non-pad part and rock touched now added to those touched before."""
    c = physics.contacts()
    others = tuple(sorted(set(td.other_parts_touched) | set(c.other_parts)))
    rocks = tuple(sorted(set(td.rocks_touched) | set(c.rocks_touched)))
    if others == td.other_parts_touched and rocks == td.rocks_touched:
        return td
    return Touchdown(**{**td.__dict__, "other_parts_touched": others, "rocks_touched": rocks})
