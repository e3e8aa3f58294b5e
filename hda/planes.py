"""Plane fits for slope and roughness: the paper's least squares and total least squares.

Slope is measured against local gravity (-z of W); roughness is the point-to-plane
residual (max and RMS).
"""

import numpy as np

from hda.types import PlaneFit

_UP_W = np.array([0.0, 0.0, 1.0])


def _finish(normal, d, points, method, condition):
    normal = np.asarray(normal, float)
    nn = np.linalg.norm(normal)
    normal, d = normal / nn, d / nn
    if normal[2] < 0:  # the paper's "beta > 90 deg -> 180 - beta"
        normal, d = -normal, -d
    resid = np.abs(points @ normal - d)
    slope_deg = float(np.degrees(np.arccos(np.clip(abs(normal[2]), 0.0, 1.0))))
    return PlaneFit(
        normal_W=normal,
        d_m=float(d),
        centroid_W=points.mean(axis=0),
        slope_deg=slope_deg,
        roughness_m=float(resid.max()),
        roughness_rms_m=float(np.sqrt(np.mean(resid**2))),
        n_points=len(points),
        method=method,
        condition=float(condition),
    )


def fit_plane_tls(points_W) -> PlaneFit:
    """Total least squares plane: the normal is the smallest right singular vector of the
    centred points, so it minimises the orthogonal distances and works for any plane.

    Args:
        points_W: (N, 3) points, N >= 3.

    Returns:
        PlaneFit with method 'tls'.
    """
    P = np.asarray(points_W, float)
    c = P.mean(axis=0)
    _, s, vt = np.linalg.svd(P - c, full_matrices=False)
    n = vt[2]
    cond = s[1] / max(s[2], 1e-300)
    return _finish(n, float(n @ c), P, "tls", cond)


def fit_plane_paper(points_W, shift_m: float | None = 1000.0) -> PlaneFit:
    """The paper's least-squares plane a x + b y + c z = 1: G p = d, d = ones,
    p = (G^T G)^-1 G^T d, slope = acos(|c| / ||p||), d_e = |a x + b y + c z - 1| / ||p||.

    The form cannot represent a plane through the coordinate origin (it would need
    a x + b y + c z = 0), and W's origin lies on the surface, so by default the points
    are expressed relative to an origin shift_m above their centroid before the fit.

    Args:
        points_W: (N, 3) points, N >= 3.
        shift_m: height of the fit's origin above the centroid [m]; None fits in W as the
            paper does (ill-posed for planes through or near W's origin).

    Returns:
        PlaneFit with method 'paper' (residuals are d_e, in W).
    """
    P = np.asarray(points_W, float)
    o = np.zeros(3) if shift_m is None else P.mean(axis=0) + shift_m * _UP_W
    G = P - o
    GtG = G.T @ G
    cond = np.linalg.cond(GtG)
    try:
        p = np.linalg.solve(GtG, G.T @ np.ones(len(G)))
    except np.linalg.LinAlgError:
        p = np.linalg.lstsq(G, np.ones(len(G)), rcond=None)[0]
    # p . (X - o) = 1  <=>  p . X = 1 + p . o
    return _finish(p, 1.0 + float(p @ o), P, "paper", cond)


def fit_plane(points_W, method: str = "tls", shift_m: float = 1000.0) -> PlaneFit:
    """Dispatch to `fit_plane_tls` or `fit_plane_paper` (shifted)."""
    if method == "tls":
        return fit_plane_tls(points_W)
    if method == "paper":
        return fit_plane_paper(points_W, shift_m)
    raise ValueError(f"unknown plane fit {method!r}")
