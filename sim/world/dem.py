"""Reading imported DEMs: any raster GDAL reads (via rasterio), or a ``.npy`` array.

Formats: GeoTIFF/COG of any compression or tiling, PDS3 IMG (attached or detached
label), PDS4, ISIS2/ISIS3 cubes, VICAR, and ENVI, EHdr, AAIGrid, HFA rasters: the
formats of LOLA and LROC NAC DTMs (`RASTER_DRIVERS`). Other GDAL drivers (VRT and the
network, tile-index and multi-file ones) are refused, so that opening a DEM never reads
other sources or runs anything; ``.npy`` files are never unpickled (``allow_pickle=False``).

Georeference (`read_dem_header`):

- **Projected CRS in metres**: the posting comes from the transform (square pixels,
  north up, no rotation; ``terrain.dem.posting_m`` must then be null or equal to it), and
  the ILS may be given in map coordinates (``terrain.dem.ils_map_m``). A geographic CRS
  (degrees) or one in other units is refused: reproject first, e.g.
  ``gdalwarp -t_srs "+proj=eqc +R=1737400 +units=m +no_defs"``.
- **No CRS** (and every ``.npy``): the raster is a plain image, any transform in it is
  ignored (its units are unknown) and ``terrain.dem.posting_m`` is required.

Heights are ``raw * scale + offset`` with the band's GDAL scale and offset (a PDS3
``SCALING_FACTOR``/``OFFSET``, a GeoTIFF's GDAL metadata), in metres. A cell has no data
where it is the band's nodata value (or masked by GDAL), NaN, infinite, or beyond
``1e30`` in magnitude (the ISIS/PDS float32 special values near -3.4e38).

Arrays come out in image order: row 0 is the north (top) edge, column 0 the west edge,
and pixel (r, c) holds the height at its centre; `sim.world.dem_terrain` flips rows to put
row 0 at the -y edge of W. Fractional pixel coordinates (``ils_rc``) count pixel centres
from 0, so the pixel's area spans ``r - 0.5 .. r + 0.5``.

Coverage: `load_dem_window` can require the DEM's area to hold a square around the ILS
(the fine heightfield: `sim.world.dem_terrain.check_dem`), or refuses the file with both
sizes named.

No data (`DemRaster.unknown`): the heights of no-data cells are filled from the nearest
valid cell, so that rendering and physics have a surface, and the cells are returned as
a mask; `sim.world.dem_terrain` carries it onto the fine grid as ``Terrain.unknown_fine``.

Every problem with a file (missing, not a raster, corrupt where it is read, wrong shape,
bands or dtype, no usable georeference or posting, ILS outside, too small, no valid
cells) is raised as `ValueError` with a one-line message: the scenario loader
(`sim.scenario.check_files`, via `sim.world.dem_terrain.check_dem`) turns it into an
exit-2 input error.
"""

from __future__ import annotations

import contextlib
import logging
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.scenario import DemSpec

# GDAL drivers a DEM may be read with: single-file (or label + data file) rasters only.
RASTER_DRIVERS = (
    "GTiff",
    "PDS",
    "PDS4",
    "ISIS3",
    "ISIS2",
    "VICAR",
    "ENVI",
    "EHdr",
    "AAIGrid",
    "HFA",
)
# Float32 DTMs (ISIS/GDAL) mark holes with about -3.4e38; anything this far out is no data.
_NODATA_ABS_LIMIT = 1e30
_MIN_SIDE_PX = 2
_REL_TOL = 1e-6  # posting equality, square pixels
_EDGE_TOL_PX = 1e-6  # coverage: a grid node this close to the DEM's edge is inside
_WINDOW_MARGIN_PX = 4  # extra pixels read around a window (interpolation support)


