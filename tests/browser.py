"""Headless Chromium for tests that look at pages as a person would (Debian's chromium).

`.ci/run` installs Debian's ``chromium`` and ``chromium-driver`` when they are missing and
sets ``LANDER_REQUIRE_BROWSER=1``, so in CI a missing browser fails instead of skipping.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


def require_browser() -> None:
    """Skip (or fail, when CI requires it) unless Chromium, its driver and Selenium exist."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not Path(p).exists()]
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("selenium")
    if missing:
        msg = f"browser test needs {', '.join(missing)} (apt-get install chromium chromium-driver)"
        if os.environ.get("LANDER_REQUIRE_BROWSER", "") not in ("", "0"):
            pytest.fail(msg)
        pytest.skip(msg)


class Browser:
    """One headless Chromium (software WebGL, no network but loopback) driven by Selenium."""

    def __init__(self, width: int = 1600, height: int = 1000):
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        self._profile = tempfile.mkdtemp(prefix="lander-chromium-")
        opts = webdriver.ChromeOptions()
        opts.binary_location = CHROMIUM
        for a in (
            "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
            "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--no-first-run", "--disable-quic",
            f"--window-size={width},{height}", f"--user-data-dir={self._profile}",
        ):  # fmt: skip
            opts.add_argument(a)
        self.driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
        # The viewport itself, exactly (the window size includes the browser's frame).
        self.driver.execute_cdp_cmd(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
        )

    def screenshot(
        self, url: str, out_png: Path, settle_s: float = 2.0, until=None, timeout_s: float = 90.0
    ) -> np.ndarray:
        """Load ``url``, wait (``until(rgb) -> bool`` on screenshots, or ``settle_s``), save.

        Returns the screenshot as an RGB uint8 array.
        """
        import cv2
        from selenium.common.exceptions import TimeoutException

        self.driver.get(url)
        t_end = time.monotonic() + timeout_s
        time.sleep(settle_s)
        rgb = None
        while True:
            try:
                self.driver.save_screenshot(str(out_png))
                rgb = cv2.cvtColor(cv2.imread(str(out_png)), cv2.COLOR_BGR2RGB)
            except TimeoutException:  # the page's main thread is busy (WebAssembly start-up)
                pass
            done = rgb is not None and (until is None or until(rgb))
            if done or time.monotonic() > t_end:
                if rgb is None:
                    raise AssertionError(f"no screenshot of {url} in {timeout_s:.0f} s")
                return rgb
            time.sleep(2.0)

    def close(self) -> None:
        """Quit the browser and remove its profile."""
        try:
            self.driver.quit()
        finally:
            shutil.rmtree(self._profile, ignore_errors=True)


# --------------------------------------------------------------------------- rerun viewer
def last_camera_frame(rrd: Path, entity: str = "/world/lander/camera/rgb") -> np.ndarray:
    """The last RGB frame of a recording's camera, decoded from its JPEG (rerun's reader)."""
    import cv2
    from rerun.chunk import RrdReader

    blobs = []
    for chunk in RrdReader(str(rrd)).stream().filter(content=entity, is_static=False):
        blobs += chunk.to_record_batch().column("EncodedImage:blob").to_pylist()
    bgr = cv2.imdecode(np.frombuffer(bytes(blobs[-1][0]), np.uint8), cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def find_image(screen_rgb: np.ndarray, image_rgb: np.ndarray) -> tuple[float, tuple]:
    """Where ``image_rgb`` appears in a screenshot at any scale: (score, (x, y, w, h)).

    The score is the best normalised cross-correlation (1 = the same pixels) over
    scales from 8 % to 100 % of the screen's width, on grey levels at half resolution.
    """
    import cv2

    screen = cv2.cvtColor(screen_rgb, cv2.COLOR_RGB2GRAY)[::2, ::2]
    img = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
    best = (-1.0, (0, 0, 0, 0))
    w = 0.08 * screen.shape[1]
    while w <= screen.shape[1]:
        h = w * img.shape[0] / img.shape[1]
        if h > screen.shape[0]:
            break
        tpl = cv2.resize(img, (int(w), int(h)), interpolation=cv2.INTER_AREA)
        res = cv2.matchTemplate(screen, tpl, cv2.TM_CCOEFF_NORMED)
        _, score, _, loc = cv2.minMaxLoc(res)
        if score > best[0]:
            best = (float(score), (2 * loc[0], 2 * loc[1], 2 * int(w), 2 * int(h)))
        w *= 1.03
    return best


def main(argv: list[str]) -> int:
    """``python tests/browser.py URL OUT.png [SECONDS]``: a screenshot for the README."""
    url, out = argv[0], Path(argv[1])
    b = Browser()
    try:
        b.screenshot(url, out, settle_s=float(argv[2]) if len(argv) > 2 else 2.0)
    finally:
        b.close()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    import sys

    raise SystemExit(main(sys.argv[1:]))
