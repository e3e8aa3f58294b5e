"""Imported DEMs: reading, validation of bad files, placement in W."""

import numpy as np
import pytest
import tifffile

from sim.dem import load_dem, read_dem_header
from sim.scenario import DemSpec, PlacedRock, TerrainSpec
from sim.terrain import build_terrain

ROWS, COLS = 240, 300


def smooth_dem(seed=0):
    """A smooth synthetic DTM (m): a few sines plus a tilt."""
    r, c = np.mgrid[0:ROWS, 0:COLS].astype(float)
    rng = np.random.default_rng(seed)
    z = 0.01 * c - 0.02 * r + 100.0
    for _ in range(4):
        kr, kc, ph = rng.uniform(0.01, 0.05), rng.uniform(0.01, 0.05), rng.uniform(0, 6)
        z += rng.uniform(0.5, 2.0) * np.sin(kr * r + kc * c + ph)
    return z


def dem_terrain_spec(path, **dem):
    return TerrainSpec(
        source="dem",
        dem=DemSpec(path=str(path), **dem),
        extent_m=200.0,
        coarse_posting_m=4.0,
        fine_extent_m=60.0,
        fine_posting_m=0.5,
    )


def test_npy_dem_loads_with_posting_and_ils_pixel(tmp_path):
    z = smooth_dem()
    path = tmp_path / "dtm.npy"
    np.save(path, z)
    assert read_dem_header(path, 1.0) == ((ROWS, COLS), 1.0)
    loaded, posting = load_dem(DemSpec(path=str(path), posting_m=1.0))
    assert posting == 1.0
    np.testing.assert_array_equal(loaded, z)

    ils = (100, 140)
    spec = dem_terrain_spec(path, posting_m=1.0, ils_pixel=ils, add_rocks=False)
    t = build_terrain(spec, np.random.default_rng(0))
    assert float(t.elevation(0.0, 0.0)) == 0.0
    z0 = z[ils]
    # Image convention: columns go to +x, rows go *down* the image, i.e. to -y.
    assert float(t.elevation(10.0, 0.0)) == pytest.approx(z[100, 150] - z0, abs=1e-9)
    assert float(t.elevation(0.0, 7.0)) == pytest.approx(z[93, 140] - z0, abs=1e-9)
    # The coarse field is the same DEM (low-passed): smooth DEM, so close.
    assert float(t.elevation(60.0, -40.0)) == pytest.approx(z[140, 200] - z0, abs=0.2)
    assert t.rock_d_m.size == 0 and t.crater_d_m.size == 0


