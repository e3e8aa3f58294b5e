"""Why the network HDA's ranked sites fail the truth: relief, not rocks (slow).

Every site the pipeline ranks on `hazardous.yaml` seeds 0 to 19 (`max_sites` lifted) is
held against the footprint truth; the unsafe ones are split by what fails them, and the
site measures the HDA has (the SfM plane residual, the shading spread) are compared on
safe and unsafe sites. README ("Why top sites fail") quotes what this prints.
"""

from dataclasses import replace

import numpy as np
import pytest

from hda.pipeline import HdaPipeline
from hda.shading import SHADING_REF
from sim.harness.window import render_imaging_window
from sim.scenario import load_scenario
from sim.selectors import HdaSelector


def ranked_sites_against_truth(seed: int) -> list[dict]:
    spec = load_scenario("scenarios/hazardous.yaml", [f"seed={seed}"])
    frames, built = render_imaging_window(spec)
    # Every site, and the shading term computed (weight 1: the term is the spread over
    # SHADING_REF); the order of the sites does not matter here.
    config = replace(HdaSelector.pipeline_config(spec), max_sites=None, shading_weight=1.0)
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
