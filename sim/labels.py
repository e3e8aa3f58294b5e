"""Truth label images: what each pixel of a rendered frame really is.

Each pixel's rendered depth is back-projected to its world point, which is looked up in
the terrain's truth rasters (craters, stamped rocks, shadows, slope); rock geoms come
straight from the segmentation pass. Priority where classes overlap: rock, shadow,
crater, steep slope, safe (a shadowed crater floor looks like a shadow).

Class ids are hda's (`hda.labels`), so the `labels` detector and the network's training
targets speak the same language as the simulator.
"""

from __future__ import annotations

import cv2
import numpy as np

from hda import labels as L
from sim.camera import RenderedFrame
from sim.terrain import Terrain

# A rock counts as a hazard label from two thirds of the 0.3 m tolerance (a 0.25 m rock on
# a gentle swell already breaks it); smaller ones are everywhere and harmless.
LABEL_MIN_ROCK_HEIGHT_M = 0.2
# A crater counts when its floor lies at least this deep below its rim.
LABEL_MIN_CRATER_RELIEF_M = 0.3
# Local slope is measured over this baseline (a footpad-to-footpad scale).
SLOPE_BASELINE_M = 2.0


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
        craters = terrain.craters
        if craters:
            relief = np.array([c.depth_m + c.rim_height_m for c in craters])
            deep = np.concatenate([relief >= LABEL_MIN_CRATER_RELIEF_M, [False]])
            raster[deep[terrain.crater_id]] = L.CRATER  # crater_id -1 picks the False
        if shadows:
            shadow = terrain.shadow_mask(sun_elevation_deg, sun_azimuth_deg)
            raster[shadow] = L.SHADOW
        if len(terrain.rocks):
            tall = np.concatenate([terrain.rock_h_m >= LABEL_MIN_ROCK_HEIGHT_M, [False]])
            raster[tall[terrain.rock_id]] = L.ROCK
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
        out = np.full(frame.depth_m.shape, L.SAFE, np.uint8)
        out[inside] = self.raster[row[inside], col[inside]]
        # Rock geoms: exact, from the segmentation ids.
        if rock_geom_to_rock:
            lut = np.zeros(max(int(frame.seg_geom.max()) + 2, max(rock_geom_to_rock) + 2), bool)
            for g, r in rock_geom_to_rock.items():
                lut[g] = bool(self.rock_is_tall[r])
            seg = frame.seg_geom
            out[lut[np.where(seg >= 0, seg, lut.size - 1)]] = L.ROCK
        return out
