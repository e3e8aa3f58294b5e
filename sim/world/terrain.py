"""Lunar terrain: nested heightfields, craters and rocks, with the truth that judges landings.

The surface is built in W (origin at the ILS on the surface, z up, x along the approach
track) on two nested square grids centred on the ILS, both with an odd number of nodes so
that the ILS is a node:

- **fine**: ``fine_extent_m`` at ``fine_posting_m`` (default 240 m at 0.25 m, 961 x 961):
  fractal relief + craters + the small ("stamped") rocks; this is the fine MuJoCo hfield.
- **coarse**: ``extent_m`` at ``coarse_posting_m`` (default 1200 m at 4 m, 301 x 301):
  the same surface low-passed. Inside the fine region it *is* a Gaussian low-pass of the
  fine bare surface (blended over a border band), so the two agree to the coarse
  posting's resolution.

Procedural relief is spectral fBm in two bands that share one power spectrum
P(k) ~ k^-(2 + 2H): wavelengths of 5 coarse postings (20 m by default) and more are
synthesised on the coarse domain and evaluated exactly (Fourier sum) on both grids;
shorter ones (fading in from 3 postings) are synthesised on the fine domain only, tapered
to zero over its last 4 coarse postings so that the fine field meets the coarse one at
its edge. The amplitude is set so that the expected RMS
slope at a ``RMS_SLOPE_BASELINE_M`` baseline (Shepard et al. 2001: RMS height difference
at that lag, over the lag, along x or y) is ``tan(rms_slope_deg)``.

Craters follow N(>D) = density_scale * a * D^-b per km^2 over the whole coarse extent.
Fresh ones (Pike 1977): depth rim-crest-to-floor ``depth_ratio_fresh * D`` (parabolic
bowl), rim ``rim_ratio_fresh * D`` above the surroundings, ejecta falling as r^-3 out to
3 R. Degraded ones: 20-70 % of the fresh depth, 0-50 % of the fresh rim, cosine bowl and
a rounded (Gaussian) rim. Profiles add.

Rocks (Golombek and Rapp 1997) exist only in the fine region: cumulative fractional area
F(D) = k exp(-q D), q = 1.79 + 0.152 / k, for D in [d_min_m, d_max_m]; fresh craters'
ejecta (1-2 radii) get ``ejecta_factor`` times the density. Each rock is a half-ellipsoid
(semi-axes D/2, D/2, h) centred on the bare surface at its centre. The largest rocks
with D >= ``geom_min_diameter_m`` (at most `MAX_GEOM_ROCKS`, placed rocks first) are
MuJoCo geoms; the rest are stamped into the fine grid (max of surface and rock cap,
evaluated at the nodes: a rock whose disc holds no node leaves no trace in the grid but
stays in the rock list).

All randomness comes from the ``rng`` given to `build_terrain`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
from scipy import ndimage

from sim.scenario import TerrainSpec
from sim.world import shadows

MAX_GEOM_ROCKS = 3000
RMS_SLOPE_BASELINE_M = 1.0

# Low band (coarse domain, evaluated exactly on both grids): full weight for wavelengths
# >= 5 coarse postings, fading out (cos^2 in power) by 3 postings, safely above the coarse
# grid's Nyquist limit (2 postings); the high band (fine domain) takes the complement.
_LOW_BAND_FULL_POSTINGS = 5.0
_LOW_BAND_ZERO_POSTINGS = 3.0
_EDGE_TAPER_POSTINGS = 4.0  # fine-only relief fades out over this many coarse postings
_FRESH_REACH_RADII = 3.0
_DEGRADED_REACH_RADII = 2.5
_DEGRADED_RIM_WIDTH_RADII = 0.5
_DEGRADED_DEPTH_FACTOR = (0.2, 0.7)  # of the fresh depth ratio (uniform)
_DEGRADED_RIM_FACTOR = (0.0, 0.5)  # of the fresh rim ratio (uniform)
_PLACED_DEGRADED_DEPTH_FACTOR = 0.45
_PLACED_DEGRADED_RIM_FACTOR = 0.25
_CLEAR_CRATER_RADII = 1.5  # a crater within this many radii of the ILS disc is dropped
_EJECTA_OUTER_RADII = 2.0
_COARSE_MIN_CRATER_POSTINGS = 2.0  # smaller craters are below the coarse grid's resolution
_ROCK_TABLE_POINTS = 4097
_SAFETY_TILE_CELLS = 3  # safety map: max/min over 3 x 3 tiles, plane at the tile centre
_UNKNOWN_MIN_WEIGHT = 0.01  # a fine node is unknown when DEM holes weigh this much in it
_SNAP = 1e-9  # fractional indices this close to a node are that node (exact node values)


# --------------------------------------------------------------------------- grids
@dataclass(frozen=True)
class Grid:
    """A regular heightfield grid in W.

    Row i is y = y0_m + i * posting_m (row 0 is the -y edge, as in MuJoCo's hfield);
    column j is x = x0_m + j * posting_m.
    """

    z_m: np.ndarray
    x0_m: float
    y0_m: float
    posting_m: float

    @property
    def ny(self) -> int:
        """Number of rows (along y)."""
        return self.z_m.shape[0]

    @property
    def nx(self) -> int:
        """Number of columns (along x)."""
        return self.z_m.shape[1]

    @property
    def x_max_m(self) -> float:
        """x of the last column."""
        return self.x0_m + (self.nx - 1) * self.posting_m

    @property
    def y_max_m(self) -> float:
        """y of the last row."""
        return self.y0_m + (self.ny - 1) * self.posting_m

    @property
    def x_m(self) -> np.ndarray:
        """x of every column, (nx,)."""
        return self.x0_m + np.arange(self.nx) * self.posting_m

    @property
    def y_m(self) -> np.ndarray:
        """y of every row, (ny,)."""
        return self.y0_m + np.arange(self.ny) * self.posting_m

    def contains(self, x, y) -> np.ndarray:
        """True where (x, y) lies inside the grid's rectangle (edges included)."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        eps = 1e-9 * self.posting_m
        return (
            (x >= self.x0_m - eps)
            & (x <= self.x_max_m + eps)
            & (y >= self.y0_m - eps)
            & (y <= self.y_max_m + eps)
        )

    def fractional_index(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) as floats, clipped to the grid, snapped onto nodes when within 1e-9."""
        fi = (np.asarray(y, dtype=float) - self.y0_m) / self.posting_m
        fj = (np.asarray(x, dtype=float) - self.x0_m) / self.posting_m
        fi, fj = np.clip(fi, 0, self.ny - 1), np.clip(fj, 0, self.nx - 1)
        ri, rj = np.rint(fi), np.rint(fj)
        fi = np.where(np.abs(fi - ri) < _SNAP, ri, fi)
        fj = np.where(np.abs(fj - rj) < _SNAP, rj, fj)
        return fi, fj

    def nearest_index(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) int arrays of the nearest node (clipped to the grid)."""
        fi, fj = self.fractional_index(x, y)
        return np.rint(fi).astype(np.intp), np.rint(fj).astype(np.intp)

    def sample(self, x, y) -> np.ndarray:
        """Bilinear height at W points (any array shape; outside the grid: edge values)."""
        fi, fj = self.fractional_index(x, y)
        i0 = np.minimum(np.floor(fi).astype(np.intp), max(self.ny - 2, 0))
        j0 = np.minimum(np.floor(fj).astype(np.intp), max(self.nx - 2, 0))
        ti, tj = fi - i0, fj - j0
        i1, j1 = np.minimum(i0 + 1, self.ny - 1), np.minimum(j0 + 1, self.nx - 1)
        z = self.z_m
        return (1 - ti) * ((1 - tj) * z[i0, j0] + tj * z[i0, j1]) + ti * (
            (1 - tj) * z[i1, j0] + tj * z[i1, j1]
        )

    def with_z(self, z_m: np.ndarray) -> Grid:
        """The same grid geometry with other heights."""
        return Grid(z_m, self.x0_m, self.y0_m, self.posting_m)


def centred_grid(extent_m: float, posting_m: float) -> Grid:
    """A flat square grid centred on (0, 0) with an odd node count, so (0, 0) is a node."""
    half_cells = max(1, int(round(extent_m / (2.0 * posting_m))))
    n = 2 * half_cells + 1
    x0 = -half_cells * posting_m
    return Grid(np.zeros((n, n)), x0, x0, posting_m)


# --------------------------------------------------------------------------- truth records
@dataclass(frozen=True, slots=True)
class Rock:
    """One rock: a half-ellipsoid (semi-axes D/2, D/2, h) centred at (x, y, z_base) in W."""

    x_m: float
    y_m: float
    z_base_m: float
    diameter_m: float
    height_m: float
    is_geom: bool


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
class FootprintTruth:
    """The true terrain under a landing footprint (a disc).

    Attributes:
        slope_deg: tilt of the total-least-squares plane of the true top surface.
        max_hazard_height_m: max(relief_m, rock_max_height_m): what the 0.3 m rule checks.
        rock_max_height_m: tallest rock (its true exposed height) touching the disc.
        relief_m: max(height_above_m, depth_below_m).
        height_above_m: highest point above the plane (vertically).
        depth_below_m: lowest point below the plane (vertically, positive down).
        normal: unit plane normal (+z up) in W.
        rock_ids: rocks touching the disc (grid cells), indices into `Terrain.rocks`.
        crater_ids: craters whose rim encloses some cell of the disc.
        n_cells: grid nodes (or sample points) in the disc.
        fine: False when the disc leaves the fine grid (sampled points, coarse beyond it).
    """

    slope_deg: float
    max_hazard_height_m: float
    rock_max_height_m: float
    relief_m: float
    height_above_m: float
    depth_below_m: float
    normal: tuple[float, float, float]
    rock_ids: tuple[int, ...]
    crater_ids: tuple[int, ...]
    n_cells: int
    fine: bool

    def is_safe(self, max_slope_deg: float = 10.0, max_hazard_height_m: float = 0.3) -> bool:
        """True when slope and hazard height are within the limits."""
        return self.slope_deg <= max_slope_deg and self.max_hazard_height_m <= max_hazard_height_m


@dataclass(frozen=True)
class SafetyMap:
    """Where a VFDE-sized footprint is safe, on a grid of footprint centres.

    Row i is y = y0_m + i * spacing_m, column j is x = x0_m + j * spacing_m.
    """

    safe: np.ndarray
    slope_deg: np.ndarray
    hazard_height_m: np.ndarray
    x0_m: float
    y0_m: float
    spacing_m: float
    vfde_m: float

    @property
    def x_m(self) -> np.ndarray:
        """x of every column."""
        return self.x0_m + np.arange(self.safe.shape[1]) * self.spacing_m

    @property
    def y_m(self) -> np.ndarray:
        """y of every row."""
        return self.y0_m + np.arange(self.safe.shape[0]) * self.spacing_m

    def at(self, x, y) -> np.ndarray:
        """Safety of the nearest centre (False outside the map)."""
        g = Grid(self.safe, self.x0_m, self.y0_m, self.spacing_m)
        i, j = g.nearest_index(x, y)
        inside = g.contains(x, y)
        return np.where(inside, self.safe[i, j], False)


class RecordView(Sequence):
    """A read-only sequence of records (`Rock`, `Crater`) over column arrays.

    Behaves like a tuple of records (len, indexing, slicing, iteration) but builds each
    record only when asked for, so ``len(terrain.rocks)`` costs nothing.
    """

    def __init__(self, record_type, columns: tuple[np.ndarray, ...]):
        self._type = record_type
        self._columns = columns
        self._n = len(columns[0])

    def __len__(self) -> int:
        return self._n

    def _make(self, i: int):
        return self._type(*(c[i].item() for c in self._columns))

    def __getitem__(self, i):
        if isinstance(i, slice):
            return tuple(self._make(k) for k in range(*i.indices(self._n)))
        i = int(i)
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError("record index out of range")
        return self._make(i)

    def __iter__(self):
        # tolist() gives Python floats and bools in one pass per column.
        return map(self._type, *(c.tolist() for c in self._columns))


# --------------------------------------------------------------------------- terrain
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
        heights above and below it vertically.
        """
        on_fine = bool(
            self.fine.contains(x - radius_m, y - radius_m)
            and self.fine.contains(x + radius_m, y + radius_m)
        )
        if on_fine:
            grid = self.fine.with_z(self.surface_m)
            p = grid.posting_m
            i_lo, i_hi = _window(y - radius_m, y + radius_m, grid.y0_m, p, grid.ny)
            j_lo, j_hi = _window(x - radius_m, x + radius_m, grid.x0_m, p, grid.nx)
            yy = grid.y_m[i_lo:i_hi, None]
            xx = grid.x_m[None, j_lo:j_hi]
            disc = (xx - x) ** 2 + (yy - y) ** 2 <= radius_m**2 * (1 + 1e-9)
            ii, jj = np.nonzero(disc)
            ii, jj = ii + i_lo, jj + j_lo
            px, py, pz = grid.x_m[jj], grid.y_m[ii], grid.z_m[ii, jj]
        else:
            # The disc leaves the fine grid: sample it at the fine posting, the top surface
            # where fine and the coarse grid's bilinear surface elsewhere (a few-metre disc
            # holds too few 4 m coarse nodes to fit a plane to).
            p = self.fine.posting_m
            k = np.arange(-math.ceil(radius_m / p), math.ceil(radius_m / p) + 1) * p
            dx, dy = np.meshgrid(k, k)
            disc = dx**2 + dy**2 <= radius_m**2 * (1 + 1e-9)
            px, py = x + dx[disc], y + dy[disc]
            pz = self.top_elevation(px, py)
        if px.size < 3:
            raise ValueError(f"footprint at ({x}, {y}) r={radius_m} m holds fewer than 3 nodes")
        pts = np.column_stack([px, py, pz])
        centroid = pts.mean(axis=0)
        d = pts - centroid
        _, vecs = np.linalg.eigh(d.T @ d)
        n = vecs[:, 0] if vecs[2, 0] >= 0 else -vecs[:, 0]
        slope_deg = math.degrees(math.acos(min(1.0, abs(float(n[2])))))
        height = (d @ n) / n[2]  # vertical height above the plane
        above, below = max(0.0, float(height.max())), max(0.0, float(-height.min()))
        if on_fine:
            rid = np.unique(self.rock_id[ii, jj])
            cid = np.unique(self.crater_id[ii, jj])
        else:
            rid = np.unique(self.rock_at(px, py))
            cid = np.unique(self.crater_at(px, py))
        rid = rid[rid >= 0]
        cid = cid[cid >= 0]
        rock_h = float(self.rock_h_m[rid].max()) if rid.size else 0.0
        relief = max(above, below)
        return FootprintTruth(
            slope_deg=slope_deg,
            max_hazard_height_m=max(relief, rock_h),
            rock_max_height_m=rock_h,
            relief_m=relief,
            height_above_m=above,
            depth_below_m=below,
            normal=(float(n[0]), float(n[1]), float(n[2])),
            rock_ids=tuple(int(r) for r in rid),
            crater_ids=tuple(int(c) for c in cid),
            n_cells=int(px.size),
            fine=on_fine,
        )

    def safety_map(
        self,
        spacing_m: float = 0.5,
        vfde_m: float = 10.0,
        max_slope_deg: float = 10.0,
        max_relief_m: float = 0.3,
    ) -> SafetyMap:
        """Safe footprint centres over the fine grid, minus a VFDE/2 border.

        Per centre: a least-squares plane over the disc of diameter ``vfde_m`` from moment
        filters (the disc is symmetric, so the fit decouples into three correlations);
        no node of a DEM's nodata (`unknown_fine`) in the disc;
        the max and min of the surface relative to that plane, over 3 x 3-node tiles
        inside the disc (plane taken at each tile's centre) and single nodes along its
        edge; and the tallest rock touching the disc. The tiles make the hazard height
        differ from the exact one by at most tan(slope) * posting * sqrt(2) (0.05 m at
        10 deg and 0.2 m); the plane is a vertical least-squares fit where `footprint`
        uses total least squares (equal on planes, close on rough ground).

        Args:
            spacing_m: centre spacing; rounded to a whole number of fine postings.
            vfde_m: footprint diameter.
            max_slope_deg: slope limit.
            max_relief_m: hazard height limit (relief or rock height).

        Returns:
            The map (``spacing_m`` is the one used).
        """
        z = np.ascontiguousarray(self.surface_m)
        g = self.fine
        p = g.posting_m
        radius_cells = vfde_m / 2.0 / p
        rc = int(math.floor(radius_cells + 1e-9))
        offs = np.arange(-rc, rc + 1)
        di, dj = np.meshgrid(offs, offs, indexing="ij")
        disc = (di**2 + dj**2) <= radius_cells**2 * (1 + 1e-9)
        n_disc = disc.sum()
        s2 = float(((dj * p) ** 2 * disc).sum())
        k_sum = disc.astype(np.float64)
        sum_z = cv2.filter2D(z, cv2.CV_64F, k_sum, borderType=cv2.BORDER_REPLICATE)
        sum_xz = cv2.filter2D(z, cv2.CV_64F, dj * p * k_sum, borderType=cv2.BORDER_REPLICATE)
        sum_yz = cv2.filter2D(z, cv2.CV_64F, di * p * k_sum, borderType=cv2.BORDER_REPLICATE)
        stride = max(1, int(math.floor(spacing_m / p + 0.5)))
        rows = slice(rc, g.ny - rc, stride)
        cols = slice(rc, g.nx - rc, stride)
        if g.ny - 2 * rc <= 0 or g.nx - 2 * rc <= 0:
            raise ValueError(f"vfde_m {vfde_m} does not fit in the fine grid")
        a = sum_xz[rows, cols] / s2
        b = sum_yz[rows, cols] / s2
        c = sum_z[rows, cols] / n_disc
        tile = _SAFETY_TILE_CELLS
        kernel = np.ones((tile, tile), np.uint8)
        pad = tile
        z_hi = np.pad(cv2.dilate(z, kernel), pad, mode="edge")
        z_lo = np.pad(cv2.erode(z, kernel), pad, mode="edge")
        rock_h = np.append(self.rock_h_m, 0.0)[self.rock_id]  # rock_id -1 picks the 0
        hi = np.full(a.shape, -np.inf)
        lo = np.full(a.shape, np.inf)
        rk = np.zeros(a.shape)
        buf = np.empty(a.shape)
        z_pad = np.pad(z, pad, mode="edge")
        rock_pad = np.pad(rock_h, pad, mode="edge")
        rock_hi = np.pad(cv2.dilate(rock_h, kernel), pad, mode="edge")
        tiles, singles = _disc_cover(radius_cells, tile)
        for (oi, oj), is_tile in [(o, True) for o in tiles] + [(o, False) for o in singles]:
            sl = (
                slice(rows.start + oi + pad, rows.stop + oi + pad, stride),
                slice(cols.start + oj + pad, cols.stop + oj + pad, stride),
            )
            plane = a * (oj * p) + b * (oi * p)
            np.subtract((z_hi if is_tile else z_pad)[sl], plane, out=buf)
            np.maximum(hi, buf, out=hi)
            np.subtract((z_lo if is_tile else z_pad)[sl], plane, out=buf)
            np.minimum(lo, buf, out=lo)
            np.maximum(rk, (rock_hi if is_tile else rock_pad)[sl], out=rk)
        relief = np.maximum(hi - c, c - lo)
        hazard = np.maximum(relief, rk)
        slope_deg = np.degrees(np.arctan(np.hypot(a, b)))
        safe = (slope_deg <= max_slope_deg) & (hazard <= max_relief_m)
        if self.unknown_fine.any():  # a footprint on a DEM's nodata is never safe
            n_unknown = cv2.filter2D(
                self.unknown_fine.astype(np.float64), cv2.CV_64F, k_sum,
                borderType=cv2.BORDER_CONSTANT,
            )  # fmt: skip
            safe &= n_unknown[rows, cols] < 0.5
        return SafetyMap(
            safe=safe,
            slope_deg=slope_deg,
            hazard_height_m=hazard,
            x0_m=g.x0_m + rc * p,
            y0_m=g.y0_m + rc * p,
            spacing_m=stride * p,
            vfde_m=vfde_m,
        )

    def shadow_mask(self, sun_elevation_deg: float, sun_azimuth_deg: float) -> np.ndarray:
        """Cast shadows of the true top surface on the fine grid (True = in shadow).

        Args:
            sun_elevation_deg: sun elevation above the horizon.
            sun_azimuth_deg: in W, from +x towards +y; the direction towards the sun.
        """
        return shadows.shadow_mask(
            self.surface_m, self.fine.posting_m, sun_elevation_deg, sun_azimuth_deg
        )


def _window(lo: float, hi: float, origin: float, posting: float, n: int) -> tuple[int, int]:
    i_lo = max(0, int(math.floor((lo - origin) / posting)))
    i_hi = min(n, int(math.ceil((hi - origin) / posting)) + 1)
    return i_lo, i_hi


def _disc_cover(radius_cells: float, tile: int) -> tuple[list, list]:
    """Cover the nodes of a disc with whole tile x tile blocks inside it plus single nodes.

    Returns:
        (tile centres, single nodes) as (row, column) offsets from the disc's centre.
    """
    half = tile // 2
    r2 = radius_cells**2 * (1 + 1e-9)
    rc = int(math.floor(radius_cells + 1e-9))
    offs = np.arange(-rc, rc + 1)
    di, dj = np.meshgrid(offs, offs, indexing="ij")
    in_disc = di**2 + dj**2 <= r2
    covered = np.zeros_like(in_disc)
    tiles = []
    k_max = rc // tile + 1
    for ki in range(-k_max, k_max + 1):
        for kj in range(-k_max, k_max + 1):
            ci, cj = ki * tile + rc, kj * tile + rc  # tile centre in the disc's window
            lo_i, hi_i, lo_j, hi_j = ci - half, ci + half + 1, cj - half, cj + half + 1
            if lo_i < 0 or lo_j < 0 or hi_i > in_disc.shape[0] or hi_j > in_disc.shape[1]:
                continue
            if in_disc[lo_i:hi_i, lo_j:hi_j].all():
                tiles.append((ki * tile, kj * tile))
                covered[lo_i:hi_i, lo_j:hi_j] = True
    si, sj = np.nonzero(in_disc & ~covered)
    singles = [(int(i - rc), int(j - rc)) for i, j in zip(si, sj, strict=True)]
    return tiles, singles


# --------------------------------------------------------------------------- relief
def _psd_shape(k: np.ndarray, hurst: float) -> np.ndarray:
    """fBm power spectrum shape k^-(2 + 2H) (k in cycles/m), zero at k = 0."""
    with np.errstate(divide="ignore"):
        s = np.where(k > 0, k ** (-(2.0 + 2.0 * hurst)), 0.0)
    return s


def _low_band_weight(k: np.ndarray, k_full: float, k_zero: float) -> np.ndarray:
    t = np.clip((k - k_full) / (k_zero - k_full), 0.0, 1.0)
    return np.cos(0.5 * np.pi * t)


def _structure(amp2: np.ndarray, fy: np.ndarray, fx: np.ndarray, n: int, lag_m: float) -> float:
    """Expected mean square height difference at ``lag_m`` (x and y averaged) of a field
    (1/n) * sum amp * W * e^{2 pi i k x} with unit white noise W: (2/n) sum amp^2 (1 - cos)."""
    cos = 0.5 * (np.cos(2 * np.pi * fx[None, :] * lag_m) + np.cos(2 * np.pi * fy[:, None] * lag_m))
    return float(2.0 / n * np.sum(amp2 * (1.0 - cos)))


def _fractal_relief(
    spec: TerrainSpec, rng: np.random.Generator, fine: Grid, coarse: Grid
) -> tuple[np.ndarray, np.ndarray]:
    """Fractal relief on the fine and the coarse grid (see the module docstring)."""
    pc, pf = coarse.posting_m, fine.posting_m
    k_full = 1.0 / (_LOW_BAND_FULL_POSTINGS * pc)
    k_zero = 1.0 / (_LOW_BAND_ZERO_POSTINGS * pc)
    # Low band: a periodic field on the coarse grid's span, kept as Fourier coefficients.
    nc = coarse.nx - 1
    noise_c = rng.standard_normal((nc, nc))
    freq_c = np.fft.fftfreq(nc, d=pc)
    m = min(nc // 2 - 1, int(math.ceil(k_zero * nc * pc)))
    idx = np.r_[0 : m + 1, nc - m : nc]
    f_low = freq_c[idx]
    k_low = np.hypot(f_low[:, None], f_low[None, :])
    # Amplitude for PSD P(k) on a grid of posting p: sqrt(P) / p (variance (1/n) sum amp^2).
    amp_low = np.sqrt(_psd_shape(k_low, spec.hurst)) / pc * _low_band_weight(k_low, k_full, k_zero)
    coef = np.fft.fft2(noise_c)[np.ix_(idx, idx)] * amp_low / (nc * nc)
    d_low = _structure(amp_low**2, f_low, f_low, nc * nc, RMS_SLOPE_BASELINE_M)
    # High band: periodic on the fine grid's span, the complement of the low band.
    nf = fine.nx - 1
    noise_f = rng.standard_normal((nf, nf))
    freq_f = np.fft.fftfreq(nf, d=pf)
    k_f = np.hypot(freq_f[:, None], freq_f[None, :])
    w_low = _low_band_weight(k_f, k_full, k_zero)
    amp_high = np.sqrt(_psd_shape(k_f, spec.hurst)) / pf * np.sqrt(np.clip(1 - w_low**2, 0, 1))
    high = np.real(np.fft.ifft2(np.fft.fft2(noise_f) * amp_high))
    d_high = _structure(amp_high**2, freq_f, freq_f, nf * nf, RMS_SLOPE_BASELINE_M)
    target = (math.tan(math.radians(spec.rms_slope_deg)) * RMS_SLOPE_BASELINE_M) ** 2
    scale = math.sqrt(target / (d_low + d_high)) if d_low + d_high > 0 else 0.0

    def low_at(g: Grid) -> np.ndarray:
        ex = np.exp(2j * np.pi * np.outer(g.x_m - coarse.x0_m, f_low))
        ey = np.exp(2j * np.pi * np.outer(g.y_m - coarse.y0_m, f_low))
        t = coef @ ex.T  # (modes_y, nx)
        return ey.real @ t.real - ey.imag @ t.imag  # real part of ey @ t

    high = np.pad(high, ((0, 1), (0, 1)), mode="wrap")  # periodic: last node = first
    taper_m = min(_EDGE_TAPER_POSTINGS * pc, (fine.nx - 1) * pf / 4.0)
    high *= _edge_taper(fine, taper_m)
    return scale * (low_at(fine) + high), scale * low_at(coarse)


def _edge_taper(g: Grid, width_m: float) -> np.ndarray:
    """1 inside, raised-cosine down to 0 at the grid's edge over ``width_m``."""

    def ramp(v, lo, hi):
        d = np.minimum(v - lo, hi - v)
        t = np.clip(d / width_m, 0.0, 1.0) if width_m > 0 else np.ones_like(d)
        return 0.5 - 0.5 * np.cos(np.pi * t)

    return ramp(g.y_m, g.y0_m, g.y_max_m)[:, None] * ramp(g.x_m, g.x0_m, g.x_max_m)[None, :]


# --------------------------------------------------------------------------- craters
@dataclass(frozen=True)
class _Craters:
    x: np.ndarray
    y: np.ndarray
    d: np.ndarray
    depth: np.ndarray
    rim: np.ndarray
    fresh: np.ndarray


def _make_craters(spec: TerrainSpec, rng: np.random.Generator, half_m: float) -> _Craters:
    cs = spec.craters
    placed = spec.placed_craters
    px = np.array([c.x_m for c in placed], float)
    py = np.array([c.y_m for c in placed], float)
    pd = np.array([c.diameter_m for c in placed], float)
    pfresh = np.array([c.fresh for c in placed], bool)
    pdepth = pd * cs.depth_ratio_fresh * np.where(pfresh, 1.0, _PLACED_DEGRADED_DEPTH_FACTOR)
    prim = pd * cs.rim_ratio_fresh * np.where(pfresh, 1.0, _PLACED_DEGRADED_RIM_FACTOR)
    if spec.source == "procedural":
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
    else:
        x = y = d = depth = rim = np.zeros(0)
        fresh = np.zeros(0, bool)
    return _Craters(
        x=np.concatenate([px, x]),
        y=np.concatenate([py, y]),
        d=np.concatenate([pd, d]),
        depth=np.concatenate([pdepth, depth]),
        rim=np.concatenate([prim, rim]),
        fresh=np.concatenate([pfresh, fresh]),
    )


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


def _draw_craters(
    z: np.ndarray, g: Grid, cr: _Craters, min_d_m: float, crater_id: np.ndarray
) -> None:
    """Add crater profiles to z (in place); label nodes inside rims, smallest crater last."""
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
        i_lo, i_hi = _window(cr.y[k] - reach[k], cr.y[k] + reach[k], g.y0_m, p, g.ny)
        j_lo, j_hi = _window(cr.x[k] - reach[k], cr.x[k] + reach[k], g.x0_m, p, g.nx)
        if i_lo >= i_hi or j_lo >= j_hi:
            continue
        dy = g.y0_m + np.arange(i_lo, i_hi)[:, None] * p - cr.y[k]
        dx = g.x0_m + np.arange(j_lo, j_hi)[None, :] * p - cr.x[k]
        rho = np.sqrt(dx**2 + dy**2) / (cr.d[k] / 2)
        z[i_lo:i_hi, j_lo:j_hi] += crater_profile(rho, cr.depth[k], cr.rim[k], bool(cr.fresh[k]))
        ids = crater_id[i_lo:i_hi, j_lo:j_hi]
        ids[rho <= 1.0] = k


# --------------------------------------------------------------------------- rocks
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


@dataclass(frozen=True)
class _Rocks:
    x: np.ndarray
    y: np.ndarray
    d: np.ndarray
    h: np.ndarray


def _make_rocks(
    spec: TerrainSpec, rng: np.random.Generator, fine: Grid, cr: _Craters, procedural: bool
) -> tuple[_Rocks, int]:
    """Placed rocks then procedural ones (by decreasing D); returns rocks and n placed."""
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
    return (
        _Rocks(
            x=np.concatenate([px, x]),
            y=np.concatenate([py, y]),
            d=np.concatenate([pd, d]),
            h=np.concatenate([ph, rs.height_ratio * d]),
        ),
        len(placed),
    )


def _sample_rocks(rs, k: float, rng: np.random.Generator, fine: Grid, cr: _Craters):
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


def _geom_flags(rocks: _Rocks, geom_min_m: float) -> np.ndarray:
    """The first MAX_GEOM_ROCKS rocks with D >= geom_min_m (placed first, then largest)."""
    candidates = np.flatnonzero(rocks.d >= geom_min_m)[:MAX_GEOM_ROCKS]
    flags = np.zeros(rocks.d.size, bool)
    flags[candidates] = True
    return flags


def _rock_caps(g: Grid, rocks: _Rocks, z_base: np.ndarray):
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


# --------------------------------------------------------------------------- assembly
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


def _dem_surfaces(
    spec: TerrainSpec, fine: Grid, coarse: Grid
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Fine (bicubic) and coarse (low-passed, bilinear) samples of the DEM around the ILS,
    the fine grid's unknown mask and the DEM's info entries.

    A fine node is unknown where no-data pixels carry at least `_UNKNOWN_MIN_WEIGHT` of
    its value: the DEM's no-data mask resampled bilinearly (after the same anti-alias
    filter as the heights), so a node is unknown when any of the (up to) 4 DEM pixels
    around it is a hole. The DEM must cover the fine grid (`sim.world.dem.load_dem_window`);
    coarse nodes beyond the DEM take its edge heights.
    """
    from sim.world.dem import load_dem_window, terrain_dem_window  # local: DEM scenarios only

    half_m, need_half_m = terrain_dem_window(spec)
    dem = load_dem_window(spec.dem, half_m, need_half_m)
    z_dem = dem.z_m[::-1]  # image row 0 is north (+y); grid row 0 is -y
    unknown_dem = dem.unknown[::-1].astype(np.float64)
    p_dem = dem.posting_m
    r_ils = z_dem.shape[0] - 1 - dem.ils_rc[0]
    c_ils = dem.ils_rc[1]

    def coords(g: Grid):
        return r_ils + g.y_m / p_dem, c_ils + g.x_m / p_dem

    def sample(src: np.ndarray, g: Grid, order: int) -> np.ndarray:
        sigma_px = 0.5 * g.posting_m / p_dem
        if sigma_px > 0.75:  # anti-alias before going to a coarser posting
            src = ndimage.gaussian_filter(src, sigma_px, mode="nearest")
        rows, cols = coords(g)
        # Cut the window the grid needs so that the spline prefilter stays small.
        r0 = max(0, int(math.floor(rows.min())) - 4)
        r1 = min(src.shape[0], int(math.ceil(rows.max())) + 5)
        c0 = max(0, int(math.floor(cols.min())) - 4)
        c1 = min(src.shape[1], int(math.ceil(cols.max())) + 5)
        rr, cc = np.meshgrid(rows - r0, cols - c0, indexing="ij")
        return ndimage.map_coordinates(src[r0:r1, c0:c1], [rr, cc], order=order, mode="nearest")

    unknown = sample(unknown_dem, fine, 1) >= _UNKNOWN_MIN_WEIGHT
    rows, cols = coords(coarse)
    # Coarse nodes outside the DEM's area (the window is cut only at the DEM's edge).
    beyond_r = (rows < -0.5) | (rows > z_dem.shape[0] - 0.5)
    beyond_c = (cols < -0.5) | (cols > z_dem.shape[1] - 0.5)
    padded = (beyond_r[:, None] | beyond_c[None, :]).mean()
    info = {
        "dem_posting_m": float(p_dem),
        "dem_unknown_fine_fraction": float(unknown.mean()),
        "dem_padded_coarse_fraction": float(padded),
    }
    return sample(z_dem, fine, 3), sample(z_dem, coarse, 1), unknown, info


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
        z_fine, z_coarse = _fractal_relief(spec, rng, fine, coarse)
        unknown_fine, dem_info = np.zeros(z_fine.shape, bool), {}
    else:
        z_fine, z_coarse, unknown_fine, dem_info = _dem_surfaces(spec, fine, coarse)
    half_m = max(abs(coarse.x0_m), abs(coarse.y0_m))
    cr = _make_craters(spec, rng, half_m)
    crater_id = np.full(z_fine.shape, -1, np.int32)
    crater_id_coarse = np.full(z_coarse.shape, -1, np.int32)
    _draw_craters(z_fine, fine, cr, 0.0, crater_id)
    min_coarse_d = _COARSE_MIN_CRATER_POSTINGS * coarse.posting_m
    _draw_craters(z_coarse, coarse, cr, min_coarse_d, crater_id_coarse)
    bare = fine.with_z(z_fine)
    taper_m = min(_EDGE_TAPER_POSTINGS * coarse.posting_m, spec.fine_extent_m / 4.0)
    z_coarse = _low_pass_into_coarse(z_coarse, coarse, bare, taper_m)
    coarse = coarse.with_z(z_coarse)

    add_rocks = procedural or (spec.dem is not None and spec.dem.add_rocks)
    rocks, _ = _make_rocks(spec, rng, fine, cr, add_rocks)
    in_fine = np.asarray(fine.contains(rocks.x, rocks.y))
    z_base = np.where(in_fine, bare.sample(rocks.x, rocks.y), coarse.sample(rocks.x, rocks.y))
    is_geom = _geom_flags(rocks, spec.rocks.geom_min_diameter_m)
    idx, cap, rid = _rock_caps(fine, rocks, z_base)
    flat_fine = z_fine.ravel().copy()
    stamped = ~is_geom[rid]
    np.maximum.at(flat_fine, idx[stamped], cap[stamped])
    flat_top = flat_fine.copy()
    np.maximum.at(flat_top, idx[~stamped], cap[~stamped])
    cap_max = np.full(flat_fine.size, -np.inf)
    np.maximum.at(cap_max, idx, cap)
    winner = cap >= cap_max[idx]
    rock_id = np.full(flat_fine.size, -1, np.int32)
    rock_id[idx[winner]] = rid[winner]

    # W's origin is on the surface at the ILS: shift everything by the hfield there.
    ci, cj = fine.nearest_index(0.0, 0.0)
    shift = flat_fine.reshape(fine.ny, fine.nx)[ci, cj]
    fine_z = flat_fine.reshape(fine.ny, fine.nx) - shift
    top_z = flat_top.reshape(fine.ny, fine.nx) - shift
    arrays = [fine_z, top_z, z_fine - shift, coarse.z_m - shift, crater_id, crater_id_coarse]
    rock_id = rock_id.reshape(fine.ny, fine.nx)
    rock_xy = np.column_stack([rocks.x, rocks.y])
    crater_xy = np.column_stack([cr.x, cr.y])
    out = [*arrays, rock_id, rock_xy, z_base - shift, rocks.d, rocks.h, is_geom]
    out += [crater_xy, cr.d, cr.depth, cr.rim, cr.fresh, unknown_fine]
    for a in out:
        a.setflags(write=False)  # truth is read-only
    return Terrain(
        fine=fine.with_z(fine_z),
        coarse=coarse.with_z(arrays[3]),
        bare=fine.with_z(arrays[2]),
        surface_m=top_z,
        crater_id=crater_id,
        crater_id_coarse=crater_id_coarse,
        rock_id=rock_id,
        rock_xy_m=rock_xy,
        rock_z_base_m=out[8],
        rock_d_m=rocks.d,
        rock_h_m=rocks.h,
        rock_is_geom=is_geom,
        crater_xy_m=crater_xy,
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
