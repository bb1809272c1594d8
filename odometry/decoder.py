"""The speed-decoder protocol: what the odometry pipeline needs from any decoder.

A decoder reads windows of the two differential signals at the decoder rate (1 kHz) and
returns, per window, the forward speed and the log of its predicted variance. A trained TCN
run (``codesign.inference.RunDecoder``) and the analytical phase decoder
(``codesign.analytic.AnalyticalDecoder``) both follow it; the pipeline never asks which one
it has.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class SpeedDecoder(Protocol):
    """Windows -> (speed, log-variance).

    Attributes:
        window_samples: samples per window at the decoder rate (1000: 1 s at 1 kHz).
    """

    window_samples: int

    def predict(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, 2, window_samples) zero-mean (s_cos, s_sin) windows in volts ->
        (forward speed (B,) m/s, log of its predicted variance (B,) in (m/s)^2)."""
        ...


@runtime_checkable
class StreamingSpeedDecoder(SpeedDecoder, Protocol):
    """A decoder that also carries its state from sample to sample: one causal estimate per
    sample of a whole recording (the pipeline uses it in place of re-decoding windows)."""

    def stream(self, s_cos: np.ndarray, s_sin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) s_cos, s_sin in volts at the decoder rate -> (speed (N,) m/s, log-variance
        (N,)); estimate i uses samples 0..i only."""
        ...


class DecoderError(ValueError):
    """An object given as a speed decoder that does not follow :class:`SpeedDecoder`."""


def check_decoder(decoder) -> SpeedDecoder:
    """``decoder`` if it follows the protocol, else a DecoderError naming what it lacks."""
    if not isinstance(decoder, SpeedDecoder):
        missing = [a for a in ("predict", "window_samples") if not hasattr(decoder, a)]
        raise DecoderError(
            f"{type(decoder).__name__} is not a speed decoder: it lacks {missing} "
            "(odometry.decoder.SpeedDecoder: predict(windows (B, 2, T)) -> (speed, logvar), "
            "window_samples T)"
        )
    n = decoder.window_samples
    if not isinstance(n, int | np.integer) or n < 2:
        raise DecoderError(
            f"{type(decoder).__name__}.window_samples must be an int >= 2, got {n!r}"
        )
    return decoder
