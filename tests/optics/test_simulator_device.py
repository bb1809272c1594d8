"""Device-agnostic simulator: every tensor it makes lives on the mask's device.

No GPU is needed to check the property. Under ``torch.device("meta")`` every factory call
that does not name a device makes a *meta* tensor (shape only, no data); mixing one with the
CPU inputs fails or turns the result into meta. So a simulation that still returns finite CPU
numbers equal to the plain run's created every tensor on its inputs' device, which is what
lets the same code run on CUDA. On a machine with CUDA the same comparison runs there.
"""

import pytest
import torch

from optics.geometry import SensorGeometry
from optics.masks import Mask, MaskParams
from optics.simulator import (
    Electronics,
    Illumination,
    SettingsError,
    prepare,
    signals_from_prepared,
    simulate,
    uniform_ground_signal,
)
from optics.textures import builtin_texture

GEO = SensorGeometry()
LED = Illumination(ambient=0.2, led_irradiance=1.0, led_xy_m=(0.03, 0.0))


def _poses(n=120):
    t = torch.arange(n, dtype=torch.float64) / 1000
    yaw = 0.2 + 0.5 * t
    x, y = 0.3 * t * torch.cos(yaw), 0.3 * t * torch.sin(yaw)
    h = 0.06 * (1 + 0.1 * torch.sin(2 * torch.pi * 7 * t))
    return torch.stack([t, x, y, yaw, h], -1)


POSES = _poses()
TEXTURE = builtin_texture("gravel")


def _run(path, mask, illum, device=None):
    gen = torch.Generator(device="cpu").manual_seed(3)
    poses = POSES if device is None else POSES.to(device)
    return simulate(
        poses,
        TEXTURE,
        mask,
        GEO,
        path=path,
        illumination=illum,
        electronics=Electronics(),
        generator=gen,
    )


@pytest.mark.slow
@pytest.mark.parametrize("path", ["fast", "reference"])
@pytest.mark.parametrize("kind", ["gabor", "freeform"])
@pytest.mark.parametrize("illum", [Illumination(), LED], ids=["uniform", "led"])
def test_no_tensor_is_made_on_the_default_device(path, kind, illum):
    mask = Mask() if kind == "gabor" else Mask.freeform(8, seed=1)
    plain = _run(path, mask, illum)
    with torch.device("meta"):
        trapped = _run(path, mask, illum)
        u = uniform_ground_signal(mask, GEO, n=64)
    for a, b in ((plain.detectors_v, trapped.detectors_v), (plain.s_cos, trapped.s_cos)):
        assert b.device.type == "cpu"
        torch.testing.assert_close(b, a, rtol=0, atol=0)
    assert u.device.type == "cpu" and torch.isfinite(u).all()


def test_gradients_reach_the_mask_under_a_foreign_default_device():
    mask = Mask(MaskParams(xi0=6.5, sigma=1.2, alpha=0.8))
    with torch.device("meta"):
        r = _run("fast", mask, LED)
        (r.s_cos.square().mean() + r.s_sin.square().mean()).backward()
    for p in (mask.raw_xi0, mask.raw_sigma, mask.raw_alpha):
        assert p.grad is not None and p.grad.device.type == "cpu" and p.grad.abs() > 0


def test_prepared_views_on_another_device_are_refused():
    mask = Mask()
    prep = prepare(POSES[:40], TEXTURE, mask, GEO)
    with pytest.raises(SettingsError, match="meta"):
        signals_from_prepared(prep.select(slice(None), device="meta"), mask)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("path", ["fast", "reference"])
def test_cuda_matches_cpu(path):
    cpu = _run(path, Mask(), LED)
    gpu = _run(path, Mask().to("cuda"), LED, device="cuda")
    assert gpu.s_cos.device.type == "cuda"
    # the same CPU generator draws the noise: only float rounding differs
    torch.testing.assert_close(gpu.detectors_v.cpu(), cpu.detectors_v, rtol=1e-5, atol=1e-6)
