"""The learned hazard detector: a MobileNetV2 + FPN-lite segmentation network in ONNX,
run by onnxruntime (one session per detector, built once).

Model contract (checked at load):
- one input ``image``: (N, 3, H, W) float32 RGB in [0, 1], H and W multiples of 32
  (the detector pads);
- one output ``logits``: (N, 5, H / s, W / s) class scores in hda.labels order
  (safe, rock, crater, shadow, slope); s is the output stride (2 for the shipped model,
  read from the metadata ``output_stride``, else inferred);
- optional metadata (ONNX metadata_props): ``classes`` (comma-separated names, must match
  hda.labels), ``long_side_px`` (input policy), ``safe_logit_bias`` (subtracted from the
  safe score before the argmax, chosen on the validation split for safe-pixel precision),
  ``hazard_dilate_px`` (pixels, at the network input scale: safe pixels this close to a
  predicted hazard take their best hazard class; chosen on the validation split with the
  bias; absent or 0: no dilation), ``precision`` (``float`` or ``int8``: a model
  quantized by `lander quantize`; absent: float).

Input policy: the frame is resized so that its long side is ``long_side_px`` (the paper's
1024) with INTER_AREA, padded to a multiple of 32, run, and the class map is brought back
to the frame's resolution (logits upsampled bilinearly to the network input, argmax,
then nearest to the frame size).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np

from hda import labels as L
from hda.config import LONG_SIDE_RANGE_PX
from hda.types import Frame

DEFAULT_MODEL = Path(__file__).parent / "models" / "hazard_mnv2.onnx"
# The shipped model quantized to INT8 (`lander quantize`; hda/models/MODEL_CARD_int8.md).
INT8_MODEL = DEFAULT_MODEL.with_name("hazard_mnv2_int8.onnx")
PACKAGED_MODELS = {"float": DEFAULT_MODEL, "int8": INT8_MODEL}
PRECISIONS = tuple(PACKAGED_MODELS)
CLASS_NAMES = tuple(L.NAMES[i] for i in range(len(L.NAMES)))
# Test-time flips (cv2.flip codes; None: the frame as it is): 1 view, 2 (and the mirror
# left-right), 4 (and the two other mirrors).
FLIP_SETS = {1: (None,), 2: (None, 1), 4: (None, 1, 0, -1)}
TRAIN_HINT = "lander train --data DIR --out {path}"


class ModelError(ValueError):
    """The hazard model file is unusable (corrupt, wrong input shape or classes)."""


class ModelNotFoundError(ModelError, FileNotFoundError):
    """The hazard model file does not exist."""


def packaged_model(precision: str = "float") -> Path:
    """The packaged model of a precision ('float': hda/models/hazard_mnv2.onnx, 'int8':
    its static INT8 quantization hda/models/hazard_mnv2_int8.onnx).

    Raises:
        ValueError: an unknown precision.
    """
    if precision not in PACKAGED_MODELS:
        raise ValueError(f"network precision must be {'|'.join(PRECISIONS)}, got {precision!r}")
    return PACKAGED_MODELS[precision]


def _hint(path) -> str:
    return f"train one with `{TRAIN_HINT.format(path=path)}` or use detector 'labels'/'classical'"


def make_session(path, intra_op_threads: int = 2, spinning: bool = False):
    """An onnxruntime CPU session with the testbed's options (FIELD-NOTES section 4)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = int(intra_op_threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    return ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])


def class_boxes(class_map: np.ndarray, classes=(L.ROCK, L.CRATER), min_px: int = 1) -> list:
    """Boxes of the connected components (8-connected) of the given classes.

    Returns dicts with ``category_id`` (hda.labels id), ``bbox`` [x, y, w, h] (COCO
    order, pixels) and ``area`` (pixels of the component).
    """
    out = []
    for c in classes:
        n, _, stats, _ = cv2.connectedComponentsWithStats(
            (class_map == c).astype(np.uint8), connectivity=8
        )
        keep = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_px) + 1
        for s in stats[keep]:
            x, y, bw, bh, a = (int(v) for v in s)
            out.append({"category_id": int(c), "bbox": [x, y, bw, bh], "area": a})
    return out


