"""The signal of the printed masks for the checks: optics' forward model on stripe textures.

The signal is optics' (:mod:`optics.simulator`), evaluated for what fabrication changes with
optics' own kernels and defaults: the gain and read noise are :class:`optics.electronics.
Electronics`' defaults, the detector weight D Omega is :func:`optics.weights.detector_weight`
(with :class:`optics.settings.OpticsSettings`' directional exponent), the photodiode blur
width is ``geometry.blur_width_mask_m(h)``. Only the evaluation is specialised, so that a
print can be judged at a few um (the simulator's grids are ~100 um): for a texture constant
along y the fast path's column profile of a band is the texture times the band's y-integral
of D Omega, and the signal is a 1-D correlation along x, evaluated here on a fine grid
(``tests/mask_fab/test_mask_fab.py`` checks it against ``optics.simulate``'s reference path):

* the ground texture is a *stripe texture* (constant along y, the paper's 1-D theory and the
  texture a Gabor mask responds to most); it is white noise at the simulator's resolution:
  independent uniform [0, 1] values on a grid of ``W / SIM_PIXELS`` in the mask plane (the
  paper resamples each view to 128 x 128), linearly interpolated;
* the detector signal is optics'
  ``G * integral of I_b(x) T(x, y) D Omega / dA dx dy`` over the mask square, with ``G`` the
  simulator's default gain (V per unit optical signal), ``I_b`` the texture blurred by the
  photodiode area (a box of width ``geometry.blur_width_mask_m(h)`` in the mask plane,
  docs/conventions.md), ``D Omega / dA = f^(n+1) / r^(n+3)`` (``detector_weight`` per unit area);
* the printed transmittance is exactly what the artwork makes on the process
  (``BandArt.t_print``, averaged onto a fine grid).

The pattern's frequency and phase are measured by a least-squares fit of the design's own
shape (envelope and gate from optics) with free frequency, amplitude and phase to the
printed differential profile T(+) - T(-) of each pair.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.fft import irfft, next_fast_len, rfft
from scipy.ndimage import uniform_filter1d
from scipy.optimize import minimize_scalar

from optics.electronics import Electronics
from optics.settings import OpticsSettings
from optics.weights import detector_weight

from .layout import BandArt, Layout, design_profiles

OPTICS = OpticsSettings()
"""The detector model the checks use: optics' defaults."""
SIGNAL_GAIN_V = float(Electronics().gain_v)
DIRECTIONAL_EXPONENT = float(OPTICS.directional_exponent)
READ_NOISE_V = float(Electronics().read_noise_v)
"""Gain (V per unit optical signal, albedo x sr), the directional exponent n of
D = cos^n(theta), and the read noise (V): optics' defaults."""


def weight_density(x_m, y_m, f_m: float) -> np.ndarray:
    """D Omega per unit mask area, f^(n+1) / r^(n+3), at mask-local (x, y) relative to the
    photodiode axis: optics' :func:`~optics.weights.detector_weight` (numpy in and out)."""
    x = torch.as_tensor(np.asarray(x_m, dtype=np.float64))
    y = torch.as_tensor(np.asarray(y_m, dtype=np.float64))
    x, y = torch.broadcast_tensors(x, y)
    return detector_weight(x, y, f_m, 1.0, OPTICS).numpy()


SIM_PIXELS = 128
"""Pixels across one mask width in the simulator's views (the paper: 128 x 128)."""


