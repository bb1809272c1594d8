import math

import numpy as np
import torch

from codesign.tcn import TCN, TCNSettings, gaussian_nll, mse_loss, receptive_field


def closed_form_parameters(s: TCNSettings) -> int:
    """Weights and biases counted from the architecture as the paper describes it: per block
    two k-tap convolutions with group norms (scale and shift) and a 1x1 residual projection
    where the width changes; attention pooling c -> h -> 1; the residual head."""
    n, c_in = 0, s.in_channels
    for c in s.channels:
        n += (c_in * c * s.kernel_size + c) + 2 * c  # conv1, norm1
        n += (c * c * s.kernel_size + c) + 2 * c  # conv2, norm2
        n += (c_in * c + c) if c_in != c else 0  # residual projection
        c_in = c
    h, hh = s.attention_hidden, s.head_hidden
    n += (c_in * h + h) + (h + 1)
    n += (c_in * hh + hh) + s.head_layers * (hh * hh + hh + 2 * hh) + (hh * 2 + 2)
    return n


def test_paper_tcn_parameter_count_and_layout():
    m = TCN()
    n = m.num_parameters()
    print(f"paper TCN: {n} parameters, receptive field {m.receptive_field}")
    assert n == closed_form_parameters(m.settings)
    assert abs(n - 184_000) / 184_000 < 0.01  # the paper's "184K parameters"
    for s in (
        TCNSettings(channels=(8,) * 9, groups=4),
        TCNSettings(channels=(4, 8, 8), groups=4, head_layers=0, attention_hidden=3),
    ):
        assert TCN(s).num_parameters() == closed_form_parameters(s)
    s = m.settings
    assert len(s.channels) == 9 and s.kernel_size == 3
    assert s.dilations == (1, 2, 4, 8, 16, 32, 64, 128, 256)
    assert s.channels[:2] == (16, 16) and s.channels[2:4] == (32, 32)
    assert set(s.channels[4:]) == {64}
    assert any(isinstance(mod, torch.nn.GroupNorm) for mod in m.modules())
    assert any(isinstance(mod, torch.nn.Dropout) for mod in m.modules())


def test_receptive_field_covers_window():
    s = TCNSettings()
    assert receptive_field(s) == 1 + 2 * 2 * 511 == 2045
    assert receptive_field(s) >= 1000
    # empirical: the output at the first time step depends on the last input sample
    m = TCN(TCNSettings(channels=(8,) * 9, groups=4, dropout=0.0)).eval()
    x = torch.randn(1, 2, 1000, requires_grad=True)
    feats = m.features(x)
    feats[0, :, 0].sum().backward()
    assert x.grad[0, :, -1].abs().sum() > 0


def test_output_shapes_and_scales():
    m = TCN(input_scale=30.0, speed_scale=5.0).eval()
    speed, logvar = m(torch.randn(3, 2, 1000) * 0.01)
    assert speed.shape == (3,) and logvar.shape == (3,)
    assert torch.isfinite(speed).all() and torch.isfinite(logvar).all()
    # unit normalised variance at initialisation: logvar ~ 2 log(speed_scale)
    assert torch.allclose(logvar, torch.full((3,), 2 * math.log(5.0)), atol=0.5)
    w = m.attention(torch.randn(2, 2, 1000))
    assert w.shape == (2, 1000)
    assert torch.allclose(w.sum(-1), torch.ones(2), atol=1e-5)


def test_bad_input_shape_names_it():
    m = TCN()
    try:
        m(torch.randn(2, 3, 100))
    except ValueError as e:
        assert "(B, 2, T)" in str(e)
    else:
        raise AssertionError("expected a ValueError")


def test_gaussian_nll_matches_formula():
    mu = torch.tensor([0.1, -0.2])
    lv = torch.tensor([-2.0, 0.5])
    y = torch.tensor([0.0, 0.3])
    ref = 0.5 * (lv + (y - mu) ** 2 / lv.exp())
    assert torch.allclose(gaussian_nll(mu, lv, y), ref.mean())
    # in normalised units: scaling speeds by s and logvar by 2 log s gives the same loss
    s = 4.0
    assert torch.allclose(
        gaussian_nll(mu * s, lv + 2 * math.log(s), y * s, s), ref.mean(), atol=1e-6
    )
    assert torch.allclose(mse_loss(mu, y), ((mu - y) ** 2).mean())


def test_tiny_tcn_overfits_a_few_windows():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    t = np.arange(200) / 1000.0  # short windows keep the test fast; the TCN takes any T
    speeds = np.array([0.3, -0.2, 0.1, -0.35, 0.05, 0.25, -0.1, 0.0])
    ph = 2 * np.pi * 60.0 * speeds[:, None] * t + rng.uniform(0, 6, (8, 1))
    x = np.stack([np.cos(ph), np.sin(ph)], 1) * 0.02 + 1e-3 * rng.standard_normal((8, 2, 200))
    x = torch.tensor(x, dtype=torch.float32)
    y = torch.tensor(speeds, dtype=torch.float32)
    m = TCN(
        TCNSettings(
            channels=(4, 4, 4, 4, 8, 8, 8, 8, 8),
            groups=4,
            dropout=0.0,
            head_hidden=32,
            head_layers=1,
        ),
        input_scale=50.0,
        speed_scale=0.4,
    )
    opt = torch.optim.Adam(m.parameters(), lr=5e-3)
    first = None
    for _ in range(80):
        s, _ = m(x)
        loss = mse_loss(s, y, 0.4)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    m.eval()
    final = mse_loss(m(x)[0], y, 0.4).item()
    assert final < first / 10, (first, final)