@dataclass(frozen=True)
class DemHeader:
    """What a DEM file says about itself, read without its pixels.

    Attributes:
        path: the file.
        driver: the GDAL driver that read it ("GTiff", "PDS", "ISIS3", ...) or "npy".
        shape: (rows, cols).
        dtype: the stored sample type (before scale and offset).
        posting_m: metres per pixel (from the transform, or the scenario's posting_m).
        crs: the projected CRS (rasterio's ``CRS.to_string()``: EPSG code or WKT), or
            None for a plain image.
        transform: GDAL geotransform coefficients (a, b, c, d, e, f): easting =
            a * col + b * row + c, northing = d * col + e * row + f at pixel corners;
            None without a CRS.
        nodata: the band's nodata value (raw units), or None.
        scale, offset: heights are raw * scale + offset, in metres.
    """

    path: Path
    driver: str
    shape: tuple[int, int]
    dtype: str
    posting_m: float
    crs: str | None = None
    transform: tuple[float, float, float, float, float, float] | None = None
    nodata: float | None = None
    scale: float = 1.0
    offset: float = 0.0

    @property
    def georeferenced(self) -> bool:
        return self.crs is not None

    def map_to_pixel(self, easting_m: float, northing_m: float) -> tuple[float, float]:
        """(row, col) pixel coordinates (centres at integers) of a map point."""
        a, _, c, _, e, f = self.transform
        return (northing_m - f) / e - 0.5, (easting_m - c) / a - 0.5

    def pixel_to_map(self, row: float, col: float) -> tuple[float, float]:
        """(easting, northing) in metres of pixel coordinates (centres at integers)."""
        a, _, c, _, e, f = self.transform
        return c + a * (col + 0.5), f + e * (row + 0.5)


@dataclass(frozen=True)
class DemRaster:
    """A DEM (or a window of it) in image order, ready to sample.

    Attributes:
        z_m: float64 heights (rows, cols), row 0 the north edge, column 0 the west edge;
            no-data cells filled from the nearest valid cell.
        unknown: bool (rows, cols), True where the file had no data (the filled cells).
        posting_m: metres per pixel.
        ils_rc: the ILS in this array's pixel coordinates (row, col; pixel centres at
            integers, fractional when the ILS was given in map coordinates).
        origin_rc: this array's (row, col) offset in the file (0, 0 for the whole file).
        header: the file's header.
    """

    z_m: np.ndarray
    unknown: np.ndarray
    posting_m: float
    ils_rc: tuple[float, float]
    origin_rc: tuple[int, int]
    header: DemHeader


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _error_text(e: BaseException) -> str:
    """The exception's message with its causes (rasterio puts GDAL's reason there)."""
    parts, seen = [], set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        msg = _one_line(e).split(" See previous exception")[0].rstrip(". ")
        if msg and not any(msg in q for q in parts):
            parts.append(msg)
        e = e.__cause__ or e.__context__
    return ": ".join(parts) or "unknown error"


def _crs_name(crs) -> str:
    """A short name for a CRS in messages: EPSG code, else PROJ string, else WKT."""
    try:
        epsg = crs.to_epsg()
        if epsg:
            return f"EPSG:{epsg}"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return crs.to_proj4()
    except Exception:  # noqa: BLE001 - a CRS PROJ cannot name
        return _one_line(crs.to_wkt())[:120]


def _open_npy(path: Path) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False, mmap_mode="r")
    except ValueError as e:
        # numpy says "...pickled data..." both for object arrays and for non-.npy files.
        raise ValueError(f"not a numeric .npy array ({_one_line(e)})") from None
    if not isinstance(arr, np.ndarray):  # an .npz archive
        raise ValueError("not a single .npy array (an .npz archive?)")
    return arr


@contextlib.contextmanager
def _quiet_gdal():
    """No Python warnings and no GDAL warnings logged (rasterio logs them to stderr): a
    problem is a ValueError with one line, nothing else."""
    log = logging.getLogger("rasterio")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # NotGeoreferencedWarning: handled by the header
            yield
    finally:
        log.setLevel(level)


def _open_raster(path: Path):
    """Open with rasterio, allowing only `RASTER_DRIVERS` (a dataset to close)."""
    import rasterio  # local: only DEM scenarios need it
    from rasterio.io import DatasetReader

    try:
        with rasterio.Env(), _quiet_gdal():
            return DatasetReader(path, driver=list(RASTER_DRIVERS))
    except Exception as e:  # noqa: BLE001 - GDAL raises several types on junk
        raise ValueError(
            f"not a raster DEM GDAL can read ({', '.join(RASTER_DRIVERS)} or .npy): "
            f"{_error_text(e)}"
        ) from None


