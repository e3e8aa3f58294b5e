"""Site relief from the image: a small network's probability that a site's disc is unsafe.

Most top sites that are not truly safe fail on relief a little over the 0.3 m limit inside
their 10 m disc, not on a rock the mask missed (README, "Why top sites fail"): SfM points
scatter about 0.2 m at 566 m, so the plane residual cannot see it, but the image can, as
shading and as the small shadows of rocks under the hazard classes' size. This module cuts
an ortho patch of the reference frame around each site (12 m square on the site's height,
north up, 0.25 m a pixel) and runs a small CNN (`hda/models/site_relief.onnx`, trained by
`lander train-relief` on patches of rendered terrain with the footprint truth) that gives
P(unsafe) for the disc. The pipeline adds ``relief_weight * P(unsafe)`` to J
(`HdaConfig.relief_weight`; 0, the default, is the paper's J).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import cv2
import numpy as np

from hda.footprint import project

PATCH_PX = 48  # patch side [px]
PATCH_HALF_M = 6.0  # half the patch side on the ground [m]: the 5 m disc and a margin
# The normalising median is taken over this radius [m]: the disc and a little more.
_MEDIAN_RADIUS_M = 5.5
DEFAULT_RELIEF_MODEL = Path(__file__).with_name("models") / "site_relief.onnx"

_g = np.linspace(-PATCH_HALF_M, PATCH_HALF_M, PATCH_PX)
# Column j at x = -6 + j * 12 / 47 m, row i at y = +6 - i * 12 / 47 m (north up).
_GX, _GY = np.meshgrid(_g, -_g)
_IN_MEDIAN = (_GX**2 + _GY**2) <= _MEDIAN_RADIUS_M**2


def ortho_patches(image: np.ndarray, centres_W, K, R_WC, r_W) -> tuple[np.ndarray, np.ndarray]:
    """Ortho patches of an RGB frame around ground points, on each point's height.

    Args:
        image: (H, W, 3) uint8 RGB frame.
        centres_W: (N, 3) patch centres in W [m] (a site's centre on its fitted plane).
        K, R_WC, r_W: the frame's camera.

    Returns:
        ((N, PATCH_PX, PATCH_PX, 3) uint8 patches, bilinear, 255 where off the image;
        (N,) bool: the patch lies wholly on the image).
    """
    centres_W = np.atleast_2d(np.asarray(centres_W, float))
    h, w = image.shape[:2]
    patches = np.empty((len(centres_W), PATCH_PX, PATCH_PX, 3), np.uint8)
    whole = np.zeros(len(centres_W), bool)
    for k, (x, y, z) in enumerate(centres_W):
        X = np.column_stack([(x + _GX).ravel(), (y + _GY).ravel(), np.full(_GX.size, z)])
        uv, depth = project(X, K, R_WC, r_W)
        map_x = uv[:, 0].reshape(PATCH_PX, PATCH_PX).astype(np.float32)
        map_y = uv[:, 1].reshape(PATCH_PX, PATCH_PX).astype(np.float32)
        patches[k] = cv2.remap(
            image,
            map_x,
            map_y,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(255, 255, 255),
        )
        inside = (uv[:, 0] > 0) & (uv[:, 0] < w - 1) & (uv[:, 1] > 0) & (uv[:, 1] < h - 1)
        whole[k] = bool(np.all(depth > 0) and np.all(inside))
    return patches, whole


def network_input(patches: np.ndarray) -> np.ndarray:
    """(N, 1, PATCH_PX, PATCH_PX) float32 input of uint8 RGB patches: the brightness over
    its median near the centre, less 1 (so exposure and sun height cancel to first order)."""
    g = np.asarray(patches, np.float32).mean(axis=-1)
    med = np.median(g[:, _IN_MEDIAN], axis=1)[:, None, None]
    return ((g / np.maximum(med, 1.0)) - 1.0)[:, None].astype(np.float32)


@cache
def _session(path: str):
    from hda.network import make_session

    return make_session(path, intra_op_threads=1)


def p_unsafe(patches: np.ndarray, model_path: str | Path = DEFAULT_RELIEF_MODEL) -> np.ndarray:
    """(N,) probability that each patch's 10 m disc is not truly safe (the relief model)."""
    if len(patches) == 0:
        return np.zeros(0)
    session = _session(str(model_path))
    (p,) = session.run(["p_unsafe"], {"patch": network_input(patches)})
    return np.asarray(p, float).reshape(-1)
