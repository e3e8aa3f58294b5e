"""The HDA pipeline on rendered frames against the terrain's truth, and in the loop."""

import numpy as np
import pytest

from hda.config import HdaConfig
from hda.pipeline import HdaPipeline
from sim.harness.recording import HDA_DETECTIONS, HDA_MASK
from sim.harness.replay import check_recording, read_entities
from sim.harness.window import render_imaging_window
from sim.scenario import load_scenario
from sim.top_site import count_truly_safe, top_site_truly_safe
from tests.loop.conftest import fly


@pytest.fixture(scope="module")
def nominal_window():
    return render_imaging_window(load_scenario("scenarios/nominal.yaml"))


@pytest.fixture(scope="module")
def nominal_result(nominal_window):
    frames, _, _ = nominal_window
    spec = load_scenario("scenarios/nominal.yaml")
    config = HdaConfig(
        detector="labels", site_finder="distance", n_orb_features=spec.hda.sfm_features
    )
    return HdaPipeline(config).run(frames)


def test_sfm_points_lie_on_the_true_dem(nominal_window, nominal_result):
    _, built, _ = nominal_window
    P = nominal_result.diagnostics.points_W
    assert len(P) > 500
    err = np.abs(P[:, 2] - built.terrain.top_elevation(P[:, 0], P[:, 1]))
    rng = np.hypot(P[:, 0], P[:, 1])
    print(
        f"\nSfM on nominal.yaml: {len(P)} points, median {np.median(err):.2f} m, p95 {np.percentile(err, 95):.2f} m"
    )
    for lo, hi in ((0, 20), (20, 50), (50, 100), (100, 300)):
        m = (rng >= lo) & (rng < hi)
        if m.any():
            print(
                f"  {lo:>3}-{hi:<3} m from the ILS: n={m.sum():5d} median {np.median(err[m]):.2f} m p95 {np.percentile(err[m], 95):.2f} m"
            )
    assert np.median(err) <= 0.5


def test_the_hda_world_is_off_the_truth_by_the_navigation_error():
    # Why the judge moves an HDA site by the window's navigation error
    # (`sim.harness.judge.true_site_W`): SfM triangulates from the navigation poses, so
    # its points are the true ground shifted by that error. Checked against the DEM.
    bias_m = np.array([3.0, -2.0, 1.5])
    spec = load_scenario(
        "scenarios/nominal.yaml", [f"navigation.position_bias_m={bias_m.tolist()}"]
    )
    frames, built, nav_offset_W = render_imaging_window(spec)
    np.testing.assert_allclose(nav_offset_W, bias_m, atol=1e-6)
    config = HdaConfig(
        detector="labels", site_finder="distance", n_orb_features=spec.hda.sfm_features
    )
    P = HdaPipeline(config).run(frames).diagnostics.points_W
    assert len(P) > 500

    def to_dem_m(Q):
        return float(np.median(np.abs(Q[:, 2] - built.terrain.top_elevation(Q[:, 0], Q[:, 1]))))

    as_placed, moved_back = to_dem_m(P), to_dem_m(P - nav_offset_W)
    print(
        f"\nSfM with a nav bias: to the DEM {as_placed:.2f} m as placed, {moved_back:.2f} m less it"
    )
    assert moved_back <= 0.5 < 1.0 <= as_placed


def test_sfm_straight_down_the_line_of_sight_is_worse(nominal_window):
    # The design choice behind the default cross-track approach velocity (README).
    spec = load_scenario("scenarios/nominal.yaml", ["approach.velocity_mps=[7.0, 0.0, -7.0]"])
    frames, built, _ = render_imaging_window(spec)
    config = HdaConfig(
        detector="labels", site_finder="distance", n_orb_features=spec.hda.sfm_features
    )
    P = HdaPipeline(config).run(frames).diagnostics.points_W
    err = np.abs(P[:, 2] - built.terrain.top_elevation(P[:, 0], P[:, 1]))
    print(f"\nSfM along the line of sight: {len(P)} points, median {np.median(err):.2f} m")
    assert np.median(err) > 0.5


def test_top_sites_slope_matches_the_truth(nominal_window, nominal_result):
    _, built, _ = nominal_window
    sites = nominal_result.sites[:3]
    assert sites, nominal_result.reason
    for s in sites:
        truth = built.terrain.footprint(s.centre_W[0], s.centre_W[1], radius_m=s.radius_m)
        assert truth.fine, "site outside the fine terrain: the truth there is too coarse"
        assert abs(s.slope_deg - truth.slope_deg) <= 2.0, (s.centre_W, s.slope_deg, truth.slope_deg)


