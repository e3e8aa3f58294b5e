"""The outcome judge: physics and the terrain's truth decide how the landing went.

Failure modes (DESIGN.md section 5): `tipped_over`, `hard_landing`, `lateral_speed`,
`hazard_under_footprint`, `slope_exceeded`, `missed_site`, `fuel_exhausted`,
`guidance_failed`, `no_safe_site`, `timeout`, `sim_error`, and `unknown_terrain`: the
lander stands (or its site lies) where the world has no truth (beyond the fine terrain,
or on a DEM's nodata), so nothing can say it is safe. A run can have several.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from sim.scenario import ScenarioSpec
from sim.world.terrain import Terrain


class FailureMode(StrEnum):
    """Why a run failed (DESIGN.md section 5); a str, so it is written as its name."""

    TIPPED_OVER = "tipped_over"
    HARD_LANDING = "hard_landing"
    LATERAL_SPEED = "lateral_speed"
    HAZARD_UNDER_FOOTPRINT = "hazard_under_footprint"
    SLOPE_EXCEEDED = "slope_exceeded"
    MISSED_SITE = "missed_site"
    FUEL_EXHAUSTED = "fuel_exhausted"
    GUIDANCE_FAILED = "guidance_failed"
    NO_SAFE_SITE = "no_safe_site"
    TIMEOUT = "timeout"
    UNKNOWN_TERRAIN = "unknown_terrain"
    SIM_ERROR = "sim_error"


@dataclass(frozen=True)
class Touchdown:
    """The state at first footpad contact and after settling."""

    time_s: float
    position_m: np.ndarray  # COM at first contact
    vertical_speed_mps: float  # positive down
    horizontal_speed_mps: float
    final_position_m: np.ndarray  # COM after settling
    final_tilt_deg: float
    pads_touching: tuple[int, ...]  # at the end of settling
    other_parts_touched: tuple[str, ...]  # any time after first contact
    rocks_touched: tuple[int, ...]  # terrain rock indices, any time after first contact


@dataclass(frozen=True)
class Verdict:
    """Success and the named failures, with the truth numbers behind them."""

    success: bool
    failure_modes: tuple[FailureMode, ...]
    terrain_slope_deg: float | None
    max_hazard_height_m: float | None
    miss_distance_m: float | None
    site_truly_safe: bool | None


def true_site_W(site_W, nav_offset_W, from_frames: bool) -> np.ndarray | None:
    """Where a selected site lies in the truth.

    A selector that reads the frames (the HDA) places its site among SfM points
    triangulated from the frames' navigation poses, so the site is the ground it saw
    shifted by the navigation error of the window (`CameraSensor.nav_offset_W`): its
    true location is ``site_W - nav_offset_W``, and guidance, flying on the same
    navigation, takes the lander there (relative navigation). A selector that reads the
    truth (the oracle) places its site in the truth already (and lands off it by the
    navigation error).

    Args:
        site_W: the site handed to guidance (None: none).
        nav_offset_W: (3,) navigation minus true camera position over the window [m].
        from_frames: whether the selector placed the site from the frames.
    """
    if site_W is None:
        return None
    site_W = np.asarray(site_W, float)
    return site_W - np.asarray(nav_offset_W, float) if from_frames else site_W


def footprint_radius_m(spec: ScenarioSpec) -> float:
    """Radius of the ground the lander stands on: pads plus a pad's width of margin."""
    return spec.lander.leg_radius_m + 2.0 * spec.lander.footpad_radius_m


