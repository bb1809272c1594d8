"""The analytical decoder (codesign.analytic) and its estimator (optics.quadrature)."""

import numpy as np
import pytest

from codesign.analytic import AnalyticalDecoder
from optics.geometry import SensorGeometry
from optics.quadrature import (
    centred,
    circle_centre,
    phase_rate,
    phase_weights,
    quadrature_speed,
    rate_variance,
)


def _tone(speeds, xi, noise=0.0, seed=0, t_len=1000, direction=-1.0, am=0.5, centre=(0, 0)):
    """(B, 2, T) s_cos, s_sin of constant-speed runs: phase direction 2 pi xi v t, amplitude
    varying like a texture's, an offset centre (the detectors' imbalance)."""
    rng = np.random.default_rng(seed)
    t = np.arange(t_len) / 1000.0
    ph = direction * 2 * np.pi * xi * np.asarray(speeds)[:, None] * t
    ph = ph + rng.uniform(0, 6, (len(speeds), 1))
    amp = 1.0 + am * np.sin(2 * np.pi * 1.3 * t)
    w = np.stack([amp * np.cos(ph) + centre[0], amp * np.sin(ph) + centre[1]], 1)
    return w + noise * rng.standard_normal(w.shape)


def test_recovers_speed_direction_and_rest_from_noisy_tones():
    dec = AnalyticalDecoder(6.0, SensorGeometry(h_nom_m=0.06))
    g = SensorGeometry(h_nom_m=0.06)
    assert dec.ground_frequency_per_m == pytest.approx(g.ground_frequency_cpm(6.0, 0.06))
    v = np.array([0.35, -0.2, 0.05, -0.01])
    speed, logvar = dec.predict(_tone(v, dec.ground_frequency_per_m, noise=0.02))
    assert np.abs(speed - v).max() < 0.005
    assert speed.shape == logvar.shape == (4,)
    # a window that does not move beyond its noise is read as standing still
    rest = 0.02 * np.random.default_rng(1).standard_normal((3, 2, 1000))
    sp, lv = dec.predict(rest)
    np.testing.assert_array_equal(sp, 0.0)
    np.testing.assert_allclose(np.exp(0.5 * lv), dec.static_sigma_m_s)


@pytest.mark.parametrize("v", [0.37, -0.21, 0.02])
def test_exact_on_a_clean_quadrature_signal(v):
    dec = AnalyticalDecoder()
    w = _tone([v], dec.ground_frequency_per_m, am=0.0, centre=(0.3, -0.2))
    sp, lv = dec.predict(w)
    assert sp[0] == pytest.approx(v, abs=1e-9)
    assert np.exp(0.5 * lv[0]) < 1e-3


def test_circle_centre_holds_over_a_fraction_of_a_cycle_where_the_mean_fails():
    """0.3 cycles in the window: the mean is far from the circle's centre, the fit is not."""
    dec = AnalyticalDecoder()  # the last 0.1 s
    v = 0.3 / dec.ground_frequency_per_m  # 0.3 cycles per second
    w = _tone([v], dec.ground_frequency_per_m, am=0.0)
    assert dec.speed(w, centre="circle")[0] == pytest.approx(v, rel=1e-6)
    assert abs(dec.speed(w, centre="mean")[0] / v - 1) > 0.1


def test_local_centre_follows_a_drifting_centre():
    """The detectors' balance drifts with the texture's brightness: a centre found over the
    last 0.1 s follows it (error ~1 %), one found over the whole second does not (~11 %)."""
    dec = AnalyticalDecoder()
    v = 0.2
    t = np.arange(1000) / 1000
    ph = -2 * np.pi * dec.ground_frequency_per_m * v * t + 0.4
    drift = 0.6 * t**2
    w = np.stack([np.cos(ph) + drift, np.sin(ph) - 0.5 * drift])[None]
    for centre in ("circle", "mean"):
        assert abs(dec.speed(w, centre=centre, local_centre=True)[0] / v - 1) < 0.03
        assert abs(dec.speed(w, centre=centre, local_centre=False)[0] / v - 1) > 0.08


@pytest.mark.parametrize("sig", [0.004, 0.02])
def test_phase_rate_variance_closed_form_and_the_bound(sig):
    """Constant amplitude, circular white noise sigma per component, centre known. The
    least-squares (Cramer-Rao) bound on the rate is sigma / sqrt(sum t^2) per sample:
    parabolic weights reach it at high SNR, flat ones sit sqrt(m / 6) above it, and
    ``rate_variance`` (with the neighbour-product term that matters at sigma m ~ 3) predicts
    both at either noise level."""
    rng = np.random.default_rng(7)
    m, om = 100, 0.3
    t = np.arange(m + 1)
    z = np.exp(1j * (om * t + rng.uniform(0, 6, (4000, 1))))
    z = z + sig * (rng.standard_normal(z.shape) + 1j * rng.standard_normal(z.shape))
    tt = t - m / 2
    bound = sig / np.sqrt((tt * tt).sum())
    err = {w: phase_rate(z, w) - om for w in ("parabolic", "flat")}
    for w in err:
        want = np.sqrt(rate_variance(sig**2, phase_weights(m, w)))
        assert np.std(err[w]) == pytest.approx(want, rel=0.06), w
        assert abs(np.mean(err[w])) < 4 * want / np.sqrt(err[w].size)
    if sig * m < 1:
        assert np.std(err["parabolic"]) == pytest.approx(bound, rel=0.06)
    assert np.std(err["flat"]) == pytest.approx(bound * np.sqrt(m / 6), rel=0.06)


