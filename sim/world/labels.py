"""Truth label images: what each pixel of a rendered frame really is.

Each pixel's rendered depth is back-projected to its world point, which is looked up in
the terrain's truth rasters (craters, stamped rocks, shadows, slope); rock geoms come
straight from the segmentation pass. Priority where classes overlap: unknown, rock,
shadow, crater, steep slope, safe (a shadowed crater floor looks like a shadow).
Pixels beyond the fine grid, and a DEM's nodata cells, are UNKNOWN: never safe.
An imported DEM has no rock list: its rocks are the nodes that stand above the local
surface by the rock label height (`protrusion_m`).

A crater is labelled where it is a hazard at the scale of a landing site
(`crater_is_hazard`): a crater up to one VFDE across whose relief reaches the 0.3 m
tolerance, or a larger one whose bowl is still that deep over a VFDE-sized piece of it.
Large, shallow, degraded craters are landable inside (their steep walls, if any, are
SLOPE), so they are not CRATER.

Class ids are hda's (`hda.labels`), so the `labels` detector and the network's training
targets speak the same language as the simulator.
"""

from __future__ import annotations

import cv2
import numpy as np

from hda import labels as L
from hda.config import HdaConfig
from sim.world.camera import RenderedFrame
from sim.world.terrain import Terrain

# A rock counts as a hazard label from two thirds of the 0.3 m tolerance (a 0.25 m rock on
# a gentle swell already breaks it); smaller ones are everywhere and harmless.
LABEL_MIN_ROCK_HEIGHT_M = 0.2
# A crater counts when its relief at the site scale (see `crater_is_hazard`) is this much.
LABEL_MIN_CRATER_RELIEF_M = 0.3
# The site scale: the VFDE the HDA looks for (the truth safety map's footprint too).
LABEL_CRATER_SITE_M = HdaConfig.vfde_m
# Local slope is measured over this baseline (a footpad-to-footpad scale).
SLOPE_BASELINE_M = 2.0
# Geometric rock truth (imported DEMs, which come with no rock list): the local surface
# under a rock is the grey opening of the top surface by a flat disc this wide, which
# removes every bump narrower than the disc (the rock model's largest is 3 m) and keeps
# planes as they are.
GEOMETRIC_ROCK_WINDOW_M = 3.0


def protrusion_m(surface_m: np.ndarray, posting_m: float,
                 window_m: float = GEOMETRIC_ROCK_WINDOW_M) -> np.ndarray:  # fmt: skip
    """Height of each node above the local surface (m, >= 0): ``surface_m`` minus its grey
    opening by a flat disc ``window_m`` across.

    A bump narrower than the disc (a boulder) stands out by its height; a plane, a slope
    or anything wider than the disc stands out by nothing.
    """
    r = max(1, int(round(window_m / posting_m / 2.0)))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    z = np.asarray(surface_m, np.float32)
    opened = cv2.morphologyEx(z, cv2.MORPH_OPEN, disc, borderType=cv2.BORDER_REPLICATE)
    return np.maximum(z - opened, 0.0).astype(np.float64)


def crater_is_hazard(diameter_m, relief_m, site_m: float = LABEL_CRATER_SITE_M):
    """Whether craters (arrays of diameter and rim-crest-to-floor-plus-rim relief) are
    hazards: their relief seen by a site of ``site_m`` across reaches the 0.3 m tolerance.

    A site at least as large as the crater holds all of its relief. Inside a larger bowl a
    site sees the bowl's curvature: the height of a paraboloid of depth h and diameter D
    above its best plane over a disc of diameter s is h (s/D)^2 / 2 (a cosine bowl's, at
    its floor, 1.23 h (s/D)^2), so the relief a site sees is taken as
    relief * min(1, (s/D)^2). A 40 m degraded crater 1.6 m deep is landable inside
    (0.1 m at a 10 m site); a fresh one (7.8 m deep) is not.
    """
    d = np.asarray(diameter_m, float)
    seen_m = np.asarray(relief_m, float) * np.minimum(1.0, (site_m / d) ** 2)
    return seen_m >= LABEL_MIN_CRATER_RELIEF_M


