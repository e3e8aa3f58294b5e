"""`lander render` and `lander replay --web`."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import cv2
import numpy as np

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
    assert labels.shape == (240, 320) and labels.max() <= 4
    cam = json.loads((out / "camera.json").read_text())
    assert np.allclose(np.array(cam["K"])[0, 0], 7363.6 * 320 / 2592)
    assert len(cam["R_WC"]) == 3 and len(cam["r_W_m"]) == 3


def test_replay_web_serves_on_loopback(benign_recorded, tmp_path):
    _, out = benign_recorded
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [
        sys.executable,
        "-m",
        "sim.cli",
        "replay",
        str(out / "run.rrd"),
        "--web",
        "--port",
        str(port),
    ]
    # Its own process group: the rerun binary it starts must go when the test ends.
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.5)
        else:
            raise AssertionError("the web viewer never listened")
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(10)
