"""Footprint model: the exact ground size of pixels, and the paper's approximation.

The exact model back-projects pixel rays (from K and the navigation pose) onto a plane:
the fitted terrain plane, or z = 0 of W by default. The paper's resolution equation is
kept beside it, as the paper writes it, for comparison (see `paper_resolution_m_per_px`).
"""

import numpy as np

_UP_W = np.array([0.0, 0.0, 1.0])


def look_at_R_WC(r_W, target_W, up_W=_UP_W) -> np.ndarray:
    """Rotation camera -> world of an OpenCV camera at r_W looking at target_W.

    Args:
        r_W: (3,) camera centre [m].
        target_W: (3,) point on the optical axis [m].
        up_W: (3,) world direction that appears up in the image.

    Returns:
        (3, 3) R_WC whose columns are the camera x (right), y (down), z (optical axis).
    """
    z = np.asarray(target_W, float) - np.asarray(r_W, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up_W)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def project(X_W, K, R_WC, r_W):
    """Project world points into the image.

    Args:
        X_W: (N, 3) points [m].
        K, R_WC, r_W: camera intrinsics and pose.

    Returns:
        (uv (N, 2) [px], depth (N,) [m] along the optical axis).
    """
    x_C = (np.asarray(X_W, float) - np.asarray(r_W, float)) @ np.asarray(R_WC, float)
    depth = x_C[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        h = x_C @ np.asarray(K, float).T
        uv = h[:, :2] / h[:, 2:3]
    return uv, depth


def rays_W(uv, K, R_WC) -> np.ndarray:
    """Unit ray directions in W through pixels.

    Args:
        uv: (N, 2) pixels.
        K, R_WC: intrinsics and camera -> world rotation.

    Returns:
        (N, 3) unit directions in W.
    """
    uv = np.atleast_2d(np.asarray(uv, float))
    h = np.column_stack([uv, np.ones(len(uv))])
    d_C = h @ np.linalg.inv(np.asarray(K, float)).T
    d_W = d_C @ np.asarray(R_WC, float).T
    return d_W / np.linalg.norm(d_W, axis=1, keepdims=True)


def backproject_to_plane(uv, K, R_WC, r_W, normal_W=_UP_W, d_m=0.0) -> np.ndarray:
    """Intersect pixel rays with the plane normal_W . X = d_m.

    Args:
        uv: (N, 2) pixels.
        K, R_WC, r_W: camera intrinsics and pose.
        normal_W: (3,) plane normal (z = 0 of W by default).
        d_m: plane offset [m].

    Returns:
        (N, 3) points in W; rows are NaN where the ray misses the plane (parallel, or
        the plane is behind the camera).
    """
    r_W = np.asarray(r_W, float)
    n = np.asarray(normal_W, float)
    d = rays_W(uv, K, R_WC)
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (d_m - r_W @ n) / denom
    t = np.where((np.abs(denom) > 1e-12) & (t > 0), t, np.nan)
    return r_W + t[:, None] * d


def ground_resolution_m_per_px(u, v, K, R_WC, r_W, normal_W=_UP_W, d_m=0.0):
    """Ground distance spanned by one pixel step at a pixel, across and along track.

    Across track is a step along image u (x right), along track a step along image v
    (y down); for an upright camera looking down the approach, these are the ground
    directions across and along the ground track.

    Returns:
        (across_m_per_px, along_m_per_px).
    """
    uv = np.array([[u - 0.5, v], [u + 0.5, v], [u, v - 0.5], [u, v + 0.5]], float)
    P = backproject_to_plane(uv, K, R_WC, r_W, normal_W, d_m)
    return float(np.linalg.norm(P[1] - P[0])), float(np.linalg.norm(P[3] - P[2]))


def _cross3(a, b) -> np.ndarray:
    """a x b of two 3-vectors (np.cross costs ten times as much on one pair)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def plane_basis(normal_W):
    """(e1, e2): unit vectors spanning the plane of the normal (e1 along-track when level)."""
    n = np.asarray(normal_W, float) / np.linalg.norm(normal_W)
    # e1 stays in the x-z plane of W when the plane is level: the along-track direction.
    e2 = _cross3(n, (1.0, 0.0, 0.0))
    if np.linalg.norm(e2) < 1e-6:
        e2 = _cross3(n, (0.0, 1.0, 0.0))
    e2 /= np.linalg.norm(e2)
    e1 = _cross3(e2, n)
    return e1, e2


def disc_ring_offsets_W(normal_W, radius_m: float, n: int) -> np.ndarray:
    """(n, 3) offsets from a disc's centre to n evenly spaced points of its rim, in the
    plane of the normal [m]."""
    e1, e2 = plane_basis(normal_W)
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return radius_m * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)


def vfde_extent_px(u, v, vfde_m, K, R_WC, r_W, normal_W=_UP_W, d_m=0.0, n_boundary=72):
    """Pixel extent of a VFDE disk of diameter vfde_m on the plane, centred at a pixel.

    Args:
        u, v: centre pixel.
        vfde_m: disk diameter [m] (a square of that side has the same extents).

    Returns:
        (width_px, height_px): the image bounding box of the projected disk.
    """
    ext = vfde_extents_px([[u, v]], vfde_m, K, R_WC, r_W, normal_W, d_m, n_boundary)[0]
    return float(ext[0]), float(ext[1])


def vfde_extents_px(uv, vfde_m, K, R_WC, r_W, normal_W=_UP_W, d_m=0.0, n_boundary=72):
    """`vfde_extent_px` for many centre pixels at once: (N, 2) widths and heights (NaN
    where a pixel's ray misses the plane)."""
    c = backproject_to_plane(np.asarray(uv, float).reshape(-1, 2), K, R_WC, r_W, normal_W, d_m)
    ok = np.all(np.isfinite(c), axis=1)
    out = np.full((len(c), 2), np.nan)
    if not ok.any():
        return out
    offsets = disc_ring_offsets_W(normal_W, 0.5 * vfde_m, n_boundary)
    rings = (c[ok][:, None, :] + offsets[None]).reshape(-1, 3)
    uv_ring, _ = project(rings, K, R_WC, r_W)
    uv_ring = uv_ring.reshape(-1, n_boundary, 2)
    out[ok] = uv_ring.max(axis=1) - uv_ring.min(axis=1)
    return out


def region_on_plane(boundary_px, centre_px, K, R_WC, r_W, normal_W=_UP_W, d_m=0.0):
    """Ground area and inscribed radius of an image region back-projected onto a plane.

    Args:
        boundary_px: (N, 2) the region's boundary polygon in pixels (convex, ordered).
        centre_px: (u, v) a pixel inside it (the site centre).

    Returns:
        (area_m2, radius_m, centre_W): the area of the ground polygon, the distance from
        the centre's ground point to the nearest polygon edge (the largest disk about
        that centre inside the region), and the centre's ground point. NaN if a ray
        misses the plane.
    """
    # One back-projection for the boundary and the centre (the last row).
    uv = np.vstack([np.asarray(boundary_px, float).reshape(-1, 2), np.reshape(centre_px, (1, 2))])
    PC = backproject_to_plane(uv, K, R_WC, r_W, normal_W, d_m)
    P, c = PC[:-1], PC[-1]
    if not np.all(np.isfinite(PC)):
        return float("nan"), float("nan"), c
    e1, e2 = plane_basis(normal_W)
    q = (P - c) @ np.column_stack([e1, e2])
    b = np.concatenate([q[1:], q[:1]])  # the next vertex of each
    x, y = q[:, 0], q[:, 1]
    area = 0.5 * abs(np.dot(x, b[:, 1]) - np.dot(y, b[:, 0]))
    a = q
    ab = b - a
    t = np.clip(-(a * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * ab, axis=1)
    return float(area), float(dist.min()), c


def box_boundary_px(x0, y0, w, h, n_per_side=8) -> np.ndarray:
    """Boundary polygon of a pixel box (outer pixel edges), counter-clockwise in image."""
    s = np.linspace(0.0, 1.0, n_per_side, endpoint=False)
    xa, xb, ya, yb = x0 - 0.5, x0 + w - 0.5, y0 - 0.5, y0 + h - 0.5
    top = np.column_stack([xa + s * (xb - xa), np.full_like(s, ya)])
    right = np.column_stack([np.full_like(s, xb), ya + s * (yb - ya)])
    bottom = np.column_stack([xb - s * (xb - xa), np.full_like(s, yb)])
    left = np.column_stack([np.full_like(s, xa), yb - s * (yb - ya)])
    return np.vstack([top, right, bottom, left])


def disk_boundary_px(u, v, radius_px, n=48) -> np.ndarray:
    """Boundary polygon of a pixel disk."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([u + radius_px * np.cos(a), v + radius_px * np.sin(a)])


def paper_resolution_m_per_px(
    pix_location, num_pixels, fov_rad, altitude_m, cam_angle_rad, literal=True
):
    """The paper's pixel-resolution equation, as the paper writes it.

    angLocation = pixLocation / (numPixels * FOV)
    rho = altitude / cos(camAngle - FOV/2 + angLocation)
    res = 2 sqrt(rho^2 - altitude^2) tan(FOV/2) / numPixels

    With literal=True angLocation is computed exactly as printed (angles in radians).
    With literal=False it uses the evidently intended pixLocation / numPixels * FOV (the
    pixel's angle from the edge of the field of view). The equation is approximate: it
    takes the ground distance from nadir as the footprint scale. In the paper's geometry
    (400 m altitude, 45 deg cant, centre pixel, 2592 px across) the intended reading
    gives 0.128 m/px (78 px per 10 m) with the text's FOV of 45 deg and 0.054 m/px
    (184 px) with the 19.96 deg FOV that K implies; the exact model gives 0.0768 m/px
    (130 px). The paper quotes about 128 px.

    Args:
        pix_location: pixel coordinate along the image direction.
        num_pixels: number of pixels along that direction.
        fov_rad: field of view along that direction [rad].
        altitude_m: spacecraft height above the ILS [m].
        cam_angle_rad: cant of the optical axis from nadir [rad].
        literal: read angLocation as printed (True) or as intended (False).

    Returns:
        res [m/px].
    """
    if literal:
        ang = pix_location / (num_pixels * fov_rad)
    else:
        ang = pix_location / num_pixels * fov_rad
    rho = altitude_m / np.cos(cam_angle_rad - fov_rad / 2 + ang)
    return float(2 * np.sqrt(rho**2 - altitude_m**2) * np.tan(fov_rad / 2) / num_pixels)
