"""The HDA pipeline end to end on synthetic frames, and its handling of bad input."""

from dataclasses import replace

import numpy as np
import pytest

from hda import labels as L
from hda.config import HdaConfig
from hda.detectors import ClassicalDetector, LabelsDetector, NetworkDetector
from hda.pipeline import STAGES, HdaPipeline

# The quadtree and 4000 ORB features: what these tests were written against (the
# defaults, `HdaConfig`'s and the scenarios', are the distance transform and 12000).
PAPER = dict(site_finder="quadtree", n_orb_features=4000)


@pytest.fixture(scope="module")
def pipe():
    return HdaPipeline(HdaConfig(**PAPER))


@pytest.mark.parametrize("finder", ["quadtree", "distance"])
def test_sites_are_ranked_valid_and_off_rocks(approach, terrain, finder):
    res = HdaPipeline(HdaConfig(site_finder=finder, n_orb_features=4000)).run(approach)
    assert res.reason is None and len(res.sites) >= 1
    assert [s.rank for s in res.sites] == list(range(1, len(res.sites) + 1))
    J = [s.cost_J for s in res.sites]
    assert J == sorted(J)
    for s in res.sites:
        # The default roughness measure is the RMS plane residual (HdaConfig docstring).
        assert s.slope_deg <= 10 and s.roughness_rms_m <= 0.3 and 2 * s.radius_m >= 10.0
        assert s.cost_J == pytest.approx(sum(s.cost_terms.values()))
        # The site centre is on the true surface, and no rock is within the VFDE radius.
        z = terrain.height_at(s.centre_W[0], s.centre_W[1])
        assert abs(s.centre_W[2] - z) < 1.0
        d = np.hypot(terrain.rocks[:, 0] - s.centre_W[0], terrain.rocks[:, 1] - s.centre_W[1])
        assert np.all(d - terrain.rocks[:, 2] > 5.0 - 0.5)
    assert set(STAGES) <= set(res.timings_s)
    assert res.diagnostics.mask.shape == approach[-1].image.shape[:2]


def test_sites_beyond_the_divert_range_are_dropped(approach):
    everywhere = HdaPipeline(HdaConfig(**PAPER)).run(approach)
    far_m = [float(np.hypot(*s.centre_W[:2])) for s in everywhere.sites]
    assert len(far_m) >= 2 and max(far_m) > min(far_m)
    cut_m = (max(far_m) + min(far_m)) / 2
    near = HdaPipeline(HdaConfig(max_divert_m=cut_m, **PAPER)).run(approach)
    kept_m = [float(np.hypot(*s.centre_W[:2])) for s in near.sites]
    assert kept_m and max(kept_m) <= cut_m
    # The near sites of the first run stay (the far ones freed their places in max_sites).
    assert {round(d, 6) for d in far_m if d <= cut_m} <= {round(d, 6) for d in kept_m}
    none = HdaPipeline(HdaConfig(max_divert_m=1.0, second_looks=(), **PAPER))
    res = none.run(approach)
    assert not res.sites and "beyond the divert range" in res.reason


def test_reachability_drops_and_costs(approach):
    base = HdaPipeline(HdaConfig(fuel_weight_per_kg=0.01, **PAPER))

    def reachable(site_W):
        return bool(site_W[1] > 0), float(np.hypot(*site_W[:2]))

    res = base.run(approach, reachable=reachable)
    assert res.sites and all(s.centre_W[1] > 0 for s in res.sites)
    for s in res.sites:
        assert s.cost_terms["fuel"] == pytest.approx(0.01 * s.propellant_kg)

    def broken(site_W):
        raise RuntimeError("solver died")

    res = base.run(approach, reachable=broken)
    assert not res.sites and "unreachable" in res.reason


def bad_cases(frames):
    f = frames[-1]
    nan_pose = replace(f, r_W=np.array([np.nan, 0, 400.0]))
    return {
        "no frames": [],
        "None": None,
        "one frame": [f],
        "wrong shape": [f, replace(f, image=f.image[:, :, 0])],
        "NaN pose": [frames[0], nan_pose],
        "not a rotation": [frames[0], replace(f, R_WC=2 * f.R_WC)],
        "all hazard": [frames[0], replace(f, labels=np.full_like(f.labels, L.ROCK))],
        "no labels": [frames[0], replace(f, labels=None)],
        "blank images": [replace(g, image=np.zeros_like(g.image)) for g in frames],
    }


@pytest.mark.parametrize(
    "case",
    [
        "no frames",
        "None",
        "one frame",
        "wrong shape",
        "NaN pose",
        "not a rotation",
        "all hazard",
        "no labels",
        "blank images",
    ],
)
def test_bad_input_gives_reason(approach, pipe, case):
    res = pipe.run(bad_cases(approach)[case])
    assert res.sites == () and isinstance(res.reason, str) and res.reason
    assert "total" in res.timings_s


def test_detectors(approach):
    f = approach[-1]
    np.testing.assert_array_equal(LabelsDetector().detect(f), f.labels)
    cm = ClassicalDetector().detect(f)
    assert cm.shape == f.labels.shape and cm.dtype == np.uint8
    rock = f.labels == L.ROCK
    hz = cm != L.SAFE
    # The baseline finds a good part of the rocks without flagging most of the image.
    assert (hz & rock).sum() > 0.3 * rock.sum()
    assert hz.mean() < 0.3
    with pytest.raises(FileNotFoundError, match="model"):
        NetworkDetector("/nonexistent/hazard.onnx")


def test_classical_pipeline_runs(approach):
    res = HdaPipeline(HdaConfig(detector="classical", **PAPER)).run(approach)
    assert res.sites or res.reason


def test_mask_dilation_grows_by_margin(approach):
    f = approach[-1]
    m0 = HdaPipeline(HdaConfig(safety_margin_m=0.0)).dilate(f.labels > 0, f)
    m1 = HdaPipeline(HdaConfig(safety_margin_m=1.0)).dilate(f.labels > 0, f)
    assert m1.sum() > m0.sum() and (m0 <= m1).all()


def test_bench_table(approach):
    from hda.bench import bench_hda, format_table

    d = bench_hda(n_runs=2, frames=approach, config=HdaConfig(**PAPER), warmup=0)
    t = format_table(d)
    for s in STAGES:
        assert s in t
    assert d["stages"]["total"]["mean_s"] > 0


def test_bench_quadtree_shifts(approach):
    from hda.bench import bench_quadtree_shifts

    rows, hazard = bench_quadtree_shifts(approach, shifts=(1, 4), n_runs=1)
    assert [r[:2] for r in rows] == [(1, 1), (4, 16)]
    assert 0.0 < hazard < 1.0
    assert rows[1][3] >= 1  # this window has free area: the pooled grids find some
    assert all(r[2] > 0 for r in rows)


def test_paper_table1_stands_beside_ours_with_the_ratio():
    from hda.bench import PAPER_TABLE1_MS, format_paper_table1

    text = format_paper_table1(network_ms=80.0, mask_quadtree_ms=4.0)
    lines = text.splitlines()
    assert len(lines) == 4
    assert PAPER_TABLE1_MS["nn_xeon_k6000"] == 3223.0  # DESIGN.md section 4
    assert "3223.0" in lines[1] and "80.0" in lines[1] and "40.3x" in lines[1]  # 3223 / 80
    assert "2867.0" in lines[2] and "35.8x" in lines[2]
    assert "100.0" in lines[3] and "4.0" in lines[3] and "25.0x" in lines[3]
