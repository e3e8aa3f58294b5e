"""Footprint model in the paper's geometry (DESIGN.md section 4)."""

import numpy as np
import pytest

from hda import footprint as fp
from tests.hda.synthetic import PAPER_K, PAPER_SIZE_PX, scaled_K

R0_W = np.array([-400.0, 0.0, 400.0])  # 400 m altitude, 400 m downrange


def paper_pose():
    return fp.look_at_R_WC(R0_W, np.zeros(3)), R0_W


def test_look_at_projects_ils_to_principal_point():
    R_WC, r_W = paper_pose()
    uv, depth = fp.project(np.zeros((1, 3)), PAPER_K, R_WC, r_W)
    np.testing.assert_allclose(uv[0], PAPER_K[:2, 2], atol=1e-9)
    assert depth[0] == pytest.approx(400 * np.sqrt(2))
    # Camera y (down in the image) points towards the near ground: negative z and -x.
    assert R_WC[2, 1] < 0 and R_WC[0, 1] < 0
    np.testing.assert_allclose(R_WC.T @ R_WC, np.eye(3), atol=1e-12)


def test_exact_footprint_130_px_across_92_along():
    R_WC, r_W = paper_pose()
    u, v = PAPER_K[0, 2], PAPER_K[1, 2]
    across, along = fp.ground_resolution_m_per_px(u, v, PAPER_K, R_WC, r_W)
    assert across == pytest.approx(566.0 / 7363.6, rel=2e-3)  # 0.0768 m/px
    assert along == pytest.approx(across * np.sqrt(2), rel=1e-2)  # 45 deg foreshortening
    w_px, h_px = fp.vfde_extent_px(u, v, 10.0, PAPER_K, R_WC, r_W)
    assert w_px == pytest.approx(130, abs=3)
    assert h_px == pytest.approx(92, abs=3)


def test_vfde_extents_of_many_pixels_at_once():
    # Nadir camera 100 m up, f = 1000 px: a 10 m disc is 100 px across everywhere.
    K = np.array([[1000.0, 0, 499.5], [0, 1000.0, 499.5], [0, 0, 1]])
    R_WC = np.diag([1.0, -1.0, -1.0])
    uv = [[0.0, 0.0], [499.5, 499.5], [999.0, 300.0]]
    ext = fp.vfde_extents_px(uv, 10.0, K, R_WC, [0.0, 0.0, 100.0])
    np.testing.assert_allclose(ext, 100.0, rtol=2e-3)  # 72 boundary points: cos(pi/72)
    # The paper's 45 deg view: a pixel above the horizon sees no ground.
    R_WC, r_W = paper_pose()
    ext = fp.vfde_extents_px(
        [[PAPER_K[0, 2], PAPER_K[1, 2]], [1296.0, -20000.0]], 10.0, PAPER_K, R_WC, r_W
    )
    assert ext[0] == pytest.approx(
        fp.vfde_extent_px(PAPER_K[0, 2], PAPER_K[1, 2], 10.0, PAPER_K, R_WC, r_W)
    )
    assert np.isnan(ext[1]).all()


def test_backprojection_roundtrip():
    R_WC, r_W = paper_pose()
    uv = np.array([[0.0, 0.0], [2591.0, 1943.0], [100.0, 1500.0]])
    P = fp.backproject_to_plane(uv, PAPER_K, R_WC, r_W)
    np.testing.assert_allclose(P[:, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(fp.project(P, PAPER_K, R_WC, r_W)[0], uv, atol=1e-6)


def test_ray_missing_plane_gives_nan():
    R_WC = fp.look_at_R_WC(R0_W, R0_W + [1.0, 0.0, 0.5])  # looking above the horizon
    P = fp.backproject_to_plane([[1295.5, 971.5]], PAPER_K, R_WC, R0_W)
    assert np.all(np.isnan(P))


def test_paper_resolution_equation_as_written():
    """The paper's approximate equation: what it gives in the paper's geometry.

    The intended reading (angLocation = pixLocation / numPixels * FOV) at the centre pixel
    gives 78 px per 10 m with the text's 45 deg FOV and 184 px with the 19.96 deg FOV of
    K; the literal print (pixLocation / (numPixels * FOV), radians) gives 47 px and 95 px.
    The exact model gives 130 px; the paper quotes about 128 px.
    """
    n = PAPER_SIZE_PX[0]
    fov_k = 2 * np.arctan(n / 2 / PAPER_K[0, 0])
    assert np.degrees(fov_k) == pytest.approx(19.96, abs=0.01)
    cant = np.radians(45)

    def px(fov, literal):
        return 10.0 / fp.paper_resolution_m_per_px(n / 2, n, fov, 400.0, cant, literal)

    assert px(np.radians(45), False) == pytest.approx(78, abs=1)
    assert px(fov_k, False) == pytest.approx(184, abs=1)
    assert px(np.radians(45), True) == pytest.approx(47, abs=1)
    assert px(fov_k, True) == pytest.approx(95, abs=1)


def test_scaled_K_keeps_geometry():
    K = scaled_K(1024)
    R_WC, r_W = paper_pose()
    uv, _ = fp.project(np.zeros((1, 3)), K, R_WC, r_W)
    np.testing.assert_allclose(uv[0], K[:2, 2])
    w_px, _ = fp.vfde_extent_px(K[0, 2], K[1, 2], 10.0, K, R_WC, r_W)
    assert w_px == pytest.approx(130 * 1024 / 2592, abs=1.5)


def test_region_on_plane_square():
    """A pixel box whose ground image is known: area and inscribed radius."""
    K = np.array([[1000.0, 0, 499.5], [0, 1000.0, 499.5], [0, 0, 1]])
    r_W = np.array([0.0, 0.0, 100.0])
    R_WC = fp.look_at_R_WC(r_W, np.zeros(3), up_W=np.array([1.0, 0.0, 0.0]))  # nadir
    bnd = fp.box_boundary_px(450, 450, 100, 100)
    area, radius, c = fp.region_on_plane(bnd, (499.5, 499.5), K, R_WC, r_W)
    assert area == pytest.approx(100.0, rel=1e-6)  # 10 m x 10 m at 0.1 m/px
    assert radius == pytest.approx(5.0, rel=1e-6)
    np.testing.assert_allclose(c, 0.0, atol=1e-9)
