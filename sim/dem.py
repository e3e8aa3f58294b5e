"""Reading imported DEMs: GeoTIFF (e.g. an LRO NAC DTM) or ``.npy``.

Both formats are read as images: row 0 is the top (north) edge, so `sim.terrain` flips
rows to put row 0 at the -y edge of W. A ``.npy`` needs its posting (m/px) in the
scenario; a GeoTIFF gives it in ModelPixelScaleTag (33550) unless the scenario overrides
it. ``.npy`` files are never unpickled (``allow_pickle=False``).

Every problem with a file (missing, not a DEM, wrong shape or dtype, no valid cells, no
posting) is raised as `ValueError` with a one-line message: the scenario loader turns it
into an exit-2 input error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import ndimage

from sim.scenario import DemSpec

_TIFF_SUFFIXES = (".tif", ".tiff")
_MODEL_PIXEL_SCALE_TAG = 33550
_GEO_KEY_DIRECTORY_TAG = 34735
_GDAL_NODATA_TAG = 42113
_GT_MODEL_TYPE_KEY = 1024  # GeoKey: 1 projected, 2 geographic (degrees), 3 geocentric
_MODEL_TYPE_GEOGRAPHIC = 2
# Float32 DTMs (ISIS/GDAL) mark holes with about -3.4e38; anything this far out is no data.
_NODATA_ABS_LIMIT = 1e30
_MIN_SIDE_PX = 2
_NAN_CHECK_ROWS = 1024  # rows per chunk when scanning a memory-mapped array


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _open_npy(path: Path) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False, mmap_mode="r")
    except ValueError as e:
        # numpy says "...pickled data..." both for object arrays and for non-.npy files.
        raise ValueError(f"not a numeric .npy array ({_one_line(e)})") from None
    if not isinstance(arr, np.ndarray):  # an .npz archive
        raise ValueError("not a single .npy array (an .npz archive?)")
    return arr


def _tiff_info(path: Path):
    """Shape, dtype, posting from tags (or None), nodata value (or None), data (or None)."""
    import tifffile  # local: only DEM scenarios need it

    try:
        tif = tifffile.TiffFile(path)
    except Exception as e:  # noqa: BLE001 - tifffile raises several types on junk
        raise ValueError(f"not a readable TIFF ({_one_line(e)})") from None
    with tif:
        if not tif.pages:
            raise ValueError("TIFF has no images")
        page = tif.pages.first
        shape, dtype = tuple(page.shape), page.dtype
        tags = page.tags
        posting = None
        scale_tag = tags.get(_MODEL_PIXEL_SCALE_TAG)
        if scale_tag is not None:
            scale = tuple(float(v) for v in scale_tag.value)
            if len(scale) < 2:
                raise ValueError("ModelPixelScaleTag has fewer than 2 values")
            sx, sy = abs(scale[0]), abs(scale[1])
            if not (np.isfinite(sx) and sx > 0):
                raise ValueError(f"bad ModelPixelScaleTag {scale}")
            if abs(sx - sy) > 1e-6 * sx:
                raise ValueError(f"non-square pixels ({sx} x {sy}) are not supported")
            geo = tags.get(_GEO_KEY_DIRECTORY_TAG)
            if geo is not None and _geo_model_type(geo.value) == _MODEL_TYPE_GEOGRAPHIC:
                raise ValueError("geographic (degree) pixel scale; give posting_m in metres")
            posting = sx
        nodata = None
        nodata_tag = tags.get(_GDAL_NODATA_TAG)
        if nodata_tag is not None:
            try:
                nodata = float(str(nodata_tag.value).strip().strip("\x00"))
            except ValueError:
                nodata = None
        data = page.asarray() if len(shape) == 2 else None
    return shape, dtype, posting, nodata, data


def _geo_model_type(values) -> int | None:
    """GTModelTypeGeoKey from a GeoKeyDirectoryTag value (header of 4, then 4 per key)."""
    values = list(values)
    for i in range(4, len(values) - 3, 4):
        if values[i] == _GT_MODEL_TYPE_KEY:
            return int(values[i + 3])
    return None


def _check_array_header(shape: tuple, dtype) -> None:
    if len(shape) != 2:
        raise ValueError(f"a DEM must be a 2-D array, got shape {shape}")
    if min(shape) < _MIN_SIDE_PX:
        raise ValueError(f"a DEM must be at least {_MIN_SIDE_PX} x {_MIN_SIDE_PX}, got {shape}")
    if dtype is None or np.dtype(dtype).kind not in "iuf":
        raise ValueError(f"a DEM must have a real numeric dtype, got {dtype}")


def _invalid_mask(z: np.ndarray, nodata: float | None) -> np.ndarray:
    """True where a cell holds no elevation (NaN, inf, nodata value, float32 fill)."""
    bad = ~np.isfinite(z)
    if z.dtype.kind == "f":
        bad |= np.abs(z) > _NODATA_ABS_LIMIT
    if nodata is not None and np.isfinite(nodata):
        bad |= z == nodata
    return bad


def _all_invalid(z: np.ndarray, nodata: float | None) -> bool:
    for r0 in range(0, z.shape[0], _NAN_CHECK_ROWS):
        if not _invalid_mask(np.asarray(z[r0 : r0 + _NAN_CHECK_ROWS]), nodata).all():
            return False
    return True


def _read(path: Path, posting_m: float | None):
    """Validate a DEM file; return (array or memmap, posting_m, nodata value or None)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no such DEM file: {path}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        arr = _open_npy(path)
        _check_array_header(arr.shape, arr.dtype)
        posting, nodata = posting_m, None
        if posting is None:
            raise ValueError("a .npy DEM needs terrain.dem.posting_m (metres per pixel)")
        data = arr
    elif suffix in _TIFF_SUFFIXES:
        shape, dtype, tag_posting, nodata, data = _tiff_info(path)
        _check_array_header(shape, dtype)
        posting = posting_m if posting_m is not None else tag_posting
        if posting is None:
            raise ValueError("GeoTIFF has no ModelPixelScaleTag; give terrain.dem.posting_m")
    else:
        raise ValueError(f"not a DEM file (expected .tif, .tiff or .npy): {path.name}")
    if not (np.isfinite(posting) and posting > 0):
        raise ValueError(f"bad posting {posting} m/px")
    if _all_invalid(data, nodata):
        raise ValueError("the DEM has no valid elevation (all NaN or no data)")
    return data, float(posting), nodata


