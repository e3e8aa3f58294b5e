"""Site finders on synthetic masks, and their comparison."""

import numpy as np
import pytest

from hda.sites import DistanceTransformFinder, QuadtreeFinder, QuadtreeRegionsFinder


def disks_mask(shape=(480, 640), n=25, seed=0):
    rng = np.random.default_rng(seed)
    h, w = shape
    v, u = np.mgrid[:h, :w]
    m = np.zeros(shape, bool)
    for cx, cy, r in zip(
        rng.uniform(0, w, n), rng.uniform(0, h, n), rng.uniform(5, 20, n), strict=True
    ):
        m |= (u - cx) ** 2 + (v - cy) ** 2 < r**2
    return m


def test_quadtree_cells_tile_the_image_and_free_cells_are_free():
    m = disks_mask()
    cells = QuadtreeFinder(8).decompose(m)
    area = sum(w * h for _, _, w, h, _ in cells)
    assert area == m.size
    for x0, y0, w, h, free in cells:
        if free:
            assert not m[y0 : y0 + h, x0 : x0 + w].any()


def _reference_quadtree(mask, min_cell_px):
    """The paper's recursion, written plainly: split a mixed cell into four until it is
    homogeneous or too small."""
    leaves = []

    def split(x0, y0, cw, ch):
        cell = mask[y0 : y0 + ch, x0 : x0 + cw]
        if not cell.any() or cell.all() or min(cw, ch) < 2 * min_cell_px:
            leaves.append((x0, y0, cw, ch, not cell.any()))
            return
        w1, h1 = cw // 2, ch // 2
        split(x0, y0, w1, h1)
        split(x0 + w1, y0, cw - w1, h1)
        split(x0, y0 + h1, w1, ch - h1)
        split(x0 + w1, y0 + h1, cw - w1, ch - h1)

    split(0, 0, mask.shape[1], mask.shape[0])
    return leaves


@pytest.mark.parametrize("shape, min_cell", [((480, 640), 8), ((97, 131), 3), ((768, 1024), 4)])
def test_quadtree_leaves_match_the_plain_recursion(shape, min_cell):
    for seed in range(3):
        m = disks_mask(shape, n=40, seed=seed)
        m[:: 7 + seed, ::11] = True  # isolated hazard pixels: a deep tree
        got = QuadtreeFinder(min_cell).decompose(m)
        assert sorted(got) == sorted(_reference_quadtree(m, min_cell))
        assert len(got) == len(set(got))
    # A view with offsets (the shifted grids) decomposes like a copy of it.
    view = m[5:, 3:]
    assert sorted(QuadtreeFinder(min_cell).decompose(view)) == sorted(
        _reference_quadtree(np.ascontiguousarray(view), min_cell)
    )


@pytest.mark.parametrize("finder", [QuadtreeFinder(8), DistanceTransformFinder(50)])
def test_candidates_are_hazard_free_and_big_enough(finder):
    m = disks_mask()
    cands = finder.find(m, 30)
    assert cands
    h, w = m.shape
    v, u = np.mgrid[:h, :w]
    for c in cands:
        assert c.size_px >= 30
        if c.shape == "disk":
            inside = (u - c.centre_px[0]) ** 2 + (v - c.centre_px[1]) ** 2 <= (c.size_px / 2) ** 2
        else:
            x0, y0, cw, ch = c.box_px
            inside = (u >= x0) & (u < x0 + cw) & (v >= y0) & (v < y0 + ch)
        assert not (inside & m).any()
        assert inside.any()


def test_empty_and_full_masks():
    full = np.ones((96, 128), bool)
    empty = np.zeros((96, 128), bool)
    for f in (QuadtreeFinder(8), DistanceTransformFinder(10)):
        assert f.find(full, 10) == []
        c = f.find(empty, 10)
        assert len(c) >= 1 and c[0].size_px >= 90


def test_distance_transform_finds_larger_sites_than_quadtree():
    """The quadtree's cells are aligned to powers of two, so a free area that straddles a
    split is cut; the distance transform places the disk where the area is. On random
    masks the largest DT disk is never smaller than the largest free quadtree square's
    inscribed disk, and usually larger."""
    larger = 0
    for seed in range(8):
        m = disks_mask(seed=seed)
        q = QuadtreeFinder(8).find(m, 10)
        d = DistanceTransformFinder(50).find(m, 10)
        best_q = max(c.size_px for c in q)
        best_d = max(c.size_px for c in d)
        assert best_d >= best_q - 1
        larger += best_d > best_q
        # DT candidates are distinct: no centre inside another disk.
        for i, a in enumerate(d):
            for b in d[i + 1 :]:
                assert (
                    np.hypot(a.centre_px[0] - b.centre_px[0], a.centre_px[1] - b.centre_px[1])
                    > a.size_px / 2
                )
    assert larger >= 6


def test_quadtree_regions_find_a_free_area_that_no_single_quadrant_holds():
    """A free disc 60 px across, centred off the quadtree's grid (on a 256 x 192 mask, whose
    quadrants are 128 x 96, 64 x 48, ...): no free leaf of the paper's quadtree spans
    40 px, but its free leaves merged into a region hold a 40 px disc, inside the free disc."""
    h, w = 192, 256
    vv, uu = np.mgrid[0:h, 0:w]
    centre = (128.0, 96.0)  # on the corner of four quadrants
    mask = np.hypot(uu - centre[0], vv - centre[1]) > 30.0  # hazard outside the disc
    assert QuadtreeFinder(min_cell_px=2).find(mask, 40) == []
    (best, *_) = QuadtreeRegionsFinder(min_cell_px=2).find(mask, 40)
    assert best.shape == "disk" and best.size_px >= 40
    cu, cv = best.centre_px
    assert np.hypot(cu - centre[0], cv - centre[1]) + best.size_px / 2 <= 30.0 + 1.0
