"""Speed from the quadrature pair, as plain functions (the paper's analytical decoding).

With s_cos ~ A cos(phi) and s_sin ~ A sin(phi) (the paper's Eq. 4), phi advances by
``direction`` 2 pi xi_g per metre travelled along the sensor's x axis, xi_g being the masks'
spatial frequency projected to the ground (``SensorGeometry.ground_frequency_cpm``;
``direction = -1`` for this project's geometry and detector order). The complex signal
z = (s_cos - c_x) + i (s_sin - c_y) about the centre (c_x, c_y) of its circle then turns at
direction xi_g v revolutions per second. Its rate is Kay's weighted estimator,

    omega = arg( sum_t w_t z[t+1] conj(z[t]) )      (rad / sample),

with parabolic weights (the least-squares phase slope at high SNR) or flat ones (the end-to-end
phase difference); the |z|^2 in each term down-weights the weak parts of a window by
itself. The centre is either the window mean (exact over whole cycles only) or an algebraic
circle fit (Kasa), which also holds over a fraction of a cycle.

Used by ``codesign.analytic`` (the decoder of the ablation and the odometry) and by
``mask_fab.montecarlo`` (speed errors of printed masks).
"""

from __future__ import annotations

import math

import numpy as np

CENTRES = ("circle", "mean")
WEIGHTS = ("parabolic", "flat")


def _pair(windows) -> tuple[np.ndarray, np.ndarray]:
    w = np.asarray(windows, dtype=np.float64)
    if w.ndim != 3 or w.shape[1] != 2 or w.shape[2] < 3:
        raise ValueError(f"windows must be (B, 2, T) with T >= 3 (s_cos, s_sin), got {w.shape}")
    return w[:, 0], w[:, 1]


