"""Craters: the size-frequency distribution, fresh and degraded profiles, drawing on grids.

Craters follow N(>D) = density_scale * a * D^-b per km^2 over the whole coarse extent.
Fresh ones (Pike 1977): depth rim-crest-to-floor ``depth_ratio_fresh * D`` (parabolic
bowl), rim ``rim_ratio_fresh * D`` above the surroundings, ejecta falling as r^-3 out to
3 R. Degraded ones: 20-70 % of the fresh depth, 0-50 % of the fresh rim, cosine bowl and
a rounded (Gaussian) rim. Profiles add.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.scenario import TerrainSpec
from sim.world.grid import Grid, index_window

_FRESH_REACH_RADII = 3.0
_DEGRADED_REACH_RADII = 2.5
_DEGRADED_RIM_WIDTH_RADII = 0.5
_DEGRADED_DEPTH_FACTOR = (0.2, 0.7)  # of the fresh depth ratio (uniform)
_DEGRADED_RIM_FACTOR = (0.0, 0.5)  # of the fresh rim ratio (uniform)
_PLACED_DEGRADED_DEPTH_FACTOR = 0.45
_PLACED_DEGRADED_RIM_FACTOR = 0.25
_CLEAR_CRATER_RADII = 1.5  # a crater within this many radii of the ILS disc is dropped


@dataclass(frozen=True, slots=True)
class Crater:
    """One crater. ``depth_m`` is rim crest to floor; ``rim_height_m`` is above the plain."""

    x_m: float
    y_m: float
    diameter_m: float
    depth_m: float
    rim_height_m: float
    fresh: bool


@dataclass(frozen=True)
class CraterArrays:
    """All craters of a terrain as columns: centres x, y (m, W), diameter d (m), depth
    rim crest to floor (m), rim height above the plain (m), fresh (bool); placed craters
    first."""

    x: np.ndarray
    y: np.ndarray
    d: np.ndarray
    depth: np.ndarray
    rim: np.ndarray
    fresh: np.ndarray


def make_craters(spec: TerrainSpec, rng: np.random.Generator, half_m: float) -> CraterArrays:
    """Placed craters, then (procedural terrain only) the size-frequency distribution over
    the square of half-side ``half_m`` and a zone's extra craters, minus those near the ILS.
    """
    cs = spec.craters
    placed = spec.placed_craters
    px = np.array([c.x_m for c in placed], float)
    py = np.array([c.y_m for c in placed], float)
    pd = np.array([c.diameter_m for c in placed], float)
    pfresh = np.array([c.fresh for c in placed], bool)
    pdepth = pd * cs.depth_ratio_fresh * np.where(pfresh, 1.0, _PLACED_DEGRADED_DEPTH_FACTOR)
    prim = pd * cs.rim_ratio_fresh * np.where(pfresh, 1.0, _PLACED_DEGRADED_RIM_FACTOR)
    if spec.source == "procedural":
        x, y, d, depth, rim, fresh = _procedural_craters(spec, rng, half_m)
    else:
        x = y = d = depth = rim = np.zeros(0)
        fresh = np.zeros(0, bool)
    return CraterArrays(
        x=np.concatenate([px, x]),
        y=np.concatenate([py, y]),
        d=np.concatenate([pd, d]),
        depth=np.concatenate([pdepth, depth]),
        rim=np.concatenate([prim, rim]),
        fresh=np.concatenate([pfresh, fresh]),
    )


def _procedural_craters(spec: TerrainSpec, rng: np.random.Generator, half_m: float):
    """(x, y, d, depth, rim, fresh) of the procedural craters (the draws' order is fixed:
    the background field, then the zone's extra craters)."""
    cs = spec.craters
    area_km2 = (2 * half_m) ** 2 / 1e6
    lo, hi = cs.d_min_m ** (-cs.b), cs.d_max_m ** (-cs.b)
    n = rng.poisson(area_km2 * cs.density_scale * cs.a_per_km2 * (lo - hi))
    d = (lo - rng.random(n) * (lo - hi)) ** (-1.0 / cs.b)
    x, y = rng.uniform(-half_m, half_m, size=(2, n))
    fresh = rng.random(n) < cs.fresh_fraction
    depth_f = np.where(fresh, 1.0, rng.uniform(*_DEGRADED_DEPTH_FACTOR, size=n))
    rim_f = np.where(fresh, 1.0, rng.uniform(*_DEGRADED_RIM_FACTOR, size=n))
    zone = spec.zone
    if zone is not None and zone.crater_density_scale > cs.density_scale:
        # The zone's denser crater field: extra craters inside its disk.
        zone_km2 = math.pi * zone.radius_m**2 / 1e6
        nz = rng.poisson(
            zone_km2 * (zone.crater_density_scale - cs.density_scale) * cs.a_per_km2 * (lo - hi)
        )
        dz = (lo - rng.random(nz) * (lo - hi)) ** (-1.0 / cs.b)
        rz = zone.radius_m * np.sqrt(rng.random(nz))
        tz = rng.uniform(0, 2 * np.pi, nz)
        x = np.concatenate([x, zone.centre_m[0] + rz * np.cos(tz)])
        y = np.concatenate([y, zone.centre_m[1] + rz * np.sin(tz)])
        d = np.concatenate([d, dz])
        fz = rng.random(nz) < cs.fresh_fraction
        fresh = np.concatenate([fresh, fz])
        depth_f = np.concatenate(
            [depth_f, np.where(fz, 1.0, rng.uniform(*_DEGRADED_DEPTH_FACTOR, size=nz))]
        )
        rim_f = np.concatenate(
            [rim_f, np.where(fz, 1.0, rng.uniform(*_DEGRADED_RIM_FACTOR, size=nz))]
        )
    keep = np.hypot(x, y) - _CLEAR_CRATER_RADII * d / 2 >= spec.clear_radius_m
    if spec.clear_radius_m <= 0:
        keep[:] = True
    x, y, d, fresh = x[keep], y[keep], d[keep], fresh[keep]
    depth = d * cs.depth_ratio_fresh * depth_f[keep]
    rim = d * cs.rim_ratio_fresh * rim_f[keep]
    return x, y, d, depth, rim, fresh


def crater_profile(rho: np.ndarray, depth_m: float, rim_m: float, fresh: bool) -> np.ndarray:
    """Height change caused by a crater at radius rho = r / R (R = D / 2).

    Fresh: parabolic bowl from the floor (rim - depth) up to the rim crest at rho = 1,
    then rim * rho^-3 (ejecta thickness, McGetchin et al. 1973), shifted to reach 0 at
    3 R. Degraded: cosine bowl and a Gaussian rim (zero slope at crest and floor).
    """
    rho = np.asarray(rho, dtype=float)
    if fresh:
        reach3 = _FRESH_REACH_RADII**-3
        inner = rim_m - depth_m + depth_m * rho**2
        with np.errstate(divide="ignore"):
            outer = rim_m * (np.maximum(rho, 1.0) ** -3 - reach3) / (1.0 - reach3)
        outer = np.where(rho < _FRESH_REACH_RADII, outer, 0.0)
    else:
        inner = rim_m - depth_m * 0.5 * (1.0 + np.cos(np.pi * np.minimum(rho, 1.0)))
        outer = rim_m * np.exp(-(((rho - 1.0) / _DEGRADED_RIM_WIDTH_RADII) ** 2))
        outer = np.where(rho < _DEGRADED_REACH_RADII, outer, 0.0)
    return np.where(rho <= 1.0, inner, outer)


def draw_craters(
    z: np.ndarray, g: Grid, cr: CraterArrays, min_d_m: float, crater_id: np.ndarray
) -> None:
    """Add crater profiles to z (in place); label nodes inside rims, smallest crater last.

    Args:
        z: the grid's heights, changed in place.
        g: the grid's geometry.
        cr: the craters.
        min_d_m: craters smaller than this are left out (below the grid's resolution).
        crater_id: int array like z, changed in place: the index of the smallest crater
            whose rim (r <= D/2) encloses the node.
    """
    p = g.posting_m
    reach = np.where(cr.fresh, _FRESH_REACH_RADII, _DEGRADED_REACH_RADII) * cr.d / 2
    touches = (
        (cr.d >= min_d_m)
        & (cr.x + reach >= g.x0_m)
        & (cr.x - reach <= g.x_max_m)
        & (cr.y + reach >= g.y0_m)
        & (cr.y - reach <= g.y_max_m)
    )
    for k in sorted(np.flatnonzero(touches), key=lambda i: -cr.d[i]):
        i_lo, i_hi = index_window(cr.y[k] - reach[k], cr.y[k] + reach[k], g.y0_m, p, g.ny)
        j_lo, j_hi = index_window(cr.x[k] - reach[k], cr.x[k] + reach[k], g.x0_m, p, g.nx)
        if i_lo >= i_hi or j_lo >= j_hi:
            continue
        dy = g.y0_m + np.arange(i_lo, i_hi)[:, None] * p - cr.y[k]
        dx = g.x0_m + np.arange(j_lo, j_hi)[None, :] * p - cr.x[k]
        rho = np.sqrt(dx**2 + dy**2) / (cr.d[k] / 2)
        z[i_lo:i_hi, j_lo:j_hi] += crater_profile(rho, cr.depth[k], cr.rim[k], bool(cr.fresh[k]))
        ids = crater_id[i_lo:i_hi, j_lo:j_hi]
        ids[rho <= 1.0] = k