# Measured on the corrected truth (exact shadows, UNKNOWN beyond the fine terrain;
# README, Results); floors just below the measurements. The truth-label HDA lost sites to
# the exact shadows: where shadow covers more of the ground (SHADOW is a hazard, as in the
# paper), the free regions break up into pieces smaller than the VFDE, and in the seeds
# where no candidate passes the HDA flies to the ILS. Measured 14 / 20 top sites truly safe
# (19 on the former truth) and 8 / 10 landings (10 before).
# With the second looks (hda.second_looks, 2026-12-15): labels 18 / 20, network 15 / 20.
# With the scenarios' two image terms in J (hda.shading; 2026-12-22): network 18 / 20 (the
# paper's J 15), labels 18 / 20 either way; the same on the flown frames (2026-12-25).
NETWORK_TOP_SITE_SAFE_OF_20 = 17  # measured 18
PAPER_J_TOP_SITE_SAFE_OF_20 = 14  # measured 15
LABELS_TOP_SITE_SAFE_OF_20 = 17  # measured 18 (14 before the second looks)
LABELS_LANDED_OF_10 = 7  # measured 8


# The network with the paper's J (the image terms the shipped scenarios add, off).
PAPER_J = ("network_paper_j", {"detector": "network", "shading_weight": 0.0, "dark_weight": 0.0})


def test_labels_top_site_on_hazardous_is_truly_safe():
    assert top_site_truly_safe(1, "labels")["labels"]


@pytest.mark.slow
def test_labels_top_site_truly_safe_for_most_of_20_seeds():
    runs = [top_site_truly_safe(k, "labels", "classical", "network", PAPER_J) for k in range(20)]
    n = {d: sum(r[d] for r in runs) for d in runs[0]}
    print(f"\ntop site truly safe on hazardous.yaml (of 20): {n}")
    assert n["labels"] >= LABELS_TOP_SITE_SAFE_OF_20
    assert n["network"] >= NETWORK_TOP_SITE_SAFE_OF_20
    assert n["network_paper_j"] >= PAPER_J_TOP_SITE_SAFE_OF_20


# low_sun.yaml (8 deg sun), with the second looks and the image terms (2026-12-22):
# labels 19 / 20 (17 with the paper's J), network 17 / 20 (17 with the paper's J); on the
# flown frames (2026-12-25): labels 19, network 17, the network with the paper's J 19.
LOW_SUN_TOP_SITE_SAFE_OF_20 = {"labels": 18, "network": 16, "network_paper_j": 16}


@pytest.mark.slow
def test_low_sun_top_site_truly_safe_for_most_of_20_seeds():
    runs = [
        top_site_truly_safe(k, "labels", "network", PAPER_J, scenario="scenarios/low_sun.yaml")
        for k in range(20)
    ]
    n = {d: sum(r[d] for r in runs) for d in runs[0]}
    print(f"\ntop site truly safe on low_sun.yaml (of 20): {n}")
    for detector, floor in LOW_SUN_TOP_SITE_SAFE_OF_20.items():
        assert n[detector] >= floor, detector


# paper.yaml (the paper's 2592 x 1944 camera, quadtree_regions), second looks, the image
# terms (2026-12-22): network 16 / 20, with the paper's J 16; 2026-12-24: network 17, the
# network of the paper's camera on the full frame (hda/models/full_res) 18; on the flown
# frames (2026-12-25): network 18, the paper's J 17, full frame 18.
PAPER_TOP_SITE_SAFE_OF_20 = {"network": 15, "network_paper_j": 15, "network_full_res": 17}
FULL_RES = (
    "network_full_res",
    {"detector": "network", "network_model": "hda/models/full_res/hazard_mnv2.onnx"},
)


@pytest.mark.slow
def test_paper_top_site_truly_safe_for_most_of_20_seeds():
    runs = [
        top_site_truly_safe(k, "network", PAPER_J, FULL_RES, scenario="scenarios/paper.yaml")
        for k in range(20)
    ]
    n = {d: sum(r[d] for r in runs) for d in runs[0]}
    print(f"\ntop site truly safe on paper.yaml (of 20): {n}")
    for variant, floor in PAPER_TOP_SITE_SAFE_OF_20.items():
        assert n[variant] >= floor, variant


def test_hda_lands_on_its_site_on_hazardous_and_records_it(tmp_path):
    s = fly("scenarios/hazardous.yaml", "hda.detector=labels", out=tmp_path)
    assert s["site"]["flown_to"] == "site" and s["hda"]["sites"]
    assert s["success"], s["failure_modes"]
    assert check_recording(tmp_path / "run.rrd", hda=True) == []


@pytest.mark.slow
def test_hda_lands_on_hazardous_for_most_of_10_seeds():
    ok = [
        fly("scenarios/hazardous.yaml", "hda.detector=labels", f"seed={k}")["success"]
        for k in range(10)
    ]
    print(f"\nHDA (labels) on hazardous.yaml: {sum(ok)}/10 landed")
    assert sum(ok) >= LABELS_LANDED_OF_10


