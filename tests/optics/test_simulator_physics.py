"""Physical invariants of the analytic simulator (fast path unless stated)."""

import math

import numpy as np
import pytest
import torch
from scipy import integrate, signal

from optics.geometry import SensorGeometry
from optics.masks import Mask, MaskParams
from optics.simulator import (
    Electronics,
    Illumination,
    OpticsSettings,
    simulate,
    uniform_ground_signal,
)
from optics.textures import Texture, builtin_texture
from optics.trajectory import straight_run

NO_EL = Electronics(enabled=False, gain_v=1.0)
RATE = 1000.0


def _band(f, p):
    """Band of +-40 % around the peak of the (lightly smoothed) spectrum."""
    ps = np.convolve(p, np.ones(5) / 5, mode="same")
    fp = f[int(np.argmax(ps))]
    return (f > 0.6 * fp) & (f < 1.4 * fp)


def dominant_frequency(x: np.ndarray, rate: float = RATE) -> float:
    """Power centroid of the Welch spectrum (averaged over windows) around its peak.

    A narrow-band signal made from a random texture has a random periodogram; its centroid
    over the pass band is a far steadier frequency estimate than the arg-max.
    """
    x = np.atleast_2d(x)
    f, p = signal.welch(x - x.mean(-1, keepdims=True), fs=rate, nperseg=1024, noverlap=768)
    p = p.mean(0)
    sel = _band(f, p)
    return float((f[sel] * p[sel]).sum() / p[sel].sum())


