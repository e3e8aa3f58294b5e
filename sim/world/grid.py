"""Regular heightfield grids in W and the index windows that cut pieces out of them.

A `Grid` holds heights at nodes spaced ``posting_m`` apart: row i at y = y0_m + i *
posting_m (row 0 is the -y edge, as in MuJoCo's hfield), column j at x = x0_m + j *
posting_m. Between nodes the surface is bilinear (`Grid.sample`). The terrain's grids
are `centred_grid`s: square, centred on the ILS, with an odd number of nodes so that the
ILS (0, 0) is a node.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_SNAP = 1e-9  # fractional indices this close to a node are that node (exact node values)


@dataclass(frozen=True)
class Grid:
    """A regular heightfield grid in W.

    Row i is y = y0_m + i * posting_m (row 0 is the -y edge, as in MuJoCo's hfield);
    column j is x = x0_m + j * posting_m.
    """

    z_m: np.ndarray
    x0_m: float
    y0_m: float
    posting_m: float

    @property
    def ny(self) -> int:
        """Number of rows (along y)."""
        return self.z_m.shape[0]

    @property
    def nx(self) -> int:
        """Number of columns (along x)."""
        return self.z_m.shape[1]

    @property
    def x_max_m(self) -> float:
        """x of the last column."""
        return self.x0_m + (self.nx - 1) * self.posting_m

    @property
    def y_max_m(self) -> float:
        """y of the last row."""
        return self.y0_m + (self.ny - 1) * self.posting_m

    @property
    def x_m(self) -> np.ndarray:
        """x of every column, (nx,)."""
        return self.x0_m + np.arange(self.nx) * self.posting_m

    @property
    def y_m(self) -> np.ndarray:
        """y of every row, (ny,)."""
        return self.y0_m + np.arange(self.ny) * self.posting_m

    def contains(self, x, y) -> np.ndarray:
        """True where (x, y) lies inside the grid's rectangle (edges included)."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        eps = 1e-9 * self.posting_m
        return (
            (x >= self.x0_m - eps)
            & (x <= self.x_max_m + eps)
            & (y >= self.y0_m - eps)
            & (y <= self.y_max_m + eps)
        )

    def fractional_index(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) as floats, clipped to the grid, snapped onto nodes when within 1e-9."""
        fi = (np.asarray(y, dtype=float) - self.y0_m) / self.posting_m
        fj = (np.asarray(x, dtype=float) - self.x0_m) / self.posting_m
        fi, fj = np.clip(fi, 0, self.ny - 1), np.clip(fj, 0, self.nx - 1)
        ri, rj = np.rint(fi), np.rint(fj)
        fi = np.where(np.abs(fi - ri) < _SNAP, ri, fi)
        fj = np.where(np.abs(fj - rj) < _SNAP, rj, fj)
        return fi, fj

    def nearest_index(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) int arrays of the nearest node (clipped to the grid)."""
        fi, fj = self.fractional_index(x, y)
        return np.rint(fi).astype(np.intp), np.rint(fj).astype(np.intp)

    def sample(self, x, y) -> np.ndarray:
        """Bilinear height at W points (any array shape; outside the grid: edge values)."""
        fi, fj = self.fractional_index(x, y)
        i0 = np.minimum(np.floor(fi).astype(np.intp), max(self.ny - 2, 0))
        j0 = np.minimum(np.floor(fj).astype(np.intp), max(self.nx - 2, 0))
        ti, tj = fi - i0, fj - j0
        i1, j1 = np.minimum(i0 + 1, self.ny - 1), np.minimum(j0 + 1, self.nx - 1)
        z = self.z_m
        return (1 - ti) * ((1 - tj) * z[i0, j0] + tj * z[i0, j1]) + ti * (
            (1 - tj) * z[i1, j0] + tj * z[i1, j1]
        )

    def with_z(self, z_m: np.ndarray) -> Grid:
        """The same grid geometry with other heights."""
        return Grid(z_m, self.x0_m, self.y0_m, self.posting_m)


def centred_grid(extent_m: float, posting_m: float) -> Grid:
    """A flat square grid centred on (0, 0) with an odd node count, so (0, 0) is a node."""
    half_cells = max(1, int(round(extent_m / (2.0 * posting_m))))
    n = 2 * half_cells + 1
    x0 = -half_cells * posting_m
    return Grid(np.zeros((n, n)), x0, x0, posting_m)


def index_window(
    lo_m: float, hi_m: float, origin_m: float, posting_m: float, n: int
) -> tuple[int, int]:
    """Index range [start, stop) of the nodes that cover the span lo_m..hi_m along one
    axis of a grid (nodes at origin_m + k * posting_m, k < n), widened to whole nodes and
    clipped to the grid."""
    i_lo = max(0, int(math.floor((lo_m - origin_m) / posting_m)))
    i_hi = min(n, int(math.ceil((hi_m - origin_m) / posting_m)) + 1)
    return i_lo, i_hi
