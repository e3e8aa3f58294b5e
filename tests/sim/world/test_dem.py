"""Imported DEMs: GDAL rasters and .npy read back from a known surface, georeference,
no-data as an unknown mask, coverage, and bad files (exit 2, one line, nothing written)."""

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest
import rasterio
from rasterio.transform import Affine

from sim.cli import main
from sim.scenario import DemSpec, PlacedRock, TerrainSpec
from sim.world.dem import load_dem, load_dem_window, read_dem_header
from sim.world.dem_terrain import check_dem
from sim.world.terrain import build_terrain

ROWS, COLS = 240, 300
LUNAR_EQC = "+proj=eqc +R=1737400 +units=m +no_defs"
E0, N0 = 41_000.0, -118_000.0  # map position of the rasters' north-west corner, m
FLOAT32_FILL = -3.4028226550889045e38  # ISIS/PDS NULL, GDAL's usual float32 nodata
SMALL_CAMERA = ["--set", "camera.width_px=160", "--set", "camera.height_px=120"]


def smooth_dem(seed=0):
    """A smooth synthetic DTM (m): a few sines plus a tilt."""
    r, c = np.mgrid[0:ROWS, 0:COLS].astype(float)
    rng = np.random.default_rng(seed)
    z = 0.01 * c - 0.02 * r + 100.0
    for _ in range(4):
        kr, kc, ph = rng.uniform(0.01, 0.05), rng.uniform(0.01, 0.05), rng.uniform(0, 6)
        z += rng.uniform(0.5, 2.0) * np.sin(kr * r + kc * c + ph)
    return z


def surface(e_m, n_m):
    """The known surface: height (m) at map coordinates (easting, northing)."""
    x, y = np.asarray(e_m) - E0, np.asarray(n_m) - N0
    return -1500.0 + 0.02 * x - 0.01 * y + 2.0 * np.sin(x / 17.0) * np.cos(y / 23.0)


def known_dem(rows, cols, posting):
    """The known surface at the pixel centres of a north-up raster at (E0, N0)."""
    r, c = np.mgrid[0:rows, 0:cols].astype(float)
    return surface(E0 + (c + 0.5) * posting, N0 - (r + 0.5) * posting)


def dem_terrain_spec(path, **dem):
    return TerrainSpec(
        source="dem",
        dem=DemSpec(path=str(path), **dem),
        extent_m=200.0,
        coarse_posting_m=4.0,
        fine_extent_m=60.0,
        fine_posting_m=0.5,
    )


