"""The landing judge on ground without truth: beyond the fine terrain, or a DEM's nodata."""

import numpy as np

from sim.harness.judge import Touchdown, judge, on_known_ground
from sim.world.terrain import build_terrain
from tests.sim.conftest import small_spec


def _touchdown(x: float, y: float) -> Touchdown:
    p = np.array([x, y, 1.3])
    return Touchdown(50.0, p, 0.5, 0.1, p, 1.0, (0, 1, 2, 3), (), ())


def _verdict(spec, terrain, x, y):
    flags = dict(fuel_exhausted=False, guidance_failed=False, no_safe_site=False, timed_out=False)
    return judge(spec, terrain, _touchdown(x, y), np.array([x, y, 0.0]), **flags)


def test_a_landing_beyond_the_fine_terrain_is_unknown_terrain_and_its_site_not_safe():
    spec = small_spec()  # flat: fine grid +-20 m, coarse to +-100 m
    terrain = build_terrain(spec.terrain, np.random.default_rng(0))
    ok = _verdict(spec, terrain, 0.0, 0.0)
    assert ok.success and ok.site_truly_safe, ok
    out = _verdict(spec, terrain, 30.0, 0.0)  # flat coarse ground: no truth there
    assert "unknown_terrain" in out.failure_modes and not out.site_truly_safe
    edge = _verdict(spec, terrain, 18.5, 0.0)  # the footprint (r 2.6 m) crosses the edge
    assert "unknown_terrain" in edge.failure_modes


def test_nodata_under_the_footprint_is_unknown_ground():
    spec = small_spec()
    terrain = build_terrain(spec.terrain, np.random.default_rng(0))
    g = terrain.fine
    unknown = np.zeros(g.z_m.shape, bool)
    i, j = g.nearest_index(5.0, 5.0)
    unknown[i, j] = True  # one nodata node at (5, 5)
    terrain.unknown_fine = unknown
    assert not on_known_ground(terrain, 5.5, 5.0, 1.0)
    assert on_known_ground(terrain, 9.0, 5.0, 1.0)
    assert "unknown_terrain" in _verdict(spec, terrain, 6.0, 5.0).failure_modes


def test_the_oracles_safety_map_never_holds_a_site_on_nodata():
    spec = small_spec()
    terrain = build_terrain(spec.terrain, np.random.default_rng(0))
    before = terrain.safety_map(vfde_m=10.0)
    assert before.safe.all()  # flat and clear
    g = terrain.fine
    unknown = np.zeros(g.z_m.shape, bool)
    i, j = g.nearest_index(0.0, 0.0)
    unknown[i, j] = True
    terrain.unknown_fine = unknown
    after = terrain.safety_map(vfde_m=10.0)
    xs = after.x0_m + np.arange(after.safe.shape[1]) * after.spacing_m
    ys = after.y0_m + np.arange(after.safe.shape[0]) * after.spacing_m
    near = np.hypot(*np.meshgrid(xs, ys)) <= 5.0 - 1e-6  # discs that hold the node
    assert not after.safe[near].any()
    assert after.safe[np.hypot(*np.meshgrid(xs, ys)) > 5.0 + g.posting_m].all()