def test_npy_dem_default_ils_is_the_centre_and_rocks_can_be_added(tmp_path):
    z = smooth_dem(1)
    path = tmp_path / "dtm.npy"
    np.save(path, z.astype(np.float32))
    rock = PlacedRock(x_m=0.0, y_m=0.0, diameter_m=1.5)
    spec = dem_terrain_spec(path, posting_m=1.0).model_copy(update={"placed_rocks": (rock,)})
    t = build_terrain(spec, np.random.default_rng(0))
    assert float(t.elevation(0.0, 0.0)) == 0.0
    assert float(t.elevation(5.0, 0.0)) == pytest.approx(
        float(z[ROWS // 2, COLS // 2 + 5]) - float(z[ROWS // 2, COLS // 2]), abs=1e-4
    )
    assert t.rock_d_m.size > 100  # add_rocks defaults to true
    assert int(t.rock_at(0.0, 0.0)) == 0 and not t.footprint(0.0, 0.0).is_safe()


def test_geotiff_posting_from_model_pixel_scale_and_holes_filled(tmp_path):
    z = smooth_dem(2).astype(np.float32)
    z[50:53, 60:64] = np.nan
    z[0, 0] = -3.4028226550889045e38  # the usual float32 no-data fill
    path = tmp_path / "dtm.tif"
    tifffile.imwrite(path, z, extratags=[(33550, "d", 3, (2.0, 2.0, 0.0), False)])
    assert read_dem_header(path, None) == ((ROWS, COLS), 2.0)
    assert read_dem_header(path, 1.5) == ((ROWS, COLS), 1.5)  # the scenario overrides
    loaded, posting = load_dem(DemSpec(path=str(path)))
    assert posting == 2.0 and loaded.dtype == np.float64
    assert np.isfinite(loaded).all() and abs(loaded[0, 0]) < 1e3
    assert loaded[51, 62] == pytest.approx(z[49, 62], abs=3.0)  # nearest valid value
    t = build_terrain(dem_terrain_spec(path, add_rocks=False), np.random.default_rng(0))
    assert float(t.elevation(0.0, 0.0)) == 0.0
    c = (ROWS // 2, COLS // 2)
    assert float(t.elevation(4.0, 0.0)) == pytest.approx(z[c[0], c[1] + 2] - z[c], abs=1e-4)


def _bad_files(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    text_tif = tmp_path / "fake.tif"
    text_tif.write_text("not a tiff at all\n")
    cube = tmp_path / "cube.npy"
    np.save(cube, np.zeros((4, 5, 6)))
    objects = tmp_path / "objects.npy"
    np.save(objects, np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    strings = tmp_path / "strings.npy"
    np.save(strings, np.array([["a", "b"], ["c", "d"]]))
    nans = tmp_path / "nans.npy"
    np.save(nans, np.full((8, 8), np.nan))
    no_scale = tmp_path / "noscale.tif"
    tifffile.imwrite(no_scale, np.zeros((8, 8), np.float32))
    rgb = tmp_path / "rgb.tif"
    tifffile.imwrite(rgb, np.zeros((8, 8, 3), np.uint8), photometric="rgb")
    junk_npy = tmp_path / "junk.npy"
    junk_npy.write_bytes(b"\x93NUMPY\x01\x00garbage")
    return {
        "missing": (tmp_path / "nope.npy", 1.0),
        "text": (text, 1.0),
        "text with .tif": (text_tif, 1.0),
        "3-D array": (cube, 1.0),
        "pickled objects": (objects, 1.0),
        "strings": (strings, 1.0),
        "all NaN": (nans, 1.0),
        "npy without posting": (tmp_path / "ok.npy", None),
        "tiff without posting": (no_scale, None),
        "rgb tiff": (rgb, 1.0),
        "corrupt npy": (junk_npy, 1.0),
    }


def test_bad_dem_files_give_one_line_value_errors(tmp_path):
    np.save(tmp_path / "ok.npy", np.zeros((8, 8)))
    for name, (path, posting) in _bad_files(tmp_path).items():
        with pytest.raises(ValueError) as info:
            read_dem_header(path, posting)
        msg = str(info.value)
        assert msg and "\n" not in msg, name
        with pytest.raises(ValueError):
            load_dem(DemSpec(path=str(path), posting_m=posting))


def test_pickled_npy_is_never_unpickled(tmp_path, monkeypatch):
    import pickle

    calls = []
    monkeypatch.setattr(pickle, "loads", lambda *a, **k: calls.append(a))
    monkeypatch.setattr(pickle, "load", lambda *a, **k: calls.append(a))
    path = tmp_path / "objects.npy"
    np.save(path, np.array([object()], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="numeric"):
        read_dem_header(path, 1.0)
    assert not calls


def test_ils_pixel_outside_the_dem_is_an_error(tmp_path):
    path = tmp_path / "dtm.npy"
    np.save(path, smooth_dem())
    spec = dem_terrain_spec(path, posting_m=1.0, ils_pixel=(ROWS + 5, 3))
    with pytest.raises(ValueError, match="outside"):
        build_terrain(spec, np.random.default_rng(0))


def test_scenario_loader_turns_bad_dem_into_input_error(tmp_path):
    from sim.errors import InputError
    from sim.scenario import load_scenario

    (tmp_path / "dtm.npy").write_text("not numpy")
    scenario = tmp_path / "s.yaml"
    scenario.write_text("terrain:\n  source: dem\n  dem:\n    path: dtm.npy\n    posting_m: 1.0\n")
    with pytest.raises(InputError) as info:
        load_scenario(scenario)
    assert "terrain.dem.path" in str(info.value) and "\n" not in str(info.value)