def hazardous_craters(terrain: Terrain) -> np.ndarray:
    """`crater_is_hazard` for every crater of a terrain (bool per crater)."""
    return crater_is_hazard(terrain.crater_d_m, terrain.crater_depth_m + terrain.crater_rim_m)


class TruthLabeller:
    """Per-scenario truth rasters, prepared once, then a label image per frame.

    Args:
        terrain: the built terrain.
        sun_elevation_deg, sun_azimuth_deg: the sun (for the shadow raster).
        max_slope_deg: slope above which terrain is labelled SLOPE.
        shadows: whether the scene has cast shadows.
    """

    def __init__(
        self,
        terrain: Terrain,
        sun_elevation_deg: float,
        sun_azimuth_deg: float,
        max_slope_deg: float = 10.0,
        shadows: bool = True,
    ):
        self.terrain = terrain
        grid = terrain.fine
        raster = np.full(grid.z_m.shape, L.SAFE, np.uint8)
        # Steep slope: gradient of the bare surface smoothed over the baseline.
        sigma_px = SLOPE_BASELINE_M / grid.posting_m / 2.0
        z_s = cv2.GaussianBlur(grid.z_m.astype(np.float64), (0, 0), sigma_px)
        gy, gx = np.gradient(z_s, grid.posting_m)
        slope_deg = np.degrees(np.arctan(np.hypot(gx, gy)))
        raster[slope_deg > max_slope_deg] = L.SLOPE
        if len(terrain.crater_d_m):
            deep = np.concatenate([hazardous_craters(terrain), [False]])
            raster[deep[terrain.crater_id]] = L.CRATER  # crater_id -1 picks the False
        if shadows:
            shadow = terrain.shadow_mask(sun_elevation_deg, sun_azimuth_deg)
            raster[shadow] = L.SHADOW
        if len(terrain.rocks):
            tall = np.concatenate([terrain.rock_h_m >= LABEL_MIN_ROCK_HEIGHT_M, [False]])
            raster[tall[terrain.rock_id]] = L.ROCK
        if terrain.source == "dem":  # no rock list: rocks from the geometry itself
            rock = protrusion_m(terrain.surface_m, grid.posting_m) >= LABEL_MIN_ROCK_HEIGHT_M
            raster[rock] = L.ROCK
        raster[terrain.unknown_fine] = L.UNKNOWN  # a DEM's nodata: no truth, never safe
        self.raster = raster
        self.rock_is_tall = (
            terrain.rock_h_m >= LABEL_MIN_ROCK_HEIGHT_M if len(terrain.rocks) else np.zeros(0, bool)
        )

    @classmethod
    def for_scenario(cls, terrain: Terrain, spec) -> TruthLabeller:
        """The labeller of a scenario's sun, slope tolerance and shadow setting."""
        return cls(
            terrain,
            spec.lighting.sun_elevation_deg,
            spec.lighting.sun_azimuth_deg,
            spec.success.max_slope_deg,
            spec.lighting.shadows,
        )

    def label(self, frame: RenderedFrame, rock_geom_to_rock: dict[int, int]) -> np.ndarray:
        """The (H, W) uint8 label image of a frame rendered with depth and segmentation."""
        grid = self.terrain.fine
        p_W = frame.pose.back_project(frame.K, frame.depth_m)
        col = np.rint((p_W[..., 0] - grid.x0_m) / grid.posting_m).astype(np.int64)
        row = np.rint((p_W[..., 1] - grid.y0_m) / grid.posting_m).astype(np.int64)
        ny, nx = grid.z_m.shape
        inside = (row >= 0) & (row < ny) & (col >= 0) & (col < nx)
        # Beyond the fine grid (the coarse far field, the sky) there is no truth.
        out = np.full(frame.depth_m.shape, L.UNKNOWN, np.uint8)
        out[inside] = self.raster[row[inside], col[inside]]
        # Rock geoms: exact, from the segmentation ids.
        if rock_geom_to_rock:
            lut = np.zeros(max(int(frame.seg_geom.max()) + 2, max(rock_geom_to_rock) + 2), bool)
            for g, r in rock_geom_to_rock.items():
                lut[g] = bool(self.rock_is_tall[r])
            seg = frame.seg_geom
            out[lut[np.where(seg >= 0, seg, lut.size - 1)]] = L.ROCK
        return out
