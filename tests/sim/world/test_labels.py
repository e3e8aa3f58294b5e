"""Truth labels: the crater rule against the terrain's own footprint truth."""

from pathlib import Path

import numpy as np
import pytest

from hda import labels as L
from sim.scenario import CraterSpec, PlacedCrater, RockSpec, TerrainSpec
from sim.world.labels import TruthLabeller, crater_is_hazard
from sim.world.terrain import build_terrain

SITE_RADIUS_M = 5.0  # the 10 m VFDE
FLAT = dict(rms_slope_deg=0.0, craters=CraterSpec(density_scale=0.0), rocks=RockSpec(abundance_k=0))


def _crater_terrain():
    placed = []
    for i, d_m in enumerate((6.0, 20.0, 30.0, 60.0)):
        for j, fresh in enumerate((True, False)):
            placed.append(
                PlacedCrater(
                    x_m=-105.0 + 70.0 * i, y_m=-50.0 + 100.0 * j, diameter_m=d_m, fresh=fresh
                )
            )
    spec = TerrainSpec(placed_craters=tuple(placed), extent_m=400.0, fine_extent_m=300.0, **FLAT)
    return build_terrain(spec, np.random.default_rng(0))


def test_crater_rule_agrees_with_the_relief_a_landing_site_sees():
    t = _crater_terrain()
    checked = 0
    for c in t.craters:
        # The worst 10 m site with its centre inside the rim (the footprint truth's relief
        # about its own best plane, as the judge measures it).
        radii = np.linspace(0.0, c.diameter_m / 2, 7)
        seen_m = max(t.footprint(c.x_m + r, c.y_m, SITE_RADIUS_M).relief_m for r in radii)
        rule = bool(crater_is_hazard(c.diameter_m, c.depth_m + c.rim_height_m))
        if abs(seen_m - 0.3) > 0.05:  # not a borderline case
            assert rule == (seen_m >= 0.3), (c, seen_m)
            checked += 1
    assert checked >= 6
    # Large degraded craters are landable inside; large fresh ones are not.
    big = {c.fresh: c for c in t.craters if c.diameter_m == 60.0}
    assert crater_is_hazard(60.0, big[True].depth_m + big[True].rim_height_m)
    assert not crater_is_hazard(60.0, big[False].depth_m + big[False].rim_height_m)


def test_labeller_marks_hazardous_craters_only():
    t = _crater_terrain()
    lab = TruthLabeller(t, 60.0, 0.0, shadows=False)
    g = t.fine

    def label_at(x, y):
        return lab.raster[
            int(round((y - g.y0_m) / g.posting_m)), int(round((x - g.x0_m) / g.posting_m))
        ]

    for c in t.craters:
        hazard = bool(crater_is_hazard(c.diameter_m, c.depth_m + c.rim_height_m))
        got = label_at(c.x_m, c.y_m)  # the floor: flat, so only the crater rule decides
        assert got == (L.CRATER if hazard else L.SAFE), c


def test_rule_keeps_every_crater_up_to_the_site_size_with_enough_relief():
    d = np.array([2.0, 5.0, 10.0, 10.0, 20.0, 40.0])
    relief = np.array([0.3, 0.29, 0.3, 0.2, 1.2, 1.2])
    assert crater_is_hazard(d, relief).tolist() == [True, False, True, False, True, False]


# --------------------------------------------------------------------------- truth coverage
@pytest.mark.parametrize("scenario", sorted(Path("scenarios").glob("*.yaml")), ids=lambda p: p.stem)
def test_no_frame_of_the_imaging_window_shows_ground_without_truth(scenario, tmp_path, monkeypatch):
    """Every pixel of every imaging-window frame is on the fine terrain (where the truth
    is) or labelled UNKNOWN, checked against the frame's own depth back-projected to W."""
    from sim.harness import recording, runner
    from sim.scenario import load_scenario

    frames = []
    monkeypatch.setattr(
        recording.Recorder, "log_frame", lambda self, t, f, lab, pose: frames.append((f, lab))
    )
    spec = load_scenario(
        scenario, ["camera.width_px=320", "camera.height_px=240", "sim.max_time_s=6"]
    )
    built = {}
    real_build = runner.build
    monkeypatch.setattr(runner, "build", lambda *a, **k: built.setdefault("b", real_build(*a, **k)))
    runner.run_cli(spec, tmp_path)
    assert len(frames) == spec.hda.n_frames
    g = built["b"].terrain.fine
    for f, lab in frames:
        p = f.pose.back_project(f.K, f.depth_m)
        col = np.rint((p[..., 0] - g.x0_m) / g.posting_m)
        row = np.rint((p[..., 1] - g.y0_m) / g.posting_m)
        on_fine = (row >= 0) & (row < g.ny) & (col >= 0) & (col < g.nx)
        assert (lab[~on_fine] == L.UNKNOWN).all()
        assert not (lab[on_fine] == L.UNKNOWN).any()  # procedural terrain: truth everywhere
    shares = [f"{100 * (lab == L.UNKNOWN).mean():.2f} %" for _, lab in frames]
    print(f"\n{scenario.stem}: UNKNOWN pixels per imaging-window frame: {shares}")


@pytest.mark.parametrize("scenario", ["nominal", "hazardous"])
def test_geometric_rock_truth_finds_every_listed_tall_rock(scenario):
    """The geometric rock truth (used for imported DEMs) against the exact rock list of a
    procedural terrain: every rock standing 0.3 m or more is found (measured: 545 of 545
    on nominal, 968 of 969 on hazardous); about half the flagged nodes lie on listed rocks,
    the rest on bumps of the relief and crater rims that stand 0.2 m over 3 m."""
    from sim.scenario import load_scenario
    from sim.world.labels import LABEL_MIN_ROCK_HEIGHT_M, protrusion_m

    spec = load_scenario(f"scenarios/{scenario}.yaml")
    t = build_terrain(spec.terrain, np.random.default_rng(1))
    g = t.fine
    flag = protrusion_m(t.surface_m, g.posting_m) >= LABEL_MIN_ROCK_HEIGHT_M
    x, y = t.rock_xy_m[:, 0], t.rock_xy_m[:, 1]
    tall = np.flatnonzero((t.rock_h_m >= 0.3) & g.contains(x, y))
    i, j = g.nearest_index(x, y)
    found = 0
    for k in tall:  # any flagged node within the rock's radius
        r = max(1, int(np.ceil(t.rock_d_m[k] / 2 / g.posting_m)))
        found += flag[max(0, i[k] - r) : i[k] + r + 1, max(0, j[k] - r) : j[k] + r + 1].any()
    assert len(tall) > 100
    assert found / len(tall) >= 0.995
    on_rocks = (flag & (t.rock_id >= 0)).sum() / flag.sum()
    assert on_rocks > 0.4  # measured 0.46 (nominal), 0.54 (hazardous)
