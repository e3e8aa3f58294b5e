"""Site finders: one protocol, `find(mask, min_size_px) -> list[Candidate]`.

The mask is True on hazards. Finders work in pixels only; whether a candidate's ground
footprint holds the VFDE is checked afterwards with the exact footprint model, so
min_size_px is a prefilter (the smallest VFDE extent anywhere in the image).

Each finder registers in `SITE_FINDERS` under its name, which `HdaConfig.site_finder`
(and a scenario's ``hda.site_finder``) selects: 'quadtree' (`QuadtreeFinder`, the
paper's), 'quadtree_regions' (`QuadtreeRegionsFinder`: the paper's leaves merged into
regions, so that it finds sites on rendered frames) and 'distance'
(`DistanceTransformFinder`).
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from hda.config import HdaConfig
from hda.registry import Registry
from hda.types import Candidate


class SiteFinder(Protocol):
    """Anything that proposes hazard-free regions of a mask, built from an HdaConfig."""

    name: str

    @classmethod
    def from_config(cls, config: HdaConfig) -> SiteFinder:
        """The finder with the config's settings."""
        ...

    def find(self, mask: np.ndarray, min_size_px: float, cells_out=None) -> list[Candidate]:
        """Return candidates, largest first."""
        ...


SITE_FINDERS: Registry = Registry("site finder")


