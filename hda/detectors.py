"""Hazard detectors: one protocol, `detect(frame) -> (H, W) uint8 class map` (hda.labels ids).

Each detector registers in `DETECTORS` under its name, which `HdaConfig.detector` (and a
scenario's ``hda.detector``) selects:

- 'labels', LabelsDetector: the frame's truth labels (perfect perception, for testing
  the rest).
- 'classical', ClassicalDetector: a non-learned baseline (dark-tail shadow threshold,
  local contrast for rocks and crater rims).
- 'network', NetworkDetector: the learned detector (MobileNetV2 + FPN-lite, run by
  onnxruntime), defined in hda.network and re-exported here.
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from hda import labels as L
from hda.config import HdaConfig
from hda.network import ModelError, ModelNotFoundError, NetworkDetector  # noqa: F401
from hda.registry import Registry
from hda.types import Frame


class Detector(Protocol):
    """Anything that turns a frame into a class map, built from an HdaConfig."""

    name: str

    @classmethod
    def from_config(cls, config: HdaConfig) -> Detector:
        """The detector with the config's settings."""
        ...

    def detect(self, frame: Frame) -> np.ndarray:
        """Return an (H, W) uint8 class map in hda.labels ids."""
        ...


DETECTORS: Registry = Registry("detector")


@DETECTORS.register
class LabelsDetector:
    """Perfect perception: returns the frame's truth label image."""

    name = "labels"

    @classmethod
    def from_config(cls, config: HdaConfig) -> LabelsDetector:
        """The labels detector has no settings."""
        return cls()

    def detect(self, frame: Frame) -> np.ndarray:
        """Return frame.labels; raises ValueError if the frame has none."""
        if frame.labels is None:
            raise ValueError("LabelsDetector needs frame.labels (truth labels)")
        return np.asarray(frame.labels, dtype=np.uint8)


@DETECTORS.register
class ClassicalDetector:
    """Non-learned baseline detector.

    Shadows: pixels in the dark tail of the intensity histogram (darker than both a low
    percentile and a fraction of the median, so an evenly lit image has few). Rocks and
    crater rims: strong local contrast (gradient magnitude of the smoothed image above a
    high percentile), closed into blobs, with small specks removed.

    Args:
        shadow_percentile: percentile of intensity that bounds the dark tail.
        shadow_fraction: shadows are also darker than this fraction of the median.
        edge_percentile: gradient-magnitude percentile above which a pixel is a rock/rim.
        min_blob_px: connected rock blobs smaller than this are dropped as texture.
    """

    name = "classical"

    def __init__(
        self, shadow_percentile=2.0, shadow_fraction=0.35, edge_percentile=97.0, min_blob_px=12
    ):
        self.shadow_percentile = shadow_percentile
        self.shadow_fraction = shadow_fraction
        self.edge_percentile = edge_percentile
        self.min_blob_px = min_blob_px

    @classmethod
    def from_config(cls, config: HdaConfig) -> ClassicalDetector:
        """The classical detector with the config's thresholds."""
        return cls(config.shadow_percentile, config.shadow_fraction, config.edge_percentile)

    def detect(self, frame: Frame) -> np.ndarray:
        """Return the class map (SAFE, ROCK, SHADOW)."""
        gray = cv2.cvtColor(np.ascontiguousarray(frame.image), cv2.COLOR_RGB2GRAY)
        out = np.zeros(gray.shape, np.uint8)
        thr = min(
            np.percentile(gray, self.shadow_percentile), self.shadow_fraction * np.median(gray)
        )
        shadow = gray <= thr
        g = cv2.GaussianBlur(gray, (0, 0), 1.5).astype(np.float32)
        mag = cv2.magnitude(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
        rock = (mag > np.percentile(mag, self.edge_percentile)).astype(np.uint8)
        rock = cv2.morphologyEx(rock, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(rock, connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= self.min_blob_px
        keep[0] = False
        out[keep[lab]] = L.ROCK
        out[shadow] = L.SHADOW
        return out


@DETECTORS.register
class ConfiguredNetworkDetector(NetworkDetector):
    """`hda.network.NetworkDetector` (where the model contract lives) with ``from_config``."""

    name = "network"

    @classmethod
    def from_config(cls, config: HdaConfig) -> ConfiguredNetworkDetector:
        """The network with the config's model, operating point and resolution."""
        return cls(
            config.network_model,
            safe_logit_bias=config.network_safe_bias,
            full_resolution=config.network_full_resolution,
            precision=None if config.network_model else config.network_precision,
            flips=config.network_flips,
            long_side_px=config.network_long_side_px,
        )


def make_detector(config: HdaConfig) -> Detector:
    """Build the detector named by an HdaConfig.

    Raises:
        ValueError: no detector of that name is registered (the message lists them).
    """
    return DETECTORS.lookup(config.detector).from_config(config)
