"""Truth labels: the crater rule against the terrain's own footprint truth."""

import numpy as np

from hda import labels as L
from sim.labels import TruthLabeller, crater_is_hazard
from sim.scenario import CraterSpec, PlacedCrater, RockSpec, TerrainSpec
from sim.terrain import build_terrain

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
