"""The shading spread and dark share of a site (hda.shading) against images whose answer
is known."""

from dataclasses import replace

import numpy as np
import pytest

from hda.config import HdaConfig
from hda.footprint import look_at_R_WC
from hda.pipeline import HdaPipeline
from hda.shading import DARK_LEVEL, site_shading

# A nadir camera 100 m over level ground, f = 1000 px: 0.1 m per pixel, so a 5 m disc
# about the point under the camera is a circle of 50 px about the principal point.
F_PX, W_PX, H_PX = 1000.0, 400, 300
K = np.array([[F_PX, 0, W_PX / 2 - 0.5], [0, F_PX, H_PX / 2 - 0.5], [0, 0, 1]])
R_WC = look_at_R_WC((0.0, 0.0, 100.0), (0.0, 0.0, 0.0), up_W=(0.0, 1.0, 0.0))
R_W = np.array([0.0, 0.0, 100.0])
UP = np.array([0.0, 0.0, 1.0])


def spread(gray, centre=(0.0, 0.0, 0.0), radius_m=5.0, blur_m=0.2):
    return site_shading(gray, np.array(centre), UP, radius_m, K, R_WC, R_W, blur_m).spread


def test_evenly_lit_ground_has_no_spread():
    assert spread(np.full((H_PX, W_PX), 120.0, np.float32)) == pytest.approx(0.0, abs=1e-6)


def test_a_dark_part_of_the_disc_spreads_it_by_its_contrast():
    """A third of the disc (u < centre - 17 px) at 60 against 100 elsewhere: the 5th
    percentile is 60, the 95th and the median 100, so the spread is 0.4 (the 0.2 m blur
    softens only a 1 px band about the edge)."""
    gray = np.full((H_PX, W_PX), 100.0, np.float32)
    uu = np.arange(W_PX)[None, :].repeat(H_PX, 0)
    gray[uu < W_PX / 2 - 0.5 - 17] = 60.0
    # The share of the disc on the dark side, computed here from the circle's geometry.
    d = 17.0 / 50.0
    dark_share = (np.arccos(d) - d * np.sqrt(1 - d * d)) / np.pi
    assert 0.2 < dark_share < 0.35  # between the 5th percentile and the median
    assert spread(gray) == pytest.approx(0.4, abs=0.01)


def test_the_disc_is_where_the_site_is_and_off_the_image_gives_nan():
    gray = np.full((H_PX, W_PX), 100.0, np.float32)
    gray[:, : W_PX // 2] = 50.0  # all dark left of the principal point
    left, right = (-10.0, 0.0, 0.0), (10.0, 0.0, 0.0)  # 100 px either side (x is image u)
    u_left = (K @ (R_WC.T @ (np.array(left) - R_W)))[0] / (R_WC.T @ (np.array(left) - R_W))[2]
    assert u_left < W_PX / 2  # the world-to-image direction the test relies on
    assert spread(gray, left) == pytest.approx(0.0, abs=1e-6)
    assert spread(gray, right) == pytest.approx(0.0, abs=1e-6)
    assert np.isnan(spread(gray, (500.0, 0.0, 0.0)))


def test_the_dark_share_counts_small_shadows_inside_the_disc():
    """2 x 2 px specks at 30 on ground at 100, on a grid inside the 50 px circle of the
    disc and outside it (none near its edge): the share is the specks' pixels inside over the circle's area
    (the disc's 48-gon is within 0.3 % of it), and the low-pass does not wash them out."""
    gray = np.full((H_PX, W_PX), 100.0, np.float32)
    cu, cv = W_PX / 2 - 0.5, H_PX / 2 - 0.5
    n_inside = 0
    for du in range(-60, 61, 8):
        for dv in range(-60, 61, 8):
            u0, v0 = int(cu + du), int(cv + dv)
            r_px = np.hypot(u0 + 0.5 - cu, v0 + 0.5 - cv)
            if 44 < r_px < 56:
                continue  # every speck clearly inside or outside the circle
            gray[v0 : v0 + 2, u0 : u0 + 2] = 30.0
            n_inside += 4 * (r_px < 50)
    seen = site_shading(gray, np.zeros(3), UP, 5.0, K, R_WC, R_W, blur_m=2.0)
    assert 30.0 < DARK_LEVEL * 100.0  # the specks are dark, the ground is not
    assert seen.dark_fraction == pytest.approx(n_inside / (np.pi * 50.0**2), rel=0.02)
    assert seen.spread == pytest.approx(0.0, abs=0.05)  # 2 m blur: specks average out
    even = site_shading(np.full((H_PX, W_PX), 100.0, np.float32), np.zeros(3), UP, 5.0, K,
                        R_WC, R_W)  # fmt: skip
    assert even.dark_fraction == 0.0 and even.spread == pytest.approx(0.0, abs=1e-6)
    off = site_shading(gray, np.array([500.0, 0.0, 0.0]), UP, 5.0, K, R_WC, R_W)
    assert np.isnan(off.dark_fraction) and np.isnan(off.spread)


def test_the_image_terms_enter_j_and_weights_zero_are_the_papers_j(approach):
    paper_config = HdaConfig(site_finder="quadtree", n_orb_features=4000)
    assert paper_config.shading_weight == paper_config.dark_weight == 0.0  # the paper's J
    config = replace(paper_config, shading_weight=0.5, dark_weight=0.5)
    shaded = HdaPipeline(config).run(approach)
    paper = HdaPipeline(paper_config).run(approach)
    assert shaded.sites and paper.sites
    for s in shaded.sites:
        assert set(s.cost_terms) == {"area", "slope", "roughness", "shading", "dark"}
        assert s.cost_terms["shading"] >= 0 and s.cost_terms["dark"] >= 0
        assert s.cost_J == pytest.approx(sum(s.cost_terms.values()))
    assert all(set(s.cost_terms) == {"area", "slope", "roughness"} for s in paper.sites)
    # The same site costs the paper's J plus its two image terms.
    by_px = {s.centre_px: s for s in paper.sites}
    common = [s for s in shaded.sites if s.centre_px in by_px]
    assert common
    for s in common:
        extra = s.cost_terms["shading"] + s.cost_terms["dark"]
        assert s.cost_J == pytest.approx(by_px[s.centre_px].cost_J + extra)
    assert any(s.cost_terms["shading"] > 0 for s in common)
    twice = HdaPipeline(replace(config, shading_weight=1.0, dark_weight=1.0)).run(approach)
    by_px2 = {s.centre_px: s for s in twice.sites}
    for s in common:
        if s.centre_px in by_px2:
            for name in ("shading", "dark"):
                t = by_px2[s.centre_px].cost_terms[name]
                assert t == pytest.approx(2 * s.cost_terms[name])
