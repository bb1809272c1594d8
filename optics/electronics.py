"""Detector electronics: gain, read noise, quantisation noise and leaky clipping.

v = sat(G s + n_r + n_q): G the gain (V per unit optical signal), n_r Gaussian read noise,
n_q uniform quantisation noise of one LSB (a differentiable stand-in for rounding), sat a
clip at full scale with a small slope above it so that gradients survive.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .settings import check_range


@dataclass(frozen=True)
class Electronics:
    """Gain, noise, quantisation and saturation of the detector channels.

    Attributes:
        gain_v: volts per unit optical signal (albedo x sr), > 0. The default puts a uniform
            albedo-0.5 ground under daylight at about 1 V on the Fixed Gabor detectors; a
            calibration against rendered irradiance replaces it.
        read_noise_v: standard deviation of Gaussian read noise, V, >= 0 (paper: 175 uV).
        adc_bits: ADC resolution over [0, full_scale_v], in [1, 32] (16).
        full_scale_v: clipping level, V, > 0 (3.2).
        leaky_slope: slope above full scale (0.01: gradients survive saturation), in [0, 1].
        read_noise, quantisation, saturation: switch each effect; ``enabled=False`` returns
            gain x optical signal only.
    """

    gain_v: float = 18.0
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
