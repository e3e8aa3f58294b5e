"""Training patches for the site relief network (`hda.relief`), with the footprint truth.

    lander relief-dataset SCENARIO -n RUNS --out FILE.npz [--campaign-seed S] [--first I]

Each run is a campaign run of the scenario (its dispersions and terrain; `lander mc
SCENARIO --seed S` run I and on), its imaging window flown as the loop flies it
(`sim.harness.window`). On the reference frame it cuts ortho patches (`hda.relief.ortho_patches`)
at random ground points, most of them where the disc holds at most 0.5 m of hazard (the
population the HDA's candidates come from: a site on a boulder is easy), and at every site
the network and the truth-label HDA rank, and stores each with the footprint truth of its
10 m disc at the true place (the point less the window's navigation error). The file holds
plain arrays only (loaded without pickle) and is written when complete: ``patch`` (N, 48,
48, 3) uint8, ``centre_W`` (the patch's centre as the HDA places it, m), ``true_xy_m``
(where the truth was taken), ``hazard_height_m``, ``slope_deg``, ``safe``, ``run`` (the
campaign run index) and ``ranked`` (a site an HDA ranked, not a drawn point).
"""

from __future__ import annotations

import io
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hda.footprint import backproject_to_plane
from hda.relief import PATCH_PX, ortho_patches
from sim.atomic import atomic_write_bytes

POINTS_PER_RUN = 250  # random ground points kept per run
HIGH_POINTS_PER_RUN = 40  # of which at most this many with hazard height over 0.5 m
_HIGH_M = 0.5
_TRIES_PER_RUN = 4000
_RAY_STEPS = 6
_EDGE = 0.08  # ground points are drawn from the frame less this share at each edge


def _random_points(frame, terrain, offset_W, radius_m, rng):
    """Ground points on the frame (W, navigation frame) and the truth at each."""
    h, w = frame.image.shape[:2]
    points, truths = [], []
    n_high = 0
    for _ in range(_TRIES_PER_RUN):
        if len(points) >= POINTS_PER_RUN:
            break
        uv = [[rng.uniform(_EDGE * w, (1 - _EDGE) * w), rng.uniform(_EDGE * h, (1 - _EDGE) * h)]]
        X = backproject_to_plane(uv, frame.K, frame.R_WC, frame.r_W)[0]
        if not np.isfinite(X).all():
            continue
        # Where the pixel's ray meets the terrain: the plane at the ground's height under
        # the last point, a few times (each step shrinks the height error by the slope).
        for _ in range(_RAY_STEPS):
            xt, yt = np.array([X[0] - offset_W[0]]), np.array([X[1] - offset_W[1]])
            z = float(terrain.top_elevation(xt, yt)[0]) + offset_W[2]
            X = backproject_to_plane(uv, frame.K, frame.R_WC, frame.r_W, d_m=z)[0]
        xt, yt = X[0] - offset_W[0], X[1] - offset_W[1]
        if not terrain.fine.contains(np.array([xt]), np.array([yt]))[0]:
            continue
        truth = terrain.footprint(float(xt), float(yt), radius_m)
        if truth.max_hazard_height_m > _HIGH_M:
            if n_high >= HIGH_POINTS_PER_RUN:
                continue
            n_high += 1
        points.append((X[0], X[1], z))
        truths.append(truth)
    return points, truths


def _ranked_sites(spec, frames, terrain, offset_W, radius_m):
    """Every site the network and the truth-label HDA rank on the frames, with its truth."""
    from hda.pipeline import HdaPipeline
    from sim.selectors import HdaSelector

    points, truths = [], []
    for detector in ("network", "labels"):
        config = replace(HdaSelector.pipeline_config(spec), detector=detector)
        for site in HdaPipeline(config).run(frames).sites:
            c = np.asarray(site.centre_W, float)
            points.append(tuple(c))
            truths.append(terrain.footprint(c[0] - offset_W[0], c[1] - offset_W[1], radius_m))
    return points, truths


def relief_dataset(
    scenario: str, n_runs: int, out: Path, campaign_seed: int = 7, first: int = 0, log=print
) -> dict:
    """Render the runs, cut and judge the patches, write ``out`` (npz); returns counts."""
    from sim.harness.window import render_imaging_window
    from sim.scenario import load_scenario
    from sim.selectors import HdaSelector
    from sim.top_site import campaign_runs

    spec = load_scenario(scenario)
    radius_m = HdaSelector.pipeline_config(spec).vfde_m / 2
    rng = np.random.default_rng([campaign_seed, first, 0x2E11EF])
    keys = ("patch", "centre_W", "true_xy_m", "hazard_height_m", "slope_deg", "safe", "run")
    cols = {k: [] for k in (*keys, "ranked")}
    t0 = time.perf_counter()
    runs = list(campaign_runs(spec, first + n_runs, campaign_seed))[first:]
    for run in runs:
        frames, built, offset_W = render_imaging_window(
            run.spec, run.run_index, run.terrain_seed, run.truth
        )
        ref = frames[HdaSelector.pipeline_config(run.spec).ref_frame % len(frames)]
        drawn = _random_points(ref, built.terrain, offset_W, radius_m, rng)
        ranked = _ranked_sites(run.spec, frames, built.terrain, offset_W, radius_m)
        for (points, truths), is_ranked in ((drawn, False), (ranked, True)):
            if not points:
                continue
            patches, whole = ortho_patches(ref.image, points, ref.K, ref.R_WC, ref.r_W)
            for patch, ok, c, t in zip(patches, whole, points, truths, strict=True):
                if not ok:
                    continue
                cols["patch"].append(patch)
                cols["centre_W"].append(c)
                cols["true_xy_m"].append((c[0] - offset_W[0], c[1] - offset_W[1]))
                cols["hazard_height_m"].append(t.max_hazard_height_m)
                cols["slope_deg"].append(t.slope_deg)
                cols["safe"].append(t.is_safe())
                cols["run"].append(run.run_index)
                cols["ranked"].append(is_ranked)
        log(f"{run.label}: {len(cols['safe'])} patches ({time.perf_counter() - t0:.0f} s)")
    arrays = {
        "patch": np.asarray(cols["patch"], np.uint8).reshape(-1, PATCH_PX, PATCH_PX, 3),
        "centre_W": np.asarray(cols["centre_W"], float).reshape(-1, 3),
        "true_xy_m": np.asarray(cols["true_xy_m"], float).reshape(-1, 2),
        "hazard_height_m": np.asarray(cols["hazard_height_m"], np.float32),
        "slope_deg": np.asarray(cols["slope_deg"], np.float32),
        "safe": np.asarray(cols["safe"], bool),
        "run": np.asarray(cols["run"], np.int64),
        "ranked": np.asarray(cols["ranked"], bool),
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(Path(out), buf.getvalue())
    return {"patches": len(arrays["safe"]), "safe": int(arrays["safe"].sum())}
