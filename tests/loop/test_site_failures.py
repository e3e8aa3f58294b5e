"""Why the network HDA's ranked sites fail the truth: relief, not rocks (slow).

Every site the pipeline ranks on `hazardous.yaml` seeds 0 to 19 (`max_sites` lifted) is
held against the footprint truth; the unsafe ones are split by what fails them, and the
site measures the HDA has (the SfM plane residual, the shading spread) are compared on
safe and unsafe sites; then the labels' own ceiling, and the scale of the relief that
decides a disc near the limit (the true surface low-passed). README ("Why top sites fail")
quotes what this prints.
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


def hazardous_terrain(seed: int):
    """(scenario, terrain) of `hazardous.yaml` at one seed, built as the loop builds it."""
    spec = load_scenario("scenarios/hazardous.yaml", [f"seed={seed}"])
    return spec, build_terrain(spec.terrain, run_streams(spec.seed, 0, None).terrain)


def label_clear_centres(spec, terrain) -> np.ndarray:
    """(ny, nx) bool on the fine grid: no labelled hazard within the VFDE radius plus the
    safety margin, as the strict pass's mask sees it; independent of the pipeline's mask
    code (a disc of nodes by its own offsets)."""
    config = HdaSelector.pipeline_config(spec)
    r = (config.vfde_m / 2 + config.safety_margin_m) / terrain.fine.posting_m
    k = int(np.floor(r))
    di, dj = np.mgrid[-k : k + 1, -k : k + 1]
    disc = ((di**2 + dj**2) <= r**2).astype(np.uint8)
    hazard = TruthLabeller.for_scenario(terrain, spec).raster != L.SAFE
    return cv2.dilate(hazard.astype(np.uint8), disc, borderValue=1) == 0


def label_clear_sites_against_truth(seed: int) -> dict:
    """Perfect perception's ceiling on one `hazardous.yaml` terrain: every fine-grid node
    that the truth labels call a clear site centre (no labelled hazard within the VFDE
    radius plus the safety margin, as the strict pass's mask sees it), held against the
    safety map; the failures split into relief of the bare ground and what the small,
    unlabelled rocks add to it."""
    spec, terrain = hazardous_terrain(seed)
    p = terrain.fine.posting_m
    config = HdaSelector.pipeline_config(spec)
    clear_all = label_clear_centres(spec, terrain)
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


# The scales of ground that 3D perception from the approach might resolve (the Gaussian
# sigma of a low-pass of the true surface); 0 is the surface itself.
LOW_PASS_SIGMAS_M = (0.0, 0.25, 0.5, 1.0, 2.0)


def disc_relief_after_low_pass(seed: int, n_centres: int, rng) -> dict:
    """The 10 m disc's relief (largest vertical distance from its total-least-squares
    plane, as the footprint truth measures it) at random centres of one `hazardous.yaml`
    terrain that the truth labels call clear (no labelled hazard within the VFDE radius
    plus the safety margin: the ground perfect perception offers), on the true top
    surface and on the same surface low-passed at each of LOW_PASS_SIGMAS_M."""
    from scipy.ndimage import gaussian_filter

    spec, terrain = hazardous_terrain(seed)
    grid = terrain.fine.with_z(terrain.surface_m)
    p, radius_m = grid.posting_m, HdaSelector.pipeline_config(spec).vfde_m / 2
    k = int(np.ceil(radius_m / p))
    di, dj = np.mgrid[-k : k + 1, -k : k + 1]
    inside = (di * p) ** 2 + (dj * p) ** 2 <= radius_m**2 * (1 + 1e-9)
    di, dj = di[inside], dj[inside]
    clear = label_clear_centres(spec, terrain)
    surfaces = {s: gaussian_filter(grid.z_m, s / p) if s else grid.z_m for s in LOW_PASS_SIGMAS_M}
    relief = {s: [] for s in LOW_PASS_SIGMAS_M}
    centres = []
    while len(centres) < n_centres:
        i, j = (int(rng.integers(k + 2, n - k - 2)) for n in (grid.ny, grid.nx))
        if not clear[i, j]:
            continue
        centres.append((i, j))
        for s, z in surfaces.items():
            d = np.column_stack([dj * p, di * p, z[i + di, j + dj]])
            d -= d.mean(axis=0)
            normal = np.linalg.eigh(d.T @ d)[1][:, 0]
            relief[s].append(float(np.abs(d @ normal / normal[2]).max()))
    return dict(grid=grid, terrain=terrain, centres=centres, relief=relief)


def _auc(score: np.ndarray, positive: np.ndarray) -> float:
    """P(a positive scores above a negative), ties half (the Mann-Whitney statistic)."""
    pos, neg = score[positive], score[~positive]
    return float(np.mean([(q > neg).mean() + 0.5 * (q == neg).mean() for q in pos]))


@pytest.mark.slow
def test_the_relief_that_fails_sites_lies_below_a_metre_of_ground():
    """Denser or sharper 3D than SfM would not rank the failing sites out: on the ground
    the truth labels call clear, the relief that tells a disc just over 0.3 m from one
    just under lives at scales under half a metre. On the true surface low-passed at sigma
    (what perfect 3D resolving the ground to about sigma would see), the disc's relief
    separates discs near the limit (0.25 to 0.40 m of true relief, where the HDA's ranked
    sites lie) little better than chance from half a metre up."""
    rng = np.random.default_rng(0)
    runs = [disc_relief_after_low_pass(seed, 1500, rng) for seed in range(8)]
    # The relief measured here is the footprint truth's, checked on a few centres.
    r = runs[0]
    for i, j in r["centres"][:5]:
        x, y = r["grid"].x_m[j], r["grid"].y_m[i]
        truth = r["terrain"].footprint(x, y, radius_m=5.0)
        assert math.isclose(truth.relief_m, r["relief"][0.0][r["centres"].index((i, j))],
                            rel_tol=1e-6, abs_tol=1e-9)  # fmt: skip
    relief = {s: np.concatenate([run["relief"][s] for run in runs]) for s in LOW_PASS_SIGMAS_M}
    true_m = relief[0.0]
    unsafe = true_m > 0.3
    near = (true_m > 0.25) & (true_m < 0.40)
    auc = {s: _auc(relief[s], unsafe) for s in LOW_PASS_SIGMAS_M}
    auc_near = {s: _auc(relief[s][near], unsafe[near]) for s in LOW_PASS_SIGMAS_M}
    print(
        f"\n{len(true_m)} label-clear 10 m discs on hazardous.yaml seeds 0-7: "
        f"{unsafe.mean():.2f} over 0.3 m of relief (median {np.median(true_m):.2f} m); "
        f"AUC of the low-passed surface's relief, all discs / near the limit (0.25-0.40 m, "
        f"{near.sum()} discs): "
        + ", ".join(f"{s} m {auc[s]:.3f} / {auc_near[s]:.3f}" for s in LOW_PASS_SIGMAS_M)
    )
    assert auc[0.0] == 1.0 and auc_near[0.0] == 1.0  # the truth itself
    assert 0.03 < unsafe.mean() < 0.15  # about the labels' ceiling, 0.94 safe, above
    assert auc_near[0.25] > auc_near[0.5]  # coarser ground, less told apart
    # Resolving the ground to half a metre already leaves the limit's discs near chance.
    assert auc_near[0.5] < 0.65 and auc_near[1.0] < 0.6 and auc_near[2.0] < 0.6
