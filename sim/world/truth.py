"""The terrain's truth about landing sites: footprint fits, the safety map, record views.

`footprint_truth` fits the true top surface under one footprint (total least squares,
exact heights); `safety_map` sweeps a VFDE-sized disc over the whole fine grid (moment
filters and 3 x 3-node tiles: fast, and close to `footprint_truth`). `Terrain.footprint`
and `Terrain.safety_map` (`sim.world.terrain`) are the usual entry points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from sim.world.grid import Grid

_SAFETY_TILE_CELLS = 3  # safety map: max/min over 3 x 3 tiles, plane at the tile centre


# --------------------------------------------------------------------------- one footprint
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


def footprint_truth(
    px: np.ndarray,
    py: np.ndarray,
    pz: np.ndarray,
    rock_at_points: np.ndarray,
    crater_at_points: np.ndarray,
    rock_h_m: np.ndarray,
    fine: bool,
) -> FootprintTruth:
    """The truth of a footprint from the top-surface points in its disc.

    Fits a total-least-squares plane to the points and measures heights above and below
    it vertically.

    Args:
        px, py, pz: the points in W, m (at least 3).
        rock_at_points, crater_at_points: the rock and crater index at each point (-1
            for none).
        rock_h_m: every rock's height (indexed by the rock indices).
        fine: whether the points are the fine grid's nodes.
    """
    pts = np.column_stack([px, py, pz])
    centroid = pts.mean(axis=0)
    d = pts - centroid
    _, vecs = np.linalg.eigh(d.T @ d)
    n = vecs[:, 0] if vecs[2, 0] >= 0 else -vecs[:, 0]
    slope_deg = math.degrees(math.acos(min(1.0, abs(float(n[2])))))
    height = (d @ n) / n[2]  # vertical height above the plane
    above, below = max(0.0, float(height.max())), max(0.0, float(-height.min()))
    rid = np.unique(rock_at_points)
    cid = np.unique(crater_at_points)
    rid = rid[rid >= 0]
    cid = cid[cid >= 0]
    rock_h = float(rock_h_m[rid].max()) if rid.size else 0.0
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
        fine=fine,
    )


# --------------------------------------------------------------------------- safety map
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


def safety_map(
    top: Grid,
    rock_height_m: np.ndarray,
    unknown: np.ndarray,
    spacing_m: float = 0.5,
    vfde_m: float = 10.0,
    max_slope_deg: float = 10.0,
    max_relief_m: float = 0.3,
) -> SafetyMap:
    """Safe footprint centres over a grid, minus a VFDE/2 border.

    Per centre: a least-squares plane over the disc of diameter ``vfde_m`` from moment
    filters (the disc is symmetric, so the fit decouples into three correlations);
    no ``unknown`` node in the disc; the max and min of the surface relative to that
    plane, over 3 x 3-node tiles inside the disc (plane taken at each tile's centre) and
    single nodes along its edge; and the tallest rock touching the disc. The tiles make
    the hazard height differ from the exact one by at most tan(slope) * posting * sqrt(2)
    (0.05 m at 10 deg and 0.2 m); the plane is a vertical least-squares fit where
    `footprint_truth` uses total least squares (equal on planes, close on rough ground).

    Args:
        top: the true top surface (the fine grid, rocks included).
        rock_height_m: like ``top.z_m``: the height of the rock at each node, 0 for none.
        unknown: like ``top.z_m``: True where the heights are no measurement (a DEM's
            nodata); a footprint on one is never safe.
        spacing_m: centre spacing; rounded to a whole number of grid postings.
        vfde_m: footprint diameter.
        max_slope_deg: slope limit.
        max_relief_m: hazard height limit (relief or rock height).

    Returns:
        The map (``spacing_m`` is the one used).
    """
    p = top.posting_m
    radius_cells = vfde_m / 2.0 / p
    rc = int(math.floor(radius_cells + 1e-9))
    if top.ny - 2 * rc <= 0 or top.nx - 2 * rc <= 0:
        raise ValueError(f"vfde_m {vfde_m} does not fit in the fine grid")
    stride = max(1, int(math.floor(spacing_m / p + 0.5)))
    centres = (slice(rc, top.ny - rc, stride), slice(rc, top.nx - rc, stride))
    z = np.ascontiguousarray(top.z_m)
    a, b, c = _disc_planes(z, p, radius_cells, centres)
    hi, lo, rk = _disc_extremes(z, rock_height_m, a, b, p, radius_cells, centres)
    relief = np.maximum(hi - c, c - lo)
    hazard = np.maximum(relief, rk)
    slope_deg = np.degrees(np.arctan(np.hypot(a, b)))
    safe = (slope_deg <= max_slope_deg) & (hazard <= max_relief_m)
    if unknown.any():  # a footprint on a DEM's nodata is never safe
        _, _, disc = _disc(radius_cells)
        n_unknown = cv2.filter2D(
            unknown.astype(np.float64), cv2.CV_64F, disc.astype(np.float64),
            borderType=cv2.BORDER_CONSTANT,
        )  # fmt: skip
        safe &= n_unknown[centres] < 0.5
    return SafetyMap(
        safe=safe,
        slope_deg=slope_deg,
        hazard_height_m=hazard,
        x0_m=top.x0_m + rc * p,
        y0_m=top.y0_m + rc * p,
        spacing_m=stride * p,
        vfde_m=vfde_m,
    )


def _disc(radius_cells: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(row offsets, column offsets, bool mask) of the nodes of a disc of radius
    ``radius_cells`` postings, on its (2 rc + 1)^2 window."""
    rc = int(math.floor(radius_cells + 1e-9))
    offs = np.arange(-rc, rc + 1)
    di, dj = np.meshgrid(offs, offs, indexing="ij")
    return di, dj, (di**2 + dj**2) <= radius_cells**2 * (1 + 1e-9)


def _disc_planes(
    z: np.ndarray, posting_m: float, radius_cells: float, centres: tuple[slice, slice]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, c) of the least-squares plane z = a dx + b dy + c over the disc at each
    centre (dx, dy from the centre, m): sums over the disc of z, dx z and dy z by filters."""
    p = posting_m
    di, dj, disc = _disc(radius_cells)
    n_disc = disc.sum()
    s2 = float(((dj * p) ** 2 * disc).sum())
    k_sum = disc.astype(np.float64)
    sum_z = cv2.filter2D(z, cv2.CV_64F, k_sum, borderType=cv2.BORDER_REPLICATE)
    sum_xz = cv2.filter2D(z, cv2.CV_64F, dj * p * k_sum, borderType=cv2.BORDER_REPLICATE)
    sum_yz = cv2.filter2D(z, cv2.CV_64F, di * p * k_sum, borderType=cv2.BORDER_REPLICATE)
    return sum_xz[centres] / s2, sum_yz[centres] / s2, sum_z[centres] / n_disc


def _disc_extremes(
    z: np.ndarray,
    rock_h: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    posting_m: float,
    radius_cells: float,
    centres: tuple[slice, slice],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(max, min) of z minus the plane a dx + b dy over the disc at each centre, from
    tile-wise max/min (plane at the tile's centre) and single edge nodes; and the
    tallest rock in the disc."""
    p = posting_m
    rows, cols = centres
    tile = _SAFETY_TILE_CELLS
    kernel = np.ones((tile, tile), np.uint8)
    pad = tile
    z_hi = np.pad(cv2.dilate(z, kernel), pad, mode="edge")
    z_lo = np.pad(cv2.erode(z, kernel), pad, mode="edge")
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
            slice(rows.start + oi + pad, rows.stop + oi + pad, rows.step),
            slice(cols.start + oj + pad, cols.stop + oj + pad, cols.step),
        )
        plane = a * (oj * p) + b * (oi * p)
        np.subtract((z_hi if is_tile else z_pad)[sl], plane, out=buf)
        np.maximum(hi, buf, out=hi)
        np.subtract((z_lo if is_tile else z_pad)[sl], plane, out=buf)
        np.minimum(lo, buf, out=lo)
        np.maximum(rk, (rock_hi if is_tile else rock_pad)[sl], out=rk)
    return hi, lo, rk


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


# --------------------------------------------------------------------------- records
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
