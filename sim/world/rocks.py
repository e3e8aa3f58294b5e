"""Rocks: the Golombek-Rapp abundance, sampling, which rocks are geoms, stamping caps.

Rocks (Golombek and Rapp 1997) exist only in the fine region: cumulative fractional area
F(D) = k exp(-q D), q = 1.79 + 0.152 / k, for D in [d_min_m, d_max_m]; fresh craters'
ejecta (1-2 radii) get ``ejecta_factor`` times the density. Each rock is a half-ellipsoid
(semi-axes D/2, D/2, h) centred on the bare surface at its centre. The largest rocks
with D >= ``geom_min_diameter_m`` (at most `MAX_GEOM_ROCKS`, placed rocks first) are
MuJoCo geoms; the rest are stamped into the fine grid (max of surface and rock cap,
evaluated at the nodes: a rock whose disc holds no node leaves no trace in the grid but
stays in the rock list).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.scenario import TerrainSpec
from sim.world.craters import CraterArrays
from sim.world.grid import Grid

MAX_GEOM_ROCKS = 3000
_EJECTA_OUTER_RADII = 2.0
_ROCK_TABLE_POINTS = 4097


@dataclass(frozen=True, slots=True)
class Rock:
    """One rock: a half-ellipsoid (semi-axes D/2, D/2, h) centred at (x, y, z_base) in W."""

    x_m: float
    y_m: float
    z_base_m: float
    diameter_m: float
    height_m: float
    is_geom: bool


@dataclass(frozen=True)
class RockArrays:
    """All rocks of a terrain as columns: centres x, y (m, W), diameter d (m), height h
    (m); placed rocks first (in scenario order), then procedural ones by decreasing d."""

    x: np.ndarray
    y: np.ndarray
    d: np.ndarray
    h: np.ndarray


def rock_abundance_q(k: float) -> float:
    """Golombek-Rapp exponent q = 1.79 + 0.152 / k (1/m)."""
    return 1.79 + 0.152 / k


def rock_number_density(k: float, d_m: np.ndarray) -> np.ndarray:
    """Rocks per m^2 per m of diameter: -dF/dD / (pi D^2 / 4) with F = k exp(-q D)."""
    q = rock_abundance_q(k)
    d_m = np.asarray(d_m, dtype=float)
    return k * q * np.exp(-q * d_m) * 4.0 / (np.pi * d_m**2)


def rock_table(k: float, d_min: float, d_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Diameters and the cumulative number of rocks per m^2 below each (trapezoid rule)."""
    d = np.geomspace(d_min, d_max, _ROCK_TABLE_POINTS)
    n = rock_number_density(k, d)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (n[1:] + n[:-1]) * np.diff(d))])
    return d, cum


def make_rocks(
    spec: TerrainSpec, rng: np.random.Generator, fine: Grid, cr: CraterArrays, procedural: bool
) -> RockArrays:
    """Placed rocks, then (when ``procedural``) Golombek-Rapp ones by decreasing D.

    Args:
        spec: the terrain section (rocks, placed rocks, zone, ILS clear radius).
        rng: the terrain's generator.
        fine: the fine grid: procedural rocks fall inside it.
        cr: the craters (fresh ones' ejecta get more rocks).
        procedural: draw procedural rocks (else only the placed ones).
    """
    rs = spec.rocks
    placed = spec.placed_rocks
    px = np.array([r.x_m for r in placed], float)
    py = np.array([r.y_m for r in placed], float)
    pd = np.array([r.diameter_m for r in placed], float)
    ph = np.array(
        [r.height_m if r.height_m is not None else rs.height_ratio * r.diameter_m for r in placed],
        float,
    )
    x = y = d = np.zeros(0)
    if procedural:
        zone = spec.zone
        if zone is None:
            x, y, d = _sample_rocks(rs, rs.abundance_k, rng, fine, cr)
        else:
            # Background abundance outside the zone, the zone's own inside it.
            xb, yb, db = _sample_rocks(rs, rs.abundance_k, rng, fine, cr)
            xz, yz, dz = _sample_rocks(rs, zone.rock_abundance_k, rng, fine, cr)
            outside = np.hypot(xb - zone.centre_m[0], yb - zone.centre_m[1]) > zone.radius_m
            inside = np.hypot(xz - zone.centre_m[0], yz - zone.centre_m[1]) <= zone.radius_m
            x = np.concatenate([xb[outside], xz[inside]])
            y = np.concatenate([yb[outside], yz[inside]])
            d = np.concatenate([db[outside], dz[inside]])
        keep = np.ones(x.size, bool)
        if spec.clear_radius_m > 0:
            keep &= np.hypot(x, y) >= spec.clear_radius_m + d / 2
        x, y, d = x[keep], y[keep], d[keep]
        order = np.argsort(-d, kind="stable")
        x, y, d = x[order], y[order], d[order]
    return RockArrays(
        x=np.concatenate([px, x]),
        y=np.concatenate([py, y]),
        d=np.concatenate([pd, d]),
        h=np.concatenate([ph, rs.height_ratio * d]),
    )


