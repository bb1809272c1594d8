"""The fast path against the reference path: the run, the figures and the Jacobian that the
accuracy tests (tests/optics/test_simulator_paths.py, tests/optics/test_simulator_sampling.py)
and benchmarks (benchmarks/simulator_accuracy.py, benchmarks/fast_resolution.py) share.

* :func:`curvy_run`: an accelerating, turning run with height vibration (yaw, scale and
  parallax all change);
* :func:`rel_rms`: the relative RMS difference of two signals;
* :func:`mask_jacobian`: d(s_cos, s_sin)/d(raw xi0, sigma, alpha) of either path, by
  forward-mode products;
* :data:`NO_ELECTRONICS`: unit gain, no noise, no quantisation (the optical signal itself).
"""

from __future__ import annotations

import torch

from .electronics import Electronics
from .geometry import SensorGeometry
from .illumination import Illumination
from .masks import Mask, MaskParams
from .settings import OpticsSettings
from .simulator import simulate

NO_ELECTRONICS = Electronics(enabled=False, gain_v=1.0)
"""Electronics off: the signals are the optical ones, in units of the reference irradiance."""

JACOBIAN_MASK = MaskParams(xi0=6.5, sigma=1.2, alpha=0.8)
"""The masks :func:`mask_jacobian` differentiates at unless told otherwise."""


def curvy_run(n=300, h_nom=0.06, seed=0):
    """Accelerating, turning run with height vibration (exercises yaw, scale and parallax)."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(n, dtype=torch.float64) / 1000
    v = 0.25 + 0.4 * t + 0.02 * torch.rand(1, generator=g, dtype=torch.float64)
    yaw = 0.3 + 0.8 * t
    x = torch.cumsum(v * torch.cos(yaw), 0) / 1000
    y = torch.cumsum(v * torch.sin(yaw), 0) / 1000
    h = h_nom * (1 + 0.15 * torch.sin(2 * torch.pi * 9 * t))
    return torch.stack([t, x, y, yaw, h], -1)


def rel_rms(a, b):
    """RMS(a - b) / RMS(b)."""
    return float(((a - b).pow(2).mean() / b.pow(2).mean()).sqrt())


def mask_jacobian(
    path: str,
    poses,
    tex,
    geo: SensorGeometry,
    params: MaskParams = JACOBIAN_MASK,
    optics: OpticsSettings = OpticsSettings(),
    illumination: Illumination = Illumination(),
) -> torch.Tensor:
    """(3, 2T): d(s_cos, s_sin)/d(raw xi0, sigma, alpha), by forward-mode products."""
    base = Mask(params)
    raws = tuple(p.detach().clone() for p in (base.raw_xi0, base.raw_sigma, base.raw_alpha))

    def fn(rx, rs, ra):
        m = Mask(params)
        for name, v in (("raw_xi0", rx), ("raw_sigma", rs), ("raw_alpha", ra)):
            delattr(m, name)
            setattr(m, name, v)
        r = simulate(
            poses,
            tex,
            m,
            geo,
            electronics=NO_ELECTRONICS,
            path=path,
            optics=optics,
            illumination=illumination,
        )
        return torch.cat([r.s_cos[0], r.s_sin[0]])

    rows = []
    for i in range(3):
        v = tuple(torch.tensor(float(i == j), dtype=torch.float64) for j in range(3))
        rows.append(torch.autograd.functional.jvp(fn, raws, v)[1])
    return torch.stack(rows)