def _guarded(fn, *args):
    """Run a reader; any failure on a bad file comes out as a one-line ValueError."""
    try:
        return fn(*args)
    except ValueError as e:
        raise ValueError(_one_line(e)) from None
    except MemoryError:
        raise
    except Exception as e:  # noqa: BLE001 - a corrupt file can fail in many ways inside readers
        raise ValueError(f"cannot read DEM: {type(e).__name__}: {_one_line(e)}") from None


def read_dem_header(path: Path, posting_m: float | None) -> tuple[tuple[int, int], float]:
    """Check that a file is a usable DEM and return its shape and posting.

    Args:
        path: a GeoTIFF (``.tif``/``.tiff``) or ``.npy`` file.
        posting_m: metres per pixel from the scenario; None reads it from the GeoTIFF's
            ModelPixelScaleTag (required for ``.npy``).

    Returns:
        ((rows, cols), posting_m).

    Raises:
        ValueError: one-line message when the file is missing or not a usable DEM.
    """
    data, posting, _ = _guarded(_read, path, posting_m)
    return (int(data.shape[0]), int(data.shape[1])), posting


def fill_holes(z_m: np.ndarray, invalid: np.ndarray) -> np.ndarray:
    """Fill invalid cells with the value of the nearest valid cell.

    Args:
        z_m: 2-D elevations.
        invalid: True where ``z_m`` has no data.

    Returns:
        A float64 copy with no holes.
    """
    z = np.array(z_m, dtype=np.float64)
    if invalid.any():
        _, (ri, ci) = ndimage.distance_transform_edt(invalid, return_indices=True)
        z = z[ri, ci]
    return z


def _load(spec: DemSpec, half_size_m: float | None):
    data, posting, nodata = _read(Path(spec.path), spec.posting_m)
    rows, cols = data.shape
    ils = spec.ils_pixel if spec.ils_pixel is not None else (rows // 2, cols // 2)
    if not (0 <= ils[0] < rows and 0 <= ils[1] < cols):
        raise ValueError(f"ils_pixel {tuple(ils)} is outside the DEM ({rows} x {cols})")
    r0, c0 = 0, 0
    if half_size_m is not None:
        window_half_px = int(np.ceil(half_size_m / posting)) + 4  # margin for interpolation
        r0, c0 = max(0, ils[0] - window_half_px), max(0, ils[1] - window_half_px)
        r1 = min(rows, ils[0] + window_half_px + 1)
        c1 = min(cols, ils[1] + window_half_px + 1)
        data = data[r0:r1, c0:c1]
    z = np.asarray(data)
    z = fill_holes(z, _invalid_mask(z, nodata))
    return z, posting, (int(ils[0] - r0), int(ils[1] - c0))


def load_dem(spec: DemSpec) -> tuple[np.ndarray, float]:
    """Load a DEM with its holes filled (nearest valid cell).

    Args:
        spec: the scenario's DEM section.

    Returns:
        (z_m, posting_m): float64 elevations, image row order (row 0 = top/north edge).

    Raises:
        ValueError: one-line message for a bad file.
    """
    z, posting, _ = _guarded(_load, spec, None)
    return z, posting


def load_dem_window(spec: DemSpec, half_size_m: float) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Load the part of a DEM within ``half_size_m`` of the ILS pixel, holes filled.

    Cropping before filling keeps big DTMs (tens of millions of cells) cheap.

    Args:
        spec: the scenario's DEM section.
        half_size_m: half-width of the square window around the ILS.

    Returns:
        (z_m, posting_m, ils_pixel): the window (image row order) and the ILS pixel
        (row, col) inside it.

    Raises:
        ValueError: one-line message for a bad file.
    """
    return _guarded(_load, spec, half_size_m)