def test_reported_sigma_matches_the_scatter():
    """The decoder's sigma (beside its floor) against the scatter of its estimates on white
    noise, the circle centre fitted from the same noisy window, for both weightings."""
    for weights in ("flat", "parabolic"):
        dec = AnalyticalDecoder(weights=weights)
        v = np.full(400, 0.2)
        sp, lv = dec.predict(_tone(v, dec.ground_frequency_per_m, noise=0.02, am=0.0, seed=3))
        sigma = np.sqrt(np.mean(np.exp(lv)) - dec.sigma_floor_m_s**2)
        assert 0.85 < np.std(sp - v) / sigma < 1.18, (weights, np.std(sp - v), sigma)
        assert abs(np.mean(sp - v)) < 3 * np.std(sp - v) / np.sqrt(v.size)


@pytest.mark.parametrize("scale", [1e-4, 1.0, 1e3])
def test_circle_fit_is_exact_at_any_signal_scale(scale):
    t = np.linspace(0, 2.0, 500)[None]
    cx, cy, r = 0.7 * scale, -1.9 * scale, 0.4 * scale
    x, y = cx + r * np.cos(t), cy + r * np.sin(t)
    fx, fy = circle_centre(x, y)
    assert fx[0] == pytest.approx(cx, abs=1e-9 * scale)
    assert fy[0] == pytest.approx(cy, abs=1e-9 * scale)


def test_kay_rate_against_the_unwrapped_phase_slope():
    """A slow, obvious reference: on a clean tone the phase rate is the unwrapped phase's
    total advance over the samples."""
    w = _tone([0.12, -0.3], 60.0, am=0.0)
    z = centred(w, "circle")
    ref = np.diff(np.unwrap(np.angle(z), axis=1), axis=1).mean(axis=1)
    np.testing.assert_allclose(phase_rate(z), ref, rtol=1e-9)
    np.testing.assert_allclose(quadrature_speed(w, 60.0, 1000.0), [0.12, -0.3], rtol=1e-9)


def test_calibration_chooses_direction_span_and_centre_on_training_windows():
    dec = AnalyticalDecoder(6.0)
    xi = dec.ground_frequency_per_m
    v = np.linspace(-0.4, 0.4, 9)
    swapped = _tone(v, xi)[:, ::-1].copy()  # sin/cos swapped: the opposite sense of rotation
    dec.calibrate(swapped, v)
    assert dec.direction == 1.0
    assert np.abs(dec.predict(swapped)[0] - v).max() < 1e-3
    d = dec.to_dict()
    assert (
        d["direction"] == 1.0
        and d["span"] in (100, 250, 500, 999)
        and d["centre"]
        in (
            "circle",
            "mean",
        )
    )


def test_bad_input_is_named():
    with pytest.raises(ValueError, match=r"\(B, 2, T\)"):
        quadrature_speed(np.zeros((3, 1000)), 60.0, 1000.0)
    with pytest.raises(ValueError, match="centre"):
        centred(np.zeros((1, 2, 10)), "median")
    with pytest.raises(ValueError, match="weights"):
        AnalyticalDecoder(weights="hann")
    with pytest.raises(ValueError, match="direction"):
        AnalyticalDecoder(direction=0.5)
    with pytest.raises(ValueError, match="xi0"):
        AnalyticalDecoder(xi0=-1.0)
    with pytest.raises(ValueError, match="target"):
        AnalyticalDecoder().calibrate(np.zeros((4, 2, 100)), np.zeros(3))


def test_a_carrier_above_the_still_test_limit_is_read_as_standing_still():
    """The still test compares the signal's spread with its sample-to-sample change; a clean
    tone of phase step phi has std(diff) = 2 sin(phi / 2) std, so it is read as still once
    sin(phi / 2) > sqrt(2) / 6: f > fs arcsin(sqrt(2) / 6) / pi = 75.7 Hz at 1 kHz, i.e.
    3.75 m/s at 20 cm (the paper's conditions) and 1.27 m/s at 6 cm. The limit is
    documented in docs/results/paper-study/README.md (the analytical row)."""
    import math

    dec = AnalyticalDecoder(6.0, SensorGeometry(h_nom_m=0.20))
    f_lim = 1000.0 * math.asin(math.sqrt(2) / 6) / math.pi
    assert f_lim == pytest.approx(75.74, abs=0.01)
    v_lim = f_lim / dec.ground_frequency_per_m
    assert v_lim == pytest.approx(3.746, abs=0.002)
    v = np.array([0.97, 1.03]) * v_lim
    sp, _ = dec.predict(_tone(v, dec.ground_frequency_per_m, am=0.0))
    assert sp[0] == pytest.approx(v[0], rel=1e-6) and sp[1] == 0.0