@SITE_FINDERS.register
class QuadtreeFinder:
    """The paper's quadtree decomposition of the hazard mask, on a few shifted grids.

    A cell is split into four (halving width and height, so cells keep the image's
    aspect ratio, which roughly matches the along-track foreshortening of a 45 deg view)
    until it is homogeneous (all free or all hazard) or too small to split. Free leaves
    whose smaller side is at least min_size_px are candidates. Homogeneity is an O(1)
    lookup in the integral image of the mask, and each level is done at once (`decompose`).

    A single quadtree only finds free cells aligned to its grid: on a 1024 px image a
    VFDE-sized free area must fill a whole 64 x 48 px quadrant. With ``shifts`` > 1 the
    decomposition is repeated on grids shifted by fractions of the image (``shifts`` per
    axis) and the free cells of all of them are pooled, a cell whose centre lies inside
    an already kept one being dropped. On a rendered 1024 x 768 mask (`lander bench hda`):
    1 grid 1.4 ms, 4 grids 5.7 ms, 16 grids 27 ms.

    Args:
        min_cell_px: cells are not split below this side.
        shifts: grid offsets per axis (1: the paper's single quadtree).
    """

    name = "quadtree"

    def __init__(self, min_cell_px: int = 8, shifts: int = 1):
        self.min_cell_px = int(min_cell_px)
        self.shifts = max(1, int(shifts))

    @classmethod
    def from_config(cls, config: HdaConfig) -> QuadtreeFinder:
        """The quadtree with the config's smallest cell and grid shifts."""
        return cls(config.quadtree_min_cell_px, config.quadtree_shifts)

    def decompose(self, mask: np.ndarray) -> list[tuple[int, int, int, int, bool]]:
        """Leaf cells (x0, y0, w, h, free) of the quadtree of a hazard mask, by level.

        Level by level and vectorised: a split halves every column and row interval
        (floor half first), so the cells of a level are the product of its column and
        row partitions; those still being split are ``alive``."""
        h, w = mask.shape
        m8 = mask.view(np.uint8) if mask.dtype == bool else (mask != 0).astype(np.uint8)
        ii = cv2.integral(m8)  # int32: enough for any image
        xs, ys = np.array([0, w]), np.array([0, h])  # the level's cell edges
        alive = np.ones((1, 1), bool)
        cells = []
        while alive.any():
            x0, x1, y0, y1 = xs[:-1], xs[1:], ys[:-1], ys[1:]
            n = ii[np.ix_(y1, x1)] - ii[np.ix_(y0, x1)] - ii[np.ix_(y1, x0)] + ii[np.ix_(y0, x0)]
            cw, ch = (x1 - x0)[None, :], (y1 - y0)[:, None]
            small = np.minimum(cw, ch) < 2 * self.min_cell_px
            leaf = alive & ((n == 0) | (n == cw * ch) | small)
            r, c = np.nonzero(leaf)
            cells += zip(
                x0[c].tolist(),
                y0[r].tolist(),
                (x1 - x0)[c].tolist(),
                (y1 - y0)[r].tolist(),
                (n[r, c] == 0).tolist(),
                strict=True,
            )
            alive &= ~leaf
            xs = np.sort(np.concatenate([xs, x0 + (x1 - x0) // 2]))
            ys = np.sort(np.concatenate([ys, y0 + (y1 - y0) // 2]))
            alive = alive.repeat(2, axis=0).repeat(2, axis=1)
        return cells

    def find(self, mask, min_size_px, cells_out=None):
        """Free quadtree leaves of smaller side >= min_size_px, largest area first."""
        mask = np.asarray(mask, bool)
        h, w = mask.shape
        cells = self.decompose(mask)
        if cells_out is not None:
            cells_out.extend(cells)  # the paper's (unshifted) tree, for the recording
        free = [c for c in cells if c[4] and min(c[2], c[3]) >= min_size_px]
        for k in range(1, self.shifts**2):
            # Shift the root by fractions of a 1/16-image cell; the part of the image
            # cut off by the shift is simply not searched in this grid.
            ox = (k % self.shifts) * w // (16 * self.shifts)
            oy = (k // self.shifts) * h // (16 * self.shifts)
            for x0, y0, cw, ch, ok in self.decompose(mask[oy:, ox:]):
                if ok and min(cw, ch) >= min_size_px:
                    free.append((x0 + ox, y0 + oy, cw, ch, True))
        free.sort(key=lambda c: -c[2] * c[3])
        kept = []
        for x0, y0, cw, ch, _ in free:
            cu, cv = x0 + (cw - 1) / 2, y0 + (ch - 1) / 2
            if any(bx <= cu < bx + bw and by <= cv < by + bh for bx, by, bw, bh in kept):
                continue
            kept.append((x0, y0, cw, ch))
        return [
            Candidate(
                (x0 + (cw - 1) / 2, y0 + (ch - 1) / 2), float(min(cw, ch)), "box", (x0, y0, cw, ch)
            )
            for x0, y0, cw, ch in kept
        ]


@SITE_FINDERS.register
class DistanceTransformFinder:
    """Largest hazard-free disks from the distance transform of the free area.

    Pixels outside the image count as hazards (nothing is known there). Peaks of the
    distance transform are taken greedily, largest first; each accepted disk suppresses
    peaks closer than its radius plus min_size_px / 2, so candidates are distinct.

    Args:
        max_candidates: most disks returned.
    """

    name = "distance"

    def __init__(self, max_candidates: int = 60):
        self.max_candidates = int(max_candidates)

    @classmethod
    def from_config(cls, config: HdaConfig) -> DistanceTransformFinder:
        """The finder returning at most the config's max_candidates disks."""
        return cls(config.max_candidates)

    def find(self, mask, min_size_px, cells_out=None):
        """Disks of diameter >= min_size_px, largest first."""
        free = np.pad((~np.asarray(mask, bool)).astype(np.uint8), 1)
        dt = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
        r_min = 0.5 * float(min_size_px)
        peak = (dt >= cv2.dilate(dt, np.ones((5, 5), np.uint8))) & (dt >= max(r_min, 1.0))
        vs, us = np.nonzero(peak)
        r = dt[vs, us]
        order = np.argsort(-r, kind="stable")
        us, vs, r = us[order].astype(float), vs[order].astype(float), r[order]
        out = []
        alive = np.ones(len(r), bool)
        while alive.any() and len(out) < self.max_candidates:
            i = int(np.argmax(alive))  # first alive = largest remaining
            u, v, ri = us[i], vs[i], float(r[i])
            # dt counts to the nearest hazard pixel centre; the free disk is 0.5 px smaller
            rf = ri - 0.5
            box = (int(u - rf), int(v - rf), int(2 * rf + 1), int(2 * rf + 1))
            out.append(Candidate((u, v), 2 * rf, "disk", box))
            alive &= np.hypot(us - u, vs - v) > ri + r_min
        return out


@SITE_FINDERS.register
class QuadtreeRegionsFinder(QuadtreeFinder):
    """The paper's quadtree with its free leaves merged into regions before the VFDE check.

    A single quadtree's free cell must be a whole aligned quadrant: on a 1024 px frame a
    10 m VFDE (about 52 x 37 px) fits only where a 64 x 48 px quadrant is free, which a
    rendered frame of lunar terrain almost never offers. Here the leaves of the paper's
    decomposition that are free, of any size, are merged with their free neighbours (cells
    that share an edge) into regions, in which the largest inscribed discs (greedy peaks
    of the distance transform, `DistanceTransformFinder`) spanning min_size_px are the
    candidates. The leaves keep the paper's idea: hazards are known at the quadtree's
    resolution (a mixed leaf at the smallest cell size counts as hazard).

    Args:
        min_cell_px: cells are not split below this side.
        max_candidates: most candidates returned (largest first).
    """

    name = "quadtree_regions"

    def __init__(self, min_cell_px: int = 8, max_candidates: int = 60):
        super().__init__(min_cell_px, 1)
        self.max_candidates = int(max_candidates)

    @classmethod
    def from_config(cls, config: HdaConfig) -> QuadtreeRegionsFinder:
        """The finder with the config's smallest cell and candidate count."""
        return cls(config.quadtree_min_cell_px, config.max_candidates)

    def find(self, mask, min_size_px, cells_out=None):
        """Discs of diameter >= min_size_px in the merged free leaves, largest first."""
        mask = np.asarray(mask, bool)
        cells = self.decompose(mask)
        if cells_out is not None:
            cells_out.extend(cells)
        free = np.zeros(mask.shape, bool)
        for x0, y0, cw, ch, ok in cells:
            if ok:
                free[y0 : y0 + ch, x0 : x0 + cw] = True
        return DistanceTransformFinder(self.max_candidates).find(~free, min_size_px)


def make_finder(config: HdaConfig) -> SiteFinder:
    """Build the site finder named by an HdaConfig.

    Raises:
        ValueError: no site finder of that name is registered (the message lists them).
    """
    return SITE_FINDERS.lookup(config.site_finder).from_config(config)