def on_known_ground(terrain: Terrain, x: float, y: float, radius_m: float) -> bool:
    """Whether a disc lies wholly where the terrain has truth: on the fine grid and on
    no unknown (nodata) node."""
    g = terrain.fine
    if not (g.contains(x - radius_m, y - radius_m) and g.contains(x + radius_m, y + radius_m)):
        return False
    unknown = terrain.unknown_fine
    if not unknown.any():
        return True
    p = g.posting_m
    i0, j0 = g.nearest_index(x - radius_m, y - radius_m)
    i1, j1 = g.nearest_index(x + radius_m, y + radius_m)
    ii, jj = np.mgrid[int(i0) : int(i1) + 1, int(j0) : int(j1) + 1]
    disc = (g.x0_m + jj * p - x) ** 2 + (g.y0_m + ii * p - y) ** 2 <= (radius_m + p) ** 2
    return not bool(unknown[ii[disc], jj[disc]].any())


def judge(
    spec: ScenarioSpec,
    terrain: Terrain,
    touchdown: Touchdown | None,
    site_W: np.ndarray | None,
    *,
    fuel_exhausted: bool,
    guidance_failed: bool,
    no_safe_site: bool,
    timed_out: bool,
) -> Verdict:
    """Judge one run.

    Args:
        spec: the scenario (success criteria).
        terrain: the truth.
        touchdown: what happened at touchdown, or None if the lander never touched.
        site_W: where the site the selector chose lies in the truth (`true_site_W`;
            None when it found none: the lander then flew to the ILS).
        fuel_exhausted, guidance_failed, no_safe_site, timed_out: flags from the loop.
    """
    s = spec.success
    modes: list[str] = []
    slope = hazard = miss = None
    truly_safe = None
    if site_W is not None:
        truth = terrain.footprint(float(site_W[0]), float(site_W[1]), radius_m=spec.hda.vfde_m / 2)
        truly_safe = bool(
            truth.slope_deg <= s.max_slope_deg
            and truth.max_hazard_height_m <= s.max_hazard_height_m
            and on_known_ground(terrain, float(site_W[0]), float(site_W[1]), spec.hda.vfde_m / 2)
        )
    if touchdown is not None:
        x, y = float(touchdown.final_position_m[0]), float(touchdown.final_position_m[1])
        under = terrain.footprint(x, y, radius_m=footprint_radius_m(spec))
        slope, hazard = float(under.slope_deg), float(under.max_hazard_height_m)
        rock_h = [float(terrain.rock_h_m[i]) for i in touchdown.rocks_touched]
        if rock_h:  # a rock the lander actually hit counts whatever the raster says
            hazard = max(hazard, max(rock_h))
        if touchdown.final_tilt_deg > s.max_tilt_deg:
            modes.append(FailureMode.TIPPED_OVER)
        if touchdown.vertical_speed_mps > s.max_vertical_speed_mps:
            modes.append(FailureMode.HARD_LANDING)
        if touchdown.horizontal_speed_mps > s.max_horizontal_speed_mps:
            modes.append(FailureMode.LATERAL_SPEED)
        if hazard > s.max_hazard_height_m or touchdown.other_parts_touched:
            modes.append(FailureMode.HAZARD_UNDER_FOOTPRINT)
        if slope > s.max_slope_deg:
            modes.append(FailureMode.SLOPE_EXCEEDED)
        if not on_known_ground(terrain, x, y, footprint_radius_m(spec)):
            modes.append(FailureMode.UNKNOWN_TERRAIN)
        target = site_W if site_W is not None else np.zeros(3)
        miss = math.hypot(
            float(touchdown.position_m[0] - target[0]), float(touchdown.position_m[1] - target[1])
        )
        if miss > s.max_miss_m:
            modes.append(FailureMode.MISSED_SITE)
    if fuel_exhausted:
        modes.append(FailureMode.FUEL_EXHAUSTED)
    if guidance_failed:
        modes.append(FailureMode.GUIDANCE_FAILED)
    if no_safe_site:
        modes.append(FailureMode.NO_SAFE_SITE)
    if timed_out or touchdown is None:
        modes.append(FailureMode.TIMEOUT)
    return Verdict(not modes, tuple(dict.fromkeys(modes)), slope, hazard, miss, truly_safe)
