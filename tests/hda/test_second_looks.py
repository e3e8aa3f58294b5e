"""The pipeline's second looks (`HdaConfig.second_looks`) when the strict pass finds nothing."""

from dataclasses import replace

import numpy as np
import pytest

from hda import labels as L
from hda.config import HdaConfig
from hda.pipeline import HdaPipeline

STRICT = HdaConfig(second_looks=())


def _relabelled(frames, paint):
    """The frames with their truth labels changed by paint(labels) (a copy)."""
    out = []
    for f in frames:
        lab = f.labels.copy()
        paint(lab)
        out.append(replace(f, labels=lab))
    return out


def _shadow_stripes(lab, period_px=24, width_px=6):
    """Shadow stripes across the safe ground: no VFDE-sized region is left free of them."""
    safe = lab == L.SAFE
    stripes = np.zeros_like(safe)
    stripes[:, (np.arange(lab.shape[1]) % period_px) < width_px] = True
    stripes[(np.arange(lab.shape[0]) % period_px) < width_px, :] = True
    lab[safe & stripes] = L.SHADOW


def test_shadow_is_verified_by_geometry_when_the_strict_pass_finds_nothing(approach, terrain):
    frames = _relabelled(approach, _shadow_stripes)
    strict = HdaPipeline(STRICT).run(frames)
    assert not strict.sites and "VFDE" in strict.reason and strict.second_look is None
    res = HdaPipeline(HdaConfig()).run(frames)
    assert res.sites and res.second_look == "shadow_verified" and res.reason is None
    for s in res.sites:  # vetted: a whole VFDE, flat and smooth, off the rocks
        assert 2 * s.radius_m >= 10.0 and s.slope_deg <= 10 and s.roughness_rms_m <= 0.3
        d = np.hypot(terrain.rocks[:, 0] - s.centre_W[0], terrain.rocks[:, 1] - s.centre_W[1])
        assert np.all(d - terrain.rocks[:, 2] > 5.0 - 0.5)


def test_least_bad_accepts_smaller_vetted_regions_only_as_the_last_look(approach):
    pipe = HdaPipeline(HdaConfig())
    # The smallest VFDE extent over the frame, px (the finders' prefilter is 0.8 of it).
    px = pipe.min_size_px(approach[-1], approach[-1].labels.shape) / 0.8

    def rock_grid(lab, period=int(1.6 * px)):  # free cells of about 7.5 m: under a VFDE
        grid = np.zeros(lab.shape, bool)
        grid[:, (np.arange(lab.shape[1]) % period) < 2] = True
        grid[(np.arange(lab.shape[0]) % period) < 2, :] = True
        lab[grid] = L.ROCK

    frames = _relabelled(approach, rock_grid)
    res = pipe.run(frames)
    assert res.second_look == "least_bad" and res.sites
    assert all(6.0 <= 2 * s.radius_m < 10.0 for s in res.sites)
    only_shadow = HdaPipeline(HdaConfig(second_looks=("shadow_verified",))).run(frames)
    assert not only_shadow.sites and "shadow_verified: " in only_shadow.reason


def test_second_looks_are_checked():
    with pytest.raises(ValueError, match="second_looks"):
        HdaConfig(second_looks=("second_opinion",))
    with pytest.raises(ValueError, match="least_bad_diameter_m"):
        HdaConfig(least_bad_diameter_m=12.0)


def _ground_area_m2(frame, u0, v0, u1, v1):
    """Area on z = 0 of the pixel rectangle [u0, u1] x [v0, v1] (its corners' rays cut
    with the ground, shoelace formula): independent of the pipeline's footprint model."""
    corners = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], float)
    rays_W = (frame.R_WC @ np.linalg.solve(frame.K, np.c_[corners, np.ones(4)].T)).T
    g = frame.r_W[None, :2] - frame.r_W[2] / rays_W[:, 2:3] * rays_W[:, :2]
    x, y = g[:, 0], g[:, 1]
    return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))


def test_small_shadow_regions_are_found_by_their_area_on_the_ground(approach):
    ref = approach[-1]
    h, w = ref.labels.shape
    uc, vc = w // 2, h // 2
    region = np.zeros((h, w), bool)
    region[vc : vc + 5, uc : uc + 5] = True  # 25 px
    region[vc + 5, uc + 5] = True  # touches it at a corner: the same region (8-connected)
    region[vc - 60 : vc - 20, uc - 60 : uc - 20] = True  # 1600 px
    small_m2 = _ground_area_m2(ref, uc - 0.5, vc - 0.5, uc + 5.5, vc + 5.5)
    large_m2 = _ground_area_m2(ref, uc - 60.5, vc - 60.5, uc - 19.5, vc - 19.5)
    assert 0.5 < small_m2 < 3.0 and large_m2 > 40 * small_m2
    pipe = HdaPipeline(HdaConfig())
    small = pipe.small_regions(region, ref, np.sqrt(small_m2 * large_m2))
    assert small.sum() == 26 and small[vc : vc + 6, uc : uc + 6].sum() == 26
    assert not pipe.small_regions(region, ref, 0.5 * small_m2).any()
    assert pipe.small_regions(region, ref, 2 * large_m2).sum() == region.sum()


def test_a_small_shadow_stays_a_hazard_in_the_second_looks(approach):
    """A rock too small for the detector casts a shadow of a few square metres: with
    shadow_blob_max_m2 the second looks keep it out of the sites, without it the site
    sits on it."""
    frames = _relabelled(approach, _shadow_stripes)
    before = HdaPipeline(HdaConfig()).run(frames)
    assert before.second_look == "shadow_verified" and before.sites
    top = before.sites[0]
    u, v = (int(round(c)) for c in top.centre_px)

    def blob(lab):  # a 6 x 6 px shadow (about 2 m^2) at the top site's centre, apart
        ring = lab[v - 7 : v + 7, u - 7 : u + 7]  # from the stripes
        ring[ring == L.SHADOW] = L.SAFE
        lab[v - 3 : v + 3, u - 3 : u + 3] = L.SHADOW

    frames = [*frames[:-1], _relabelled(frames[-1:], blob)[0]]  # the reference frame
    ignored = HdaPipeline(HdaConfig()).run(frames)
    assert np.allclose(ignored.sites[0].centre_W, top.centre_W, atol=0.5)
    kept = HdaPipeline(HdaConfig(shadow_blob_max_m2=5.0)).run(frames)
    assert kept.second_look == "shadow_verified" and kept.sites
    for s in kept.sites:  # no disc of a site holds the shadow
        assert np.hypot(*(s.centre_W[:2] - top.centre_W[:2])) > 5.0
    with pytest.raises(ValueError, match="shadow_blob_max_m2"):
        HdaConfig(shadow_blob_max_m2=-1.0)
