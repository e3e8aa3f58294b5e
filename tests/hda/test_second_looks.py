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
