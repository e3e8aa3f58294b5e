"""Why the network HDA's ranked sites fail the truth: relief, not rocks (slow).

Every site the pipeline ranks on `hazardous.yaml` seeds 0 to 19 (`max_sites` lifted) is
held against the footprint truth; the unsafe ones are split by what fails them, and the
site measures the HDA has (the SfM plane residual, the shading spread) are compared on
safe and unsafe sites. README ("Why top sites fail") quotes what this prints.
"""

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from hda import labels as L
from hda.pipeline import HdaPipeline
from hda.shading import SHADING_REF
from sim.harness.window import render_imaging_window
from sim.scenario import load_scenario
from sim.seeding import run_streams
from sim.selectors import HdaSelector
from sim.world.labels import TruthLabeller
from sim.world.terrain import build_terrain
from sim.world.truth import safety_map as truth_safety_map


def ranked_sites_against_truth(seed: int) -> list[dict]:
    spec = load_scenario("scenarios/hazardous.yaml", [f"seed={seed}"])
    frames, built, _ = render_imaging_window(spec)
    # Every site, and the shading term computed (weight 1: the term is the spread over
    # SHADING_REF); the order of the sites does not matter here.
    config = replace(
        HdaSelector.pipeline_config(spec), max_sites=None, shading_weight=1.0, shading_blur_m=0.5
    )
    res = HdaPipeline(config).run(frames)
    out = []
    for s in res.sites:
        c = np.asarray(s.centre_W)
        truth = built.terrain.footprint(c[0], c[1], radius_m=config.vfde_m / 2)
        out.append(
            dict(
                safe=truth.is_safe(),
                relief=truth.relief_m > 0.3,
                relief_m=truth.relief_m,
                rock=truth.rock_max_height_m > 0.3,
                roughness_rms_m=s.roughness_rms_m,
                shading=s.cost_terms["shading"] * SHADING_REF,
            )
        )
    return out


@pytest.mark.slow
def test_unsafe_ranked_sites_fail_on_relief_that_shading_sees_and_sfm_does_not():
    sites = [s for k in range(20) for s in ranked_sites_against_truth(k)]
    unsafe = [s for s in sites if not s["safe"]]
    safe = [s for s in sites if s["safe"]]
    assert len(unsafe) >= 10 and len(safe) >= 10

    def median(group, key):
        return float(np.nanmedian([s[key] for s in group]))

    n_relief = sum(s["relief"] for s in unsafe)
    relief_q_m = np.percentile([s["relief_m"] for s in unsafe if s["relief"]], (25, 75))
    n_rock = sum(s["rock"] for s in unsafe)
    print(
        f"\n{len(sites)} ranked sites, {len(unsafe)} not truly safe: {n_relief} on relief "
        f"over 0.3 m (quartiles {relief_q_m[0]:.2f} to {relief_q_m[1]:.2f} m), {n_rock} on a "
        f"rock over 0.3 m; median SfM RMS residual safe "
        f"{median(safe, 'roughness_rms_m'):.3f} / unsafe {median(unsafe, 'roughness_rms_m'):.3f}"
        f" m; median shading spread safe {median(safe, 'shading'):.3f} / unsafe "
        f"{median(unsafe, 'shading'):.3f}"
    )
    assert n_relief >= 0.8 * len(unsafe)  # relief, far more than rocks, fails them
    assert median(unsafe, "shading") > median(safe, "shading")


def label_clear_sites_against_truth(seed: int) -> dict:
    """Perfect perception's ceiling on one `hazardous.yaml` terrain: every fine-grid node
    that the truth labels call a clear site centre (no labelled hazard within the VFDE
    radius plus the safety margin, as the strict pass's mask sees it), held against the
    safety map; the failures split into relief of the bare ground and what the small,
    unlabelled rocks add to it."""
    spec = load_scenario("scenarios/hazardous.yaml", [f"seed={seed}"])
    terrain = build_terrain(spec.terrain, run_streams(spec.seed, 0, None).terrain)
    p = terrain.fine.posting_m
    config = HdaSelector.pipeline_config(spec)
    # Independent of the pipeline's mask code: a disc of nodes by its own offsets.
    r = (config.vfde_m / 2 + config.safety_margin_m) / p
    k = int(np.floor(r))
    di, dj = np.mgrid[-k : k + 1, -k : k + 1]
    disc = ((di**2 + dj**2) <= r**2).astype(np.uint8)
    hazard = TruthLabeller.for_scenario(terrain, spec).raster != L.SAFE
    clear_all = cv2.dilate(hazard.astype(np.uint8), disc, borderValue=1) == 0
    top = terrain.safety_map(spacing_m=p)
    # The safety map's centres are the nodes at least VFDE/2 inside the grid.
    ri = round((terrain.fine.ny - top.safe.shape[0]) / 2)
    rj = round((terrain.fine.nx - top.safe.shape[1]) / 2)
    clear = clear_all[ri:-ri, rj:-rj]
    none = np.zeros(terrain.fine.z_m.shape, bool)
    bare = truth_safety_map(terrain.bare, np.zeros(none.shape), none, spacing_m=p)
    failed = clear & ~top.safe
    return dict(
        n_clear=int(clear.sum()),
        n_failed=int(failed.sum()),
        n_failed_bare=int((failed & ~bare.safe).sum()),
        n_failed_steep=int((failed & (top.slope_deg > config.max_slope_deg)).sum()),
        median_bare_relief_m=float(np.median(bare.hazard_height_m)),
    )


@pytest.mark.slow
def test_perfect_perception_clear_sites_are_truly_safe_nine_times_in_ten():
    """The ceiling that README's "Why top sites fail" quotes: ground that the truth labels
    call clear is truly safe about nine times in ten, and what fails it is relief (of the
    bare ground, or what small rocks below the label height add to it), not slope. A
    detector as good as the labels can not make the top site safer than that."""
    runs = [label_clear_sites_against_truth(k) for k in range(8)]
    n = {key: sum(r[key] for r in runs) for key in runs[0] if key.startswith("n_")}
    bare_relief_m = np.median([r["median_bare_relief_m"] for r in runs])
    precision = 1 - n["n_failed"] / n["n_clear"]
    # The chance of >= 19 of 20 top sites safe if each is safe with that probability.
    p19 = sum(math.comb(20, j) * precision**j * (1 - precision) ** (20 - j) for j in (19, 20))
    print(
        f"\nlabel-clear site centres on hazardous.yaml seeds 0-7: {n['n_clear']}, truly safe "
        f"{precision:.3f}; of the {n['n_failed']} unsafe, {n['n_failed_bare']} fail on the "
        f"bare ground's relief already, {n['n_failed_steep']} on slope; P(>= 19 of 20 safe) "
        f"at that rate {p19:.2f}; median bare relief of a 10 m disc {bare_relief_m:.2f} m"
    )
    assert n["n_clear"] > 1000
    assert 0.85 <= precision < 0.95  # the 19 / 20 asks for more than the labels give
    assert n["n_failed_steep"] <= 0.05 * n["n_failed"]  # relief, not slope
    assert n["n_failed_bare"] >= 0.3 * n["n_failed"]  # the ground itself, not only rocks
