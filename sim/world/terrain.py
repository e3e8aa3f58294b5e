"""Lunar terrain: nested heightfields, craters and rocks, with the truth that judges landings.

The surface is built in W (origin at the ILS on the surface, z up, x along the approach
track) on two nested square grids centred on the ILS (`sim.world.grid.centred_grid`),
both with an odd number of nodes so that the ILS is a node:

- **fine**: ``fine_extent_m`` at ``fine_posting_m`` (default 240 m at 0.25 m, 961 x 961):
  fractal relief + craters + the small ("stamped") rocks; this is the fine MuJoCo hfield.
- **coarse**: ``extent_m`` at ``coarse_posting_m`` (default 1200 m at 4 m, 301 x 301):
  the same surface low-passed. Inside the fine region it *is* a Gaussian low-pass of the
  fine bare surface (blended over a border band), so the two agree to the coarse
  posting's resolution.

`build_terrain` assembles it: relief (`sim.world.relief`, or an imported DEM:
`sim.world.dem_terrain`), craters (`sim.world.craters`), rocks (`sim.world.rocks`), then
shifts everything so that the fine hfield is 0 at the ILS. The truth queries
(`Terrain.footprint`, `Terrain.safety_map`) are in `sim.world.truth`.

All randomness comes from the ``rng`` given to `build_terrain`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import cached_property

import cv2
import numpy as np

from sim.scenario import TerrainSpec
from sim.world import shadows
from sim.world.craters import Crater, CraterArrays, draw_craters, make_craters
from sim.world.dem_terrain import dem_surfaces
from sim.world.grid import Grid, centred_grid, index_window
from sim.world.relief import EDGE_TAPER_POSTINGS, fractal_relief
from sim.world.rocks import Rock, geom_flags, make_rocks, stamp_rocks
from sim.world.truth import FootprintTruth, RecordView, SafetyMap, footprint_truth, safety_map

_COARSE_MIN_CRATER_POSTINGS = 2.0  # smaller craters are below the coarse grid's resolution


@dataclass(eq=False)
class Terrain:
    """The built terrain and its truth (see the module docstring).

    Attributes:
        fine: bare surface + craters + stamped (non-geom) rocks: the fine hfield.
        coarse: the whole extent, low-passed.
        bare: the fine grid without any rock.
        surface_m: fine-grid heights with geom rocks too (the true top surface).
        crater_id: fine-grid index of the smallest crater whose rim (r <= D/2) encloses
            the node, -1 for none.
        crater_id_coarse: the same on the coarse grid.
        rock_id: fine-grid index of the rock whose cap is highest at the node, -1 none.
        rock_xy_m, rock_z_base_m, rock_d_m, rock_h_m, rock_is_geom: rock arrays; placed
            rocks first (in scenario order), then procedural ones by decreasing diameter.
        crater_xy_m, crater_d_m, crater_depth_m, crater_rim_m, crater_fresh: crater
            arrays; placed craters first.
        source: "procedural" or "dem".
        unknown_fine: bool, the fine grid's shape and orientation (like ``fine.z_m``:
            row i at y = fine.y0_m + i * posting, column j at x = fine.x0_m + j * posting):
            True where an imported DEM had no data (its height there is a nearest-valid
            fill, not a measurement; `sim.world.dem`); all False for procedural terrain and
            when not given.
    """

    fine: Grid
    coarse: Grid
    bare: Grid
    surface_m: np.ndarray
    crater_id: np.ndarray
    crater_id_coarse: np.ndarray
    rock_id: np.ndarray
    rock_xy_m: np.ndarray
    rock_z_base_m: np.ndarray
    rock_d_m: np.ndarray
    rock_h_m: np.ndarray
    rock_is_geom: np.ndarray
    crater_xy_m: np.ndarray
    crater_d_m: np.ndarray
    crater_depth_m: np.ndarray
    crater_rim_m: np.ndarray
    crater_fresh: np.ndarray
    source: str = "procedural"
    info: dict = field(default_factory=dict)
    unknown_fine: np.ndarray | None = None
    # Cast-shadow masks already computed, by (sun elevation, azimuth) (`shadow_mask`).
    _shadow_masks: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        if self.unknown_fine is None:
            self.unknown_fine = np.zeros(self.fine.z_m.shape, bool)
            self.unknown_fine.setflags(write=False)

    @cached_property
    def rocks(self) -> RecordView:
        """All rocks as `Rock` records: a read-only sequence, built record by record on
        access (there can be 1e5 of them; prefer the arrays in loops)."""
        cols = (self.rock_xy_m[:, 0], self.rock_xy_m[:, 1], self.rock_z_base_m, self.rock_d_m)
        return RecordView(Rock, (*cols, self.rock_h_m, self.rock_is_geom))

    @cached_property
    def craters(self) -> RecordView:
        """All craters as `Crater` records (a read-only sequence, like `rocks`)."""
        cols = (self.crater_xy_m[:, 0], self.crater_xy_m[:, 1], self.crater_d_m)
        return RecordView(
            Crater, (*cols, self.crater_depth_m, self.crater_rim_m, self.crater_fresh)
        )

    @property
    def geom_rock_indices(self) -> np.ndarray:
        """Indices of the rocks that are MuJoCo geoms."""
        return np.flatnonzero(self.rock_is_geom)

    def elevation(self, x, y) -> np.ndarray:
        """Height of the hfields (no geom rocks): fine grid where inside, else coarse."""
        inside = self.fine.contains(x, y)
        return np.where(inside, self.fine.sample(x, y), self.coarse.sample(x, y))

    def top_elevation(self, x, y) -> np.ndarray:
        """Height of the true top surface (geom rocks included), coarse outside the fine grid."""
        inside = self.fine.contains(x, y)
        top = self.fine.with_z(self.surface_m)
        return np.where(inside, top.sample(x, y), self.coarse.sample(x, y))

    def crater_at(self, x, y) -> np.ndarray:
        """Crater index at W points (nearest node of the fine grid, else coarse), -1 none."""
        fi, fj = self.fine.nearest_index(x, y)
        ci, cj = self.coarse.nearest_index(x, y)
        inside = self.fine.contains(x, y)
        return np.where(inside, self.crater_id[fi, fj], self.crater_id_coarse[ci, cj])

    def rock_at(self, x, y) -> np.ndarray:
        """Rock index at W points (nearest fine-grid node), -1 for none or outside."""
        i, j = self.fine.nearest_index(x, y)
        return np.where(self.fine.contains(x, y), self.rock_id[i, j], -1)

    def footprint(self, x: float, y: float, radius_m: float = 5.0) -> FootprintTruth:
        """The true slope and hazards under a disc of ``radius_m`` centred at (x, y).

        Fits a total-least-squares plane to the top-surface nodes in the disc (the fine
        grid's; where the disc leaves the fine grid, points at the fine posting on the
        top surface there and the coarse grid's bilinear surface beyond) and measures
        heights above and below it vertically (`sim.world.truth.footprint_truth`).
        """
        on_fine = bool(
            self.fine.contains(x - radius_m, y - radius_m)
            and self.fine.contains(x + radius_m, y + radius_m)
        )
        if on_fine:
            px, py, pz, rock_ids, crater_ids = self._fine_disc(x, y, radius_m)
        else:
            px, py, pz, rock_ids, crater_ids = self._sampled_disc(x, y, radius_m)
        if px.size < 3:
            raise ValueError(f"footprint at ({x}, {y}) r={radius_m} m holds fewer than 3 nodes")
        return footprint_truth(px, py, pz, rock_ids, crater_ids, self.rock_h_m, on_fine)

    def _fine_disc(self, x: float, y: float, radius_m: float):
        """(x, y, z, rock id, crater id) of the top surface's fine nodes in the disc."""
        grid = self.fine.with_z(self.surface_m)
        p = grid.posting_m
        i_lo, i_hi = index_window(y - radius_m, y + radius_m, grid.y0_m, p, grid.ny)
        j_lo, j_hi = index_window(x - radius_m, x + radius_m, grid.x0_m, p, grid.nx)
        yy = grid.y_m[i_lo:i_hi, None]
        xx = grid.x_m[None, j_lo:j_hi]
        disc = (xx - x) ** 2 + (yy - y) ** 2 <= radius_m**2 * (1 + 1e-9)
        ii, jj = np.nonzero(disc)
        ii, jj = ii + i_lo, jj + j_lo
        px, py, pz = grid.x_m[jj], grid.y_m[ii], grid.z_m[ii, jj]
        return px, py, pz, self.rock_id[ii, jj], self.crater_id[ii, jj]

    def _sampled_disc(self, x: float, y: float, radius_m: float):
        """(x, y, z, rock id, crater id) at points of the disc spaced the fine posting.

        For a disc that leaves the fine grid: the top surface where fine and the coarse
        grid's bilinear surface elsewhere (a few-metre disc holds too few 4 m coarse
        nodes to fit a plane to).
        """
        p = self.fine.posting_m
        k = np.arange(-math.ceil(radius_m / p), math.ceil(radius_m / p) + 1) * p
        dx, dy = np.meshgrid(k, k)
        disc = dx**2 + dy**2 <= radius_m**2 * (1 + 1e-9)
        px, py = x + dx[disc], y + dy[disc]
        pz = self.top_elevation(px, py)
        return px, py, pz, self.rock_at(px, py), self.crater_at(px, py)

    def safety_map(
        self,
        spacing_m: float = 0.5,
        vfde_m: float = 10.0,
        max_slope_deg: float = 10.0,
        max_relief_m: float = 0.3,
    ) -> SafetyMap:
        """Safe footprint centres over the fine grid, minus a VFDE/2 border
        (`sim.world.truth.safety_map` on the true top surface; a footprint on a DEM's
        nodata, `unknown_fine`, is never safe).

        Args:
            spacing_m: centre spacing; rounded to a whole number of fine postings.
            vfde_m: footprint diameter.
            max_slope_deg: slope limit.
            max_relief_m: hazard height limit (relief or rock height).

        Returns:
            The map (``spacing_m`` is the one used).
        """
        rock_height_m = np.append(self.rock_h_m, 0.0)[self.rock_id]  # rock_id -1 picks the 0
        return safety_map(
            self.fine.with_z(self.surface_m),
            rock_height_m,
            self.unknown_fine,
            spacing_m,
            vfde_m,
            max_slope_deg,
            max_relief_m,
        )

    def shadow_mask(self, sun_elevation_deg: float, sun_azimuth_deg: float) -> np.ndarray:
        """Cast shadows of the true top surface on the fine grid (True = in shadow).

        Args:
            sun_elevation_deg: sun elevation above the horizon.
            sun_azimuth_deg: in W, from +x towards +y; the direction towards the sun.

        Returns a read-only array, computed once per sun: the texture and the truth
        labels of a run both read it.
        """
        key = (float(sun_elevation_deg), float(sun_azimuth_deg))
        cache = self._shadow_masks
        if key not in cache:
            mask = shadows.shadow_mask(
                self.surface_m, self.fine.posting_m, sun_elevation_deg, sun_azimuth_deg
            )
            mask.setflags(write=False)
            cache[key] = mask
        return cache[key]


# --------------------------------------------------------------------------- assembly
def build_terrain(spec: TerrainSpec, rng: np.random.Generator) -> Terrain:
    """Build the terrain described by ``spec``.

    Args:
        spec: the scenario's terrain section.
        rng: the terrain's generator (all randomness comes from it).

    Returns:
        The terrain, shifted so that the fine hfield is exactly 0 at the ILS (0, 0).

    Raises:
        ValueError: a bad DEM file (one-line message).
    """
    fine = centred_grid(spec.fine_extent_m, spec.fine_posting_m)
    coarse = centred_grid(spec.extent_m, spec.coarse_posting_m)
    procedural = spec.source == "procedural"
    if procedural:
        z_fine, z_coarse = fractal_relief(spec, rng, fine, coarse)
        unknown_fine, dem_info = np.zeros(z_fine.shape, bool), {}
    else:
        z_fine, z_coarse, unknown_fine, dem_info = dem_surfaces(spec, fine, coarse)
    half_m = max(abs(coarse.x0_m), abs(coarse.y0_m))
    cr = make_craters(spec, rng, half_m)
    crater_id, crater_id_coarse = _draw_all_craters(cr, fine, coarse, z_fine, z_coarse)
    bare = fine.with_z(z_fine)
    taper_m = min(EDGE_TAPER_POSTINGS * coarse.posting_m, spec.fine_extent_m / 4.0)
    coarse = coarse.with_z(_low_pass_into_coarse(z_coarse, coarse, bare, taper_m))

    add_rocks = procedural or (spec.dem is not None and spec.dem.add_rocks)
    rocks = make_rocks(spec, rng, fine, cr, add_rocks)
    in_fine = np.asarray(fine.contains(rocks.x, rocks.y))
    z_base = np.where(in_fine, bare.sample(rocks.x, rocks.y), coarse.sample(rocks.x, rocks.y))
    is_geom = geom_flags(rocks, spec.rocks.geom_min_diameter_m)
    hfield_z, top_z, rock_id = stamp_rocks(bare, rocks, z_base, is_geom)

    # W's origin is on the surface at the ILS: shift everything by the hfield there.
    ci, cj = fine.nearest_index(0.0, 0.0)
    shift = hfield_z[ci, cj]
    terrain = Terrain(
        fine=fine.with_z(hfield_z - shift),
        coarse=coarse.with_z(coarse.z_m - shift),
        bare=bare.with_z(z_fine - shift),
        surface_m=top_z - shift,
        crater_id=crater_id,
        crater_id_coarse=crater_id_coarse,
        rock_id=rock_id,
        rock_xy_m=np.column_stack([rocks.x, rocks.y]),
        rock_z_base_m=z_base - shift,
        rock_d_m=rocks.d,
        rock_h_m=rocks.h,
        rock_is_geom=is_geom,
        crater_xy_m=np.column_stack([cr.x, cr.y]),
        crater_d_m=cr.d,
        crater_depth_m=cr.depth,
        crater_rim_m=cr.rim,
        crater_fresh=cr.fresh,
        source=spec.source,
        info={
            "n_rocks": int(rocks.d.size),
            "n_geom_rocks": int(is_geom.sum()),
            "n_craters": int(cr.d.size),
            "shift_m": float(shift),
            **dem_info,
        },
        unknown_fine=unknown_fine,
    )
    _make_read_only(terrain)  # truth is read-only
    return terrain


def _draw_all_craters(
    cr: CraterArrays, fine: Grid, coarse: Grid, z_fine: np.ndarray, z_coarse: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Draw the craters into both grids' heights (in place); return their crater-id grids
    (fine, coarse). The coarse grid leaves out craters below its resolution."""
    crater_id = np.full(z_fine.shape, -1, np.int32)
    crater_id_coarse = np.full(z_coarse.shape, -1, np.int32)
    draw_craters(z_fine, fine, cr, 0.0, crater_id)
    min_coarse_d = _COARSE_MIN_CRATER_POSTINGS * coarse.posting_m
    draw_craters(z_coarse, coarse, cr, min_coarse_d, crater_id_coarse)
    return crater_id, crater_id_coarse


def _low_pass_into_coarse(
    coarse_z: np.ndarray, coarse: Grid, fine_bare: Grid, taper_m: float
) -> np.ndarray:
    """Inside the fine region, replace the coarse heights by a Gaussian low-pass of the
    fine bare surface (sigma half a coarse posting), blended over ``taper_m`` at its edge."""
    sigma_cells = 0.5 * coarse.posting_m / fine_bare.posting_m
    lp = fine_bare.z_m
    if sigma_cells > 0.3:
        lp = cv2.GaussianBlur(lp, (0, 0), sigma_cells, borderType=cv2.BORDER_REPLICATE)
    lp_grid = fine_bare.with_z(lp)
    xx, yy = np.meshgrid(coarse.x_m, coarse.y_m)
    inside = fine_bare.contains(xx, yy)
    edge = np.minimum.reduce(
        [
            xx[inside] - fine_bare.x0_m,
            fine_bare.x_max_m - xx[inside],
            yy[inside] - fine_bare.y0_m,
            fine_bare.y_max_m - yy[inside],
        ]
    )
    w = np.clip(edge / taper_m, 0.0, 1.0) if taper_m > 0 else np.ones_like(edge)
    out = coarse_z.copy()
    out[inside] = (1 - w) * coarse_z[inside] + w * lp_grid.sample(xx[inside], yy[inside])
    return out


def _make_read_only(terrain: Terrain) -> None:
    """Every array of the terrain (its grids' heights too) read-only."""
    for f in fields(terrain):
        value = getattr(terrain, f.name)
        if isinstance(value, Grid):
            value = value.z_m
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
