"""An imported DEM as the terrain's surfaces: the window read, its check, resampling.

`sim.world.dem` reads the file (image order: row 0 the north edge); here its heights go
onto the terrain's grids in W (row 0 the -y edge, so the rows are flipped), the fine grid
bicubic, the coarse one low-passed and bilinear.

Coverage (`terrain_dem_window`, `check_dem`): the DEM's area must hold the whole fine
heightfield (``terrain.fine_extent_m`` around the ILS), or the scenario is refused with
both sizes named. Beyond the DEM's edge the coarse far field repeats the DEM's edge
heights (edge replication): the camera may see that flat-extruded band when the DEM is
smaller than ``terrain.extent_m``; ``Terrain.info["dem_padded_coarse_fraction"]`` says
how much of the coarse grid it is.

No data: the DEM's no-data mask (`sim.world.dem.DemRaster.unknown`) is carried onto the
fine grid as ``Terrain.unknown_fine`` (`dem_surfaces`).
"""

from __future__ import annotations

import math

import numpy as np

from sim.scenario import TerrainSpec
from sim.world.dem import DemHeader, load_dem_window
from sim.world.grid import Grid, centred_grid

_UNKNOWN_MIN_WEIGHT = 0.01  # a fine node is unknown when DEM holes weigh this much in it


def terrain_dem_window(terrain: TerrainSpec) -> tuple[float, float]:
    """(half_size_m, need_half_m) that the terrain reads a scenario's DEM with: the
    coarse grid's half-side (1 % more) and the fine grid's half-side."""
    fine = centred_grid(terrain.fine_extent_m, terrain.fine_posting_m)
    coarse = centred_grid(terrain.extent_m, terrain.coarse_posting_m)
    return max(abs(coarse.x0_m), abs(coarse.y0_m)) * 1.01, fine.x_max_m


def check_dem(terrain: TerrainSpec) -> DemHeader:
    """Check a scenario's DEM as `lander validate` does, without building the terrain.

    Reads the header, places the ILS, checks that the DEM covers the fine heightfield
    and reads the window the run will read (so that a file corrupt there is refused now),
    without filling holes. For a big DTM that is a small part of the file.

    Args:
        terrain: the scenario's terrain section (source 'dem').

    Returns:
        The DEM's header.

    Raises:
        ValueError: one-line message naming what is wrong.
    """
    half_m, need_half_m = terrain_dem_window(terrain)
    return load_dem_window(terrain.dem, half_m, need_half_m, fill=False).header


def dem_surfaces(
    spec: TerrainSpec, fine: Grid, coarse: Grid
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Fine (bicubic) and coarse (low-passed, bilinear) samples of the DEM around the ILS,
    the fine grid's unknown mask and the DEM's info entries.

    A fine node is unknown where no-data pixels carry at least `_UNKNOWN_MIN_WEIGHT` of
    its value: the DEM's no-data mask resampled bilinearly (after the same anti-alias
    filter as the heights), so a node is unknown when any of the (up to) 4 DEM pixels
    around it is a hole. The DEM must cover the fine grid (`load_dem_window`); coarse
    nodes beyond the DEM take its edge heights.
    """
    half_m, need_half_m = terrain_dem_window(spec)
    dem = load_dem_window(spec.dem, half_m, need_half_m)
    z_dem = dem.z_m[::-1]  # image row 0 is north (+y); grid row 0 is -y
    unknown_dem = dem.unknown[::-1].astype(np.float64)
    p_dem = dem.posting_m
    ils_rc = (z_dem.shape[0] - 1 - dem.ils_rc[0], dem.ils_rc[1])
    unknown = _resample(unknown_dem, fine, ils_rc, p_dem, 1) >= _UNKNOWN_MIN_WEIGHT
    rows, cols = _dem_coords(coarse, ils_rc, p_dem)
    # Coarse nodes outside the DEM's area (the window is cut only at the DEM's edge).
    beyond_r = (rows < -0.5) | (rows > z_dem.shape[0] - 0.5)
    beyond_c = (cols < -0.5) | (cols > z_dem.shape[1] - 0.5)
    padded = (beyond_r[:, None] | beyond_c[None, :]).mean()
    info = {
        "dem_posting_m": float(p_dem),
        "dem_unknown_fine_fraction": float(unknown.mean()),
        "dem_padded_coarse_fraction": float(padded),
    }
    z_fine = _resample(z_dem, fine, ils_rc, p_dem, 3)
    z_coarse = _resample(z_dem, coarse, ils_rc, p_dem, 1)
    return z_fine, z_coarse, unknown, info


def _dem_coords(
    g: Grid, ils_rc: tuple[float, float], posting_dem_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The DEM's (flipped) fractional rows of the grid's rows and columns of its columns."""
    return ils_rc[0] + g.y_m / posting_dem_m, ils_rc[1] + g.x_m / posting_dem_m


def _resample(
    src: np.ndarray, g: Grid, ils_rc: tuple[float, float], posting_dem_m: float, order: int
) -> np.ndarray:
    """``src`` (flipped DEM rows) at the grid's nodes: a spline of ``order``, after an
    anti-alias Gaussian when the grid's posting is coarser than the DEM's."""
    # Imported here: scipy.ndimage takes 0.2 to 0.4 s to import, on the start-up of every
    # run (campaign workers start a process per run), and only DEM terrains need it.
    from scipy import ndimage

    sigma_px = 0.5 * g.posting_m / posting_dem_m
    if sigma_px > 0.75:  # anti-alias before going to a coarser posting
        src = ndimage.gaussian_filter(src, sigma_px, mode="nearest")
    rows, cols = _dem_coords(g, ils_rc, posting_dem_m)
    # Cut the window the grid needs so that the spline prefilter stays small.
    r0 = max(0, int(math.floor(rows.min())) - 4)
    r1 = min(src.shape[0], int(math.ceil(rows.max())) + 5)
    c0 = max(0, int(math.floor(cols.min())) - 4)
    c1 = min(src.shape[1], int(math.ceil(cols.max())) + 5)
    rr, cc = np.meshgrid(rows - r0, cols - c0, indexing="ij")
    return ndimage.map_coordinates(src[r0:r1, c0:c1], [rr, cc], order=order, mode="nearest")
