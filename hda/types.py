"""Plain-data types that cross the hda interface (frozen dataclasses of numpy arrays).

Frames: W is the ILS frame (origin at the intended landing site on the surface, z up
against gravity, x along the approach ground track); C is the OpenCV camera frame (x
right, y down, z along the optical axis). A world point X_W projects as
x_C = R_WC.T @ (X_W - r_W), pixel = K x_C / z.
"""

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One camera image with its navigation pose.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        K: (3, 3) pinhole intrinsics [px].
        R_WC: (3, 3) rotation camera -> world (columns are the camera axes in W).
        r_W: (3,) camera centre in W [m].
        t_s: acquisition time [s].
        labels: (H, W) uint8 truth class ids (hda.labels) or None.
    """

    image: np.ndarray
    K: np.ndarray
    R_WC: np.ndarray
    r_W: np.ndarray
    t_s: float = 0.0
    labels: np.ndarray | None = None


@dataclass(frozen=True)
class PlaneFit:
    """A plane n . X = d fitted to points (n unit, pointing up: n_z >= 0).

    Attributes:
        normal_W: (3,) unit normal, n_z >= 0.
        d_m: offset so that normal_W @ X = d_m on the plane [m].
        centroid_W: (3,) mean of the fitted points [m].
        slope_deg: angle between the normal and local vertical [deg].
        roughness_m: max point-to-plane distance [m].
        roughness_rms_m: RMS point-to-plane distance [m].
        n_points: number of points fitted.
        method: 'tls' or 'paper'.
        condition: condition number of the normal-equation matrix (paper form) or the
            ratio of the two largest singular values to the smallest (TLS); large means
            ill-posed.
    """

    normal_W: np.ndarray
    d_m: float
    centroid_W: np.ndarray
    slope_deg: float
    roughness_m: float
    roughness_rms_m: float
    n_points: int
    method: str
    condition: float = 1.0


@dataclass(frozen=True)
class Candidate:
    """A hazard-free region of the reference image found by a site finder.

    Attributes:
        centre_px: (u, v) centre in pixels (u right, v down).
        size_px: side of the free square (quadtree) or diameter of the free disk
            (distance transform) [px]; for a quadtree cell of unequal sides, the
            smaller side.
        shape: 'square' or 'disk'.
        box_px: (x0, y0, w, h) bounding box of the free region [px].
    """

    centre_px: tuple[float, float]
    size_px: float
    shape: str
    box_px: tuple[int, int, int, int]


@dataclass(frozen=True)
class Site:
    """A ranked landing site.

    Attributes:
        rank: 1 is best.
        centre_W: (3,) site centre on the fitted plane in W [m].
        area_m2: ground area of the hazard-free region [m^2].
        radius_m: radius of the largest hazard-free disk inscribed in it [m].
        slope_deg: slope against local gravity (-z) [deg].
        roughness_m: max point-to-plane residual [m].
        roughness_rms_m: RMS point-to-plane residual [m].
        cost_J: the paper's cost (plus the optional terms); lower is better.
        n_points: number of 3D points in the plane fit.
        cost_terms: the terms of J: 'area', 'slope', 'roughness' and the optional
            'shading', 'dark' (hda.shading), 'relief' (hda.relief) and 'fuel'.
        centre_px: (u, v) centre in the reference image [px].
        propellant_kg: propellant to reach it, when a reachability callable was given.
    """

    rank: int
    centre_W: np.ndarray
    area_m2: float
    radius_m: float
    slope_deg: float
    roughness_m: float
    roughness_rms_m: float
    cost_J: float
    n_points: int
    cost_terms: dict
    centre_px: tuple[float, float] = (float("nan"), float("nan"))
    propellant_kg: float | None = None


@dataclass(frozen=True)
class Diagnostics:
    """Intermediate products of one HDA run, for plots, recordings and tests.

    Attributes:
        mask: (H, W) bool dilated hazard mask of the reference frame (None if not made).
        class_map: (H, W) uint8 class map from the detector.
        quadtree_cells: list of (x0, y0, w, h, free) leaf cells (empty for other finders).
        candidates: candidates found in the mask, before the 3D checks.
        n_keypoints: keypoints per frame.
        n_matches: matches of each other frame with the reference frame.
        points_W: (M, 3) triangulated points in W.
        points_px: (M, 2) their pixels in the reference frame.
        plane_fits: one PlaneFit (or None) per candidate.
        rejected: per candidate, why it was dropped (None if kept).
        ref_index: index of the reference frame in the input.
    """

    mask: np.ndarray | None = None
    class_map: np.ndarray | None = None
    quadtree_cells: list = field(default_factory=list)
    candidates: list = field(default_factory=list)
    n_keypoints: list = field(default_factory=list)
    n_matches: list = field(default_factory=list)
    points_W: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    points_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    plane_fits: list = field(default_factory=list)
    rejected: list = field(default_factory=list)
    ref_index: int = -1


@dataclass(frozen=True)
class HdaResult:
    """The output of one HDA run.

    Attributes:
        sites: ranked sites, best (rank 1) first; empty when none was found.
        reason: why there is no site (None when there are sites).
        diagnostics: intermediate products.
        timings_s: wall-clock seconds per stage ('detection', 'mask', 'site_finding',
            'sfm', 'plane_fits', 'ranking', 'total'), summed over the passes.
        second_look: which second look found the sites ('shadow_verified', 'least_bad';
            `hda.config.HdaConfig.second_looks`), None when the strict pass did (or none did).
    """

    sites: tuple
    reason: str | None
    diagnostics: Diagnostics
    timings_s: dict
    second_look: str | None = None