def test_network_lands_on_hazardous_and_records_its_mask_and_boxes(tmp_path):
    s = fly("scenarios/hazardous.yaml", "hda.detector=network", out=tmp_path)
    assert s["site"]["flown_to"] == "site" and s["hda"]["sites"], s["hda"]["reason"]
    assert s["success"], s["failure_modes"]
    assert s["site"]["distance_from_ils_m"] > 5.0  # off the boulder on the ILS
    assert check_recording(tmp_path / "run.rrd", hda=True) == []
    ents = read_entities(tmp_path / "run.rrd")
    assert "SegmentationImage:buffer" in ents[HDA_MASK]["components"]
    boxes = ents[HDA_DETECTIONS]
    assert {"Boxes2D:half_sizes", "Boxes2D:class_ids"} <= boxes["components"], boxes


@pytest.mark.slow
def test_network_lands_on_hazardous_for_8_of_10_seeds():
    runs = [
        fly("scenarios/hazardous.yaml", "hda.detector=network", "hda.latency_s=3.0", f"seed={k}")
        for k in range(10)
    ]
    ok = [r["success"] for r in runs]
    why = [r["failure_modes"] for r in runs if not r["success"]]
    print(f"\nHDA (network) on hazardous.yaml: {sum(ok)}/10 landed; failures {why}")
    assert sum(ok) >= 8


def test_no_frames_gives_a_reason_and_the_loop_keeps_the_ils():
    s = fly(
        "scenarios/benign.yaml",
        "hda.selector=hda",
        "faults.drop_frames=[0, 1, 2]",
        "camera.width_px=320",
        "camera.height_px=240",
    )
    assert s["hda"]["frames"]["delivered"] == 0 and s["hda"]["reason"]
    assert s["site"]["flown_to"] == "ils" and "no_safe_site" in s["failure_modes"]
    assert any(e["event"] == "no_site" for e in s["events"])


# The image terms' weights on seeds the top-site figures above do not count: the paper's J
# beside the shipped 0.5 / 0.5 and the plateau's ends (README, "Why top sites fail").
IMAGE_TERM_WEIGHTS = (0.25, 0.5, 1.0)


@pytest.mark.slow
def test_image_terms_rank_safer_sites_on_other_seeds_over_a_plateau_of_weights():
    variants = [PAPER_J] + [
        (f"network_w{w}", {"detector": "network", "shading_weight": w, "dark_weight": w})
        for w in IMAGE_TERM_WEIGHTS
    ]
    n = count_truly_safe("scenarios/hazardous.yaml", range(20, 60), *variants)
    m = count_truly_safe("scenarios/low_sun.yaml", range(20, 40), *variants)
    print(f"\ntop site truly safe, hazardous.yaml seeds 20-59 (of 40): {n}")
    print(f"top site truly safe, low_sun.yaml seeds 20-39 (of 20): {m}")
    for w in IMAGE_TERM_WEIGHTS:
        name = f"network_w{w}"
        assert n[name] + m[name] >= n["network_paper_j"] + m["network_paper_j"], name


def test_the_window_alone_renders_the_closed_loops_frames_bit_for_bit(monkeypatch):
    # `lander sites` and the top-site figures render the imaging window open loop; they
    # judge what `lander mc` flies only if its frames are the flown ones: the same
    # control steps, navigation draws and truth dispersions (here a thrust error).
    from sim.campaign.dispersions import sample_run, truth_of
    from sim.harness.runner import run_one
    from sim.selectors import HdaSelector

    spec = load_scenario(
        "scenarios/hazardous.yaml",
        [
            "camera.width_px=320",
            "camera.height_px=240",
            "sim.record=false",
            "hda.selector=perfect_perception",
            "dispersions.thrust_error_sigma=0.03",
        ],
    )
    run_spec, values, terrain_seed = sample_run(spec, 0, 3)
    truth = truth_of(spec, values)
    assert truth["thrust_scale"] != 1.0
    flown = []
    select = HdaSelector.select

    def seen(self, frames, reachable):
        flown.extend(frames)
        return select(self, frames, reachable)

    monkeypatch.setattr(HdaSelector, "select", seen)
    run_one(run_spec, 3, None, terrain_seed, truth)
    frames, _, nav_offset_W = render_imaging_window(run_spec, 3, terrain_seed, truth)
    assert len(frames) == len(flown) == 3
    for a, b in zip(flown, frames, strict=True):
        assert a.t_s == b.t_s
        np.testing.assert_array_equal(a.r_W, b.r_W)
        np.testing.assert_array_equal(a.R_WC, b.R_WC)
        np.testing.assert_array_equal(a.image, b.image)
    assert np.linalg.norm(nav_offset_W) > 0.01  # the run's drawn navigation bias
