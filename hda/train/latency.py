"""Latency of the shipped hazard network against the paper's detector architecture.

A development measurement, not flight software: it lives beside training because the
paper's architecture (`hda.train.ssd`) needs torch to be built and exported. Without
torch the network is still timed and the result says why the SSD part was skipped.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from hda.network import NetworkDetector, make_session
from hda.types import Frame


def median_ms(fn, warmup=3, runs=15) -> float:
    """Median wall-clock time of fn() in milliseconds, after warmup untimed calls."""
    for _ in range(warmup):
        fn()
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(t)


def bench_ssd(long_side_px: int, width: int, height: int, threads: int = 2) -> dict:
    """Median latency (ms) of the paper's architecture at the network's input size.

    Raises:
        ImportError: torch is missing (the message names the install command).
    """
    from hda.train import require_torch
    from hda.train.ssd import export_ssd, make_anchors, nms

    torch = require_torch()
    s = long_side_px / max(width, height)
    iw, ih = round(width * s), round(height * s)
    iw, ih = iw + (-iw % 32), ih + (-ih % 32)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "ssd.onnx"
        torch.set_num_threads(max(1, threads))
        export_ssd(p, iw, ih)
        sess = make_session(p, threads)
    x = np.random.default_rng(0).random((1, 3, ih, iw), dtype=np.float32)

    def full():
        b, sc = sess.run(None, {"image": x})
        nms(b[0], sc[0])

    return {
        "ssd_input": [iw, ih],
        "ssd_anchors": int(len(make_anchors(iw, ih))),
        "ssd_ort_ms": median_ms(lambda: sess.run(None, {"image": x})),
        "ssd_total_ms": median_ms(full),
    }


def bench_network(
    model_path=None, width: int = 1024, height: int = 768, threads: int = 2, log=print
) -> dict:
    """Latency of the hazard network vs the paper's architecture, same input, same runtime.

    Times (3 warm-ups, median of 15): the shipped network's onnxruntime run alone and the
    full `NetworkDetector.detect` (pre/post-processing included) on a width x height
    frame; then the paper's MobileNetV2 + SSD + FPN-lite (untrained, exported to ONNX the
    same way, see hda.train.ssd) with its box decoding (in the graph) and NMS (OpenCV).
    The SSD part needs torch; without it the result says so under ``ssd_skipped``.

    Returns a dict of milliseconds and the ratio ``ssd_over_network``.
    """
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    frame = Frame(img, np.eye(3), np.eye(3), np.zeros(3))
    det = NetworkDetector(model_path, intra_op_threads=threads, full_resolution=False)
    x, _ = det.preprocess(img)
    res = {
        "width": width,
        "height": height,
        "threads": threads,
        "network_input": [int(x.shape[3]), int(x.shape[2])],
        "network_ort_ms": median_ms(lambda: det.session.run(None, {det.input_name: x})),
        "network_detect_ms": median_ms(lambda: det.detect(frame)),
    }
    try:
        res.update(bench_ssd(det.long_side_px, width, height, threads))
        res["ssd_over_network"] = res["ssd_total_ms"] / res["network_detect_ms"]
    except ImportError as e:
        res["ssd_skipped"] = str(e)
    if log:
        msg = (
            f"hazard network {width}x{height} (input {res['network_input'][0]}x"
            f"{res['network_input'][1]}, {threads} threads): ORT {res['network_ort_ms']:.1f} ms, "
            f"detect {res['network_detect_ms']:.1f} ms"
        )
        if "ssd_total_ms" in res:
            msg += (
                f"; paper MNv2+SSD+FPN-lite: {res['ssd_total_ms']:.1f} ms "
                f"(ratio {res['ssd_over_network']:.2f})"
            )
        else:
            msg += f"; SSD skipped: {res['ssd_skipped']}"
        log(msg)
    return res