def _sample_rocks(rs, k: float, rng: np.random.Generator, fine: Grid, cr: CraterArrays):
    """Golombek-Rapp rocks of abundance k over the fine grid, plus fresh-crater ejecta."""
    if k <= 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    table_d, table_cum = rock_table(k, rs.d_min_m, rs.d_max_m)
    per_m2 = table_cum[-1]
    area = (fine.x_max_m - fine.x0_m) * (fine.y_max_m - fine.y0_m)
    n = rng.poisson(per_m2 * area)
    x = rng.uniform(fine.x0_m, fine.x_max_m, n)
    y = rng.uniform(fine.y0_m, fine.y_max_m, n)
    # Extra rocks on fresh craters' ejecta (annulus R..2R): (factor - 1) x density.
    extra = max(0.0, rs.ejecta_factor - 1.0)
    r_c = cr.d / 2
    near = (
        cr.fresh
        & (cr.x + 2 * r_c >= fine.x0_m)
        & (cr.x - 2 * r_c <= fine.x_max_m)
        & (cr.y + 2 * r_c >= fine.y0_m)
        & (cr.y - 2 * r_c <= fine.y_max_m)
    )
    ring_area = np.pi * (_EJECTA_OUTER_RADII**2 - 1.0) * r_c[near] ** 2
    n_ej = rng.poisson(extra * per_m2 * ring_area)
    owner = np.repeat(np.flatnonzero(near), n_ej)
    u, theta = rng.random(owner.size), rng.uniform(0, 2 * np.pi, owner.size)
    rad = r_c[owner] * np.sqrt(1.0 + (_EJECTA_OUTER_RADII**2 - 1.0) * u)
    x = np.concatenate([x, cr.x[owner] + rad * np.cos(theta)])
    y = np.concatenate([y, cr.y[owner] + rad * np.sin(theta)])
    d = np.interp(rng.random(x.size) * per_m2, table_cum, table_d)
    keep = np.asarray(fine.contains(x, y))
    return x[keep], y[keep], d[keep]


def geom_flags(rocks: RockArrays, geom_min_m: float) -> np.ndarray:
    """The first MAX_GEOM_ROCKS rocks with D >= geom_min_m (placed first, then largest)."""
    candidates = np.flatnonzero(rocks.d >= geom_min_m)[:MAX_GEOM_ROCKS]
    flags = np.zeros(rocks.d.size, bool)
    flags[candidates] = True
    return flags


def rock_caps(g: Grid, rocks: RockArrays, z_base: np.ndarray):
    """(flat node index, cap height, rock index) for every node inside a rock's disc."""
    p = g.posting_m
    radius = rocks.d / 2
    ci = np.rint((rocks.y - g.y0_m) / p).astype(np.intp)
    cj = np.rint((rocks.x - g.x0_m) / p).astype(np.intp)
    half = np.ceil(radius / p + 0.5).astype(np.intp)  # nodes within r lie within this
    out_idx, out_cap, out_rock = [], [], []
    for m in np.unique(half):
        sel = np.flatnonzero(half == m)
        offs = np.arange(-m, m + 1)
        oi, oj = (a.ravel() for a in np.meshgrid(offs, offs, indexing="ij"))
        ii = ci[sel, None] + oi[None, :]
        jj = cj[sel, None] + oj[None, :]
        dy = g.y0_m + ii * p - rocks.y[sel, None]
        dx = g.x0_m + jj * p - rocks.x[sel, None]
        rho2 = (dx**2 + dy**2) / radius[sel, None] ** 2
        ok = (rho2 < 1.0) & (ii >= 0) & (ii < g.ny) & (jj >= 0) & (jj < g.nx)
        cap = z_base[sel, None] + rocks.h[sel, None] * np.sqrt(np.clip(1.0 - rho2, 0.0, None))
        out_idx.append((ii * g.nx + jj)[ok])
        out_cap.append(cap[ok])
        out_rock.append(np.broadcast_to(sel[:, None], ok.shape)[ok])
    if not out_idx:
        return np.zeros(0, np.intp), np.zeros(0), np.zeros(0, np.intp)
    return np.concatenate(out_idx), np.concatenate(out_cap), np.concatenate(out_rock)


def stamp_rocks(
    bare: Grid, rocks: RockArrays, z_base: np.ndarray, is_geom: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rocks' caps on the fine grid's nodes.

    Args:
        bare: the fine grid without rocks.
        rocks: all rocks.
        z_base: each rock's base height (the bare surface at its centre), m.
        is_geom: which rocks are MuJoCo geoms (`geom_flags`).

    Returns:
        (hfield heights: bare surface and the non-geom rocks' caps; top heights: every
        rock's cap too; rock id: the rock whose cap is highest at the node, -1 for none),
        each (ny, nx) like the grid.
    """
    idx, cap, rid = rock_caps(bare, rocks, z_base)
    flat_fine = bare.z_m.ravel().copy()
    stamped = ~is_geom[rid]
    np.maximum.at(flat_fine, idx[stamped], cap[stamped])
    flat_top = flat_fine.copy()
    np.maximum.at(flat_top, idx[~stamped], cap[~stamped])
    cap_max = np.full(flat_fine.size, -np.inf)
    np.maximum.at(cap_max, idx, cap)
    winner = cap >= cap_max[idx]
    rock_id = np.full(flat_fine.size, -1, np.int32)
    rock_id[idx[winner]] = rid[winner]
    shape = (bare.ny, bare.nx)
    return flat_fine.reshape(shape), flat_top.reshape(shape), rock_id.reshape(shape)
