"""Plane fits: the paper's least squares (shifted and not) against total least squares."""

import numpy as np
import pytest

from hda.planes import fit_plane, fit_plane_paper, fit_plane_tls


def noisy_plane(
    slope_deg, offset_m, centre_xy=(0.0, 0.0), n=400, sigma_m=0.02, seed=0, azimuth_deg=30.0
):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-5, 5, (n, 2)) + centre_xy
    a = np.radians(azimuth_deg)
    g = np.tan(np.radians(slope_deg)) * np.array([np.cos(a), np.sin(a)])
    z = offset_m + (xy - centre_xy) @ g + rng.normal(0.0, sigma_m, n)
    return np.column_stack([xy, z])


@pytest.mark.parametrize("slope_deg", [0.0, 2.0, 5.0, 10.0, 15.0, 20.0])
@pytest.mark.parametrize("offset_m", [0.0, 35.0])
@pytest.mark.parametrize("method", ["tls", "paper"])
def test_slope_within_0p2_deg(slope_deg, offset_m, method):
    P = noisy_plane(slope_deg, offset_m, seed=int(slope_deg * 10 + offset_m))
    fit = fit_plane(P, method)
    assert fit.slope_deg == pytest.approx(slope_deg, abs=0.2)
    assert fit.roughness_rms_m == pytest.approx(0.02, rel=0.25)
    assert fit.normal_W[2] > 0


def test_unshifted_paper_form_breaks_through_origin():
    """a x + b y + c z = 1 cannot hold for a plane through the origin (W's origin is on
    the surface): the unshifted fit is ill-conditioned and its slope and residuals are
    wrong; shifted and TLS fits are not affected."""
    errs = []
    for seed in range(5):
        P = noisy_plane(5.0, 0.0, seed=seed)
        raw = fit_plane_paper(P, shift_m=None)
        shifted = fit_plane_paper(P, shift_m=1000.0)
        tls = fit_plane_tls(P)
        errs.append(abs(raw.slope_deg - 5.0))
        assert raw.roughness_m > 0.3  # residuals blow up to the plane's extent
        assert abs(shifted.slope_deg - 5.0) < 0.2 and abs(tls.slope_deg - 5.0) < 0.2
        assert shifted.roughness_m < 0.1 and tls.roughness_m < 0.1
    assert max(errs) > 1.0
    # Away from the origin the paper's form works unshifted.
    far = fit_plane_paper(noisy_plane(5.0, 0.0, centre_xy=(300.0, 200.0)), shift_m=None)
    assert far.slope_deg == pytest.approx(5.0, abs=0.2)


def test_roughness_sees_a_rock():
    P = noisy_plane(3.0, 0.0, sigma_m=0.01)
    P[0, 2] += 0.5
    fit = fit_plane_tls(P)
    assert fit.roughness_m == pytest.approx(0.5, abs=0.05)
    assert fit.roughness_rms_m < 0.05


def test_fits_agree_and_plane_equation():
    P = noisy_plane(7.0, 12.0, centre_xy=(40.0, -20.0))
    a, b = fit_plane_tls(P), fit_plane_paper(P)
    np.testing.assert_allclose(a.normal_W, b.normal_W, atol=1e-3)
    assert abs(P @ a.normal_W - a.d_m).max() == pytest.approx(a.roughness_m)
