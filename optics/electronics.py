"""Detector electronics: gain, read noise, quantisation noise and leaky clipping.

v = sat(G s + n_r + n_q): G the gain (V per unit optical signal), n_r Gaussian read noise,
n_q uniform quantisation noise of one LSB (a differentiable stand-in for rounding), sat a
clip at full scale with a small slope above it so that gradients survive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .settings import SettingsError, check_range


def centre_pixel_solid_angle_sr(pixels: int, fov_deg: float) -> float:
    """Exact solid angle (sr) of the centre pixel of a square pinhole view.

    The view spans ``fov_deg`` over ``pixels`` pixels at unit focal distance, so the pitch is
    p = 2 tan(fov / 2) / pixels; a p x p square centred on the axis at distance 1 subtends
    4 asin(p^2 / (p^2 + 4)) (the rectangle formula 4 asin(ab / sqrt((a^2 + 4)(b^2 + 4)))).
    """
    if pixels < 1 or not 0 < fov_deg < 180:
        raise SettingsError(f"need pixels >= 1 and fov_deg in (0, 180), got {pixels}, {fov_deg}")
    p = 2 * math.tan(math.radians(fov_deg) / 2) / pixels
    return 4 * math.asin(p * p / (p * p + 4))


# The authors' published simulator: 1.2243e-3 V per unit of its pixel sum, a unit that is the
# solid angle of the centre pixel of its 128-pixel, 70 deg pinhole view (1.1970e-4 sr), i.e.
# 10.23 V per (albedo x sr) here (docs/optics.md). The paper's text prints 1.22e-4.
PUBLISHED_GAIN_V_PER_UNIT = 1.2243e-3
PUBLISHED_VIEW_PIXELS = 128
PUBLISHED_VIEW_FOV_DEG = 70.0
PUBLISHED_GAIN_V = PUBLISHED_GAIN_V_PER_UNIT / centre_pixel_solid_angle_sr(
    PUBLISHED_VIEW_PIXELS, PUBLISHED_VIEW_FOV_DEG
)


@dataclass(frozen=True)
class Electronics:
    """Gain, noise, quantisation and saturation of the detector channels.

    Attributes:
        gain_v: volts per unit optical signal (albedo x sr), > 0. Default: the authors'
            published gain converted to these units, :data:`PUBLISHED_GAIN_V` = 10.23 V
            (docs/optics.md); a calibration against rendered irradiance replaces it.
        read_noise_v: standard deviation of Gaussian read noise, V, >= 0 (paper: 175 uV).
        adc_bits: ADC resolution over [0, full_scale_v], in [1, 32] (16).
        full_scale_v: clipping level, V, > 0 (3.2).
        leaky_slope: slope above full scale (0.01: gradients survive saturation), in [0, 1].
        read_noise, quantisation, saturation: switch each effect; ``enabled=False`` returns
            gain x optical signal only.
    """

    gain_v: float = PUBLISHED_GAIN_V
    read_noise_v: float = 175e-6
    adc_bits: int = 16
    full_scale_v: float = 3.2
    leaky_slope: float = 0.01
    read_noise: bool = True
    quantisation: bool = True
    saturation: bool = True
    enabled: bool = True

    def __post_init__(self):
        n = type(self).__name__
        check_range(n, "gain_v", self.gain_v, 0, None, lo_open=True)
        check_range(n, "read_noise_v", self.read_noise_v, 0, None)
        check_range(n, "adc_bits", self.adc_bits, 1, 32, integer=True)
        check_range(n, "full_scale_v", self.full_scale_v, 0, None, lo_open=True)
        check_range(n, "leaky_slope", self.leaky_slope, 0, 1)

    @property
    def lsb_v(self) -> float:
        return self.full_scale_v / 2**self.adc_bits


def _noise(draw, like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Noise shaped like ``like``, drawn where the generator lives (a CPU generator gives the
    same noise whatever device the signals are on), then moved to the signals."""
    dev = generator.device if generator is not None else like.device
    return draw(like.shape, generator=generator, dtype=like.dtype, device=dev).to(like.device)


def apply_electronics(
    optical: torch.Tensor, el: Electronics, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Volts from optical signals: gain, read noise, quantisation noise, leaky saturation."""
    v = optical * el.gain_v
    if not el.enabled:
        return v
    if el.read_noise and el.read_noise_v > 0:
        v = v + el.read_noise_v * _noise(torch.randn, v, generator)
    if el.quantisation:
        # uniform quantisation noise of one LSB (differentiable stand-in for rounding)
        v = v + el.lsb_v * (_noise(torch.rand, v, generator) - 0.5)
    if el.saturation:
        fs = el.full_scale_v
        v = torch.where(v > fs, fs + el.leaky_slope * (v - fs), v)
    return v
