import math

import numpy as np
import pytest
import torch

from optics.geometry import SensorGeometry
from optics.masks import FIXED_GABOR, Mask, MaskParams, MaskParamsError


def gabor_reference(
    x_local, k, g: SensorGeometry, xi0=6.0, sigma=1.0, alpha=1.0, t_min=0.00988, t_max=0.672
):
    """Independent transcription of docs/conventions.md's mask definition along x (in the gate)."""
    off = g.pattern_offset_m[k, 0]
    u = 2 * math.pi * (x_local - off) / g.mask_side_m
    env = alpha * np.exp(-(u**2) / (2 * sigma**2))
    gf = env * (np.cos(xi0 * u) if k < 2 else np.sin(xi0 * u))
    m = np.maximum(gf, 0) if k % 2 == 0 else np.maximum(-gf, 0)
    t = t_min + (t_max - t_min) * m
    gate = np.abs(x_local - off) <= g.gate_half_width_m()
    return np.where(gate, t, t_min)


def test_band_profiles_match_design_formula():
    g = SensorGeometry()
    m = Mask()
    x = torch.linspace(-0.0079, 0.0079, 501, dtype=torch.float64)
    prof = m.band_profiles(x, g).detach().numpy()
    assert prof.shape == (4, 3, 501)
    for k in range(4):
        # alpha = 1 sits on the open bound of the sigmoid parameterisation: 1 - 1e-6
        np.testing.assert_allclose(prof[k, 1], gabor_reference(x.numpy(), k, g), atol=2e-6)
        np.testing.assert_allclose(prof[k, 0], 0.00988, atol=1e-12)


def test_differential_pair_is_the_signed_gabor():
    g = SensorGeometry(gate_to_shared=False)
    m = Mask()
    x = torch.linspace(-0.007, 0.007, 301, dtype=torch.float64)
    p = m.band_profiles(x, g)[:, 0]
    span = 0.672 - 0.00988
    u = 2 * math.pi * (x - g.pattern_offset_m[0, 0]) / g.mask_side_m
    expect = torch.exp(-(u**2) / 2) * torch.cos(6 * u)
    torch.testing.assert_close((p[0] - p[1]) / span, expect, atol=2e-6, rtol=0)


def test_image_orientation_and_range():
    g = SensorGeometry()
    img = Mask().image(g, 64)
    assert img.shape == (4, 64, 64)
    img = img.detach()
    assert float(img.min()) >= 0.00988 - 1e-12 and float(img.max()) <= 0.672 + 1e-12
    # pattern varies along x only inside the gate: rows in the gate are identical
    rows = img[0, 28:36]
    assert torch.allclose(rows, rows[0].expand_as(rows))


def test_single_pair_and_no_envelope_variants():
    g = SensorGeometry()
    sp = Mask(MaskParams(kind="gabor_single_pair")).image(g, 32)
    assert torch.allclose(sp[2:], torch.full_like(sp[2:], 0.00988))
    ne = Mask(MaskParams(kind="gabor_no_envelope"), learnable=True)
    # without envelope the pattern keeps full amplitude near the gate edge (u = 2.09 rad,
    # where exp(-u^2/2) would have taken it down to 11 %)
    x = torch.tensor([0.005333], dtype=torch.float64) + g.pattern_offset_m[0, 0]
    u = 2 * math.pi * 0.005333 / g.mask_side_m
    assert math.cos(6 * u) > 0.5
    val = ne.band_profiles(x, g)[0, 1, 0]
    assert float(val) == pytest.approx(0.00988 + 0.66212 * math.cos(6 * u), rel=1e-5)


def test_bounded_parameters_and_gradients():
    m = Mask()
    assert float(m.xi0) == pytest.approx(6.0, rel=1e-9)
    assert float(m.sigma) == pytest.approx(1.0, rel=1e-9)
    assert float(m.alpha) == pytest.approx(1.0, abs=1e-5)
    with torch.no_grad():
        m.raw_xi0 += 1e3  # any step stays inside the bounds
    assert 0.5 < float(m.xi0) <= 16.0
    m2 = Mask(MaskParams(alpha=0.7))
    m2.image(SensorGeometry(), 32).sum().backward()
    for p in (m2.raw_xi0, m2.raw_sigma, m2.raw_alpha):
        assert p.grad is not None and float(p.grad.abs()) > 0


def test_toml_round_trip(tmp_path):
    p = MaskParams(xi0=7.25, sigma=1.5, alpha=0.8)
    f = p.save(tmp_path / "m.toml")
    q = MaskParams.load(f)
    assert q == p
    ff = Mask.freeform(8, seed=1).to_params()
    g = ff.save(tmp_path / "ff.toml")
    r = MaskParams.load(g)
    np.testing.assert_allclose(r.pixels, ff.pixels)
    assert Mask(q).to_params().xi0 == pytest.approx(7.25)


@pytest.mark.parametrize(
    "text,match",
    [
        ("[mask]\nkind='gabor'\nxi0=0.1\n", "xi0"),
        ("[mask]\nkind='hexagon'\n", "kind"),
        ("[mask]\nxi0=6\nfrequency=3\n", "unknown key"),
        ("[mask]\nxi0='six'\n", "xi0"),
        ("[mask]\nt_min=0.8\nt_max=0.5\n", "t_min"),
        ("[nomask]\n", r"\[mask\]"),
        ("[mask\n", "not valid TOML"),
    ],
)
def test_bad_mask_files(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(MaskParamsError, match=match):
        MaskParams.load(f)


def test_default_is_fixed_gabor():
    assert (FIXED_GABOR.xi0, FIXED_GABOR.sigma, FIXED_GABOR.alpha) == (6.0, 1.0, 1.0)
    assert FIXED_GABOR.kind == "gabor"
