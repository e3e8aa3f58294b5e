"""`lander render` and `lander replay --web`."""

import json

import cv2
import numpy as np

from hda import labels as L
from sim.cli import main


def test_render_writes_the_first_frame_with_its_truth(tmp_path, capsys):
    out = tmp_path / "frame"
    args = [
        "render",
        "scenarios/nominal.yaml",
        "--out",
        str(out),
        "--set",
        "camera.width_px=320",
        "--set",
        "camera.height_px=240",
    ]
    assert main(args) == 0
    rgb = cv2.imread(str(out / "rgb.png"))
    assert rgb.shape == (240, 320, 3) and rgb.std() > 5
    depth = np.load(out / "depth.npy", allow_pickle=False)
    assert depth.shape == (240, 320) and 450 < np.median(depth) < 700
    labels = cv2.imread(str(out / "labels.png"), cv2.IMREAD_UNCHANGED)
    assert labels.shape == (240, 320) and set(np.unique(labels)) <= set(L.LABEL_NAMES)
    cam = json.loads((out / "camera.json").read_text())
    assert np.allclose(np.array(cam["K"])[0, 0], 7363.6 * 320 / 2592)
    assert len(cam["R_WC"]) == 3 and len(cam["r_W_m"]) == 3