# Metadata keys with numbers: (default, lowest, highest, integer).
METADATA_NUMBERS = {
    "long_side_px": (1024, *LONG_SIDE_RANGE_PX, True),
    "input_multiple": (32, 1, 1024, True),
    "output_stride": (None, 1, 1024, True),
    "hazard_dilate_px": (0, 0, 256, True),
    "safe_logit_bias": (0.0, -100.0, 100.0, False),
}


def parse_metadata(meta: dict, path) -> dict:
    """The model's metadata (ONNX metadata_props, strings) checked and converted.

    ``classes`` must match hda.labels; the numbers must parse and lie in the ranges of
    `METADATA_NUMBERS` (integers may be written ``3`` or ``3.0``). Absent keys take
    their defaults.

    Returns:
        {key: value} for ``classes``, ``precision`` and every key of `METADATA_NUMBERS`.

    Raises:
        ModelError: one line naming the model file and the key.
    """
    if meta.get("precision", "float") not in PRECISIONS:
        raise ModelError(
            f"hazard model {path} metadata precision={meta['precision']!r} is not one of "
            f"{', '.join(PRECISIONS)}; {_hint(path)}"
        )
    if "classes" in meta and tuple(meta["classes"].split(",")) != CLASS_NAMES:
        raise ModelError(
            f"hazard model {path} classes {meta['classes']!r} do not match "
            f"{','.join(CLASS_NAMES)}; {_hint(path)}"
        )
    out: dict = {"classes": CLASS_NAMES, "precision": meta.get("precision", "float")}
    for key, (default, low, high, integer) in METADATA_NUMBERS.items():
        if key not in meta:
            out[key] = default
            continue
        raw = meta[key]
        kind = "an integer" if integer else "a number"
        try:
            value = float(raw)
        except (TypeError, ValueError):
            value = math.nan
        if not (low <= value <= high) or (integer and value != int(value)):
            raise ModelError(
                f"hazard model {path} metadata {key}={raw!r} is not {kind} in "
                f"[{low}, {high}]; {_hint(path)}"
            )
        out[key] = int(value) if integer else value
    return out


def check_model(model_path=None) -> None:
    """Check that a hazard model loads and meets the contract above (`NetworkDetector`'s
    checks; None = the shipped model).

    Raises:
        ModelNotFoundError: the file does not exist.
        ModelError: it is not a usable hazard model (one line naming the file).
    """
    NetworkDetector(model_path, intra_op_threads=1)


