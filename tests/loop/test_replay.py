"""`lander replay --web` looked at in a real browser (headless Chromium), and its server's life."""

import os
import re
import signal
import socket
import subprocess
import sys
import time

import pytest
from browser import Browser, find_image, last_camera_frame, require_browser

from sim.cli import main
from sim.harness.replay import viewer_url

# The camera view holds the RGB frame when its pixels match the frame this closely (the
# browser's scaling and the JPEG leave about 0.85; the labels over it drop it below 0.5).
_SAME_PICTURE_NCC = 0.7


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> set[str]:
    """The local addresses (hex, as in /proc/net/tcp) listening on ``port``."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if state == "0A" and int(p, 16) == port:  # 0A: LISTEN
                out.add(addr)
    return out


def _wait_listening(port: int, timeout_s: float = 60.0) -> set[str]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if addrs := _listening(port):
            return addrs
        time.sleep(0.3)
    raise AssertionError(f"nothing listened on port {port} in {timeout_s:.0f} s")


def test_replay_web_shows_the_rgb_frame_in_chromium_and_stops_with_its_process(
    benign_recorded, tmp_path
):
    require_browser()
    _, out = benign_recorded
    rrd = out / "run.rrd"
    web, grpc = _free_port(), _free_port()
    cmd = [sys.executable, "-m", "sim.cli", "replay", str(rrd), "--web",
           "--web-port", str(web), "--grpc-port", str(grpc)]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True
    )
    browser = None
    try:
        line = proc.stdout.readline()
        urls = re.findall(r"http://\S+", line)
        assert urls == [viewer_url(web, grpc)], line  # one address, with the data port in it
        # Loopback only: 0100007F is 127.0.0.1 in /proc/net/tcp.
        assert _wait_listening(web) == {"0100007F"}
        assert _wait_listening(grpc) == {"0100007F"}

        frame = last_camera_frame(rrd)
        browser = Browser(1600, 1000)
        shot = tmp_path / "replay.png"
        score = []

        def rgb_on_screen(rgb):
            score.append(find_image(rgb, frame)[0])
            return score[-1] >= _SAME_PICTURE_NCC

        browser.screenshot(urls[0], shot, settle_s=10.0, until=rgb_on_screen, timeout_s=300)
        print(f"\ncamera view against the recorded RGB frame: NCC {max(score):.3f}")
        assert score and score[-1] >= _SAME_PICTURE_NCC, (
            f"the viewer never showed the camera's RGB frame (best NCC {max(score):.2f}); "
            f"screenshot: {shot}"
        )
        if d := os.environ.get("LANDER_SCREENSHOT_DIR"):
            (shot.parent / shot.name).replace(os.path.join(d, shot.name))
    finally:
        if browser is not None:
            browser.close()
        # SIGTERM to `lander replay` alone: it must take rerun's server down with it.
        proc.send_signal(signal.SIGTERM)
        proc.wait(15)
    deadline = time.monotonic() + 10
    while (_listening(web) or _listening(grpc)) and time.monotonic() < deadline:
        time.sleep(0.2)
    leftover = _listening(web) | _listening(grpc)
    if leftover:
        os.killpg(proc.pid, signal.SIGKILL)
    assert not leftover, "the viewer server outlived `lander replay`"


@pytest.mark.parametrize(
    "args, key",
    [
        (["--web-port", "0"], "--web-port"),
        (["--grpc-port", "70000"], "--grpc-port"),
        (["--web-port", "9500", "--grpc-port", "9500"], "--grpc-port"),
    ],
)
def test_replay_refuses_bad_ports_with_one_line(benign_recorded, capsys, args, key):
    _, out = benign_recorded
    assert main(["replay", str(out / "run.rrd"), "--web", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err, err


def test_replay_of_a_missing_recording_exits_2(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nope.rrd")]) == 2
    assert "no such recording" in capsys.readouterr().err
