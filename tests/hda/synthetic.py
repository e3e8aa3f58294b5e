"""Synthetic frames in pure numpy/OpenCV, for the hda tests (no simulator).

A heightfield (gentle multi-scale relief plus Gaussian bumps as rocks) with a
procedural, corner-rich albedo is ray-cast per pixel from cameras on the approach
(by default from (-400, 0, 400) m moving 10 m/s along the line of sight to the ILS,
pointed at it). Each frame carries exact rock labels. Occlusion is ignored: the relief
is low enough at a 45 deg view that each ray hits the surface once.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from hda import labels as L
from hda.footprint import look_at_R_WC, rays_W
from hda.types import Frame

PAPER_K = np.array([[7363.6, 0.0, 1295.5], [0.0, 7363.6, 971.5], [0.0, 0.0, 1.0]])
PAPER_SIZE_PX = (2592, 1944)


def scaled_K(width_px: int, K=PAPER_K, full_width_px: int = PAPER_SIZE_PX[0]) -> np.ndarray:
    """The paper's K for an image scaled to width_px (pixel centres kept consistent)."""
    s = width_px / full_width_px
    Ks = K.astype(float).copy()
    Ks[0, 0] *= s
    Ks[1, 1] *= s
    Ks[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    Ks[1, 2] = (K[1, 2] + 0.5) * s - 0.5
    return Ks


@dataclass(frozen=True)
class SyntheticTerrain:
    """A gridded heightfield with albedo and rock labels, centred on the ILS.

    Attributes:
        z_m: (N, N) heights [m] on the grid, row i at y = y0 + i * posting.
        albedo: (N, N) float32 albedo in [0, 1].
        rock: (N, N) uint8, 1 inside a rock.
        x0_m: grid origin (the centre of cell 0) in x and y [m].
        posting_m: grid spacing [m].
        rocks: (R, 4) rock list: x, y, radius, height [m].
        sun_W: (3,) unit direction towards the sun.
    """

    z_m: np.ndarray
    albedo: np.ndarray
    rock: np.ndarray
    x0_m: float
    posting_m: float
    rocks: np.ndarray
    sun_W: np.ndarray

    def height_at(self, x_m, y_m) -> np.ndarray:
        """Bilinear height of the surface at world x, y [m]."""
        return _sample(self.z_m, self, np.asarray(x_m, float), np.asarray(y_m, float))


def _sample(grid, terrain, x, y, interp=cv2.INTER_LINEAR):
    shape = np.shape(x)
    n = int(np.prod(shape))
    cols = 4096  # cv2.remap wants maps under 32767 on a side
    rows = max(1, -(-n // cols))
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = (np.ravel(x) - terrain.x0_m) / terrain.posting_m
    my[:n] = (np.ravel(y) - terrain.x0_m) / terrain.posting_m
    out = cv2.remap(
        grid,
        mx.reshape(rows, cols),
        my.reshape(rows, cols),
        interp,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return out.ravel()[:n].reshape(shape)


def _noise(rng, n, cell_px):
    m = max(2, int(np.ceil(n / cell_px)) + 1)
    g = rng.standard_normal((m, m)).astype(np.float32)
    return cv2.resize(g, (n, n), interpolation=cv2.INTER_CUBIC)


def make_terrain(
    seed=0,
    half_size_m=128.0,
    posting_m=0.125,
    n_rocks=60,
    relief_m=1.5,
    tilt_deg=0.0,
    rock_region_m=90.0,
    sun_elevation_deg=35.0,
    rock_height_m=(0.5, 2.0),
) -> SyntheticTerrain:
    """Build a synthetic terrain.

    Args:
        seed: seed of the terrain's generator.
        half_size_m: the grid covers [-half_size_m, half_size_m]^2.
        posting_m: grid spacing [m].
        n_rocks: number of Gaussian bumps.
        relief_m: amplitude of the gentle large-scale relief [m].
        tilt_deg: slope of an overall plane tilted about y (rising towards +x) [deg].
        rock_region_m: rocks are placed in [-r, r]^2.
        sun_elevation_deg: sun elevation. The sun stands towards +x (``sun_W`` =
            (cos el, 0, sin el)), ahead of a lander approaching from -x: the cameras
            of `approach_frames` look up-sun, and slopes facing +x are the lit ones.
        rock_height_m: range of rock heights [m].

    Returns:
        SyntheticTerrain.
    """
    rng = np.random.default_rng(seed)
    n = int(round(2 * half_size_m / posting_m)) + 1
    x0 = -half_size_m
    c = (np.arange(n) * posting_m + x0).astype(np.float32)
    X, Y = np.meshgrid(c, c)
    z = relief_m * (0.7 * _noise(rng, n, 60 / posting_m) + 0.3 * _noise(rng, n, 20 / posting_m))
    z = z - z[n // 2, n // 2] + np.tan(np.radians(tilt_deg)) * X  # ILS on the surface
    rock = np.zeros((n, n), np.uint8)
    rocks = np.column_stack(
        [
            rng.uniform(-rock_region_m, rock_region_m, (n_rocks, 2)),
            rng.uniform(1.0, 3.0, n_rocks),
            rng.uniform(*rock_height_m, n_rocks),
        ]
    )
    for rx, ry, rr, rh in rocks:
        i0, i1 = (np.array([ry - 2 * rr, ry + 2 * rr]) - x0) / posting_m
        j0, j1 = (np.array([rx - 2 * rr, rx + 2 * rr]) - x0) / posting_m
        i0, j0 = max(int(i0), 0), max(int(j0), 0)
        i1, j1 = min(int(i1) + 1, n), min(int(j1) + 1, n)
        d2 = (X[i0:i1, j0:j1] - rx) ** 2 + (Y[i0:i1, j0:j1] - ry) ** 2
        z[i0:i1, j0:j1] += rh * np.exp(-d2 / (2 * (rr / 2) ** 2))
        rock[i0:i1, j0:j1][d2 < rr**2] = 1
    # Corner-rich albedo: multi-scale noise plus small dark and bright spots.
    alb = 0.5 + 0.10 * _noise(rng, n, 8 / posting_m) + 0.08 * _noise(rng, n, 2 / posting_m)
    alb += 0.06 * _noise(rng, n, 0.6 / posting_m)
    n_spots = int(0.02 * (2 * half_size_m) ** 2)
    spots = np.zeros((n, n), np.float32)
    ij = rng.integers(0, n, (n_spots, 2))
    spots[ij[:, 0], ij[:, 1]] = rng.choice([-1.0, 1.0], n_spots) * rng.uniform(0.5, 1.0, n_spots)
    spots = cv2.GaussianBlur(spots, (0, 0), 0.5 / posting_m) * (2 * np.pi * (0.5 / posting_m) ** 2)
    alb = np.clip(alb + 0.25 * spots + 0.08 * rock, 0.05, 1.0).astype(np.float32)
    el = np.radians(sun_elevation_deg)
    sun = np.array([np.cos(el), 0.0, np.sin(el)])
    return SyntheticTerrain(z.astype(np.float32), alb, rock, x0, posting_m, rocks, sun)


def render(
    terrain: SyntheticTerrain, K, R_WC, r_W, size_px=(1024, 768), n_iter=8, noise_dn=1.0, rng=None
):
    """Ray-cast an image and its rock labels.

    Newton iterations on t for r_z + t d_z = z(r_xy + t d_xy), from the hit on z = 0.

    Args:
        terrain: the surface.
        K, R_WC, r_W: camera intrinsics and pose.
        size_px: (width, height).
        n_iter: Newton iterations.
        noise_dn: standard deviation of the image noise [DN]; needs rng when > 0.
        rng: numpy Generator for the noise.

    Returns:
        (image (H, W, 3) uint8 RGB, labels (H, W) uint8, points_W (H, W, 3) hit points).
    """
    w, h = size_px
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    d = rays_W(np.column_stack([u.ravel(), v.ravel()]), K, R_WC)
    r_W = np.asarray(r_W, float)
    t = -r_W[2] / d[:, 2]
    gy, gx = np.gradient(terrain.z_m, terrain.posting_m)
    gx, gy = gx.astype(np.float32), gy.astype(np.float32)
    for _ in range(n_iter):
        px, py = r_W[0] + t * d[:, 0], r_W[1] + t * d[:, 1]
        g = r_W[2] + t * d[:, 2] - _sample(terrain.z_m, terrain, px, py)
        dg = (
            d[:, 2]
            - _sample(gx, terrain, px, py) * d[:, 0]
            - _sample(gy, terrain, px, py) * d[:, 1]
        )
        t = t - g / np.where(np.abs(dg) > 1e-3, dg, -1e-3)
    P = r_W + t[:, None] * d
    px, py = P[:, 0], P[:, 1]
    nx, ny = -_sample(gx, terrain, px, py), -_sample(gy, terrain, px, py)
    nrm = np.sqrt(nx**2 + ny**2 + 1.0)
    shade = np.clip((nx * terrain.sun_W[0] + ny * terrain.sun_W[1] + terrain.sun_W[2]) / nrm, 0, 1)
    alb = _sample(terrain.albedo, terrain, px, py)
    img = 255.0 * alb * (0.15 + 0.85 * shade / terrain.sun_W[2] * 0.8)
    if noise_dn > 0:
        img = img + (rng or np.random.default_rng(0)).normal(0.0, noise_dn, img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8).reshape(h, w)
    lab = _sample(terrain.rock, terrain, px, py, cv2.INTER_NEAREST).reshape(h, w)
    labels = np.where(lab > 0, L.ROCK, L.SAFE).astype(np.uint8)
    return np.repeat(img[:, :, None], 3, axis=2), labels, P.reshape(h, w, 3)


def approach_frames(
    terrain=None,
    seed=0,
    n_frames=3,
    dt_s=1.5,
    width_px=1024,
    r0_W=(-400.0, 0.0, 400.0),
    v_W=None,
    target_W=(0.0, 0.0, 0.0),
):
    """Frames along the approach, with exact poses and labels.

    Args:
        terrain: the surface (default: make_terrain(seed)).
        seed: seed for the terrain (when built here) and the image noise.
        n_frames: number of frames.
        dt_s: time between frames [s].
        width_px: image width; height is 3/4 of it; K is the paper's, scaled.
        r0_W: first camera centre [m].
        v_W: camera velocity [m/s] (default 10 m/s along the line of sight to target).
        target_W: point the camera looks at in every frame (the ILS).

    Returns:
        (frames, terrain).
    """
    terrain = terrain if terrain is not None else make_terrain(seed)
    rng = np.random.default_rng(seed + 1)
    r0 = np.asarray(r0_W, float)
    if v_W is None:
        los = np.asarray(target_W, float) - r0
        v_W = 10.0 * los / np.linalg.norm(los)
    K = scaled_K(width_px)
    size = (width_px, width_px * 3 // 4)
    frames = []
    for i in range(n_frames):
        t_s = i * dt_s
        r_W = r0 + t_s * np.asarray(v_W, float)
        R_WC = look_at_R_WC(r_W, target_W)
        img, lab, _ = render(terrain, K, R_WC, r_W, size, rng=rng)
        frames.append(Frame(img, K, R_WC, r_W, t_s, lab))
    return frames, terrain
