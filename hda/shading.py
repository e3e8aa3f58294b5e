"""Shading spread: how much the ground's brightness varies inside a site, a relief proxy.

Under an oblique sun the brightness of regolith follows the local slope of the ground, so
undulations the structure from motion cannot resolve still show in the image: 0.3 m of
relief over a 10 m disc tilts the ground by a few degrees, while SfM points scatter about
0.2 m at 566 m range. Measured 2026-12-21 on `hazardous.yaml` seeds 0 to 19 with the
network, every ranked site against the footprint truth (`pytest --runslow -s
tests/loop/test_site_failures.py`): 33 of the 36 sites that were not truly safe failed on
relief (quartiles 0.32 to 0.36 m), 12 on a rock over 0.3 m; the SfM plane residual was
the same on safe and unsafe sites (medians 0.164 / 0.167 m), the brightness spread
defined here was not (0.280 / 0.328).

A second image term counts the disc's dark pixels: the small shadows that rocks and
sharp relief cast, where the network often sees none (its recall is 0.61 for rocks of
0.3 to 0.5 m, hda/models/MODEL_CARD.md). The shipped scenarios add both to J
(`site_shading`; `HdaConfig.shading_weight` and `dark_weight` 0.5 each, the spread
low-passed by 2 m): README, "Why top sites fail", quotes what they change and the
command that measures it.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from hda.footprint import disc_ring_offsets_W, project

# Fewer pixels than this inside the disc: no measurement (the term is then 0).
_MIN_PIXELS = 16
# The spread that costs as much as a site at the slope or roughness limit (a term of 1):
# about the scenarios' typical site, so the term weighs like the paper's three.
SHADING_REF = 0.3
# A pixel darker than this share of the disc's median brightness is a small shadow.
DARK_LEVEL = 0.6
# The dark share that costs a term of 1: the 0.02 median of the network's ranked sites
# on hazardous.yaml and low_sun.yaml is about 0.4 of it, their 90th percentile (0.25)
# five times it (measured 2026-12-22 for issue 18's note).
DARK_REF = 0.05


@dataclass(frozen=True)
class SiteShading:
    """What the image says of a site's disc (`site_shading`); NaN where it cannot say.

    Attributes:
        spread: 5th to 95th percentile range of the low-passed brightness over its median.
        dark_fraction: share of the disc's pixels darker than DARK_LEVEL times the median
            of its (unfiltered) brightness.
    """

    spread: float
    dark_fraction: float


_NO_SHADING = SiteShading(float("nan"), float("nan"))


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 brightness of an (H, W, 3) uint8 RGB image."""
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY).astype(np.float32)


def site_shading(
    gray: np.ndarray,
    centre_W,
    normal_W,
    radius_m: float,
    K,
    R_WC,
    r_W,
    blur_m: float = 0.5,
) -> SiteShading:
    """Spread and dark share of the ground's brightness inside a disc on the site's plane.

    The brightness is low-passed (a Gaussian of ``blur_m`` on the ground, so that pixel
    noise and regolith grain do not count), then the 5th to 95th percentile range inside
    the disc is divided by its median: 0 for evenly lit ground, about 0.3 on the
    scenarios' typical sites (0.5 m blur; 0.2 at 2 m). The dark share is counted on the
    unfiltered brightness, so that shadows of a pixel or two count.

    Args:
        gray: (H, W) float32 brightness of the reference frame (`to_gray`).
        centre_W: (3,) disc centre on the plane in W [m].
        normal_W: (3,) unit plane normal.
        radius_m: disc radius [m] (the VFDE's).
        K, R_WC, r_W: the reference camera.
        blur_m: standard deviation of the low-pass filter on the ground [m].

    Returns:
        SiteShading (both >= 0), NaN where the disc is off the image or too small to
        measure.
    """
    ring = np.asarray(centre_W, float) + disc_ring_offsets_W(normal_W, radius_m, 48)
    uv, depth = project(ring, K, R_WC, r_W)
    if not (np.all(depth > 0) and np.all(np.isfinite(uv))):
        return _NO_SHADING
    h, w = gray.shape
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    radius_px = 0.25 * float((hi - lo).sum())  # mean of the two half-extents
    sigma_px = max(blur_m * radius_px / radius_m, 0.5)
    pad = int(np.ceil(3.0 * sigma_px))
    x0, y0 = max(int(np.floor(lo[0])) - pad, 0), max(int(np.floor(lo[1])) - pad, 0)
    x1, y1 = min(int(np.ceil(hi[0])) + pad + 1, w), min(int(np.ceil(hi[1])) + pad + 1, h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return _NO_SHADING
    raw = gray[y0:y1, x0:x1]
    crop = cv2.GaussianBlur(raw, (0, 0), sigma_px)
    inside = np.zeros(crop.shape, np.uint8)
    cv2.fillPoly(inside, [np.round(uv - (x0, y0)).astype(np.int32)], 1)
    inside = inside.astype(bool)
    values = crop[inside]
    if values.size < _MIN_PIXELS:
        return _NO_SHADING
    p5, p50, p95 = np.percentile(values, (5.0, 50.0, 95.0))
    seen = raw[inside]
    dark = float(np.mean(seen < DARK_LEVEL * np.median(seen)))
    return SiteShading(float((p95 - p5) / max(p50, 1.0)), dark)