def _check_array_header(shape: tuple, dtype) -> None:
    if len(shape) != 2:
        raise ValueError(f"a DEM must be a 2-D array, got shape {shape}")
    if min(shape) < _MIN_SIDE_PX:
        raise ValueError(f"a DEM must be at least {_MIN_SIDE_PX} x {_MIN_SIDE_PX}, got {shape}")
    if dtype is None or np.dtype(dtype).kind not in "iuf":
        raise ValueError(f"a DEM must have a real numeric dtype, got {dtype}")


def _check_posting(posting: float | None, what: str) -> float:
    if posting is None:
        raise ValueError(f"{what} needs terrain.dem.posting_m (metres per pixel)")
    if not (np.isfinite(posting) and posting > 0):
        raise ValueError(f"bad posting {posting} m/px")
    return float(posting)


def _raster_header(path: Path, ds, posting_m: float | None) -> DemHeader:
    if ds.count != 1:
        raise ValueError(f"a DEM must have one band, got {ds.count} ({ds.driver})")
    _check_array_header((ds.height, ds.width), ds.dtypes[0])
    scale, offset = float(ds.scales[0]), float(ds.offsets[0])
    if not (np.isfinite(scale) and scale != 0 and np.isfinite(offset)):
        raise ValueError(f"bad height scale {scale} / offset {offset}")
    nodata = None if ds.nodata is None else float(ds.nodata)
    common = dict(
        path=path,
        driver=str(ds.driver),
        shape=(int(ds.height), int(ds.width)),
        dtype=str(ds.dtypes[0]),
        nodata=nodata,
        scale=scale,
        offset=offset,
    )
    crs = ds.crs
    if not crs:
        posting = _check_posting(posting_m, "a raster without a CRS (a plain image)")
        return DemHeader(posting_m=posting, **common)
    if crs.is_geographic:
        raise ValueError(
            f"geographic CRS (degrees) is not supported ({_crs_name(crs)}): reproject the DEM "
            "to a projected CRS in metres, e.g. gdalwarp -t_srs '+proj=eqc +R=1737400 +units=m'"
        )
    if not crs.is_projected:
        raise ValueError(f"the CRS is not a projected one ({_crs_name(crs)})")
    try:
        unit, factor = crs.linear_units_factor
    except Exception as e:  # noqa: BLE001 - CRSError when the units are unknown
        raise ValueError(f"the CRS has no known linear unit ({_error_text(e)})") from None
    if abs(float(factor) - 1.0) > _REL_TOL:
        raise ValueError(f"the CRS is in {unit}, not metres: reproject the DEM to metres")
    t = ds.transform
    if t.b != 0 or t.d != 0:
        raise ValueError(f"a rotated or sheared transform is not supported ({tuple(t)[:6]})")
    if not (t.a > 0 and t.e < 0):
        raise ValueError(f"the raster is not north up (pixel size {t.a}, {t.e})")
    if abs(t.a + t.e) > _REL_TOL * t.a:
        raise ValueError(f"non-square pixels ({t.a} x {-t.e} m) are not supported")
    posting = float(t.a)
    if not np.isfinite(posting):
        raise ValueError(f"bad pixel size {posting}")
    if posting_m is not None and abs(posting_m - posting) > _REL_TOL * posting:
        raise ValueError(
            f"terrain.dem.posting_m = {posting_m} m disagrees with the raster's georeferenced "
            f"posting {posting:g} m: leave it null"
        )
    transform = (t.a, t.b, t.c, t.d, t.e, t.f)
    return DemHeader(posting_m=posting, crs=crs.to_string(), transform=transform, **common)


def _header(path: Path, posting_m: float | None) -> DemHeader:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no such DEM file: {path}")
    if path.suffix.lower() == ".npy":
        arr = _open_npy(path)
        _check_array_header(arr.shape, arr.dtype)
        posting = _check_posting(posting_m, "a .npy DEM")
        shape = (int(arr.shape[0]), int(arr.shape[1]))
        return DemHeader(path, "npy", shape, str(arr.dtype), posting)
    ds = _open_raster(path)
    with ds, _quiet_gdal():
        return _raster_header(path, ds, posting_m)


def _guarded(fn, *args):
    """Run a reader; any failure on a bad file comes out as a one-line ValueError."""
    try:
        return fn(*args)
    except ValueError as e:
        raise ValueError(_one_line(e)) from None
    except MemoryError:
        raise
    except Exception as e:  # noqa: BLE001 - a corrupt file can fail in many ways inside readers
        raise ValueError(f"cannot read DEM: {type(e).__name__}: {_error_text(e)}") from None


