"""Truth on an imported DEM with boulders: the labels see them, and the truth-label HDA and
the oracle land where the DEM itself shows clear ground.

The DEM is a procedural terrain's true top surface (boulders included) written as a
georeferenced GeoTIFF; the procedural terrain's rock list is the independent truth of
where its boulders are. The imported DEM comes with no rock list: the labels must find
the boulders from the heights alone.
"""

import json

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from sim.cli import main
from sim.scenario import load_scenario
from sim.world.terrain import build_terrain

LUNAR_EQC = "+proj=eqc +R=1737400 +units=m +no_defs"
FOOTPRINT_R_M = 2.6  # the judge's lander footprint radius (leg radius + two pad radii)


@pytest.fixture(scope="module")
def boulder_dem(tmp_path_factory):
    """(scenario path, DEM heights in W rows (row 0 at -y), posting, x0, y0, the rocks)."""
    d = tmp_path_factory.mktemp("dem")
    spec = load_scenario("scenarios/hazardous.yaml")  # a boulder field around the ILS
    t = build_terrain(spec.terrain, np.random.default_rng(7))
    g, z = t.fine, t.surface_m
    p = g.posting_m
    with rasterio.open(
        d / "boulders.tif", "w", driver="GTiff", height=g.ny, width=g.nx, count=1,
        dtype="float32", crs=LUNAR_EQC, compress="lzw", tiled=True, blockxsize=256,
        blockysize=256, transform=from_origin(g.x0_m - p / 2, g.y_max_m + p / 2, p, p),
    ) as ds:  # fmt: skip
        ds.write(z[::-1].astype(np.float32), 1)  # GeoTIFF row 0 is north (+y)
    scenario = d / "boulders.yaml"
    scenario.write_text(
        "name: dem_boulders\n"
        "seed: 1\n"
        "terrain:\n"
        "  source: dem\n"
        "  fine_extent_m: 230\n"
        "  dem: {path: boulders.tif, ils_map_m: [0.0, 0.0]}\n"
        "  rocks: {abundance_k: 0.0}\n"  # the DEM as it is: no procedural rocks on top
        "  craters: {density_scale: 0.0}\n"
        "lighting: {sun_elevation_deg: 30.0, sun_azimuth_deg: 90.0}\n"
        "hda: {selector: hda, detector: labels}\n"
    )
    # W's origin is on the surface at the ILS: the import lowers the DEM by its height there.
    z = z.astype(np.float32).astype(np.float64)
    i0, j0 = g.nearest_index(0.0, 0.0)
    z -= z[i0, j0]
    rocks = (t.rock_xy_m, t.rock_z_base_m - t.surface_m[i0, j0], t.rock_d_m, t.rock_h_m)
    return scenario, z, p, g.x0_m, g.y0_m, rocks


def test_labels_of_an_imported_dem_mark_its_boulders(boulder_dem, tmp_path):
    scenario, *_, rocks = boulder_dem
    assert main(["render", str(scenario), "--out", str(tmp_path / "r")]) == 0
    import cv2

    lab = cv2.imread(str(tmp_path / "r" / "labels.png"), cv2.IMREAD_UNCHANGED)
    depth = np.load(tmp_path / "r" / "depth.npy")
    cam = json.loads((tmp_path / "r" / "camera.json").read_text())
    K, R_WC, r_W = (np.array(cam[k]) for k in ("K", "R_WC", "r_W_m"))
    xy, z_base, d_m, h_m = rocks
    tall = h_m > 0.3
    top_W = np.column_stack([xy[tall], z_base[tall] + h_m[tall]])
    p_C = (top_W - r_W) @ R_WC
    uv = p_C @ K.T
    u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
    h, w = lab.shape
    in_image = (u >= 2) & (u < w - 2) & (v >= 2) & (v < h - 2) & (p_C[:, 2] > 0)
    marked = visible = 0
    for k in np.flatnonzero(in_image):
        ui, vi = int(round(u[k])), int(round(v[k]))
        if abs(depth[vi, ui] - p_C[k, 2]) > 1.0:  # hidden behind something nearer
            continue
        r_px = max(1, int(np.ceil(0.5 * d_m[tall][k] / p_C[k, 2] * K[0, 0]))) + 1
        visible += 1
        marked += bool((lab[vi - r_px : vi + r_px + 1, ui - r_px : ui + r_px + 1] == 1).any())
    assert visible > 100, visible
    print(f"\nboulders over 0.3 m in view: {visible}, marked ROCK: {marked / visible:.3f}")
    assert marked / visible >= 0.95


def _dem_clear(z, posting, x0, y0, x, y, r=FOOTPRINT_R_M):
    """Slope (deg) and relief (m) of the DEM's nodes within r of (x, y), by total least
    squares: the DEM's own verdict, computed here without the simulator."""
    ny, nx = z.shape
    jj, ii = np.meshgrid(np.arange(nx), np.arange(ny))
    px, py = x0 + jj * posting, y0 + ii * posting
    m = (px - x) ** 2 + (py - y) ** 2 <= r * r
    pts = np.column_stack([px[m], py[m], z[m]])
    c = pts - pts.mean(0)
    n = np.linalg.svd(c, full_matrices=False)[2][-1]
    n = n if n[2] > 0 else -n
    height = (c @ n) / n[2]
    return float(np.degrees(np.arccos(n[2]))), float(np.abs(height).max())


@pytest.mark.parametrize("selector", ["hda", "oracle"])
def test_truth_label_hda_and_oracle_land_where_the_dem_is_clear(boulder_dem, tmp_path, selector):
    scenario, z, posting, x0, y0, _ = boulder_dem
    out = tmp_path / selector
    args = ["run", str(scenario), "--out", str(out), "--set", f"hda.selector={selector}",
            "--set", "hda.latency_s=2.0", "--set", "sim.record=false"]  # fmt: skip
    assert main(args) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["success"], s["failure_modes"]
    x, y = s["touchdown"]["position_m"][:2]
    slope_deg, relief_m = _dem_clear(z, posting, x0, y0, x, y)
    print(f"\n{selector}: touchdown ({x:.1f}, {y:.1f}) m, DEM slope {slope_deg:.1f} deg, "
          f"relief {relief_m:.2f} m")  # fmt: skip
    assert slope_deg < 10.0 and relief_m <= 0.3
