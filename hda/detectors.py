"""Hazard detectors: one protocol, `detect(frame) -> (H, W) uint8 class map` (hda.labels ids).

- LabelsDetector: the frame's truth labels (perfect perception, for testing the rest).
- ClassicalDetector: a non-learned baseline (dark-tail shadow threshold, local contrast
  for rocks and crater rims).
- NetworkDetector: the learned detector (MobileNetV2-based, run by onnxruntime); the
  hazard-network issue delivers the model.
"""

from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from hda import labels as L
from hda.types import Frame


class Detector(Protocol):
    """Anything that turns a frame into a class map."""

    def detect(self, frame: Frame) -> np.ndarray:
        """Return an (H, W) uint8 class map in hda.labels ids."""
        ...


class LabelsDetector:
    """Perfect perception: returns the frame's truth label image."""

    def detect(self, frame: Frame) -> np.ndarray:
        """Return frame.labels; raises ValueError if the frame has none."""
        if frame.labels is None:
            raise ValueError("LabelsDetector needs frame.labels (truth labels)")
        return np.asarray(frame.labels, dtype=np.uint8)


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

    def __init__(
        self, shadow_percentile=2.0, shadow_fraction=0.35, edge_percentile=97.0, min_blob_px=12
    ):
        self.shadow_percentile = shadow_percentile
        self.shadow_fraction = shadow_fraction
        self.edge_percentile = edge_percentile
        self.min_blob_px = min_blob_px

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


class NetworkDetector:
    """The learned hazard detector, run by onnxruntime (imported lazily).

    The model file and its input/output contract come with the hazard-network issue;
    until then this loads any ONNX model that takes (1, 3, H, W) float32 RGB in [0, 1]
    and returns (1, C, h, w) per-class scores in hda.labels order.

    Args:
        model_path: ONNX file; default hda/models/hazard.onnx.
        long_side_px: the image is resized so its long side has this many pixels (the
            paper trains at 1024).
    """

    def __init__(self, model_path=None, long_side_px=1024):
        path = Path(model_path) if model_path else Path(__file__).parent / "models" / "hazard.onnx"
        if not path.is_file():
            raise FileNotFoundError(
                f"hazard network model not found at {path}: train and export it "
                "(lander train) or use detector='labels' or 'classical'"
            )
        try:
            import onnxruntime as ort
        except ImportError as e:  # pragma: no cover - onnxruntime is a dependency
            raise ImportError("NetworkDetector needs onnxruntime: pip install onnxruntime") from e
        self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        self.long_side_px = long_side_px

    def detect(self, frame: Frame) -> np.ndarray:
        """Return the class map (argmax of the network's scores, resized back)."""
        h, w = frame.image.shape[:2]
        s = self.long_side_px / max(h, w)
        img = cv2.resize(frame.image, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
        x = (img.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
        scores = self.session.run(None, {self.input_name: x})[0][0]
        cls = np.argmax(scores, axis=0).astype(np.uint8)
        return cv2.resize(cls, (w, h), interpolation=cv2.INTER_NEAREST)


def make_detector(config) -> Detector:
    """Build the detector named by an HdaConfig."""
    if config.detector == "labels":
        return LabelsDetector()
    if config.detector == "classical":
        return ClassicalDetector(
            config.shadow_percentile, config.shadow_fraction, config.edge_percentile
        )
    return NetworkDetector(config.network_model)