def read_dem_header(path: Path, posting_m: float | None = None) -> DemHeader:
    """Check that a file is a usable DEM from its metadata alone (no pixels are read).

    Args:
        path: a raster GDAL reads (`RASTER_DRIVERS`) or a ``.npy`` file.
        posting_m: metres per pixel from the scenario: required for ``.npy`` and rasters
            without a CRS; for a georeferenced raster null or equal to its posting.

    Returns:
        The header (shape, posting, CRS, transform, nodata, scale and offset).

    Raises:
        ValueError: one-line message when the file is missing or not a usable DEM.
    """
    return _guarded(_header, path, posting_m)


def _ils_rc(header: DemHeader, spec: DemSpec) -> tuple[float, float]:
    """The ILS in the file's pixel coordinates; ValueError when outside the DEM."""
    rows, cols = header.shape
    if spec.ils_map_m is not None:
        if not header.georeferenced:
            raise ValueError(
                "terrain.dem.ils_map_m needs a georeferenced raster (projected CRS) but the "
                f"DEM has no CRS: give terrain.dem.ils_pixel instead ({header.driver})"
            )
        e_m, n_m = spec.ils_map_m
        r, c = header.map_to_pixel(e_m, n_m)
        if not (-0.5 <= r <= rows - 0.5 and -0.5 <= c <= cols - 0.5):
            e0, n1 = header.pixel_to_map(-0.5, -0.5)  # north-west corner
            e1, n0 = header.pixel_to_map(rows - 0.5, cols - 0.5)  # south-east corner
            raise ValueError(
                f"terrain.dem.ils_map_m ({e_m:g}, {n_m:g}) m is outside the DEM (easting "
                f"{e0:g}..{e1:g} m, northing {n0:g}..{n1:g} m)"
            )
        return float(r), float(c)
    if spec.ils_pixel is not None:
        r, c = spec.ils_pixel
        if not (0 <= r < rows and 0 <= c < cols):
            raise ValueError(
                f"terrain.dem.ils_pixel ({r}, {c}) is outside the DEM ({rows} x {cols} px)"
            )
        return float(r), float(c)
    return float(rows // 2), float(cols // 2)


def _check_coverage(header: DemHeader, ils: tuple[float, float], need_half_m: float) -> None:
    """The DEM's area must hold the square of half-side ``need_half_m`` around the ILS."""
    rows, cols = header.shape
    p = header.posting_m
    reach = {  # metres from the ILS to the DEM's edge (pixel areas included)
        "west": (ils[1] + 0.5) * p,
        "east": (cols - 0.5 - ils[1]) * p,
        "north": (ils[0] + 0.5) * p,
        "south": (rows - 0.5 - ils[0]) * p,
    }
    tol = _EDGE_TOL_PX * p
    short = {k: need_half_m - v for k, v in reach.items() if v < need_half_m - tol}
    if short:
        where = ", ".join(f"{v:.3g} m {k}" for k, v in short.items())
        raise ValueError(
            f"DEM too small around the ILS: it covers {cols * p:g} x {rows * p:g} m ({cols} x "
            f"{rows} px at {p:g} m) but the fine heightfield (terrain.fine_extent_m) needs "
            f"{2 * need_half_m:g} x {2 * need_half_m:g} m around the ILS; short by {where}"
        )


def _invalid_mask(raw: np.ndarray, z: np.ndarray, masked: np.ndarray | None) -> np.ndarray:
    """True where a cell holds no elevation (masked/nodata, NaN, inf, float32 fill)."""
    bad = ~np.isfinite(z)
    bad |= np.abs(z) > _NODATA_ABS_LIMIT
    if raw.dtype.kind == "f":
        bad |= ~np.isfinite(raw) | (np.abs(raw) > _NODATA_ABS_LIMIT)
    if masked is not None:
        bad |= masked
    return bad


def _read_window(header: DemHeader, r0: int, r1: int, c0: int, c1: int):
    """(heights float64 with holes as they are, invalid mask) of rows r0:r1, cols c0:c1."""
    if header.driver == "npy":
        arr = _open_npy(header.path)
        raw = np.asarray(arr[r0:r1, c0:c1])
        z = raw.astype(np.float64)
        return z, _invalid_mask(raw, z, None)
    from rasterio.windows import Window

    ds = _open_raster(header.path)
    with ds, _quiet_gdal():
        band = ds.read(1, window=Window(c0, r0, c1 - c0, r1 - r0), masked=True)
    raw = np.ma.getdata(band)
    z = raw.astype(np.float64) * header.scale + header.offset
    return z, _invalid_mask(raw, z, np.ma.getmaskarray(band))


def _window_bounds(header: DemHeader, ils, half_m: float | None):
    rows, cols = header.shape
    if half_m is None:
        return 0, rows, 0, cols
    half_px = int(math.ceil(half_m / header.posting_m)) + _WINDOW_MARGIN_PX
    r0 = max(0, int(math.floor(ils[0])) - half_px)
    c0 = max(0, int(math.floor(ils[1])) - half_px)
    r1 = min(rows, int(math.ceil(ils[0])) + half_px + 1)
    c1 = min(cols, int(math.ceil(ils[1])) + half_px + 1)
    return r0, r1, c0, c1


def _load(spec: DemSpec, half_m: float | None, need_half_m: float | None, fill: bool = True):
    header = _header(Path(spec.path), spec.posting_m)
    ils = _ils_rc(header, spec)
    if need_half_m is not None:
        _check_coverage(header, ils, need_half_m)
    r0, r1, c0, c1 = _window_bounds(header, ils, half_m)
    z, invalid = _read_window(header, r0, r1, c0, c1)
    ils_w = (ils[0] - r0, ils[1] - c0)
    if need_half_m is not None:
        fr0, fr1, fc0, fc1 = _window_bounds(header, ils, need_half_m)
        if invalid[fr0 - r0 : fr1 - r0, fc0 - c0 : fc1 - c0].all():
            raise ValueError(
                "the DEM has no valid elevation (all no data) in the fine heightfield around "
                "the ILS"
            )
    elif invalid.all():
        raise ValueError("the DEM has no valid elevation (all NaN or no data)")
    if fill:
        z = fill_holes(z, invalid)
    return DemRaster(z, invalid, header.posting_m, ils_w, (r0, c0), header)


def fill_holes(z_m: np.ndarray, invalid: np.ndarray) -> np.ndarray:
    """Fill invalid cells with the value of the nearest valid cell.

    Args:
        z_m: 2-D elevations.
        invalid: True where ``z_m`` has no data.

    Returns:
        A float64 copy with no holes.
    """
    from scipy import ndimage  # here: 0.2 to 0.4 s to import, and only DEMs need it

    z = np.array(z_m, dtype=np.float64)
    if invalid.any():
        _, (ri, ci) = ndimage.distance_transform_edt(invalid, return_indices=True)
        z = z[ri, ci]
    return z


def load_dem(spec: DemSpec) -> DemRaster:
    """Load a whole DEM: heights with holes filled, and the mask of the holes.

    Args:
        spec: the scenario's DEM section (path, posting_m, ILS).

    Returns:
        The `DemRaster` of the whole file (image order, ``origin_rc`` (0, 0)).

    Raises:
        ValueError: one-line message for a bad file or an ILS outside it.
    """
    return _guarded(_load, spec, None, None)


def load_dem_window(
    spec: DemSpec, half_size_m: float, need_half_m: float | None = None, fill: bool = True
) -> DemRaster:
    """Load the part of a DEM within ``half_size_m`` of the ILS (plus a 4-pixel margin).

    Only that window is read and filled, which keeps big DTMs (tens of millions of cells)
    cheap. Where the window would leave the DEM it is cut at the DEM's edge.

    Args:
        spec: the scenario's DEM section.
        half_size_m: half-side of the square window around the ILS, m.
        need_half_m: half-side of the square around the ILS that the DEM must cover
            (the fine heightfield), m; None checks nothing.
        fill: fill the holes (False leaves them as read: for checking a file only).

    Returns:
        The window's `DemRaster` (image order; ``ils_rc`` inside the window).

    Raises:
        ValueError: one-line message for a bad file, an ILS outside it, or a DEM that
            does not cover ``need_half_m``.
    """
    return _guarded(_load, spec, half_size_m, need_half_m, fill)
