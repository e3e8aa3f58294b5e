"""Procedural fractal relief on the terrain's two nested grids.

Procedural relief is spectral fBm in two bands that share one power spectrum
P(k) ~ k^-(2 + 2H): wavelengths of 5 coarse postings (20 m by default) and more are
synthesised on the coarse domain and evaluated exactly (Fourier sum) on both grids;
shorter ones (fading in from 3 postings) are synthesised on the fine domain only, tapered
to zero over its last 4 coarse postings (`EDGE_TAPER_POSTINGS`) so that the fine field
meets the coarse one at its edge. The amplitude is set so that the expected RMS
slope at a ``RMS_SLOPE_BASELINE_M`` baseline (Shepard et al. 2001: RMS height difference
at that lag, over the lag, along x or y) is ``tan(rms_slope_deg)``.
"""

from __future__ import annotations

import math

import numpy as np

from sim.scenario import TerrainSpec
from sim.world.grid import Grid

RMS_SLOPE_BASELINE_M = 1.0
EDGE_TAPER_POSTINGS = 4.0  # fine-only relief fades out over this many coarse postings

# Low band (coarse domain, evaluated exactly on both grids): full weight for wavelengths
# >= 5 coarse postings, fading out (cos^2 in power) by 3 postings, safely above the coarse
# grid's Nyquist limit (2 postings); the high band (fine domain) takes the complement.
_LOW_BAND_FULL_POSTINGS = 5.0
_LOW_BAND_ZERO_POSTINGS = 3.0


def _psd_shape(k: np.ndarray, hurst: float) -> np.ndarray:
    """fBm power spectrum shape k^-(2 + 2H) (k in cycles/m), zero at k = 0."""
    with np.errstate(divide="ignore"):
        s = np.where(k > 0, k ** (-(2.0 + 2.0 * hurst)), 0.0)
    return s


def _low_band_weight(k: np.ndarray, k_full: float, k_zero: float) -> np.ndarray:
    t = np.clip((k - k_full) / (k_zero - k_full), 0.0, 1.0)
    return np.cos(0.5 * np.pi * t)


def _structure(amp2: np.ndarray, fy: np.ndarray, fx: np.ndarray, n: int, lag_m: float) -> float:
    """Expected mean square height difference at ``lag_m`` (x and y averaged) of a field
    (1/n) * sum amp * W * e^{2 pi i k x} with unit white noise W: (2/n) sum amp^2 (1 - cos)."""
    cos = 0.5 * (np.cos(2 * np.pi * fx[None, :] * lag_m) + np.cos(2 * np.pi * fy[:, None] * lag_m))
    return float(2.0 / n * np.sum(amp2 * (1.0 - cos)))


def fractal_relief(
    spec: TerrainSpec, rng: np.random.Generator, fine: Grid, coarse: Grid
) -> tuple[np.ndarray, np.ndarray]:
    """Fractal relief on the fine and the coarse grid (see the module docstring).

    Args:
        spec: the terrain section (``hurst``, ``rms_slope_deg``).
        rng: the terrain's generator: draws the coarse band's noise, then the fine band's.
        fine, coarse: the two grids (their heights are not read).

    Returns:
        (fine heights, coarse heights), m.
    """
    pc, pf = coarse.posting_m, fine.posting_m
    k_full = 1.0 / (_LOW_BAND_FULL_POSTINGS * pc)
    k_zero = 1.0 / (_LOW_BAND_ZERO_POSTINGS * pc)
    # Low band: a periodic field on the coarse grid's span, kept as Fourier coefficients.
    nc = coarse.nx - 1
    noise_c = rng.standard_normal((nc, nc))
    freq_c = np.fft.fftfreq(nc, d=pc)
    m = min(nc // 2 - 1, int(math.ceil(k_zero * nc * pc)))
    idx = np.r_[0 : m + 1, nc - m : nc]
    f_low = freq_c[idx]
    k_low = np.hypot(f_low[:, None], f_low[None, :])
    # Amplitude for PSD P(k) on a grid of posting p: sqrt(P) / p (variance (1/n) sum amp^2).
    amp_low = np.sqrt(_psd_shape(k_low, spec.hurst)) / pc * _low_band_weight(k_low, k_full, k_zero)
    coef = np.fft.fft2(noise_c)[np.ix_(idx, idx)] * amp_low / (nc * nc)
    d_low = _structure(amp_low**2, f_low, f_low, nc * nc, RMS_SLOPE_BASELINE_M)
    # High band: periodic on the fine grid's span, the complement of the low band.
    nf = fine.nx - 1
    noise_f = rng.standard_normal((nf, nf))
    freq_f = np.fft.fftfreq(nf, d=pf)
    k_f = np.hypot(freq_f[:, None], freq_f[None, :])
    w_low = _low_band_weight(k_f, k_full, k_zero)
    amp_high = np.sqrt(_psd_shape(k_f, spec.hurst)) / pf * np.sqrt(np.clip(1 - w_low**2, 0, 1))
    high = np.real(np.fft.ifft2(np.fft.fft2(noise_f) * amp_high))
    d_high = _structure(amp_high**2, freq_f, freq_f, nf * nf, RMS_SLOPE_BASELINE_M)
    target = (math.tan(math.radians(spec.rms_slope_deg)) * RMS_SLOPE_BASELINE_M) ** 2
    scale = math.sqrt(target / (d_low + d_high)) if d_low + d_high > 0 else 0.0

    def low_at(g: Grid) -> np.ndarray:
        ex = np.exp(2j * np.pi * np.outer(g.x_m - coarse.x0_m, f_low))
        ey = np.exp(2j * np.pi * np.outer(g.y_m - coarse.y0_m, f_low))
        t = coef @ ex.T  # (modes_y, nx)
        return ey.real @ t.real - ey.imag @ t.imag  # real part of ey @ t

    high = np.pad(high, ((0, 1), (0, 1)), mode="wrap")  # periodic: last node = first
    taper_m = min(EDGE_TAPER_POSTINGS * pc, (fine.nx - 1) * pf / 4.0)
    high *= _edge_taper(fine, taper_m)
    return scale * (low_at(fine) + high), scale * low_at(coarse)


def _edge_taper(g: Grid, width_m: float) -> np.ndarray:
    """1 inside, raised-cosine down to 0 at the grid's edge over ``width_m``."""

    def ramp(v, lo, hi):
        d = np.minimum(v - lo, hi - v)
        t = np.clip(d / width_m, 0.0, 1.0) if width_m > 0 else np.ones_like(d)
        return 0.5 - 0.5 * np.cos(np.pi * t)

    return ramp(g.y_m, g.y0_m, g.y_max_m)[:, None] * ramp(g.x_m, g.x0_m, g.x_max_m)[None, :]