def circle_centre(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B,) centres of the least-squares circles x^2 + y^2 + D x + E y + F = 0 (Kasa) through
    the points (x, y) of each row (B, T). Points on a line give a far centre, not an error.

    Solved in coordinates about the mean and scaled to unit RMS radius, so the tiny ridge that
    keeps degenerate rows solvable acts alike at any signal scale."""
    mx, my = x.mean(axis=1, keepdims=True), y.mean(axis=1, keepdims=True)
    r = np.sqrt(np.mean((x - mx) ** 2 + (y - my) ** 2, axis=1, keepdims=True))
    r = np.where(r > 0, r, 1.0)
    u, v = (x - mx) / r, (y - my) / r
    a = np.stack([u, v, np.ones_like(u)], axis=2)
    rhs = -(u * u + v * v)
    ata = np.einsum("bni,bnj->bij", a, a) + 1e-12 * x.shape[1] * np.eye(3)
    atb = np.einsum("bni,bn->bi", a, rhs)
    sol = np.linalg.solve(ata, atb[..., None])[..., 0]
    return mx[:, 0] - 0.5 * sol[:, 0] * r[:, 0], my[:, 0] - 0.5 * sol[:, 1] * r[:, 0]


def centred(
    windows, centre: str = "circle", span: int | None = None, local: bool = False
) -> np.ndarray:
    """(B, n) complex z for each window's last ``span`` + 1 samples (all when None), about its
    centre found over the whole window, or over those samples only when ``local`` (which
    follows a centre that drifts, as the detectors' balance does with the local brightness
    of a texture)."""
    if centre not in CENTRES:
        raise ValueError(f"centre must be one of {CENTRES}, got {centre!r}")
    x, y = _pair(windows)
    n = x.shape[1] if span is None else min(int(span) + 1, x.shape[1])
    x, y = x[:, -n:], y[:, -n:]
    fx, fy = (x, y) if local else _pair(windows)
    if centre == "mean":
        cx, cy = fx.mean(axis=1), fy.mean(axis=1)
    else:
        cx, cy = circle_centre(fx, fy)
    return (x - cx[:, None]) + 1j * (y - cy[:, None])


def phase_weights(m: int, weights: str = "parabolic") -> np.ndarray:
    """(m,) weights, summing to 1, of the m phase differences of an (m + 1)-sample span.

    ``"parabolic"``: Kay's, w_t ~ 1 - ((t - (m - 1) / 2) / ((m + 1) / 2))^2, the least-squares
    phase slope at high SNR (the Cramer-Rao bound for a tone in white noise while
    sigma_phase m << 3; see :func:`rate_variance`). ``"flat"``: the
    end-to-end phase difference over the span, ~m / 6 times the variance on white noise but
    the better of the two where the phase error is a bounded jitter (a texture's), which only
    its two ends see.
    """
    if weights not in WEIGHTS:
        raise ValueError(f"weights must be one of {WEIGHTS}, got {weights!r}")
    if m < 1:
        raise ValueError(f"need at least 2 samples for a phase rate, got {m + 1}")
    if weights == "flat":
        return np.full(m, 1.0 / m)
    t = np.arange(m)
    w = 1.0 - ((t - (m - 1) / 2) / ((m + 1) / 2)) ** 2
    return w / w.sum()


def rate_variance(var_phase, w: np.ndarray):
    """var(omega) of :func:`phase_rate` with weights w for independent phase errors of
    variance ``var_phase`` (circular noise over the amplitude, squared):

        var_phase sum_j (w_{j-1} - w_j)^2 + 2 var_phase^2 sum_t w_t^2,

    the first term the weighted phase differences' (w zero outside the span: 2 / m^2 flat,
    ~12 / m^3 parabolic, the least-squares bound), the second the products of neighbouring
    noise terms, n[t+1] conj(n[t]), inside the sum, which do not telescope: they matter once
    sigma_phase m ~ 3 for parabolic weights."""
    w = np.asarray(w, dtype=np.float64)
    d2 = float(np.sum(np.diff(np.concatenate([[0.0], w, [0.0]])) ** 2))
    return var_phase * d2 + 2.0 * np.square(var_phase) * float(np.sum(w * w))


def phase_rate(z: np.ndarray, weights: str = "parabolic") -> np.ndarray:
    """(B,) phase rate of complex rows z (B, n), rad/sample, in (-pi, pi]:
    arg( sum_t w_t z[t+1] conj(z[t]) ) with :func:`phase_weights` (Kay's estimator)."""
    w = phase_weights(z.shape[1] - 1, weights)
    return np.angle(np.sum(w * z[:, 1:] * np.conj(z[:, :-1]), axis=-1))


def speed_from_centred(
    z: np.ndarray,
    xi_ground_cpm: float,
    rate_hz: float,
    *,
    direction: float = -1.0,
    weights: str = "parabolic",
) -> np.ndarray:
    """(B,) speed, m/s, of centred rows z (B, n) sampled at ``rate_hz``:
    v = omega rate / (2 pi xi_g direction). Unambiguous up to |v| < rate / (2 xi_g) (half a
    turn per sample)."""
    if not (xi_ground_cpm > 0 and rate_hz > 0 and direction in (-1.0, 1.0)):
        raise ValueError(
            f"need xi_ground_cpm > 0, rate_hz > 0, direction +-1; got {xi_ground_cpm!r}, "
            f"{rate_hz!r}, {direction!r}"
        )
    return phase_rate(z, weights) * rate_hz / (2 * math.pi * xi_ground_cpm * direction)


def quadrature_speed(
    windows,
    xi_ground_cpm: float,
    rate_hz: float,
    *,
    direction: float = -1.0,
    span: int | None = None,
    centre: str = "circle",
    local: bool = False,
    weights: str = "parabolic",
) -> np.ndarray:
    """(B,) speed, m/s, of windows (B, 2, T) of (s_cos, s_sin) sampled at ``rate_hz``, from
    the phase rate over the last ``span`` samples about the centre :func:`centred` finds."""
    z = centred(windows, centre, span, local)
    return speed_from_centred(z, xi_ground_cpm, rate_hz, direction=direction, weights=weights)
