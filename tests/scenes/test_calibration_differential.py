"""The differential validation's metrics against closed forms, and its targets against
corrupted predictions (scenes.calibrate.differential_validation; no rendering)."""

from __future__ import annotations

import numpy as np
import pytest

from scenes.calibrate.differential_validation import (
    TARGETS,
    cos_sin_phase_deg,
    differential_metrics,
    signal_error_metrics,
    spectral_metrics,
)

F_HZ = 18.3  # about the carrier of the Fixed Gabor mask at 0.3 m/s
T = np.arange(500) / 250.0  # the run: 2 s at 250 Hz


def _pair(f=F_HZ, phase_deg=0.0, gain=1.0):
    """s_cos = g cos(2 pi f t + phase), s_sin = g sin(2 pi f t), plus a texture-like drift."""
    drift = 0.3 * T + 0.2 * np.sin(2 * np.pi * 1.1 * T)
    x = 2 * np.pi * f * T
    return gain * np.cos(x + np.radians(phase_deg)) + drift, gain * np.sin(x) + 0.5 * drift


@pytest.mark.parametrize("phase_deg", [0.0, 0.3, -7.0])
def test_a_sinusoid_pair_gives_its_frequency_and_phase(phase_deg):
    """cos(w t + phi) against sin(w t): frequency f, cos-sin phase 90 deg + phi."""
    c, s = _pair(phase_deg=phase_deg)
    assert cos_sin_phase_deg(T, c, s, F_HZ) == pytest.approx(90.0 + phase_deg, abs=0.02)
    c0, s0 = _pair()
    r = spectral_metrics(T, c0, s0, c, s, min_abs_hz=F_HZ / 3, expected_hz=F_HZ)
    assert r["frequency_rendered_hz"] == pytest.approx(F_HZ, rel=1e-4)
    assert r["frequency_rel_error"] < 1e-4
    assert r["phase_error_deg"] == pytest.approx(phase_deg, abs=0.02)
    # a prediction at 0.2 % higher frequency: that error, whatever the phase
    c2, s2 = _pair(f=1.002 * F_HZ)
    r2 = spectral_metrics(T, c0, s0, c2, s2, min_abs_hz=F_HZ / 3)
    assert r2["frequency_rel_error"] == pytest.approx(2e-3, rel=0.05)


def test_beyond_noise_removes_known_noise():
    """ren = truth + N(0, se^2) with se 10 % of the signal's RMS, sim = (1 + g) truth: the
    error beyond noise is g (and ~0 for g = 0), the noise figure 10 %."""
    rng = np.random.default_rng(3)
    n = 200_000
    truth = np.sin(np.linspace(0, 400 * np.pi, n)) + 0.3 * rng.standard_normal(n)
    rms = np.sqrt(np.mean(truth**2))
    se = np.full(n, 0.1 * rms)
    ren = truth + se * rng.standard_normal(n)
    for g in (0.0, 0.03):
        m = signal_error_metrics(ren, se, (1 + g) * truth)
        assert m["noise_rel"] == pytest.approx(0.1, rel=0.01)
        assert m["rel_rms"] == pytest.approx(np.hypot(0.1, g), rel=0.02)
        # at g = 0 only the noise power's own scatter remains: (2 / n)^(1/4) x 10 % = 0.56 %
        assert m["excess_resolution"] == pytest.approx(0.1 * (2 / n) ** 0.25, rel=0.01)
        tol = 2 * m["excess_resolution"] if g == 0 else 0.003
        assert m["excess_rel_rms"] == pytest.approx(g, abs=tol)
        assert m["correlation"] == pytest.approx(1 / np.sqrt(1.01), abs=1e-3)
        # an exact prediction's correlation with these renders: the ceiling
        assert m["correlation_ceiling"] == pytest.approx(1 / np.sqrt(1.01), abs=1e-3)
    with pytest.raises(ValueError, match="one shape"):
        signal_error_metrics(ren[:5], se[:4], ren[:5])


def _inputs(sim_cos_fn, sim_sin_fn, noise=1e-3, seed=0):
    """Pose set and run: rendered = truth + noise of a known standard error; predicted =
    the given functions of the truth."""
    rng = np.random.default_rng(seed)
    pc = rng.uniform(-1, 1, 24)
    ps = rng.uniform(-1, 1, 24)
    tc, ts = _pair()
    ren = {
        "s_cos": pc + noise * rng.standard_normal(24),
        "s_sin": ps + noise * rng.standard_normal(24),
        "s_cos_stderr": np.full(24, noise),
        "s_sin_stderr": np.full(24, noise),
    }
    traj = {
        "t": T,
        "s_cos": tc + noise * rng.standard_normal(len(T)),
        "s_sin": ts + noise * rng.standard_normal(len(T)),
        "s_cos_stderr": np.full(len(T), noise),
        "s_sin_stderr": np.full(len(T), noise),
    }
    sim = {"s_cos": sim_cos_fn(pc), "s_sin": sim_sin_fn(ps)}
    tsim = {"s_cos": sim_cos_fn(tc), "s_sin": sim_sin_fn(ts)}
    return differential_metrics(ren, sim, traj, tsim, F_HZ / 3, F_HZ, seed=1, noise_draws=4)


@pytest.mark.slow
def test_targets_pass_an_exact_prediction_and_fail_corrupted_ones():
    def ident(x):
        return x

    good = _inputs(ident, ident)
    assert good["all_pass"], good["pass"]
    assert good["poses"]["s_cos"]["excess_rel_rms"] < 0.005
    assert abs(good["trajectory"]["phase_error_deg"]) < 0.05
    assert good["trajectory"]["phase_noise_std_deg"] < 0.05  # 0.1 % noise: tiny spread
    # s_sin with its sign flipped: anticorrelated, the rotation reversed, the phase 180 deg off
    flip = _inputs(ident, lambda x: -x)
    assert not flip["all_pass"]
    assert not flip["pass"]["correlation"] and not flip["pass"]["excess_rel_rms"]
    assert not flip["pass"]["frequency_rel_error"]
    assert flip["poses"]["s_sin"]["correlation"] < -0.99
    # 5 % gain error on both: correlation and frequency intact, the error beyond noise 5 %
    gain = _inputs(lambda x: 1.05 * x, lambda x: 1.05 * x)
    assert gain["pass"]["correlation"] and gain["pass"]["frequency_rel_error"]
    assert not gain["pass"]["excess_rel_rms"] and not gain["all_pass"]
    assert gain["poses"]["s_cos"]["excess_rel_rms"] == pytest.approx(0.05, abs=0.002)
    # ... and it is a pure scale error: gain 1 / 1.05, nothing left after it
    assert gain["poses"]["s_cos"]["gain"] == pytest.approx(1 / 1.05, rel=1e-3)
    assert gain["poses"]["s_cos"]["excess_after_gain"] < 0.002
    assert TARGETS["excess_rel_rms"] == 0.02 and TARGETS["phase_error_deg"] == 0.5