# --------------------------------------------------------------------------- writers
def write_gdal(
    path,
    driver,
    raw,
    posting,
    crs=LUNAR_EQC,
    transform=None,
    scale=None,
    offset=None,
    nodata=None,
    **options,
):
    """A one-band raster written by GDAL (rasterio)."""
    if transform is None and crs is not None:
        transform = Affine(posting, 0.0, E0, 0.0, -posting, N0)
    kw = dict(driver=driver, width=raw.shape[1], height=raw.shape[0], count=1)
    kw.update(dtype=raw.dtype.name, crs=crs, transform=transform, nodata=nodata, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        ds = rasterio.open(path, "w", **kw)
    with ds:
        ds.write(raw, 1)
        if scale is not None:
            ds.scales, ds.offsets = (scale,), (offset,)
    return path


def write_pds3(path, raw, posting, scale=1.0, offset=0.0, missing="16#FF7FFFFB#"):
    """A PDS3 IMG as real ones are made (GDAL cannot write PDS3): an attached label in
    fixed-length records, then the raw little-endian samples, in an equirectangular
    projection whose pixel (1, 1) centre is at (E0 + p/2, N0 - p/2)."""
    rows, cols = raw.shape
    sample_type = {"f": "PC_REAL", "i": "LSB_INTEGER", "u": "LSB_UNSIGNED_INTEGER"}
    record = cols * raw.dtype.itemsize

    def label(n_records):
        return "\r\n".join(
            [
                "PDS_VERSION_ID = PDS3",
                "RECORD_TYPE = FIXED_LENGTH",
                f"RECORD_BYTES = {record}",
                f"FILE_RECORDS = {rows + n_records}",
                f"LABEL_RECORDS = {n_records}",
                f"^IMAGE = {n_records + 1}",
                "OBJECT = IMAGE",
                f"  LINES = {rows}",
                f"  LINE_SAMPLES = {cols}",
                "  BANDS = 1",
                f"  SAMPLE_TYPE = {sample_type[raw.dtype.kind]}",
                f"  SAMPLE_BITS = {8 * raw.dtype.itemsize}",
                "  UNIT = METER",
                f"  SCALING_FACTOR = {scale!r}",
                f"  OFFSET = {offset!r}",
                f"  MISSING_CONSTANT = {missing}",
                "END_OBJECT = IMAGE",
                "OBJECT = IMAGE_MAP_PROJECTION",
                '  MAP_PROJECTION_TYPE = "EQUIRECTANGULAR"',
                "  A_AXIS_RADIUS = 1737.4 <KM>",
                "  B_AXIS_RADIUS = 1737.4 <KM>",
                "  C_AXIS_RADIUS = 1737.4 <KM>",
                "  COORDINATE_SYSTEM_NAME = PLANETOCENTRIC",
                "  POSITIVE_LONGITUDE_DIRECTION = EAST",
                "  CENTER_LATITUDE = 0.0 <DEG>",
                "  CENTER_LONGITUDE = 0.0 <DEG>",
                "  LINE_FIRST_PIXEL = 1",
                f"  LINE_LAST_PIXEL = {rows}",
                "  SAMPLE_FIRST_PIXEL = 1",
                f"  SAMPLE_LAST_PIXEL = {cols}",
                "  MAP_PROJECTION_ROTATION = 0.0 <DEG>",
                f"  MAP_SCALE = {posting / 1000.0!r} <KM/PIXEL>",
                # Sample s (1-based) is centred at x = (s - SAMPLE_PROJECTION_OFFSET - 1) * scale,
                # line l at y = (LINE_PROJECTION_OFFSET - l + 1) * scale.
                f"  LINE_PROJECTION_OFFSET = {N0 / posting - 0.5!r} <PIXEL>",
                f"  SAMPLE_PROJECTION_OFFSET = {-(E0 / posting + 0.5)!r} <PIXEL>",
                "END_OBJECT = IMAGE_MAP_PROJECTION",
                "END",
                "",
            ]
        )

    n = 1
    while len(label(n)) > n * record:
        n += 1
    path.write_bytes(
        label(n).encode("ascii").ljust(n * record)
        + raw.astype(raw.dtype.newbyteorder("<")).tobytes()
    )
    return path


HOLE = (slice(20, 30), slice(90, 104))  # rows, cols of the no-data block in every raster


def _float32(z):
    raw = z.astype(np.float32)
    raw[HOLE] = FLOAT32_FILL
    return raw, raw.astype(np.float64)


def _scaled_int(z, scale, offset, nodata):
    raw = np.rint((z - offset) / scale).astype(np.int16)
    raw[HOLE] = nodata
    return raw, raw * scale + offset


def make_raster(fmt, folder, z, posting):
    """Write ``z`` (m) as ``fmt``; (path, the heights as stored, in m, holes included).

    LOLA-style files hold radii: their heights are ``z + 1737400`` m.
    """
    if fmt == "geotiff_lzw_tiled":
        raw, stored = _float32(z)
        p = write_gdal(
            folder / "dtm.tif",
            "GTiff",
            raw,
            posting,
            nodata=FLOAT32_FILL,
            tiled=True,
            blockxsize=64,
            blockysize=64,
            compress="lzw",
            predictor=3,
        )
    elif fmt == "geotiff_int16_cm":
        raw, stored = _scaled_int(z, 0.01, -1500.0, -32768)
        p = write_gdal(
            folder / "dtm_cm.tif",
            "GTiff",
            raw,
            posting,
            scale=0.01,
            offset=-1500.0,
            nodata=-32768,
            compress="deflate",
        )
    elif fmt == "pds3_float32":
        raw, stored = _float32(z)
        p = write_pds3(folder / "dtm.img", raw, posting)
    elif fmt == "pds3_int16_lola":  # LOLA LDEM style: radius = raw * 0.5 + 1737400 m
        raw, stored = _scaled_int(z + 1737400.0, 0.5, 1737400.0, -32768)
        p = write_pds3(folder / "ldem.img", raw, posting, 0.5, 1737400.0, missing="-32768")
    elif fmt == "isis3":
        raw, stored = _float32(z)
        p = write_gdal(folder / "dtm.cub", "ISIS3", raw, posting, nodata=FLOAT32_FILL)
    elif fmt == "pds4":
        raw, stored = _float32(z)
        p = write_gdal(folder / "dtm.xml", "PDS4", raw, posting, nodata=FLOAT32_FILL)
    elif fmt == "vicar_nan_holes":
        raw = z.astype(np.float32)
        raw[HOLE] = np.nan
        stored = raw.astype(np.float64)
        p = write_gdal(folder / "dtm.vic", "VICAR", raw, posting)
    else:
        raise KeyError(fmt)
    return p, stored


FORMATS = [
    "geotiff_lzw_tiled",
    "geotiff_int16_cm",
    "pds3_float32",
    "pds3_int16_lola",
    "isis3",
    "pds4",
    "vicar_nan_holes",
]
# What the stored dtype can hold of the known surface (m): float32 near 1500 m, 1 cm, 0.5 m.
QUANTUM_M = {"geotiff_int16_cm": 0.005, "pds3_int16_lola": 0.25}


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("fmt", FORMATS)
def test_rasters_round_trip_a_known_surface(tmp_path, fmt):
    rows, cols, posting = 120, 140, 1.0
    z = known_dem(rows, cols, posting)
    path, stored = make_raster(fmt, tmp_path, z, posting)
    if fmt == "pds3_int16_lola":
        z = z + 1737400.0  # radii
    files = sorted(tmp_path.iterdir())

    h = read_dem_header(path)
    assert h.shape == (rows, cols) and h.posting_m == pytest.approx(posting, rel=1e-12)
    assert h.georeferenced and h.transform == pytest.approx((posting, 0, E0, 0, -posting, N0))
    assert rasterio.crs.CRS.from_string(h.crs).is_projected
    dem = load_dem(DemSpec(path=str(path)))
    assert dem.z_m.shape == (rows, cols) and dem.z_m.dtype == np.float64
    expected_unknown = np.zeros((rows, cols), bool)
    expected_unknown[HOLE] = True
    np.testing.assert_array_equal(dem.unknown, expected_unknown)
    ok = ~expected_unknown
    err_stored = np.abs(dem.z_m[ok] - stored[ok]).max()
    err_true = np.abs(dem.z_m[ok] - z[ok]).max()
    relief = dem.z_m[ok] - dem.z_m[60, 70]
    err_relief = np.abs(relief - (stored[ok] - stored[60, 70])).max()
    print(
        f"{fmt}: |read - stored| {err_stored:.2g} m, relief {err_relief:.2g} m, "
        f"|read - surface| {err_true:.2g} m"
    )
    assert err_stored <= 1e-9 and err_relief <= 1e-9  # to the dtype's precision: exact
    quantum = QUANTUM_M.get(fmt, 1e-4)  # float32 near 1500 m: 6e-5 m
    assert err_true <= quantum + 1e-9  # what the stored dtype holds of the surface
    # Holes are filled from the nearest valid cell (for rendering and physics only).
    assert np.isfinite(dem.z_m).all() and np.abs(dem.z_m - z).max() < 5.0
    assert sorted(tmp_path.iterdir()) == files  # reading wrote nothing (no .aux.xml)


def test_header_reads_no_pixels_and_the_check_reads_only_the_window(tmp_path, monkeypatch):
    z = known_dem(600, 700, 1.0)
    path, _ = make_raster("geotiff_lzw_tiled", tmp_path, z, 1.0)
    windows = []
    real_read = rasterio.io.DatasetReader.read

    def spy(self, *args, **kw):
        windows.append(kw.get("window"))
        return real_read(self, *args, **kw)

    monkeypatch.setattr(rasterio.io.DatasetReader, "read", spy)
    assert read_dem_header(path).shape == (600, 700)
    assert windows == []
    check_dem(dem_terrain_spec(path))  # coarse extent 200 m: a 210 x 210 px window
    assert len(windows) == 1 and windows[0].width * windows[0].height < 220 * 220


def test_scaled_dem_gives_heights_in_metres_not_raw_counts(tmp_path):
    z = known_dem(120, 140, 1.0)
    path, stored = make_raster("geotiff_int16_cm", tmp_path, z, 1.0)
    h = read_dem_header(path)
    assert (h.dtype, h.scale, h.offset, h.nodata) == ("int16", 0.01, -1500.0, -32768.0)
    t = build_terrain(dem_terrain_spec(path, add_rocks=False), np.random.default_rng(0))
    # W's origin at the centre pixel (60, 70); 10 m east is 10 columns on.
    assert float(t.elevation(10.0, 0.0)) == pytest.approx(stored[60, 80] - stored[60, 70], abs=1e-3)


def test_ils_in_map_coordinates_places_the_known_surface(tmp_path):
    posting = 1.0
    path, _ = make_raster("isis3", tmp_path, known_dem(120, 140, posting), posting)
    e_ils, n_ils = E0 + 63.3, N0 - 57.8  # not a pixel centre
    t = build_terrain(
        dem_terrain_spec(path, ils_map_m=(e_ils, n_ils), add_rocks=False),
        np.random.default_rng(0),
    )
    assert float(t.elevation(0.0, 0.0)) == 0.0
    for x, y in [(10.0, 0.0), (0.0, 10.0), (-21.7, 13.1), (25.0, -28.0)]:
        # x is east, y is north: W's axes are the map's.
        expected = surface(e_ils + x, n_ils + y) - surface(e_ils, n_ils)
        assert float(t.bare.sample(x, y)) == pytest.approx(expected, abs=2e-3)
    # The same place named by pixel or by map position builds the same terrain.
    e_px, n_px = E0 + 70.5 * posting, N0 - 60.5 * posting  # centre of pixel (60, 70)
    by_map = build_terrain(
        dem_terrain_spec(path, ils_map_m=(e_px, n_px), add_rocks=False), np.random.default_rng(0)
    )
    by_px = build_terrain(
        dem_terrain_spec(path, ils_pixel=(60, 70), add_rocks=False), np.random.default_rng(0)
    )
    np.testing.assert_allclose(by_map.fine.z_m, by_px.fine.z_m, atol=1e-9)


def test_nodata_becomes_the_unknown_mask_on_the_fine_grid(tmp_path):
    path, _ = make_raster("geotiff_lzw_tiled", tmp_path, known_dem(120, 140, 1.0), 1.0)
    t = build_terrain(dem_terrain_spec(path, add_rocks=False), np.random.default_rng(0))
    u = t.unknown_fine
    assert u.shape == t.fine.z_m.shape and u.dtype == bool and not u.flags.writeable
    # The hole: rows 20..29, cols 90..103 of the file; the ILS is pixel (60, 70), so the
    # hole is 31..40 m north (+y) and 20..33 m east (+x) of it (pixel centres).
    xx, yy = np.meshgrid(t.fine.x_m, t.fine.y_m)  # row i at y_m[i], column j at x_m[j]
    inside = (xx >= 20.0) & (xx <= 33.0) & (yy >= 31.0) & (yy <= 40.0)
    near = (xx > 18.9) & (xx < 34.1) & (yy > 29.9) & (yy < 41.1)
    assert u[inside].all() and not u[~near].any()
    assert t.info["dem_unknown_fine_fraction"] == pytest.approx(u.mean())
    assert np.isfinite(t.fine.z_m).all()
    # The judge reads it: a footprint inside the hole is not on known ground.
    from sim.harness.judge import on_known_ground

    assert not on_known_ground(t, 26.5, 35.5, 3.0) and on_known_ground(t, -10.0, -10.0, 3.0)
    # Procedural terrain has no unknown cells.
    proc = build_terrain(TerrainSpec(fine_extent_m=40.0, extent_m=100.0), np.random.default_rng(0))
    assert proc.unknown_fine.shape == proc.fine.z_m.shape and not proc.unknown_fine.any()


def test_raster_without_crs_takes_the_scenario_posting(tmp_path):
    z = smooth_dem(2).astype(np.float32)
    path = write_gdal(
        tmp_path / "plain.tif", "GTiff", z, 2.0, crs=None, transform=Affine(7.0, 0, 0, 0, -7.0, 0)
    )
    with pytest.raises(ValueError, match="posting_m"):
        read_dem_header(path)
    h = read_dem_header(path, 2.0)
    assert not h.georeferenced and h.posting_m == 2.0  # the transform's 7 m is ignored
    with pytest.raises(ValueError, match="ils_map_m needs a georeferenced"):
        load_dem(DemSpec(path=str(path), posting_m=2.0, ils_map_m=(0.0, 0.0)))
    t = build_terrain(
        dem_terrain_spec(path, posting_m=2.0, add_rocks=False), np.random.default_rng(0)
    )
    c = (ROWS // 2, COLS // 2)
    assert float(t.elevation(4.0, 0.0)) == pytest.approx(z[c[0], c[1] + 2] - z[c], abs=1e-4)


def test_georeferenced_posting_must_match_the_scenario(tmp_path):
    path, _ = make_raster("isis3", tmp_path, known_dem(120, 140, 1.0), 1.0)
    assert read_dem_header(path, 1.0).posting_m == 1.0
    with pytest.raises(ValueError, match="disagrees"):
        read_dem_header(path, 2.0)


def test_dem_window_is_cut_at_the_dem_edge_and_pads_the_coarse_field(tmp_path):
    path, stored = make_raster("pds4", tmp_path, known_dem(120, 140, 1.0), 1.0)
    dem = load_dem_window(DemSpec(path=str(path)), 30.0)  # ILS (60, 70), 30 + 4 px around
    assert dem.origin_rc == (26, 36) and dem.z_m.shape == (69, 69) and dem.ils_rc == (34, 34)
    dem = load_dem_window(DemSpec(path=str(path)), 80.0)
    assert dem.origin_rc == (0, 0) and dem.z_m.shape == (120, 140) and dem.ils_rc == (60, 70)
    t = build_terrain(dem_terrain_spec(path, add_rocks=False), np.random.default_rng(0))
    # 200 m of coarse field on a 140 x 120 m DEM: 1 - 0.7 * 0.6 of it lies beyond.
    assert t.info["dem_padded_coarse_fraction"] == pytest.approx(0.58, abs=0.03)
    # Beyond the DEM the coarse field repeats the DEM's edge (here its east column).
    edge = stored[60, 139] - stored[60, 70]
    for x in (80.0, 95.0):
        assert float(t.elevation(x, 0.0)) == pytest.approx(edge, abs=0.3)


# --------------------------------------------------------------------------- .npy and old cases
def test_npy_dem_loads_with_posting_and_ils_pixel(tmp_path):
    z = smooth_dem()
    path = tmp_path / "dtm.npy"
    np.save(path, z)
    h = read_dem_header(path, 1.0)
    assert (h.shape, h.posting_m, h.driver, h.georeferenced) == ((ROWS, COLS), 1.0, "npy", False)
    dem = load_dem(DemSpec(path=str(path), posting_m=1.0))
    assert dem.posting_m == 1.0 and not dem.unknown.any()
    np.testing.assert_array_equal(dem.z_m, z)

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


def test_npy_holes_are_filled_and_marked_unknown(tmp_path):
    z = smooth_dem(2).astype(np.float32)
    z[50:53, 60:64] = np.nan
    z[0, 0] = FLOAT32_FILL
    path = tmp_path / "dtm.npy"
    np.save(path, z)
    dem = load_dem(DemSpec(path=str(path), posting_m=2.0))
    assert np.isfinite(dem.z_m).all() and abs(dem.z_m[0, 0]) < 1e3
    assert dem.unknown.sum() == 13 and dem.unknown[0, 0] and dem.unknown[51, 62]
    assert dem.z_m[51, 62] == pytest.approx(z[49, 62], abs=3.0)  # nearest valid value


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
    no_crs = write_gdal(
        tmp_path / "nocrs.tif", "GTiff", np.zeros((8, 8), np.float32), 1.0, crs=None
    )
    rgb = write_gdal(tmp_path / "rgb.tif", "GTiff", np.zeros((8, 8), np.uint8), 1.0, count=3)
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
        "raster without CRS or posting": (no_crs, None),
        "three-band raster": (rgb, 1.0),
        "corrupt npy": (junk_npy, 1.0),
    }


def test_bad_dem_files_give_one_line_value_errors(tmp_path):
    np.save(tmp_path / "ok.npy", np.zeros((8, 8)))
    for name, (path, posting) in _bad_files(tmp_path).items():
        with pytest.raises(ValueError) as info:
            load_dem(DemSpec(path=str(path), posting_m=posting))
        msg = str(info.value)
        assert msg and "\n" not in msg, name
        if name != "all NaN":  # the header alone cannot see that
            with pytest.raises(ValueError):
                read_dem_header(path, posting)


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


# --------------------------------------------------------------------------- the CLI
CLI_POSTING, CLI_SIDE = 2.0, 420  # an 840 m DEM: the 800 m coarse field lies on it


def _scenario(folder, dem_path, **dem):
    """A scenario YAML in ``folder``: a small fine grid so that the commands stay quick."""
    dem_yaml = json.dumps({"path": str(dem_path), **dem})
    text = (
        "# an imported DEM\nname: dem\nterrain:\n  source: dem\n  extent_m: 800\n"
        f"  fine_extent_m: 120\n  dem: {dem_yaml}\nhda:\n  selector: ils\n"
    )
    path = folder / "s.yaml"
    path.write_text(text)
    return path


def _cli(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("fmt", ["geotiff_lzw_tiled", "geotiff_int16_cm", "pds3_float32", "isis3"])
def test_validate_render_and_run_accept_each_format(tmp_path, capsys, fmt):
    z = known_dem(CLI_SIDE, CLI_SIDE, CLI_POSTING)
    dem_path, _ = make_raster(fmt, tmp_path, z, CLI_POSTING)
    scenario = _scenario(tmp_path, dem_path)
    code, out, err = _cli(["validate", scenario], capsys)
    assert code == 0 and "valid scenario" in out, err
    frame = tmp_path / "frame"
    code, out, err = _cli(["render", scenario, "--out", frame, *SMALL_CAMERA], capsys)
    assert code == 0, err
    assert {"rgb.png", "depth.npy", "labels.png", "camera.json"} <= {
        p.name for p in frame.iterdir()
    }
    depth = np.load(frame / "depth.npy", allow_pickle=False)
    assert depth.shape == (120, 160) and 450 < np.median(depth) < 700
    run = tmp_path / "run"
    argv = ["run", scenario, "--out", run, *SMALL_CAMERA, "--set", "sim.record=false"]
    code, out, err = _cli(argv, capsys)
    assert code == 0, err
    s = json.loads((run / "summary.json").read_text())
    assert "sim_error" not in s["failure_modes"] and s["touchdown"]["time_s"] > 30.0, s


def test_run_flies_over_a_geotiff_dem(tmp_path, capsys):
    z = known_dem(CLI_SIDE, CLI_SIDE, CLI_POSTING)
    dem_path, _ = make_raster("geotiff_lzw_tiled", tmp_path, z, CLI_POSTING)
    scenario = _scenario(tmp_path, dem_path, ils_map_m=[E0 + 400.0, N0 - 430.0])
    out = tmp_path / "run"
    code, stdout, err = _cli(["run", scenario, "--out", out, *SMALL_CAMERA], capsys)
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert "sim_error" not in s["failure_modes"], s["failure_modes"]
    assert s["site"]["selector"] == "ils" and s["touchdown"]["time_s"] > 30.0
    assert (out / "run.rrd").is_file()


def _bad_cases(tmp_path):
    """name: (DEM file, DemSpec extras, words the one line must hold)."""
    z = known_dem(CLI_SIDE, CLI_SIDE, CLI_POSTING)
    good, _ = make_raster("geotiff_lzw_tiled", tmp_path, z, CLI_POSTING)
    small = write_gdal(
        tmp_path / "small.tif", "GTiff", known_dem(40, 50, 2.0).astype(np.float32), 2.0
    )
    degrees = write_gdal(
        tmp_path / "degrees.tif",
        "GTiff",
        z.astype(np.float32),
        0.0,
        crs="+proj=longlat +R=1737400 +no_defs",
        transform=Affine(1e-4, 0.0, 10.0, 0.0, -1e-4, -5.0),
    )
    rotated = write_gdal(
        tmp_path / "rotated.tif",
        "GTiff",
        z.astype(np.float32),
        0.0,
        transform=Affine(1.9, 0.3, E0, 0.3, -1.9, N0),
    )
    truncated = tmp_path / "truncated.tif"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size * 6 // 10])
    text = tmp_path / "text.tif"
    text.write_text("elevation,easting,northing\n1,2,3\n")
    plain = write_gdal(tmp_path / "plain.tif", "GTiff", z.astype(np.float32), 0.0, crs=None)
    npy = tmp_path / "dtm.npy"
    np.save(npy, z)
    return {
        "too small": (small, {}, ["too small", "100 x 80 m", "120 x 120 m"]),
        "geographic CRS": (degrees, {}, ["geographic"]),
        "rotated transform": (rotated, {}, ["rotated"]),
        "truncated GeoTIFF": (truncated, {}, ["cannot read"]),
        "text named .tif": (text, {}, ["not a raster"]),
        "ILS pixel outside": (good, {"ils_pixel": [500, 3]}, ["ils_pixel", "outside"]),
        "ILS map outside": (good, {"ils_map_m": [E0 - 10.0, N0]}, ["ils_map_m", "outside"]),
        "ILS near the edge": (good, {"ils_pixel": [5, 200]}, ["too small", "north"]),
        "ILS map on a plain raster": (
            plain,
            {"posting_m": 2.0, "ils_map_m": [1.0, 2.0]},
            ["ils_map_m"],
        ),
        "ILS map on a .npy": (npy, {"posting_m": 2.0, "ils_map_m": [1.0, 2.0]}, ["ils_map_m"]),
        "no CRS, no posting": (plain, {}, ["posting_m"]),
        "posting disagrees": (good, {"posting_m": 1.0}, ["disagrees"]),
        "both ILS keys": (good, {"ils_pixel": [1, 2], "ils_map_m": [1.0, 2.0]}, ["not both"]),
    }


def test_bad_dems_exit_2_with_one_line_and_write_nothing(tmp_path, capsys):
    cases = _bad_cases(tmp_path)
    for name, (dem_path, dem, words) in cases.items():
        folder = tmp_path / name.replace(" ", "_").replace(",", "")
        folder.mkdir()
        scenario = _scenario(folder, dem_path, **dem)
        before = sorted(tmp_path.rglob("*"))
        for argv in (
            ["validate", scenario],
            ["run", scenario, "--out", folder / "out"],
            ["render", scenario, "--out", folder / "frame"],
        ):
            code, out, err = _cli(argv, capsys)
            lines = err.strip().splitlines()
            assert code == 2 and len(lines) == 1, (name, argv[0], err)
            assert "s.yaml" in lines[0] and "terrain.dem" in lines[0], (name, lines[0])
            for w in words:
                assert w in lines[0], (name, lines[0])
        assert sorted(tmp_path.rglob("*")) == before, name  # no out/, no frame/, no .aux.xml


def test_a_corrupt_dem_is_one_line_on_the_real_stderr(tmp_path):
    """In a fresh process (pytest captures the logging that GDAL's warnings go to)."""
    cases = _bad_cases(tmp_path)
    scenario = _scenario(tmp_path, cases["truncated GeoTIFF"][0])
    code = "import sys; from sim.cli import main; sys.exit(main(sys.argv[1:]))"
    out = tmp_path / "out"
    argv = [sys.executable, "-c", code, "run", str(scenario), "--out", str(out), *SMALL_CAMERA]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stdout == "", proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "cannot read DEM" in proc.stderr
    assert not out.exists()
