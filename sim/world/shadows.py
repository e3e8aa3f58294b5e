"""Cast shadows on a heightfield from a distant sun, by a horizon march along exact sun lines.

The surface between the grid nodes is the bilinear interpolation of the nodes (the
surface `sim.world.grid.Grid.sample` gives). A node p is in shadow when the ray from p
towards the sun passes below that surface somewhere ahead: some point q = p + t u
(t > 0, u the sun's horizontal direction) has z(q) > z(p) + t tan(e) by more than
`_SHADOW_TOL_M` (1 mm). Points beyond the grid's edge are not surface: they cast no
shadow.

Every node's ray is followed along its own exact sun line: no resampling onto a rotated
canvas, so odd and even grids and every azimuth are alike. The grid is flipped and
transposed so that the ray runs towards +column with a row slope m in [0, 1]; then every
node's ray crosses the same sequence of column and row lines at the same offsets, and
each step of the march is a constant-offset interpolation of the whole grid (shifted
slices with constant weights, OpenCV arithmetic in float32 about the median height).
The ray is cut at every crossing of a column or row line, so each piece lies in one
cell; on a cell's edge the surface is linear, and inside the cell the surface minus the
ray is a quadratic in the distance whose curvature is the cell's twist
d = z00 - z01 - z10 + z11 times m. Each piece's maximum is taken exactly, from its two
end values and d (the vertex where the piece is concave and the vertex lies inside it,
else the larger end). So the march is exact for the bilinear surface, up to float32
rounding: no step can pass over a ridge, a rock's top or a wall one cell wide.

The march of a node stops where its ray has climbed above the highest node in the
quadrant ahead of it (rows and columns onwards, in the canonical frame), or leaves the
grid; each step touches only the bounding box of the nodes still marching. Its length,
and the cost, grow as relief / tan(e): on the scenarios' 961 x 961 fine grid (about 9 m
of relief) 0.5 s at 5 deg elevation for an oblique sun, 0.3 s at 8 deg, 0.1 s at 30 deg,
and less for a sun along the grid's axes (m = 0: no curvature). `lander shadows --validate`
(`validate`) prints the cost and the agreement with a brute-force ray cast, beside the
rotate-sweep-rotate method this replaces (two bilinear warps that flattened features
a cell or two wide, worst on odd-sized grids).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

# Shadow depth (m) below which a cell counts as lit: absorbs rounding on surfaces that
# face the sun and on the grazing ray of each node's own cell.
_SHADOW_TOL_M = 1e-3
_NO_OCCLUDER = -1e6  # shadow depth where nothing occludes
_SNAP = 1e-9  # fractions within this of a node are taken as on the node


def _canonical(z: np.ndarray, sun_azimuth_deg: float):
    """Flip / transpose z so that the sun lies towards +column with row slope in [0, 1].

    Returns (z', m, undo) with undo(a') mapping a canonical-frame array back.
    """
    az = math.radians(sun_azimuth_deg)
    ux, uy = math.cos(az), math.sin(az)  # towards the sun, in (column, row) = (x, y) units
    transpose = abs(uy) > abs(ux)
    if transpose:
        z, ux, uy = z.T, uy, ux
    flip_c, flip_r = ux < 0, uy < 0
    if flip_c:
        z = z[:, ::-1]
    if flip_r:
        z = z[::-1, :]

    def undo(a: np.ndarray) -> np.ndarray:
        if flip_r:
            a = a[::-1, :]
        if flip_c:
            a = a[:, ::-1]
        if transpose:
            a = a.T
        return np.ascontiguousarray(a)

    m = min(abs(uy) / abs(ux), 1.0)
    if m < 1e-12:  # along the grid's rows: the surface is linear between nodes
        m = 0.0
    elif m > 1.0 - 1e-12:
        m = 1.0
    return np.ascontiguousarray(z), m, undo


def _split(v: float) -> tuple[int, float]:
    """(integer part, fraction) with fractions within _SNAP of a node snapped to it."""
    n = math.floor(v + _SNAP)
    f = v - n
    return n, (0.0 if f < _SNAP else f)


def _breaks(m: float, s_max: float) -> np.ndarray:
    """Column offsets s of the cell-edge crossings of the line (s, m s), 0 and then every
    column and row line crossed up to s_max."""
    cols = np.arange(1.0, math.floor(s_max) + 1.0)
    rows = np.arange(1.0, math.floor(m * s_max) + 1.0) / m if m > 0 else np.zeros(0)
    breaks = np.unique(np.concatenate([[0.0], cols, rows[rows <= s_max]]))
    return breaks[np.concatenate([[True], np.diff(breaks) > 1e-7])]


def shadow_depth(
    z_m: np.ndarray, posting_m: float, sun_elevation_deg: float, sun_azimuth_deg: float
) -> np.ndarray:
    """How far below the sun's grazing ray each cell lies (m); positive means shadowed.

    Args:
        z_m: (ny, nx) heights; row i is y, column j is x, as in `sim.world.grid.Grid`.
        posting_m: grid spacing.
        sun_elevation_deg: sun elevation above the horizon (> 0).
        sun_azimuth_deg: sun azimuth in the grid's frame, from +x towards +y (direction
            towards the sun).

    Returns:
        (ny, nx) float64: where positive, the largest height of the (bilinear) surface
        above the node's sun ray; lit nodes read about 0 or less (the march stops where
        nothing more can occlude), and -1e6 where the ray leaves the grid at once.
    """
    if not sun_elevation_deg > 0:
        raise ValueError(f"sun elevation must be > 0 deg, got {sun_elevation_deg}")
    z64 = np.asarray(z_m, dtype=np.float64)
    z0 = float(np.median(z64)) if z64.size else 0.0
    zc, m, undo = _canonical((z64 - z0).astype(np.float32), sun_azimuth_deg)
    relief = float(zc.max() - zc.min()) if zc.size else 0.0
    rise = posting_m * math.hypot(1.0, m) * math.tan(math.radians(sun_elevation_deg))
    s_max = min(relief / rise, zc.shape[1] - 1.0)
    horizon = _march(zc, m, rise, s_max)
    depth = horizon.astype(np.float64) - zc
    depth = np.where(np.isfinite(horizon), np.maximum(depth, _NO_OCCLUDER), _NO_OCCLUDER)
    return undo(depth)


@dataclass(frozen=True)
class _Curvature:
    """Per cell, along a ray of row slope m: the surface's s^2 term inside the cell is
    d m, d the cell's twist z00 - z01 - z10 + z11; kappa = -d m (concave where > 0),
    floored at 1e-9, with 2 kappa and 1 / (4 kappa) kept for the march (float32)."""

    kappa: np.ndarray
    kappa2: np.ndarray
    quarter_inv_kappa: np.ndarray

    @classmethod
    def of(cls, zc: np.ndarray, m: float) -> _Curvature:
        """The curvature terms of the canonical grid ``zc`` for row slope ``m`` > 0."""
        twist = zc[:-1, :-1] - zc[:-1, 1:] - zc[1:, :-1] + zc[1:, 1:]
        kappa = np.maximum(-m * twist, np.float32(1e-9))
        return cls(kappa, 2 * kappa, 0.25 / kappa)


def _live_extents(zc: np.ndarray, rise: float) -> tuple[np.ndarray, np.ndarray]:
    """How far (columns along the ray) the nodes of each row onwards and of each column
    onwards may still be shadowed: both non-increasing.

    A node's ray, at s columns out, is s rise above the node and inside the quadrant of
    rows >= i, columns >= j, whose highest node bounds the surface there; no sample
    beyond s_node = (that height - z) / rise can shadow the node.
    """
    quadrant = np.maximum.accumulate(np.maximum.accumulate(zc[::-1, ::-1], 0), 1)[::-1, ::-1]
    s_node = (quadrant - zc) / np.float32(rise)
    rows_live = np.maximum.accumulate(s_node.max(axis=1)[::-1])[::-1]
    cols_live = np.maximum.accumulate(s_node.max(axis=0)[::-1])[::-1]
    return rows_live, cols_live


def _march(zc: np.ndarray, m: float, rise: float, s_max: float) -> np.ndarray:
    """The horizon march in the canonical frame: per node, the max over its ray of the
    (bilinear) surface minus the ray (float32; -inf where the ray leaves the grid at once).

    Each segment between cell-edge crossings touches the nodes [:rows, :cols] of the
    bounding box of those still live (`_live_extents`).
    """
    ny, nx = zc.shape
    horizon = np.full((ny, nx), -np.inf, np.float32)  # max over the ray of z - rise
    curvature = _Curvature.of(zc, m) if m > 0 and ny > 1 and nx > 1 else None
    rows_live, cols_live = _live_extents(zc, rise)
    bufs = [np.empty((ny, nx), np.float32) for _ in range(5)]
    prev = zc  # surface minus ray at the segment's start, for the nodes [:rows, :cols]
    breaks = _breaks(m, min(s_max, float(rows_live[0]) + 2.0))
    for s0, s1 in zip(breaks[:-1], breaks[1:], strict=True):
        live_rows = int(np.count_nonzero(rows_live >= s0))
        live_cols = int(np.count_nonzero(cols_live >= s0))
        bufs[0], bufs[1] = bufs[1], bufs[0]
        end = _segment_end(zc, m, rise, float(s1), live_rows, live_cols, bufs[0])
        if end is None:
            break
        mid = 0.5 * float(s0 + s1)
        cn, cq = math.floor(m * mid), math.floor(mid)  # the cell the segment crosses
        crows = min(ny - cn - 1, live_rows)
        ccols = min(nx - cq - 1, live_cols)
        if m > 0 and crows > 0 and ccols > 0:
            cells = (slice(cn, cn + crows), slice(cq, cq + ccols))
            v = _segment_cell_max(prev, end, curvature, cells, float(s1 - s0), bufs[2:])
            croi = horizon[:crows, :ccols]
            cv2.max(croi, v, dst=croi)
        if not (m > 0 and (crows, ccols) == end.shape):  # else the segment's max has c
            roi = horizon[: end.shape[0], : end.shape[1]]
            cv2.max(roi, end, dst=roi)
        prev = end
    return horizon


def _segment_end(
    zc: np.ndarray, m: float, rise: float, s1: float, live_rows: int, live_cols: int, buf
) -> np.ndarray | None:
    """The surface minus the ray at column offset ``s1`` (a cell-edge crossing: linear
    interpolation along the edge), for the nodes whose crossing is inside the grid and
    that may still be shadowed; written into ``buf``. None when there are none."""
    ny, nx = zc.shape
    q, g = _split(s1)
    n, f = _split(m * s1)
    rows = min(ny - n - (f > 0), live_rows)
    cols = min(nx - q - (g > 0), live_cols)
    if rows <= 0 or cols <= 0:
        return None
    end = buf[:rows, :cols]
    drop = -s1 * rise
    a0 = zc[n : n + rows, q : q + cols]
    if f > 0:
        b0 = zc[n + 1 : n + 1 + rows, q : q + cols]
        cv2.addWeighted(a0, 1.0 - f, b0, f, drop, dst=end)
    elif g > 0:
        b0 = zc[n : n + rows, q + 1 : q + 1 + cols]
        cv2.addWeighted(a0, 1.0 - g, b0, g, drop, dst=end)
    else:
        cv2.add(a0, drop, dst=end)
    return end


def _segment_cell_max(
    prev: np.ndarray,
    end: np.ndarray,
    curvature: _Curvature,
    cells: tuple[slice, slice],
    length: float,
    bufs: list[np.ndarray],
) -> np.ndarray:
    """The exact maximum of the surface minus the ray over a segment inside one cell,
    for the nodes ``cells`` covers (the segment's cell, offset from each node).

    Inside the cell, t in [0, L] columns from the segment's start, the surface minus the
    ray is g(t) = a + p t - kappa t^2, p = (c - a) / L + kappa L, with a, c its values at
    the ends. Its maximum over the segment is at t = w / (2 kappa), w = clip(p, 0, 2 kappa
    L): a + w (2 p - w) / (4 kappa), which is max(a, c) where the vertex is outside (or the
    cell convex: kappa is floored at 1e-9). In units of L (p~ = p / L, w~ = w / L):
    a + L^2 w~ (2 p~ - w~) / (4 kappa).
    """
    crows = cells[0].stop - cells[0].start
    ccols = cells[1].stop - cells[1].start
    a, c = prev[:crows, :ccols], end[:crows, :ccols]
    p, w, v = (b[:crows, :ccols] for b in bufs)
    inv_l2 = 1.0 / (length * length)
    cv2.addWeighted(c, inv_l2, a, -inv_l2, 0.0, dst=p)
    cv2.add(p, curvature.kappa[cells], dst=p)
    cv2.max(p, 0.0, dst=w)
    cv2.min(w, curvature.kappa2[cells], dst=w)
    cv2.addWeighted(p, 2.0, w, -1.0, 0.0, dst=v)
    cv2.multiply(v, w, dst=v, scale=length * length)
    cv2.multiply(v, curvature.quarter_inv_kappa[cells], dst=v)
    cv2.add(v, a, dst=v)
    return v


def shadow_mask(
    z_m: np.ndarray, posting_m: float, sun_elevation_deg: float, sun_azimuth_deg: float
) -> np.ndarray:
    """Boolean shadow mask of a heightfield (True = in shadow).

    Args:
        z_m: (ny, nx) heights; row i is y, column j is x.
        posting_m: grid spacing.
        sun_elevation_deg: sun elevation above the horizon (> 0).
        sun_azimuth_deg: from +x towards +y, towards the sun.

    Returns:
        (ny, nx) bool.
    """
    return shadow_depth(z_m, posting_m, sun_elevation_deg, sun_azimuth_deg) > _SHADOW_TOL_M


# --------------------------------------------------------------------------- validation
def ray_cast_shadow_depth(
    z_m: np.ndarray,
    posting_m: float,
    sun_elevation_deg: float,
    sun_azimuth_deg: float,
    substeps: int = 8,
) -> np.ndarray:
    """Brute-force reference for `shadow_depth`: each node's ray sampled every 1/substeps
    of a posting along the exact sun direction (bilinear surface, float64), from the node
    until the ray clears the grid's relief; samples outside the grid are ignored. Slow:
    for validation only."""
    z = np.asarray(z_m, dtype=np.float64)
    z = z - float(np.median(z))
    ny, nx = z.shape
    az = math.radians(sun_azimuth_deg)
    ux, uy = math.cos(az), math.sin(az)
    tan_e = math.tan(math.radians(sun_elevation_deg))
    relief = float(z.max() - z.min())
    horizon = np.full((ny, nx), -np.inf)
    t_max = min(relief / (posting_m * tan_e), math.hypot(nx, ny))
    for k in range(1, int(math.ceil(t_max * substeps)) + 1):
        t = k / substeps  # cells along the ray
        q, g = _split(t * ux)
        n, f = _split(t * uy)
        # nodes (i, j) whose taps (i + n + {0, 1}, j + q + {0, 1}) are inside the grid
        i0, i1 = max(0, -n), min(ny, ny - n - (f > 0))
        j0, j1 = max(0, -q), min(nx, nx - q - (g > 0))
        if i0 >= i1 or j0 >= j1:
            break
        rows, cols = slice(i0 + n, i1 + n), slice(j0 + q, j1 + q)
        rows1, cols1 = slice(i0 + n + 1, i1 + n + 1), slice(j0 + q + 1, j1 + q + 1)
        val = (1 - f) * (1 - g) * z[rows, cols]
        if g > 0:
            val += (1 - f) * g * z[rows, cols1]
        if f > 0:
            val += f * (1 - g) * z[rows1, cols]
        if f > 0 and g > 0:
            val += f * g * z[rows1, cols1]
        val -= t * posting_m * tan_e
        roi = horizon[i0:i1, j0:j1]
        np.maximum(roi, val, out=roi)
    return np.where(np.isfinite(horizon), np.maximum(horizon - z, _NO_OCCLUDER), _NO_OCCLUDER)


def rotated_sweep_shadow_depth(
    z_m: np.ndarray, posting_m: float, sun_elevation_deg: float, sun_azimuth_deg: float
) -> np.ndarray:
    """The former method, kept only for `validate`: the grid warped (bilinear) onto a
    canvas rotated to the sun, a cumulative maximum along its rows, and the shadow depth
    warped back. Loses features a cell or two wide, badly so on odd-sized grids, whose
    canvas centre sits half a cell off."""
    z = np.asarray(z_m, dtype=np.float64)
    ny, nx = z.shape
    az = np.deg2rad(sun_azimuth_deg)
    ux, uy = np.cos(az), np.sin(az)
    vx, vy = -uy, ux
    side = int(np.ceil(np.hypot(nx, ny))) + 2
    cr = (side - 1) / 2.0
    cj, ci = (nx - 1) / 2.0, (ny - 1) / 2.0
    to_src = np.array(
        [[ux, vx, cj - ux * cr - vx * cr], [uy, vy, ci - uy * cr - vy * cr]], dtype=np.float64
    )
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    zr = cv2.warpAffine(z, to_src, (side, side), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    tan_e = np.tan(np.deg2rad(sun_elevation_deg))
    w = zr - (np.arange(side) * posting_m * tan_e)[None, :]
    ahead = np.maximum.accumulate(w[:, ::-1], axis=1)[:, ::-1]
    ahead = np.concatenate([ahead[:, 1:], np.full((side, 1), -np.inf)], axis=1)
    depth_r = np.maximum(ahead - w, _NO_OCCLUDER)
    to_rot = np.array(
        [[ux, uy, cr - ux * cj - uy * ci], [vx, vy, cr - vx * cj - vy * ci]], dtype=np.float64
    )
    return cv2.warpAffine(depth_r, to_rot, (nx, ny), flags=flags, borderMode=cv2.BORDER_REPLICATE)


def rock_shadow_length(
    shape: str, height_m: float, radius_m: float, sun_elevation_deg: float, sun_azimuth_deg: float
) -> tuple[float, float]:
    """(measured, expected) shadow length (m) of one rock on flat ground.

    Measured: the farthest shadowed node along the anti-sun direction, from the rock's
    centre (a node), on a grid of posting min(R / 10, expected / 60). Expected: h / tan(e)
    for a cone (its apex casts the tip); sqrt(R^2 + (h / tan e)^2) for a half-ellipsoid
    cap like `sim.world.rocks`' rocks (where the grazing ray tangent to it lands). A cone's
    shadow ends in a sharp wedge that nodes off its axis miss: measure it along grid
    lines or diagonals.
    """
    tan_e = math.tan(math.radians(sun_elevation_deg))
    expected = height_m / tan_e
    if shape == "cap":
        expected = math.hypot(radius_m, expected)
    posting_m = min(radius_m / 10, expected / 60)
    half = int(math.ceil((expected + radius_m) / posting_m)) + 3
    offs = np.arange(-half, half + 1) * posting_m
    x, y = np.meshgrid(offs, offs)
    rho = np.hypot(x, y) / radius_m
    if shape == "cone":
        z = height_m * np.clip(1.0 - rho, 0.0, None)
    elif shape == "cap":
        z = height_m * np.sqrt(np.clip(1.0 - rho**2, 0.0, None))
    else:
        raise ValueError(f"unknown rock shape {shape!r}")
    mask = shadow_mask(z, posting_m, sun_elevation_deg, sun_azimuth_deg)
    az = math.radians(sun_azimuth_deg)
    back = -(x * math.cos(az) + y * math.sin(az))  # along the anti-sun direction
    return (float(back[mask].max()) if mask.any() else 0.0), expected


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 1.0


def _best_of(fn, repeats: int = 3) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def validate(
    scenario: str = "scenarios/nominal.yaml",
    elevations_deg=(5.0, 8.0, 15.0, 30.0, 60.0),
    azimuths_deg=(90.0,),
    substeps: int = 16,
    log=print,
) -> list[dict]:
    """Shadow area and IoU of the march and of the former rotate-sweep against the
    brute-force ray cast (`ray_cast_shadow_depth`, posting / substeps steps) on a
    scenario's fine terrain (the terrain `lander run` builds), with each method's cost
    (best of 3); then the shadow length of a cone and a cap on flat ground. Prints the
    tables; returns the rows of the first."""
    from sim.scenario import load_scenario
    from sim.seeding import terrain_generator
    from sim.world.terrain import build_terrain

    spec = load_scenario(scenario, [])
    terrain = build_terrain(spec.terrain, terrain_generator(spec.seed))
    z, p = terrain.surface_m, terrain.fine.posting_m
    rows = []
    for az in azimuths_deg:
        log(
            f"shadows on {scenario} (seed {spec.seed}): fine surface {z.shape[1]} x "
            f"{z.shape[0]}, {p} m posting, relief {z.max() - z.min():.1f} m, sun azimuth "
            f"{az:g} deg; IoU against a brute-force ray cast (posting / {substeps} steps)"
        )
        log("  elev   ray cast    old area  old IoU    new area  new IoU   old (s)  new (s)")
        for e in elevations_deg:
            ref = ray_cast_shadow_depth(z, p, e, az, substeps=substeps) > _SHADOW_TOL_M
            old_s, old = _best_of(
                lambda e=e, az=az: rotated_sweep_shadow_depth(z, p, e, az) > _SHADOW_TOL_M
            )
            new_s, new = _best_of(lambda e=e, az=az: shadow_mask(z, p, e, az))
            row = dict(
                azimuth_deg=az,
                elevation_deg=e,
                ray_cast_pct=100 * ref.mean(),
                old_pct=100 * old.mean(),
                old_iou=_iou(old, ref),
                new_pct=100 * new.mean(),
                new_iou=_iou(new, ref),
                old_s=old_s,
                new_s=new_s,
            )
            rows.append(row)
            log(
                f"  {e:4.0f}  {row['ray_cast_pct']:7.3f} %  {row['old_pct']:7.3f} %  "
                f"{row['old_iou']:6.3f}   {row['new_pct']:7.3f} %  {row['new_iou']:6.3f}   "
                f"{old_s:6.2f}   {new_s:6.2f}"
            )
    log(
        "rock shadow length on flat ground, h = 1 m, R = 0.25 m (measured / expected - 1; "
        "cone: h / tan e, cap: sqrt(R^2 + (h / tan e)^2)):"
    )
    cases = [("cone", a) for a in (0.0, 45.0, 90.0, 225.0)]
    cases += [("cap", a) for a in (37.0, 180.0, 300.0)]
    log("  rock  az    " + "".join(f"  elev {e:<4g}" for e in elevations_deg))
    for shape, a in cases:
        cells = []
        for e in elevations_deg:
            got, want = rock_shadow_length(shape, 1.0, 0.25, e, a)
            cells.append(f"  {100 * (got / want - 1):+6.1f} %")
        log(f"  {shape:<4} {a:4.0f}  " + "".join(cells))
    return rows