class NetworkDetector:
    """The learned hazard detector.

    Args:
        model_path: ONNX file (default: the packaged model of ``precision``).
        long_side_px: input policy: resize so the long side has this many pixels
            (default: the model's ``long_side_px`` metadata, else 1024); 0 or None with
            ``full_resolution=True`` runs the frame at its own size.
        intra_op_threads: onnxruntime intra-op threads.
        spinning: let onnxruntime's threads spin (faster, burns a core while idle).
        full_resolution: run at the frame's resolution (padded) instead of resizing.
        safe_logit_bias: operating point, subtracted from the safe logit before the
            argmax (default: the model's ``safe_logit_bias`` metadata, else 0).
        precision: which packaged model runs when model_path is None: 'float' (the
            default: hda/models/hazard_mnv2.onnx) or 'int8' (its static INT8
            quantization, hda/models/hazard_mnv2_int8.onnx). Given with a model_path, it
            is checked against the model's ``precision`` metadata (absent: float); None
            with a model_path: the model's own.

    Raises:
        ModelNotFoundError: the file does not exist.
        ModelError: the file is not a loadable ONNX model, its input/outputs do not
            match the contract above, or its precision is not ``precision``.
        ValueError: an unknown precision.
    """

    def __init__(
        self,
        model_path=None,
        long_side_px: int | None = None,
        intra_op_threads: int = 2,
        spinning: bool = False,
        full_resolution: bool = False,
        safe_logit_bias: float | None = None,
        precision: str | None = None,
        flips: int = 1,
    ):
        if flips not in FLIP_SETS:
            raise ValueError(f"flips must be one of {sorted(FLIP_SETS)}, not {flips}")
        path = Path(model_path) if model_path else packaged_model(precision or "float")
        self.path = path
        if not path.is_file():
            raise ModelNotFoundError(f"hazard model not found: {path}; {_hint(path)}")
        try:
            self.session = make_session(path, intra_op_threads, spinning)
        except Exception as e:  # onnxruntime raises its own Fail/InvalidGraph types
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ModelError(
                f"cannot load hazard model {path}: {first[:200]}; {_hint(path)}"
            ) from None
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4 or inputs[0].shape[1] != 3:
            shapes = [i.shape for i in inputs]
            raise ModelError(
                f"hazard model {path} must take one (N, 3, H, W) image, has inputs {shapes}; "
                f"{_hint(path)}"
            )
        if inputs[0].type != "tensor(float)":
            raise ModelError(f"hazard model {path} input must be float32; {_hint(path)}")
        out_shape = outputs[0].shape
        meta = self.session.get_modelmeta().custom_metadata_map
        n_cls = out_shape[1] if len(out_shape) == 4 else None
        if not isinstance(n_cls, int) or n_cls != len(CLASS_NAMES):
            raise ModelError(
                f"hazard model {path} must output (N, {len(CLASS_NAMES)}, h, w) class scores, "
                f"has {out_shape}; {_hint(path)}"
            )
        checked = parse_metadata(meta, path)
        if precision is not None and checked["precision"] != precision:
            raise ModelError(
                f"hazard model {path} has precision {checked['precision']} (its metadata), "
                f"not {precision}; {_hint(path)}"
            )
        self.precision = checked["precision"]
        self.input_name = inputs[0].name
        self.output_name = outputs[0].name
        self.metadata = dict(meta)
        self.long_side_px = int(long_side_px or checked["long_side_px"])
        self.full_resolution = bool(full_resolution)
        self.safe_logit_bias = float(
            checked["safe_logit_bias"] if safe_logit_bias is None else safe_logit_bias
        )
        self.hazard_dilate_px = checked["hazard_dilate_px"]
        self.multiple = checked["input_multiple"]
        self.flips = FLIP_SETS[flips]
        self.last_timings_s: dict = {}

    # ---------------------------------------------------------------- processing
    def _input_size(self, w: int, h: int) -> tuple[int, int]:
        if self.full_resolution:
            return w, h
        s = self.long_side_px / max(h, w)
        return max(1, round(w * s)), max(1, round(h * s))

    def preprocess(self, image: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """(1, 3, Hp, Wp) float32 network input of an RGB uint8 image and its unpadded size."""
        h, w = image.shape[:2]
        iw, ih = self._input_size(w, h)
        img = (
            image
            if (iw, ih) == (w, h)
            else cv2.resize(image, (iw, ih), interpolation=cv2.INTER_AREA)
        )
        m = self.multiple
        ph, pw = -ih % m, -iw % m
        if ph or pw:
            img = cv2.copyMakeBorder(img, 0, ph, 0, pw, cv2.BORDER_REFLECT_101)
        x = np.empty((1, 3) + img.shape[:2], np.float32)
        np.multiply(np.moveaxis(img, 2, 0), np.float32(1.0 / 255.0), out=x[0], casting="unsafe")
        return x, (iw, ih)

    def upsample(self, logits: np.ndarray, in_size, padded_size) -> np.ndarray:
        """(h, w, C) float32 logits at the unpadded network input size in_size (w, h)
        (no safe bias): the padding cropped, upsampled bilinearly by the output stride."""
        iw, ih = in_size
        c, lh, lw = logits.shape
        hwc = np.ascontiguousarray(np.moveaxis(logits, 0, 2))
        stride_y = padded_size[1] / lh
        stride_x = padded_size[0] / lw
        crop = hwc[: int(np.ceil(ih / stride_y)), : int(np.ceil(iw / stride_x))]
        # A generic resize: cell i is centred at pixel 2i + 0.5 (training samples its label
        # at 2i + 1) and every pixel blends four cells. Registered sampling was measured
        # (2026-12-15, MODEL_CARD.md notes): the same safe-pixel curve, better hazard IoU, but
        # one-cell hazard peaks cut the safe area, so the loop needs a lower bias to find
        # sites (59/60 at -0.5), and there rock recall over 1 m and crater recall over 5 m
        # fall below their targets (0.941, 0.857). The blend is kept.
        return cv2.resize(
            crop,
            (round(crop.shape[1] * stride_x), round(crop.shape[0] * stride_y)),
            interpolation=cv2.INTER_LINEAR,
        )[:ih, :iw]

    def classify(self, up: np.ndarray, out_size) -> np.ndarray:
        """Class map at out_size (w, h) of (h, w, C) upsampled logits (the safe bias, the
        hazard dilation, then nearest to out_size)."""
        ih, iw = up.shape[:2]
        if self.safe_logit_bias:
            up[..., L.SAFE] -= self.safe_logit_bias
        cls = np.argmax(up, axis=2).astype(np.uint8)
        r = self.hazard_dilate_px
        if r > 0:
            haz = (cls != L.SAFE).astype(np.uint8)
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            grow = (cv2.dilate(haz, k) > 0) & (haz == 0)
            if grow.any():
                cls[grow] = (np.argmax(up[grow][:, 1:], axis=1) + 1).astype(np.uint8)
        w, h = out_size
        if (w, h) != (iw, ih):
            cls = cv2.resize(cls, (w, h), interpolation=cv2.INTER_NEAREST)
        return cls

    def logits(self, image: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """Raw (C, h', w') logits of an RGB image and the unpadded network input size."""
        x, in_size = self.preprocess(image)
        return self.session.run([self.output_name], {self.input_name: x})[0][0], in_size

    def detect(self, frame: Frame) -> np.ndarray:
        """Return the (H, W) uint8 class map (hda.labels ids) at the frame's resolution."""
        image = np.ascontiguousarray(frame.image)
        h, w = image.shape[:2]
        t0 = time.perf_counter()
        # With flips, each is a view the network was trained on (flips are in the
        # training's augmentation); the mean of the views' logits, flipped back, is
        # classified. One view at a time: a batch of four ran slower on 2 cores (2026-12-25).
        up, pre_s, net_s = None, 0.0, 0.0
        for code in self.flips:
            ta = time.perf_counter()
            x, in_size = self.preprocess(image if code is None else cv2.flip(image, code))
            tb = time.perf_counter()
            out = self.session.run([self.output_name], {self.input_name: x})[0][0]
            net_s += time.perf_counter() - tb
            pre_s += tb - ta
            u = self.upsample(out, in_size, (x.shape[3], x.shape[2]))
            u = u if code is None else cv2.flip(u, code)
            up = u if up is None else up + u
        cls = self.classify(up if len(self.flips) == 1 else up / len(self.flips), (w, h))
        t1, t2 = t0 + pre_s, t0 + pre_s + net_s  # "post": the upsampling, flips and classes
        t3 = time.perf_counter()
        self.last_timings_s = {"pre": t1 - t0, "net": t2 - t1, "post": t3 - t2, "total": t3 - t0}
        return cls

    def boxes(self, class_map: np.ndarray, classes=(L.ROCK, L.CRATER, L.SHADOW)) -> list:
        """The paper's box view: connected components of the predicted classes."""
        return class_boxes(class_map, classes)
