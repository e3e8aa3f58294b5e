"""Cast shadows on a heightfield from a distant sun, by a horizon sweep.

A cell at p is in shadow when some surface point q further towards the sun rises above
the ray from p to the sun: z(q) > z(p) + s tan(e), with s the horizontal distance along
the sun's azimuth. With w = z - s_q tan(e) (s_q measured along the azimuth), that is
max over q ahead of w(q) > w(p): a cumulative maximum along the sun's direction. The grid
is rotated so that this direction is an image axis (one bilinear warp), the cumulative
maximum is taken along rows, and the shadow depth is warped back. Cost is independent of
the sun's elevation: about 0.1 s for a 1281 x 1281 grid.
"""

from __future__ import annotations

import cv2
import numpy as np

# Shadow depth (m) below which a cell counts as lit: absorbs interpolation noise on
# surfaces that face the sun.
_SHADOW_TOL_M = 1e-3


def shadow_depth(
    z_m: np.ndarray, posting_m: float, sun_elevation_deg: float, sun_azimuth_deg: float
) -> np.ndarray:
    """How far below the sun's grazing ray each cell lies (m); positive means shadowed.

    Args:
        z_m: (ny, nx) heights; row i is y, column j is x, as in `sim.terrain.Grid`.
        posting_m: grid spacing.
        sun_elevation_deg: sun elevation above the horizon (> 0).
        sun_azimuth_deg: sun azimuth in the grid's frame, from +x towards +y (direction
            towards the sun).

    Returns:
        (ny, nx) float64: max over occluders of (occluder height above the sun ray), or a
        large negative number where nothing occludes. Points beyond the grid edge are the
        edge heights repeated, which cannot cast shadows (they fall away along the ray).
    """
    z = np.asarray(z_m, dtype=np.float64)
    ny, nx = z.shape
    az = np.deg2rad(sun_azimuth_deg)
    ux, uy = np.cos(az), np.sin(az)  # towards the sun, in (column, row) = (x, y) units
    vx, vy = -uy, ux
    side = int(np.ceil(np.hypot(nx, ny))) + 2
    cr = (side - 1) / 2.0  # centre of the rotated canvas
    cj, ci = (nx - 1) / 2.0, (ny - 1) / 2.0
    # Rotated canvas (column = along the sun, row = across) -> source grid (inverse map).
    to_src = np.array(
        [[ux, vx, cj - ux * cr - vx * cr], [uy, vy, ci - uy * cr - vy * cr]], dtype=np.float64
    )
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    zr = cv2.warpAffine(z, to_src, (side, side), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    tan_e = np.tan(np.deg2rad(sun_elevation_deg))
    w = zr - (np.arange(side) * posting_m * tan_e)[None, :]
    ahead = np.maximum.accumulate(w[:, ::-1], axis=1)[:, ::-1]  # max over columns >= j
    ahead = np.concatenate([ahead[:, 1:], np.full((side, 1), -np.inf)], axis=1)  # > j
    depth_r = np.maximum(ahead - w, -1e6)
    to_rot = np.array(
        [[ux, uy, cr - ux * cj - uy * ci], [vx, vy, cr - vx * cj - vy * ci]], dtype=np.float64
    )
    return cv2.warpAffine(depth_r, to_rot, (nx, ny), flags=flags, borderMode=cv2.BORDER_REPLICATE)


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
