"""Monte Carlo of fabrication errors: frequency/phase spread and (with a decoder) speed RMSE.

Fabrication errors drawn per sample (uniform within the profile's bounds): print scale
error, film expansion (temperature and humidity each uniform over their +- range), and an
x placement error of each mask. Each sample is turned into the printed pattern's frequency
and quadrature error (the same fit as the checks). When a decoder is given, each sample's
masks also produce simulated signals (the 1-D model of :mod:`mask_fab.signal`, constant
speed, nominal height, read noise) that the decoder turns into speed, and the speed RMSE is
compared with that of the unperturbed print on the same textures and noise.

Decoder interface: ``decoder(s_cos, s_sin, fs_hz) -> speed``, with ``s_cos``/``s_sin`` arrays
(B, T) of differential signals in volts and the result (B,) in m/s. A trained run's TCN is
passed in by the command line (``mvio check-mask/export-mask --run``; this package does not
import codesign); :func:`analytic_decoder` is the paper's analytical baseline (frequency of
the quadrature signal).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter1d

from optics.quadrature import quadrature_speed

from .layout import Layout
from .signal import (
    READ_NOISE_V,
    SIGNAL_GAIN_V,
    SIM_PIXELS,
    Perturbation,
    freq_phase,
    grid,
    printed_band,
    row_weights,
    texture_knots,
)

Decoder = Callable[[np.ndarray, np.ndarray, float], np.ndarray]


def sample_perturbations(layout: Layout, n: int, seed: int = 0) -> list[Perturbation]:
    tol = layout.process.tolerance
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        scale = rng.uniform(-1, 1) * tol.scale
        scale += tol.thermal_expansion_per_K * tol.temperature_range_K * rng.uniform(-1, 1)
        scale += tol.humidity_expansion_per_pct_rh * tol.humidity_range_pct_rh * rng.uniform(-1, 1)
        shifts = tuple(float(v) for v in rng.uniform(-1, 1, 4) * tol.placement_m)
        out.append(Perturbation(float(scale), shifts))
    return out


def analytic_decoder(layout: Layout) -> Decoder:
    """Speed from the rotation rate of z = s_cos + i s_sin (paper's analytical decoder,
    ``optics.quadrature``): the phase advance over each whole constant-speed window (flat
    weights: the texture's phase jitter dominates), about its mean."""
    geo = layout.geometry
    xi_g = geo.ground_frequency_cpm(layout.params.xi0, geo.h_nom_m)

    def decode(s_cos, s_sin, fs):
        return quadrature_speed(
            np.stack([s_cos, s_sin], 1), xi_g, fs, centre="mean", weights="flat"
        )

    return decode


def simulate_pairs(
    layout: Layout,
    pert: Perturbation,
    speeds: np.ndarray,
    *,
    fs: float = 1000.0,
    n_t: int = 1000,
    seed: int = 0,
    read_noise_v: float = READ_NOISE_V,
    dx_m: float = 8e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """(s_cos, s_sin), each (B, n_t), for constant-speed windows over natural stripe textures.

    Seeded: the same ``seed`` gives the same textures and noise for every perturbation.
    """
    geo = layout.geometry
    h = geo.h_nom_m
    f = geo.mask_distance_m
    m = (f + h) / f
    w = geo.mask_side_m
    b = float(geo.blur_width_mask_m(h))
    ge, gc = grid(geo, dx_m)
    dx = float(ge[1] - ge[0])
    weights = []
    rw = row_weights(layout, gc)
    for k, ma in enumerate(layout.masks):
        wt = sum(rw[k][i] * printed_band(bd, ge) for i, bd in enumerate(ma.bands))
        weights.append(uniform_filter1d(wt, max(1, round(b / dx)), mode="constant"))
    scale = SIGNAL_GAIN_V * dx
    rng = np.random.default_rng(seed)
    t = np.arange(n_t) / fs
    out = np.zeros((4, speeds.size, n_t))
    dg = dx * m
    span = np.max(np.abs(speeds)) * t[-1] + 2 * (w * m + geo.pitch_m * m)
    tex_px = w * m / SIM_PIXELS
    knots = np.arange(-span, span + tex_px, tex_px)
    for bi, v in enumerate(speeds):
        kv = texture_knots(rng, knots.size, "natural")
        for k in range(4):
            q = geo.photodiode_xy_m[k, 0]
            # printed mask-local x seen at sensor-frame x = q + gc (scale about array centre)
            x_local = (q + gc - pert.shift_m[k]) / (1.0 + pert.scale) - q
            wk = np.interp(x_local, gc, weights[k], left=0.0, right=0.0)
            g0 = q + gc * m  # ground point of each mask-plane sample (sensor frame)
            # s(t) = scale * sum_i wk[i] * tex(g0[i] + v t); shifts as a ground-grid correlation
            ng = int(math.ceil((g0[-1] - g0[0]) / dg)) + 1
            gg = g0[0] + np.arange(ng) * dg
            wg = np.interp(gg, g0, wk)
            lo = min(0.0, v * t[-1])
            hi = max(0.0, v * t[-1])
            shifts = np.arange(lo - dg, hi + 2 * dg, dg)
            tex = np.interp(gg[0] + shifts[0] + np.arange(ng + shifts.size) * dg, knots, kv)
            nfft = 1 << int(math.ceil(math.log2(tex.size + ng)))
            cor = np.fft.irfft(np.fft.rfft(tex, nfft) * np.conj(np.fft.rfft(wg, nfft)), nfft)
            sig = scale * cor[: shifts.size]  # dg = m dx: one ground sample per mask sample
            out[k, bi] = np.interp(v * t, shifts, sig)
    out += rng.standard_normal(out.shape) * read_noise_v
    return out[0] - out[1], out[2] - out[3]


@dataclass
class MonteCarloResult:
    n: int
    xi_err_rms: float
    xi_err_p95: float
    quad_err_rms_deg: float | None
    quad_err_p95_deg: float | None
    speed_rmse_nominal: float | None = None
    speed_rmse_mean: float | None = None
    speed_rmse_p95: float | None = None

    @property
    def speed_cost(self) -> float | None:
        if self.speed_rmse_mean is None:
            return None
        return self.speed_rmse_mean - self.speed_rmse_nominal


def run_monte_carlo(
    layout: Layout,
    *,
    n: int = 40,
    seed: int = 0,
    decoder: Decoder | None = None,
    v_max: float = 0.4,
    n_windows: int = 8,
    fs: float = 1000.0,
    n_t: int = 1000,
) -> MonteCarloResult:
    """``n`` fabrication-error samples; with a decoder, the speed RMSE of ``n_windows``
    constant-speed windows of ``n_t`` samples at ``fs`` (the decoder's window and rate)."""
    perts = sample_perturbations(layout, n, seed)
    xi_e, q_e = [], []
    for p in perts:
        fp = freq_phase(layout, p, dx_m=8e-6)
        xi_e.append(fp.xi_err)
        if fp.quad_err_deg is not None:
            q_e.append(fp.quad_err_deg)
    xi_e = np.abs(np.asarray(xi_e))
    q = np.abs(np.asarray(q_e)) if q_e else None
    res = MonteCarloResult(
        n,
        float(np.sqrt(np.mean(xi_e**2))),
        float(np.percentile(xi_e, 95)),
        None if q is None else float(np.sqrt(np.mean(q**2))),
        None if q is None else float(np.percentile(q, 95)),
    )
    if decoder is not None:
        rng = np.random.default_rng(seed + 1)
        speeds = rng.uniform(-v_max, v_max, n_windows)

        def rmse(p):
            sc, ss = simulate_pairs(layout, p, speeds, fs=fs, n_t=n_t, seed=seed + 2)
            est = np.asarray(decoder(sc, ss, fs), dtype=float)
            return float(np.sqrt(np.mean((est - speeds) ** 2)))

        res.speed_rmse_nominal = rmse(Perturbation())
        vals = np.array([rmse(p) for p in perts])
        res.speed_rmse_mean = float(vals.mean())
        res.speed_rmse_p95 = float(np.percentile(vals, 95))
    return res
