"""The site relief term (hda.relief): ortho patches against a camera whose geometry is
known, the network's input, and the term in J."""

from dataclasses import replace

import numpy as np
import pytest

from hda.config import HdaConfig
from hda.footprint import look_at_R_WC
from hda.pipeline import HdaPipeline
from hda.relief import PATCH_HALF_M, PATCH_PX, network_input, ortho_patches, p_unsafe

# A nadir camera 100 m over level ground, f = 1000 px: 0.1 m per pixel, image x along W's
# x and image down along W's -y (the camera's up is +y).
F_PX, W_PX, H_PX = 1000.0, 400, 300
CX, CY = W_PX / 2 - 0.5, H_PX / 2 - 0.5
K = np.array([[F_PX, 0, CX], [0, F_PX, CY], [0, 0, 1]])
R_WC = look_at_R_WC((0.0, 0.0, 100.0), (0.0, 0.0, 0.0), up_W=(0.0, 1.0, 0.0))
R_W = np.array([0.0, 0.0, 100.0])


def ramp_image(axis: int) -> np.ndarray:
    """RGB image whose value is the pixel's u (axis 1) or v (axis 0) over 2."""
    vv, uu = np.mgrid[0:H_PX, 0:W_PX].astype(float)
    value = (uu if axis == 1 else vv) / 2.0
    return np.repeat(np.round(value).astype(np.uint8)[..., None], 3, axis=2)


def test_an_ortho_patch_samples_the_ground_north_up_on_the_sites_height():
    """Column j of a patch lies at x = x0 - 6 + 12 j / 47 m, row i at y = y0 + 6 - 12 i /
    47 m: on this camera at u = cx + 10 x and v = cy - 10 y pixels (ground 100 m down)."""
    centre = np.array([3.0, -2.0, 0.0])
    g = np.linspace(-PATCH_HALF_M, PATCH_HALF_M, PATCH_PX)
    u_expected = CX + 10.0 * (centre[0] + g)  # per column
    v_expected = CY - 10.0 * (centre[1] - g)  # per row: y falls down the rows
    for axis, expected in ((1, u_expected[None, :]), (0, v_expected[:, None])):
        patches, whole = ortho_patches(ramp_image(axis), centre[None], K, R_WC, R_W)
        assert patches.shape == (1, PATCH_PX, PATCH_PX, 3) and whole[0]
        got = patches[0, ..., 0].astype(float)
        assert np.abs(got - np.broadcast_to(expected / 2.0, got.shape)).max() <= 1.0
    # A site 10 m higher is 90 m from the camera: the same patch covers 1/0.9 as many px.
    high = np.array([[0.0, 0.0, 10.0]])
    patches, _ = ortho_patches(ramp_image(1), high, K, R_WC, R_W)
    span_px = 2.0 * (patches[0, 0, -1, 0] - patches[0, 0, 0, 0])
    assert span_px == pytest.approx(2 * PATCH_HALF_M * F_PX / 90.0, abs=2.0)


def test_a_patch_off_the_frame_is_not_whole():
    patches, whole = ortho_patches(ramp_image(1), [[0.0, 0.0, 0.0], [18.0, 0.0, 0.0]], K,
                                   R_WC, R_W)  # fmt: skip
    assert whole.tolist() == [True, False]  # 18 + 6 m is 240 px right of the centre: off
    assert (patches[1, :, -1] == 255).all()  # off the image: the border value


def test_the_input_is_the_brightness_over_its_median():
    flat = np.full((2, PATCH_PX, PATCH_PX, 3), 90, np.uint8)
    flat[1] = 180  # twice the exposure
    x = network_input(flat)
    assert x.shape == (2, 1, PATCH_PX, PATCH_PX) and x.dtype == np.float32
    assert np.abs(x).max() == 0.0
    spot = np.full((1, PATCH_PX, PATCH_PX, 3), 100, np.uint8)
    spot[0, :4, :4] = 50  # a dark corner, outside the median's disc
    assert network_input(spot)[0, 0, 0, 0] == pytest.approx(-0.5)


def test_the_shipped_model_sees_a_shadowed_disc_as_less_safe_than_even_ground():
    """Even ground against the same ground with a long dark shadow across the disc (what a
    boulder or a crater rim throws): the network's P(unsafe) is a probability, and higher."""
    rng = np.random.default_rng(0)
    even = np.clip(rng.normal(110, 6, (PATCH_PX, PATCH_PX)), 0, 255)
    shadow = even.copy()
    shadow[18:30, 10:40] *= 0.15
    patches = np.repeat(np.stack([even, shadow]).astype(np.uint8)[..., None], 3, axis=3)
    p = p_unsafe(patches)
    assert p.shape == (2,) and np.all((p >= 0) & (p <= 1))
    assert p[1] > p[0] + 0.2


def test_the_relief_term_enters_j_with_its_weight(approach):
    base = HdaConfig(site_finder="quadtree", n_orb_features=4000)
    assert base.relief_weight == 0.0  # the paper's J
    plain = HdaPipeline(base).run(approach)
    relief = HdaPipeline(replace(base, relief_weight=2.0)).run(approach)
    assert plain.sites and relief.sites
    assert all("relief" not in s.cost_terms for s in plain.sites)
    ref = approach[-1]
    by_px = {s.centre_px: s for s in plain.sites}
    n_whole = 0
    for s in relief.sites:
        patch, whole = ortho_patches(ref.image, [s.centre_W], ref.K, ref.R_WC, ref.r_W)
        p = p_unsafe(patch)[0] if whole[0] else 1.0  # a patch off the frame: unseen, P = 1
        n_whole += int(whole[0])
        assert s.cost_terms["relief"] == pytest.approx(2.0 * p, abs=1e-6)
        assert s.cost_J == pytest.approx(sum(s.cost_terms.values()))
        if s.centre_px in by_px:
            assert s.cost_J == pytest.approx(by_px[s.centre_px].cost_J + 2.0 * p)
    assert n_whole > 0
    with pytest.raises(ValueError, match="relief_weight"):
        HdaConfig(relief_weight=-1.0)
