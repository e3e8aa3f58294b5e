"""`lander render`: the first camera frame of a scenario with its truth, written to disk."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from hda import labels as L
from sim.scenario import ScenarioSpec
from sim.world.build import build
from sim.world.camera import Camera
from sim.world.labels import TruthLabeller
from sim.world.physics import Physics

# Display colours of the label classes (RGB), shared with the recording.
LABEL_COLORS = {
    L.SAFE: (60, 60, 60),
    L.ROCK: (255, 60, 40),
    L.CRATER: (255, 200, 0),
    L.SHADOW: (40, 90, 255),
    L.SLOPE: (200, 0, 255),
    L.UNKNOWN: (255, 255, 255),
}


def colorize_labels(label: np.ndarray) -> np.ndarray:
    """RGB picture of a label image."""
    lut = np.zeros((256, 3), np.uint8)
    for k, c in LABEL_COLORS.items():
        lut[k] = c
    return lut[label]


def render_first_frame(spec: ScenarioSpec, out_dir: Path) -> Path:
    """Build the world, render the frame at t = 0 and write it with its truth.

    Writes ``rgb.png``, ``depth.npy`` (float32 planar z-depth in m), ``depth.png``
    (16-bit, millimetres), ``labels.png`` (class ids, see `hda.labels`),
    ``labels_color.png`` and ``camera.json`` (K, size, pose R_WC / r_W in W, OpenCV axes).
    Files appear all at once: they are written to a temporary folder first.
    """
    built = build(spec)
    physics = Physics(built.world)
    camera = Camera(built.world)
    try:
        frame = camera.render(physics.data, t_s=physics.time_s)
    finally:
        camera.close()
    labeller = TruthLabeller.for_scenario(built.terrain, spec)
    label = labeller.label(frame, built.world.rock_geom_to_rock)
    meta = {
        "scenario": spec.name,
        "seed": spec.seed,
        "t_s": frame.t_s,
        "width_px": int(frame.rgb.shape[1]),
        "height_px": int(frame.rgb.shape[0]),
        "K": frame.K.tolist(),
        "R_WC": frame.pose.R_WC.tolist(),
        "r_W_m": frame.pose.r_W.tolist(),
        "q_WB_wxyz": physics.q_WB.tolist(),
        "lander_r_W_m": physics.r_W.tolist(),
        "sun_elevation_deg": spec.lighting.sun_elevation_deg,
        "sun_azimuth_deg": spec.lighting.sun_azimuth_deg,
        "label_ids": {v: k for k, v in L.LABEL_NAMES.items()},
        "camera_axes": "OpenCV: x right, y down, z optical axis; R_WC maps camera to W",
    }
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".render-", dir=out_dir.parent))
    try:
        cv2.imwrite(str(tmp / "rgb.png"), frame.rgb[..., ::-1])
        np.save(tmp / "depth.npy", frame.depth_m.astype(np.float32), allow_pickle=False)
        depth_mm = np.clip(frame.depth_m * 1000.0, 0, 65535).astype(np.uint16)
        cv2.imwrite(str(tmp / "depth.png"), depth_mm)
        cv2.imwrite(str(tmp / "labels.png"), label)
        cv2.imwrite(str(tmp / "labels_color.png"), colorize_labels(label)[..., ::-1])
        (tmp / "camera.json").write_text(json.dumps(meta, indent=2))
        out_dir.mkdir(exist_ok=True)
        for f in tmp.iterdir():
            os.replace(f, out_dir / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir
