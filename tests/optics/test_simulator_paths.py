"""The fast path against the reference path, gradients against finite differences."""

import math

import numpy as np
import pytest
import torch

from optics.crosscheck import NO_ELECTRONICS, curvy_run, mask_jacobian, rel_rms
from optics.geometry import SensorGeometry
from optics.masks import Mask, MaskParams
from optics.simulator import (
    Electronics,
    Illumination,
    OpticsSettings,
    SettingsError,
    simulate,
)
from optics.textures import builtin_texture


@pytest.mark.parametrize("texture", ["gravel", "fractal", "brick"])
def test_fast_matches_reference_signals(texture):
    geo = SensorGeometry()
    tex = builtin_texture(texture)
    poses = curvy_run()
    m = Mask()
    with torch.no_grad():
        fast = simulate(poses, tex, m, geo, electronics=NO_ELECTRONICS)
        ref = simulate(poses, tex, m, geo, electronics=NO_ELECTRONICS, path="reference")
    # the four detector signals: <= 1 %
    assert rel_rms(fast.optical, ref.optical) <= 0.01
    # differential signals, mean removed (the part the decoder sees): <= 2 %
    for a, b in ((fast.s_cos, ref.s_cos), (fast.s_sin, ref.s_sin)):
        a, b = a - a.mean(), b - b.mean()
        assert rel_rms(a, b) <= 0.02
        assert float(torch.corrcoef(torch.stack([a[0], b[0]]))[0, 1]) >= 0.999


@pytest.mark.slow
def test_fast_matches_reference_gradients():
    """Every column of the Jacobian of the differential signals w.r.t. (xi0, sigma, alpha)."""
    geo = SensorGeometry()
    tex = builtin_texture("gravel")
    poses = curvy_run(200)
    jf = mask_jacobian("fast", poses, tex, geo)
    jr = mask_jacobian("reference", poses, tex, geo)
    cos = torch.nn.functional.cosine_similarity(jf, jr, dim=1)
    assert float(cos.min()) >= 0.999, cos
    ratio = jf.norm(dim=1) / jr.norm(dim=1)
    assert torch.allclose(ratio, torch.ones(3, dtype=torch.float64), atol=0.02), ratio


# the housing's effects the idealised sensor leaves out (the calibrated model has them)
XT = OpticsSettings(crosstalk=1.0)
SKY = Illumination(shadow_half_side_m=0.045)
LED = Illumination(
    ambient=0.0,
    led_irradiance=1.0,
    led_xy_m=(0.06, 0.0),
    led_height_above_mask_m=-0.0386,
    led_tilt_rad=math.radians(60),
    led_azimuth_rad=math.pi,
    led_size_m=3e-3,
)


@pytest.mark.slow
@pytest.mark.parametrize(
    "optics, illumination",
    [
        (XT, Illumination()),
        (XT, SKY),
        (XT, LED),
        (OpticsSettings(crosstalk=0.5, shield_depth_m=0), SKY),
    ],
    ids=["crosstalk", "crosstalk-shadowed-sky", "crosstalk-tilted-led", "no-shield"],
)
def test_fast_matches_reference_with_the_housing(optics, illumination):
    geo = SensorGeometry()
    tex = builtin_texture("gravel")
    poses = curvy_run(40)
    m = Mask(MaskParams(xi0=6.5, sigma=1.2, alpha=0.8))
    kw = dict(electronics=NO_ELECTRONICS, optics=optics, illumination=illumination)
    with torch.no_grad():
        fast = simulate(poses, tex, m, geo, **kw)
        ref = simulate(poses, tex, m, geo, path="reference", **kw)
        plain = simulate(poses, tex, m, geo, electronics=NO_ELECTRONICS, illumination=illumination)
    assert rel_rms(fast.optical, ref.optical) <= 0.01
    # differential signals: 2.5 % (measured 1.0-2.0 %; the shadow's kinks on the coarser grid)
    for a, b in ((fast.s_cos, ref.s_cos), (fast.s_sin, ref.s_sin)):
        assert rel_rms(a - a.mean(), b - b.mean()) <= 0.025
    # the crosstalk is a real share of the light, so the check above is not vacuous
    assert float((fast.optical / plain.optical).max()) > 1.05


@pytest.mark.slow
def test_fast_matches_reference_gradients_with_the_housing():
    geo = SensorGeometry()
    tex = builtin_texture("gravel")
    poses = curvy_run(40)
    jf = mask_jacobian("fast", poses, tex, geo, optics=XT, illumination=SKY)
    jr = mask_jacobian("reference", poses, tex, geo, optics=XT, illumination=SKY)
    cos = torch.nn.functional.cosine_similarity(jf, jr, dim=1)
    assert float(cos.min()) >= 0.999, cos


def test_freeform_fast_matches_reference():
    geo = SensorGeometry()
    tex = builtin_texture("pebbles")
    poses = curvy_run(150)
    m = Mask.freeform(8, seed=3)
    with torch.no_grad():
        m.raw_pixels.mul_(20.0)  # strong per-pixel contrast
        fast = simulate(poses, tex, m, geo, electronics=NO_ELECTRONICS)
        ref = simulate(poses, tex, m, geo, electronics=NO_ELECTRONICS, path="reference")
    assert rel_rms(fast.optical, ref.optical) <= 0.01
    a, b = fast.s_cos - fast.s_cos.mean(), ref.s_cos - ref.s_cos.mean()
    assert rel_rms(a, b) <= 0.03


def test_reference_gradcheck_float64_small_view():
    geo = SensorGeometry()
    tex = builtin_texture("fractal")
    poses = curvy_run(4)
    opt = OpticsSettings(view_resolution=8, time_chunk=2)
    base = Mask(MaskParams(xi0=5.3, sigma=1.4, alpha=0.7))

    def fn(rx, rs, ra):
        m = Mask(MaskParams(xi0=5.3, sigma=1.4, alpha=0.7))
        for name, v in (("raw_xi0", rx), ("raw_sigma", rs), ("raw_alpha", ra)):
            delattr(m, name)  # replace the parameter by the gradcheck input itself
            setattr(m, name, v)
        r = simulate(poses, tex, m, geo, optics=opt, electronics=NO_ELECTRONICS, path="reference")
        return r.optical

    inputs = tuple(
        p.detach().clone().requires_grad_(True)
        for p in (base.raw_xi0, base.raw_sigma, base.raw_alpha)
    )
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-8, rtol=1e-4)


def test_fast_gradient_matches_central_differences():
    geo = SensorGeometry()
    tex = builtin_texture("gravel")
    poses = curvy_run(120)
    params = MaskParams(xi0=6.3, sigma=1.1, alpha=0.9)

    opt = OpticsSettings(precision="float64")  # a finite difference needs the precision

    def loss(m):
        r = simulate(poses, tex, m, geo, electronics=NO_ELECTRONICS, optics=opt)
        return (r.s_cos * torch.linspace(-1, 1, 120, dtype=torch.float64)).sum() + r.s_sin.sum()

    m = Mask(params)
    loss(m).backward()
    for name in ("raw_xi0", "raw_sigma", "raw_alpha"):
        eps = 1e-4
        vals = []
        for sgn in (1, -1):
            mm = Mask(params)
            with torch.no_grad():
                getattr(mm, name).add_(sgn * eps)
                vals.append(float(loss(mm)))
        fd = (vals[0] - vals[1]) / (2 * eps)
        assert float(getattr(m, name).grad) == pytest.approx(fd, rel=2e-3, abs=1e-9)


def test_noise_is_reproducible_with_a_generator():
    geo = SensorGeometry()
    tex = builtin_texture("gravel")
    poses = curvy_run(50)
    a = simulate(poses, tex, Mask(), geo, generator=torch.Generator().manual_seed(7))
    b = simulate(poses, tex, Mask(), geo, generator=torch.Generator().manual_seed(7))
    c = simulate(poses, tex, Mask(), geo, generator=torch.Generator().manual_seed(8))
    assert torch.equal(a.detectors_v, b.detectors_v)
    assert not torch.equal(a.detectors_v, c.detectors_v)
    # noise is at the read-noise level, not more
    d = (a.detectors_v - c.detectors_v).std()
    assert float(d) == pytest.approx(np.sqrt(2) * 1.75e-4, rel=0.2)


@pytest.mark.parametrize(
    "poses,match",
    [
        (torch.zeros(10, 4), "poses must be"),
        (torch.tensor([[0.0, 0, 0, 0, -0.06], [0.001, 0, 0, 0, 0.06]]), "height"),
        (torch.tensor([[0.0, float("nan"), 0, 0, 0.06], [0.001, 0, 0, 0, 0.06]]), "non-finite"),
    ],
)
def test_bad_poses(poses, match):
    with pytest.raises(SettingsError, match=match):
        simulate(poses, builtin_texture("gravel"), Mask(), SensorGeometry())


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"view_resolution": 2}, "view_resolution"),
        ({"directional_exponent": -1}, "directional"),
        ({"fast_resolution": 8.5}, "fast_resolution"),
        ({"precision": "float16"}, "precision"),
    ],
)
def test_bad_settings(kw, match):
    with pytest.raises(SettingsError, match=match):
        OpticsSettings(**kw)
    with pytest.raises(SettingsError, match="gain_v"):
        Electronics(gain_v=0)


def test_prepared_views_of_different_heights_concatenate():
    """A batch's ground grid covers its own lowest height, so batches at other heights have
    other (nested) grids; concatenated views give each window exactly its own signals."""
    from optics.simulator import PreparedViews, prepare, signals_from_prepared

    geo = SensorGeometry()
    tex = builtin_texture("gravel")
    m = Mask(MaskParams(xi0=6.5, sigma=1.2, alpha=0.8))
    low, high = curvy_run(30, h_nom=0.04), curvy_run(30, h_nom=0.07)
    pl, ph = prepare(low, tex, m, geo), prepare(high, tex, m, geo)
    assert pl.grid_x.numel() > ph.grid_x.numel()  # lower: wider footprint parallax
    both = PreparedViews.concat([ph, pl])
    with torch.no_grad():
        s = signals_from_prepared(both, m)
        torch.testing.assert_close(s[0], signals_from_prepared(ph, m)[0], rtol=1e-6, atol=0)
        torch.testing.assert_close(s[1], signals_from_prepared(pl, m)[0], rtol=1e-6, atol=0)
    with pytest.raises(SettingsError, match="not nested"):
        PreparedViews.concat([ph, prepare(high, tex, m, geo, OpticsSettings(fast_resolution=48))])


@pytest.mark.parametrize("h_spread", [0.002, 0.08])
def test_height_node_interpolation_hat_gemm_equals_the_two_node_formula(h_spread):
    """The no-gradient interpolation of node tables (one hat-matrix GEMM over the chunk's
    nodes; beyond 64 nodes two gathers) against the obvious (1 - w) T[j] + w T[j + 1]."""
    from optics.fast import HeightGrid

    geo = SensorGeometry()
    g = torch.Generator().manual_seed(0)
    h = geo.h_nom_m + h_spread * (torch.rand(3, 40, generator=g, dtype=torch.float64) - 0.5)
    hg = HeightGrid.build(h, geo)
    table = torch.randn(hg.h.numel(), 4, 7, generator=g)
    sl = slice(5, 30)
    idx, w = hg.index[:, sl], hg.weight[:, sl].float()[..., None, None]
    want = (1 - w) * table[idx] + w * table[idx + 1]
    got = hg.lerp(table, sl)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    # the two branches were both taken: few nodes (GEMM) and many (gathers)
    assert (int(idx.max()) - int(idx.min()) + 2 > 64) == (h_spread > 0.01)
