"""The analytical decoder: speed from the phase rate of the quadrature signals, no network.

The paper's baseline. The estimator is ``optics.quadrature``: z = s_cos + i s_sin about the
centre of its circle turns at direction xi_g v revolutions per second, xi_g the masks' spatial
frequency projected to the ground at the nominal height. Over the last ``span`` samples,
omega = arg(sum w_t z[t+1] conj z[t]) (Kay's estimator, flat or parabolic weights) and
v = omega fs / (2 pi xi_g direction).

By default nothing is fitted: direction -1 (this geometry and detector order), the window's
last 0.1 s (the speed target's span), centre by circle fit over the window, flat weights.
:meth:`AnalyticalDecoder.calibrate` chooses direction, span, centre and weights on training
windows (never on test windows) by their mean squared error; the ablation does that. The
predicted variance is the estimator's on independent phase errors, their variance taken from
a straight-line fit over the span; a window whose signal does not move beyond its
sample-to-sample noise is read as standing still. That test cannot tell a fast carrier from
noise: a clean tone of phase step phi per sample has std(diff) = 2 sin(phi / 2) std, so any
carrier above fs arcsin(sqrt(2) / 6) / pi (75.7 Hz at 1 kHz) reads as still: 3.75 m/s at
h_nom = 20 cm, 1.27 m/s at 6 cm (tests/codesign/test_analytic.py). The decoder has the
TCN's interface: ``predict(windows) -> (speed, log-variance)``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from optics.geometry import SensorGeometry
from optics.quadrature import (
    CENTRES,
    WEIGHTS,
    centred,
    phase_weights,
    quadrature_speed,
    rate_variance,
    speed_from_centred,
)

SPANS = (100, 250, 500, 1000)  # samples the calibration chooses among


@dataclass
class AnalyticalDecoder:
    """Speed from the quadrature phase rate.

    Attributes:
        xi0: the masks' frequency, cycles per mask width W (> 0).
        geometry: the sensor (h_nom sets the ground frequency).
        rate_hz: sample rate of the windows, Hz (> 0).
        span: samples at the window's end the rate is fitted over, >= 2.
        direction: +-1, the sense of rotation of z for forward motion.
        centre: ``"circle"`` (Kasa fit) or ``"mean"``.
        local_centre: find the centre over the span only (it follows a drifting centre: the
            detectors' balance moves with the texture's local brightness), else over the
            whole window.
        weights: ``"flat"`` (the end-to-end phase advance over the span) or ``"parabolic"``
            (Kay's, the least-squares slope: best on white noise; a texture's bounded phase
            jitter favours flat).
        static_sigma_m_s: standard deviation reported for a window read as standing still.
        sigma_floor_m_s: added in quadrature to every reported standard deviation (no
            estimate is claimed better than this), m/s.
        window_samples: the window length the odometry pipeline cuts for this decoder
            (``odometry.decoder.SpeedDecoder``), samples at ``rate_hz`` (>= 2; the estimator
            itself reads any length).
    """

    xi0: float = 6.0
    geometry: SensorGeometry = field(default_factory=SensorGeometry)
    rate_hz: float = 1000.0
    span: int = 100
    direction: float = -1.0
    centre: str = "circle"
    local_centre: bool = False
    weights: str = "flat"
    static_sigma_m_s: float = 0.005
    sigma_floor_m_s: float = 1e-4
    window_samples: int = 1000

    def __post_init__(self) -> None:
        if (
            not (self.xi0 > 0 and self.rate_hz > 0 and self.static_sigma_m_s > 0)
            or not self.sigma_floor_m_s >= 0
        ):
            raise ValueError(
                f"AnalyticalDecoder needs xi0, rate_hz, static_sigma_m_s > 0 and "
                f"sigma_floor_m_s >= 0; got {self.xi0!r}, {self.rate_hz!r}, "
                f"{self.static_sigma_m_s!r}, {self.sigma_floor_m_s!r}"
            )
        if (
            int(self.span) < 2
            or int(self.window_samples) < 2
            or self.direction not in (-1.0, 1.0)
            or self.centre not in CENTRES
            or self.weights not in WEIGHTS
        ):
            raise ValueError(
                f"AnalyticalDecoder: span >= 2, window_samples >= 2, direction +-1, centre in "
                f"{CENTRES}, weights in {WEIGHTS}; got {self.span!r}, {self.window_samples!r}, "
                f"{self.direction!r}, {self.centre!r}, {self.weights!r}"
            )

    @property
    def ground_frequency_per_m(self) -> float:
        """xi_g = xi0 f / (W (f + h_nom)), cycles/m."""
        return self.geometry.ground_frequency_cpm(self.xi0, self.geometry.h_nom_m)

    def _k(self) -> float:
        """Phase advance per metre, rad/m."""
        return 2 * math.pi * self.ground_frequency_per_m * self.direction

    def speed(
        self,
        windows: np.ndarray,
        span: int | None = None,
        centre: str | None = None,
        weights: str | None = None,
        local_centre: bool | None = None,
    ) -> np.ndarray:
        """(B,) speed, m/s, with this decoder's (or the given) span, centre and weights."""
        return quadrature_speed(
            windows,
            self.ground_frequency_per_m,
            self.rate_hz,
            direction=self.direction,
            span=self.span if span is None else span,
            centre=centre or self.centre,
            local=self.local_centre if local_centre is None else local_centre,
            weights=weights or self.weights,
        )

    def predict(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, 2, T) windows -> (speed (B,) m/s, log-variance (B,))."""
        w = np.asarray(windows, dtype=np.float64)
        z = centred(w, self.centre, self.span, self.local_centre)
        speed = speed_from_centred(
            z,
            self.ground_frequency_per_m,
            self.rate_hz,
            direction=self.direction,
            weights=self.weights,
        )
        # var(v) = var(omega) (rate / k)^2, the phase's variance from the residual of a
        # straight line through the unwrapped phase
        n = z.shape[1]
        ph = np.unwrap(np.angle(z), axis=1)
        tt = np.arange(n) - (n - 1) / 2
        slope = (ph * tt).sum(axis=1) / (tt * tt).sum()
        resid = ph - ph.mean(axis=1, keepdims=True) - slope[:, None] * tt
        var_ph = (resid**2).sum(axis=1) / max(n - 2, 1)
        var_om = rate_variance(var_ph, phase_weights(n - 1, self.weights))
        var_v = var_om * (self.rate_hz / self._k()) ** 2 + self.sigma_floor_m_s**2
        # standing still: the signal does not move beyond its sample-to-sample noise
        x, y = w[:, 0, -n:], w[:, 1, -n:]
        noise = np.hypot(np.diff(x, axis=1).std(axis=1), np.diff(y, axis=1).std(axis=1))
        spread = np.hypot(x.std(axis=1), y.std(axis=1))
        static = spread < 3.0 * noise / np.sqrt(2.0)
        speed = np.where(static, 0.0, speed)
        var_v = np.where(static, self.static_sigma_m_s**2, var_v)
        return speed, np.clip(np.log(var_v), -20.0, 10.0)

    def calibrate(self, windows: np.ndarray, target: np.ndarray) -> AnalyticalDecoder:
        """Choose direction, span, centre (and where it is found) and weights on training
        windows by MSE (in place)."""
        target = np.asarray(target, dtype=np.float64)
        t_len = np.asarray(windows).shape[-1]
        if target.shape != (np.asarray(windows).shape[0],):
            raise ValueError(f"target must be (B,) for the windows, got {target.shape}")
        best = None
        spans = sorted({min(s, t_len - 1) for s in SPANS})
        for choice in itertools.product(CENTRES, (False, True), WEIGHTS, spans):
            centre, local, weights, span = choice
            # the speed for direction +1; direction -1 flips it
            forward = self.speed(windows, span, centre, weights, local) * self.direction
            for direction in (-1.0, 1.0):
                mse = float(np.mean((forward * direction - target) ** 2))
                if best is None or mse < best[0]:
                    best = (mse, direction, choice)
        _, self.direction, (self.centre, self.local_centre, self.weights, self.span) = best
        return self

    def to_dict(self) -> dict:
        return {
            "xi0": self.xi0,
            "xi_ground_cpm": self.ground_frequency_per_m,
            "rate_hz": self.rate_hz,
            "span": int(self.span),
            "direction": self.direction,
            "centre": self.centre,
            "local_centre": self.local_centre,
            "weights": self.weights,
        }