def phase_lead(a: np.ndarray, b: np.ndarray, rate: float = RATE) -> float:
    """Phase of a relative to b over the pass band (radians, in (-pi, pi])."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    f, pab = signal.csd(
        a - a.mean(-1, keepdims=True), b - b.mean(-1, keepdims=True), fs=rate, nperseg=1024
    )
    f, paa = signal.welch(a - a.mean(-1, keepdims=True), fs=rate, nperseg=1024)
    sel = _band(f, paa.mean(0))
    # scipy's csd is conj(A) B: its angle is phase(b) - phase(a)
    return float(-np.angle(pab.mean(0)[sel].sum()))


def straight_runs(v, duration, h, n=6):
    """n parallel straight runs over different parts of the texture, batched (n, T, 5)."""
    return torch.stack(
        [
            torch.as_tensor(
                straight_run(v, duration, RATE, h, x0_m=0.013 * i, y0_m=0.037 * i).poses
            )
            for i in range(n)
        ]
    )


def run(traj, tex, mask, geo, **kw):
    with torch.no_grad():
        return simulate(traj, tex, mask, geo, electronics=NO_EL, **kw)


@pytest.fixture(scope="module")
def white():
    return builtin_texture("white", seed=3, pixel_size_m=0.5e-3)


@pytest.mark.slow
def test_dominant_frequency_is_xi_times_v(white):
    """Spectrally flat texture: f = xi0 f/(W (f + h)) v (the paper's Eq. 2)."""
    geo = SensorGeometry()
    mask = Mask(MaskParams(sigma=2.5))  # narrow spectral peak: a clean frequency estimate
    v = 0.5
    res = run(straight_runs(v, 4.0, geo.h_nom_m), white, mask, geo)
    expect = geo.ground_frequency_cpm(6.0, geo.h_nom_m) * v
    for s in (res.s_cos.numpy(), res.s_sin.numpy()):
        assert dominant_frequency(s) == pytest.approx(expect, rel=0.02)


@pytest.mark.slow
def test_dominant_frequency_fixed_gabor(white):
    geo = SensorGeometry()
    v = 0.4
    res = run(straight_runs(v, 4.0, geo.h_nom_m), white, Mask(), geo)
    expect = geo.ground_frequency_cpm(6.0, geo.h_nom_m) * v
    # sigma = 1 makes the pass band broad (+-17 %), so the estimate is noisier
    for s in (res.s_cos.numpy(), res.s_sin.numpy()):
        assert dominant_frequency(s) == pytest.approx(expect, rel=0.03)


def test_reversal_flips_quadrature_phase():
    geo = SensorGeometry()
    tex = builtin_texture("gravel")
    fwd = run(straight_run(0.3, 4.0, RATE, geo.h_nom_m), tex, Mask(), geo)
    bwd = run(straight_run(-0.3, 4.0, RATE, geo.h_nom_m, x0_m=1.2), tex, Mask(), geo)
    pf = phase_lead(fwd.s_cos[0].numpy(), fwd.s_sin[0].numpy())
    pb = phase_lead(bwd.s_cos[0].numpy(), bwd.s_sin[0].numpy())
    assert abs(abs(pf) - math.pi / 2) < math.radians(15)
    assert abs(abs(pb) - math.pi / 2) < math.radians(15)
    assert np.sign(pf) == -np.sign(pb)


def test_signals_are_linear_in_texture():
    geo = SensorGeometry()
    a = builtin_texture("fractal", seed=1).image
    b = builtin_texture("pebbles", seed=2).image
    ta, tb = Texture(0.4 * a), Texture(0.4 * b[: a.shape[0], : a.shape[1]])
    tab = Texture(0.4 * a + 0.4 * b[: a.shape[0], : a.shape[1]])
    traj = straight_run(0.2, 0.3, RATE, geo.h_nom_m)
    m = Mask()
    for path in ("fast", "reference"):
        opt = OpticsSettings(view_resolution=32)
        ra, rb, rab = (run(traj, t, m, geo, path=path, optics=opt).optical for t in (ta, tb, tab))
        torch.testing.assert_close(rab, ra + rb, rtol=1e-5, atol=1e-9)


@pytest.mark.slow
def test_height_scales_frequency_and_shifts_phase_by_parallax(white):
    geo = SensorGeometry()
    mask = Mask(MaskParams(sigma=2.5))
    v = 0.5
    h1, h2 = geo.h_nom_m, 1.3 * geo.h_nom_m
    r1 = run(straight_runs(v, 4.0, h1), white, mask, geo)
    r2 = run(straight_runs(v, 4.0, h2), white, mask, geo)
    f1 = dominant_frequency(r1.s_cos.numpy())
    f2 = dominant_frequency(r2.s_cos.numpy())
    f = geo.mask_distance_m
    assert f2 / f1 == pytest.approx((f + h1) / (f + h2), rel=0.02)
    # s_sin is advanced by parallax / v: its phase relative to s_cos moves by 2 pi xi_g dx
    p1 = phase_lead(r1.s_sin.numpy(), r1.s_cos.numpy())
    p2 = phase_lead(r2.s_sin.numpy(), r2.s_cos.numpy())
    dx = geo.parallax_x_m(h2) - geo.parallax_x_m(h1)
    predicted = 2 * math.pi * geo.ground_frequency_cpm(6.0, h2) * dx
    measured = math.remainder(p2 - p1, 2 * math.pi)
    assert abs(predicted) > math.radians(20)  # the test is sensitive
    assert measured == pytest.approx(predicted, abs=math.radians(8))


def _mask_value(x, y, k, geo: SensorGeometry):
    """Independent closed form of mask k's transmittance at mask-local (x, y)."""
    half = geo.mask_side_m / 2
    if abs(x) > half or abs(y) > half:
        return 0.0
    off = geo.pattern_offset_m[k]
    gh = geo.gate_half_width_m()
    if abs(x - off[0]) > gh or abs(y - off[1]) > gh:
        return 0.00988
    u = 2 * math.pi * (x - off[0]) / geo.mask_side_m
    gab = math.exp(-(u**2) / 2) * (math.cos(6 * u) if k < 2 else math.sin(6 * u))
    m = max(gab, 0.0) if k % 2 == 0 else max(-gab, 0.0)
    return 0.00988 + (0.672 - 0.00988) * m


@pytest.mark.slow
@pytest.mark.parametrize("n_exp", [1.0, 2.5])
def test_uniform_ground_equals_integral_of_weights(n_exp):
    """Uniform albedo rho: s_k = rho * int M (f/r)^(n+3) / f^2 dA, with either path."""
    geo = SensorGeometry()
    f = geo.mask_distance_m
    rho = 0.6
    opt = OpticsSettings(directional_exponent=n_exp, view_resolution=96)
    expect = []
    for k in range(4):
        off = geo.pattern_offset_m[k]
        gh = geo.gate_half_width_m()
        half = geo.mask_side_m / 2

        def fn(y, x, k=k):
            return (
                _mask_value(x, y, k, geo)
                * (f / math.sqrt(f * f + x * x + y * y)) ** (n_exp + 3)
                / f**2
            )

        # integrate the gated pattern band finely, the t_min surround coarsely
        inner, _ = integrate.dblquad(
            fn, off[0] - gh, off[0] + gh, off[1] - gh, off[1] + gh, epsabs=1e-10, epsrel=1e-7
        )
        whole_tmin, _ = integrate.dblquad(
            lambda y, x: 0.00988 * (f / math.sqrt(f * f + x * x + y * y)) ** (n_exp + 3) / f**2,
            -half,
            half,
            -half,
            half,
        )
        gate_tmin, _ = integrate.dblquad(
            lambda y, x: 0.00988 * (f / math.sqrt(f * f + x * x + y * y)) ** (n_exp + 3) / f**2,
            off[0] - gh,
            off[0] + gh,
            off[1] - gh,
            off[1] + gh,
        )
        expect.append(rho * (inner + whole_tmin - gate_tmin))
    expect = torch.tensor(expect, dtype=torch.float64)
    tex = Texture(np.full((64, 64), rho, dtype=np.float32))
    traj = straight_run(0.1, 0.01, RATE, geo.h_nom_m)
    # the fast path integrates the band profiles exactly; the reference point-samples the
    # mask at its view_resolution pixel centres, which costs it a few 0.1 % at N = 96
    for path, tol in (("fast", 1e-3), ("reference", 1e-2)):
        res = run(traj, tex, Mask(), geo, path=path, optics=opt)
        torch.testing.assert_close(res.optical[0].mean(0), expect, rtol=tol, atol=0)
    torch.testing.assert_close(
        uniform_ground_signal(Mask(), geo, rho, opt, n=768).detach(), expect, rtol=2e-3, atol=0
    )


def test_led_falloff_over_uniform_ground():
    """Uniform ground under an LED only: the detectors' signal scales as the LED irradiance
    z0^2 z^(m+1)/r^(m+3) integrated over each view; at large height it falls as 1/z^2."""
    geo = SensorGeometry()
    tex = Texture(np.full((32, 32), 0.5, dtype=np.float32))
    illum = Illumination(ambient=0.0, led_irradiance=1.0, led_height_above_mask_m=0.0)
    sig = []
    for h in (0.4, 0.8):
        r = run(straight_run(0.0, 0.002, RATE, h), tex, Mask(), geo, illumination=illum)
        sig.append(float(r.optical[0, 0].sum()))
    assert sig[0] / sig[1] == pytest.approx(4.0, rel=0.03)


def test_electronics_noise_quantisation_and_saturation():
    el = Electronics(gain_v=1.0)
    x = torch.full((1, 20000, 4), 1.0, dtype=torch.float64)
    from optics.simulator import apply_electronics

    v = apply_electronics(x, el, torch.Generator().manual_seed(1))
    expect_std = math.sqrt(el.read_noise_v**2 + el.lsb_v**2 / 12)
    assert float(v.std()) == pytest.approx(expect_std, rel=0.03)
    sat = apply_electronics(
        torch.tensor([[[4.2, 3.0, 0.0, 10.0]]]),
        Electronics(gain_v=1.0, read_noise=False, quantisation=False),
    )
    torch.testing.assert_close(sat[0, 0], torch.tensor([3.21, 3.0, 0.0, 3.268]))
    # leaky saturation keeps gradients alive
    y = torch.tensor([5.0], requires_grad=True)
    apply_electronics(y, Electronics(gain_v=1.0, read_noise=False, quantisation=False)).backward()
    assert float(y.grad) == pytest.approx(0.01)


@pytest.mark.slow
@pytest.mark.parametrize("depth_m", [0.0, 0.045], ids=["no-shield", "shield"])
def test_crosstalk_over_uniform_ground_is_the_integral_of_the_neighbours_weights(depth_m):
    """Uniform ground and light: each path's signal with crosstalk weight c is own + c xt,
    linear in c, and equals the pixel sum over all four films of D Omega(m - q_k) V M_j
    (``uniform_ground_signal``); without a shield the whole plate's films are seen."""
    geo = SensorGeometry()
    rho = 0.4
    tex = Texture(np.full((64, 64), rho, dtype=np.float32))
    traj = straight_run(0.1, 0.004, RATE, geo.h_nom_m)
    for path, tol in (("fast", 2e-3), ("reference", 5e-3)):
        sig = {}
        for c in (0.5, 1.0):
            opt = OpticsSettings(crosstalk=c, shield_depth_m=depth_m, view_resolution=96)
            sig[c] = run(traj, tex, Mask(), geo, path=path, optics=opt).optical[0].mean(0)
            want = uniform_ground_signal(Mask(), geo, rho, opt, n=768).detach()
            torch.testing.assert_close(sig[c], want, rtol=tol, atol=0)
        own = 2 * sig[0.5] - sig[1.0]  # own + 0.5 xt and own + xt
        xt = sig[1.0] - own
        plain = run(traj, tex, Mask(), geo, path=path).optical[0].mean(0)
        if depth_m == 0.0:  # no visibility cut: the own film's signal is the idealised one
            torch.testing.assert_close(own, plain, rtol=tol, atol=0)
        assert bool((xt > 0.05 * own).all()), xt / own