def grid(geometry, dx_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell edges and centres of a fine grid over the mask square (mask-local x, m)."""
    half = geometry.mask_side_m / 2
    n = max(8, round(geometry.mask_side_m / dx_m))
    e = np.linspace(-half, half, n + 1)
    return e, 0.5 * (e[1:] + e[:-1])


def piecewise_average(edges: np.ndarray, values: np.ndarray, grid_edges: np.ndarray):
    """Exact mean of a piecewise-constant function over each cell of ``grid_edges``."""
    cum = np.concatenate([[0.0], np.cumsum(np.diff(edges) * values)])
    c = np.interp(grid_edges, edges, cum)
    return np.diff(c) / np.diff(grid_edges)


def printed_band(band: BandArt, grid_edges: np.ndarray) -> np.ndarray:
    return piecewise_average(band.edges_m, band.t_print, grid_edges)


def band_heights(layout: Layout) -> list[np.ndarray]:
    return [np.array([b.y1_m - b.y0_m for b in ma.bands]) for ma in layout.masks]


def row_weights(layout: Layout, centres: np.ndarray, n_gauss: int = 24) -> list[np.ndarray]:
    """Per detector, (R, N): integral over each row's y of D Omega / dA = f^(n+1) / r^(n+3)
    at mask-local x (m); the mask square is centred under its photodiode."""
    f = layout.geometry.mask_distance_m
    gx, gw = np.polynomial.legendre.leggauss(n_gauss)
    out = []
    for ma in layout.masks:
        rows = []
        for b in ma.bands:
            y = 0.5 * (b.y0_m + b.y1_m) + 0.5 * (b.y1_m - b.y0_m) * gx
            dens = weight_density(centres[:, None], y[None, :], f)
            rows.append(0.5 * (b.y1_m - b.y0_m) * dens @ gw)
        out.append(np.stack(rows))
    return out


def printed_profiles(layout: Layout, grid_edges: np.ndarray) -> list[np.ndarray]:
    """Per detector, (R, N) printed transmittance of each band on the grid."""
    return [np.stack([printed_band(b, grid_edges) for b in ma.bands]) for ma in layout.masks]


def design_on_grid(layout: Layout, centres: np.ndarray) -> list[np.ndarray]:
    """Per detector, (R, N) design transmittance of each (non-empty) band on the grid."""
    from optics.masks import Mask

    prof = design_profiles(Mask(layout.params, learnable=False), layout.geometry, centres)
    return [prof[ma.detector, [b.band for b in ma.bands]] for ma in layout.masks]


# -------------------------------------------------------------------------- residue
TEXTURES = ("natural", "white")


def texture_knots(rng: np.random.Generator, n: int, kind: str = "natural") -> np.ndarray:
    """Texture values on the simulator's pixel grid, within [0, 1].

    ``white``: independent uniform [0, 1] (flat spectrum up to the simulator's Nyquist, the
    hardest case). ``natural``: amplitude spectrum falling as 1/f (natural-image statistics),
    scaled to mean 0.5 and standard deviation 0.2, clipped to [0, 1].
    """
    if kind == "white":
        return rng.uniform(0.0, 1.0, n)
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n)
    f[0] = np.inf
    t = np.fft.irfft(spec / (f * n), n)
    t = (t - t.mean()) / (t.std() + 1e-300)
    return np.clip(0.5 + 0.2 * t, 0.0, 1.0)


def texture_knots_2d(rng: np.random.Generator, ny: int, nx: int, kind: str = "natural"):
    """(ny, nx) texture on the simulator's pixel grid, within [0, 1]: ``white`` independent
    uniform pixels; ``natural`` an isotropic 1/f amplitude spectrum (1/|k|), mean 0.5, sd
    0.2, clipped."""
    if kind == "white":
        return rng.uniform(0.0, 1.0, (ny, nx))
    spec = np.fft.rfft2(rng.standard_normal((ny, nx)))
    ky = np.fft.fftfreq(ny)[:, None]
    kx = np.fft.rfftfreq(nx)[None, :]
    k = np.hypot(ky, kx)
    k[0, 0] = np.inf
    t = np.fft.irfft2(spec / k, (ny, nx))
    t = (t - t.mean()) / (t.std() + 1e-300)
    return np.clip(0.5 + 0.2 * t, 0.0, 1.0)


def _hat_integral(t: np.ndarray, a: float) -> np.ndarray:
    """Integral from -inf to t of the hat function max(0, 1 - |s| / a)."""
    t = np.clip(t, -a, a)
    return np.where(t < 0, (t + a) ** 2 / (2 * a), a - (a - t) ** 2 / (2 * a))


@dataclass
class Residue:
    """Residue of the print (V rms per detector) for one texture spectrum.

    ``stripe_v``: stripe texture (constant along y: the worst case for an error of the print
    averaged along y, and the texture a Gabor mask responds to most); ``field_v``: an
    isotropic 2-D texture (varies along y too: the only one that sees how the print is laid
    out along y); ``rms_v`` the larger of the two, per detector.
    """

    rms_v: np.ndarray  # (4,)
    stripe_v: np.ndarray  # (4,)
    field_v: np.ndarray  # (4,)
    signal_rms_v: np.ndarray  # (4,) the ideal signal's AC rms (stripe texture), V
    blur_m: float
    dx_m: float


def _row_nodes(bands: list[BandArt], step: float, n_gauss: int = 3):
    """Gauss-Legendre nodes over every row's y range (pieces of at most ``step``)."""
    gx, gw = np.polynomial.legendre.leggauss(n_gauss)
    ys, ws, idx = [], [], []
    for i, b in enumerate(bands):
        h = b.y1_m - b.y0_m
        m = max(1, math.ceil(h / step))
        e = b.y0_m + h * np.arange(m + 1) / m
        c, hw = 0.5 * (e[1:] + e[:-1]), 0.5 * np.diff(e)
        ys.append((c[:, None] + hw[:, None] * gx[None, :]).ravel())
        ws.append((hw[:, None] * gw[None, :]).ravel())
        idx.append(np.full(ys[-1].size, i))
    return np.concatenate(ys), np.concatenate(ws), np.concatenate(idx)


def halftone_residue(
    layout: Layout,
    *,
    h_m: float | None = None,
    dx_m: float = 4e-6,
    n_textures: int = 3,
    travel_widths: float = 3.0,
    seed: int = 0,
    texture: str = "natural",
) -> Residue:
    """RMS difference between the signals of the printed and the designed masks, V.

    Signal model (module docstring): ``s(x0) = G * integral of I_b(x + x0, y) T(x, y) D Omega
    / dA dx dy`` over the mask square, the texture ``I`` moving along x by ``x0`` over
    ``travel_widths`` mask widths, ``I_b`` it blurred by the photodiode box (side
    ``blur_width_mask_m(h)`` in x *and* y). ``T`` is the print row by row (each row is
    constant along y over its own y range, so the y-integral is exact up to the smooth
    weight, 3-point Gauss per <= 1/2 texture pixel): the model assumes nothing about the
    print being the same in every row. Two textures with the same spectrum kind: a stripe
    texture (constant along y) and an isotropic 2-D texture, both on the simulator's
    128-pixel grid (``W / 128`` in the mask plane) with bilinear interpolation. The 2-D one
    is evaluated exactly for that interpolation: with the box, each texture row k acts
    through the weight ``psi_k(y)`` = box * hat, so the signal is a sum over texture rows of
    1-D correlations along x. Each window is made zero-mean before the RMS (the decoder sees
    zero-mean windows); the mean over ``n_textures`` seeded textures is reported.
    """
    if texture not in TEXTURES:
        raise ValueError(f"texture must be one of {TEXTURES}, got {texture!r}")
    prep = prepare_residue(layout, h_m=h_m, dx_m=dx_m)
    return evaluate_residue(
        prep, n_textures=n_textures, travel_widths=travel_widths, seed=seed, texture=texture
    )


@dataclass
class _ResiduePrep:
    err_r: list  # per detector (J, N): print-error weight per texture row, box-blurred in x
    ide_r: list  # the same for the ideal mask
    ky: np.ndarray
    gc: np.ndarray
    dx: float
    blur_m: float
    mask_side_m: float
    tex_m: float


def prepare_residue(layout: Layout, *, h_m: float | None = None, dx_m: float = 4e-6):
    """The texture-independent part of :func:`halftone_residue` (reuse it for several
    textures)."""
    geo = layout.geometry
    h = geo.h_nom_m if h_m is None else h_m
    b = float(geo.blur_width_mask_m(h))
    ge, gc = grid(geo, dx_m)
    dx = float(ge[1] - ge[0])
    w = geo.mask_side_m
    tex = w / SIM_PIXELS
    f = geo.mask_distance_m
    ky = np.arange(-w / 2 - b / 2 - 2 * tex, w / 2 + b / 2 + 2 * tex, tex)
    des_all = design_on_grid(layout, gc)
    nb = max(1, round(b / dx))
    # per detector: (J, N) weights of the print error and of the ideal mask per texture row
    err_r, ide_r = [], []
    for ma, de in zip(layout.masks, des_all):
        yn, wn, ri = _row_nodes(ma.bands, tex / 2)
        pr = np.stack([printed_band(bd, ge) for bd in ma.bands])
        er = pr - de
        psi = (
            _hat_integral(yn[None, :] - ky[:, None] + b / 2, tex)
            - _hat_integral(yn[None, :] - ky[:, None] - b / 2, tex)
        ) / b  # (J, nodes)
        acc_e = np.zeros((ky.size, gc.size))
        acc_i = np.zeros((ky.size, gc.size))
        for s0 in range(0, yn.size, 512):
            sl = slice(s0, s0 + 512)
            wt = wn[sl, None] * weight_density(gc[None, :], yn[sl, None], f)
            acc_e += psi[:, sl] @ (wt * er[ri[sl]])
            acc_i += psi[:, sl] @ (wt * de[ri[sl]])
        err_r.append(uniform_filter1d(acc_e, nb, axis=1, mode="constant"))
        ide_r.append(uniform_filter1d(acc_i, nb, axis=1, mode="constant"))
    return _ResiduePrep(err_r, ide_r, ky, gc, dx, b, w, tex)


def evaluate_residue(
    prep: _ResiduePrep,
    *,
    n_textures: int = 3,
    travel_widths: float = 3.0,
    seed: int = 0,
    texture: str = "natural",
) -> Residue:
    """:func:`halftone_residue` for prepared weights."""
    if texture not in TEXTURES:
        raise ValueError(f"texture must be one of {TEXTURES}, got {texture!r}")
    err_r, ide_r, ky, gc, dx = prep.err_r, prep.ide_r, prep.ky, prep.gc, prep.dx
    w, tex, b = prep.mask_side_m, prep.tex_m, prep.blur_m
    rng = np.random.default_rng(seed)  # stripe textures: the same draws as the 1-D model
    rng2 = np.random.default_rng([seed, 2])  # 2-D textures
    n_x = gc.size
    n_shift = round(travel_widths * w / dx)
    L = n_x + n_shift
    xs = np.arange(L) * dx
    kx = np.arange(0.0, L * dx + 2 * tex, tex)
    nfft = next_fast_len(L + n_x, real=True)
    scale = SIGNAL_GAIN_V * dx
    stripe, field, sig = np.zeros(4), np.zeros(4), np.zeros(4)
    # correlation s(x0) = sum_i tex[i + x0] wgt[i] = irfft(FT(tex) conj(FT(wgt))); for the 2-D
    # texture the sum over texture rows is taken in the frequency domain
    fe = [np.conj(rfft(e, nfft, axis=-1)) for e in err_r]
    fe1 = [f_.sum(0) for f_ in fe]
    fi1 = [np.conj(rfft(i_.sum(0), nfft)) for i_ in ide_r]

    def rms(spec):
        s = scale * irfft(spec, nfft)[: n_shift + 1]
        return float(np.sqrt(np.mean((s - s.mean()) ** 2)))

    for _ in range(n_textures):
        t1 = np.interp(xs, kx, texture_knots(rng, kx.size, texture))
        ft1 = rfft(t1, nfft)
        t2 = texture_knots_2d(rng2, ky.size, kx.size, texture)
        t2 = np.stack([np.interp(xs, kx, row) for row in t2])
        ft2 = rfft(t2, nfft, axis=-1)
        for k in range(4):
            stripe[k] += rms(ft1 * fe1[k]) / n_textures
            sig[k] += rms(ft1 * fi1[k]) / n_textures
            field[k] += rms(np.einsum("jf,jf->f", ft2, fe[k])) / n_textures
    return Residue(np.maximum(stripe, field), stripe, field, sig, b, dx)


# ---------------------------------------------------------------- frequency and phase
@dataclass
class PairFit:
    xi: float  # cycles per mask width
    phase_deg: float  # phase at the designed pattern centre (cos: 0, sin: -90)
    amplitude: float


@dataclass
class Perturbation:
    """Fabrication errors: relative scale about the array centre and per-mask x shifts (m)."""

    scale: float = 0.0
    shift_m: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


def _pattern_band(layout: Layout) -> int:
    return 1 if layout.geometry.gate_to_shared else 0


def pair_profile(
    layout: Layout,
    pair: int,
    x_sensor_m: np.ndarray,
    pert: Perturbation | None = None,
    source: str = "print",
    dx_m: float = 2e-6,
) -> np.ndarray:
    """Differential pattern T(+) - T(-) of a pair (0 cos, 1 sin) at sensor-frame x (m) of the
    mask plane, on the pattern band, under a fabrication perturbation."""
    geo = layout.geometry
    pert = pert or Perturbation()
    ge, gc = grid(geo, dx_m)
    r = _pattern_band(layout)
    out = np.zeros_like(x_sensor_m)
    des = design_on_grid(layout, gc) if source != "print" else None
    for sgn, k in ((1.0, 2 * pair), (-1.0, 2 * pair + 1)):
        rows = [(i, b) for i, b in enumerate(layout.masks[k].bands) if b.band == r]
        hs = np.array([b.y1_m - b.y0_m for _, b in rows])
        if source == "print":
            prof = sum(h * printed_band(b, ge) for h, (_, b) in zip(hs, rows)) / hs.sum()
        else:
            prof = des[k][rows[0][0]]
        px = geo.photodiode_xy_m[k, 0]
        x_local = (x_sensor_m - pert.shift_m[k]) / (1.0 + pert.scale) - px
        out += sgn * np.interp(x_local, gc, prof, left=0.0, right=0.0)
    return out


def fit_pair(layout: Layout, pair: int, pert: Perturbation | None = None, **kw) -> PairFit:
    """Fit the design shape with free frequency, amplitude and phase to a pair's pattern."""
    geo, p = layout.geometry, layout.params
    k = 2 * pair
    c = geo.pattern_centre_xy_m[k, 0]
    w = geo.mask_side_m
    gh = geo.gate_half_width_m() if geo.gate_to_shared else w / 2
    x = c + np.linspace(-gh, gh, 4001)[1:-1]
    y = pair_profile(layout, pair, x, pert, **kw)
    u = 2 * math.pi * (x - c) / w
    env = np.ones_like(u) if p.kind == "gabor_no_envelope" else np.exp(-(u**2) / (2 * p.sigma**2))

    def solve(xi):
        a = np.stack([env * np.cos(xi * u), env * np.sin(xi * u)], 1)
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        return coef, float(np.sum((a @ coef - y) ** 2))

    r = minimize_scalar(
        lambda xi: solve(xi)[1],
        bounds=(0.9 * p.xi0, 1.1 * p.xi0),
        method="bounded",
        options={"xatol": 1e-7 * p.xi0},
    )
    coef, _ = solve(r.x)
    amp = float(math.hypot(*coef))
    phase = math.degrees(math.atan2(-coef[1], coef[0]))
    return PairFit(float(r.x), phase, amp)


def wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


@dataclass
class FreqPhase:
    xi_cos: float
    xi_sin: float | None
    xi_err: float  # worst relative frequency error
    quad_err_deg: float | None  # (phase_cos - phase_sin) - 90
    phase_cos_deg: float
    phase_sin_deg: float | None


def freq_phase(layout: Layout, pert: Perturbation | None = None, **kw) -> FreqPhase:
    xi0 = layout.params.xi0
    fc = fit_pair(layout, 0, pert, **kw)
    if layout.params.kind == "gabor_single_pair":
        return FreqPhase(fc.xi, None, abs(fc.xi / xi0 - 1), None, fc.phase_deg, None)
    fs = fit_pair(layout, 1, pert, **kw)
    quad = wrap_deg(fc.phase_deg - fs.phase_deg - 90.0)
    xi_err = max(abs(fc.xi / xi0 - 1), abs(fs.xi / xi0 - 1))
    return FreqPhase(fc.xi, fs.xi, xi_err, quad, fc.phase_deg, fs.phase_deg)


def quadrature_per_height_deg_per_m(geometry, xi0: float) -> float:
    """|d(phase_cos - phase_sin)/dh| at h_nom: how the quadrature phase encodes height."""

    def q(h):
        return 360.0 * geometry.ground_frequency_cpm(xi0, h) * geometry.parallax_x_m(h)

    h, dh = geometry.h_nom_m, 1e-5
    return abs(q(h + dh) - q(h - dh)) / (2 * dh)
