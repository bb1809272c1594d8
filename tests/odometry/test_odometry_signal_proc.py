"""Signal processing: notch and low-pass responses, resampling, windows, gating + median."""

import numpy as np
import pytest

from odometry.signal_proc import (
    STRIDE_MS,
    GateSettings,
    SignalError,
    estimate_times,
    extract_windows,
    gate_and_median,
    lowpass_sos,
    median_filter_1d,
    notch_filter,
    notch_sos,
    preprocess,
    resample_uniform,
    sliding_windows,
    zero_phase_response_db,
)

FS = 41600.0


@pytest.mark.parametrize("mains", [60.0, 50.0])
def test_notch_response_40db_at_mains_and_flat_10_to_400hz(mains):
    sos = notch_sos(FS, mains)
    at = zero_phase_response_db(sos, [mains - 0.05, mains, mains + 0.05], FS)
    assert np.all(at <= -40.0)
    f = np.linspace(10, 400, 2000)
    f = f[np.abs(f - mains) > 10]  # the pass band excludes the notch itself
    assert np.all(np.abs(zero_phase_response_db(sos, f, FS)) <= 1.0)


def test_notch_in_time_domain():
    t = np.arange(int(4 * FS)) / FS
    keep = 0.3 * np.sin(2 * np.pi * 23.0 * t) + 0.2 * np.sin(2 * np.pi * 310.0 * t + 1)
    hum = 0.5 * np.sin(2 * np.pi * 60.0 * t + 0.3)
    y = notch_filter(keep + hum, FS)
    mid = slice(int(FS), int(3 * FS))
    resid = y[mid] - keep[mid]
    # residual hum at least 40 dB below the input hum, the wanted tones kept within 1 dB
    assert 20 * np.log10(np.std(resid) / np.std(hum[mid])) < -40
    g = 20 * np.log10(np.std(y[mid]) / np.std(keep[mid]))
    assert abs(g) < 1.0


def test_lowpass_passes_band_and_rejects_above():
    sos = lowpass_sos(FS, 450.0)
    assert np.all(np.abs(zero_phase_response_db(sos, np.linspace(1, 350, 100), FS)) < 1.0)
    assert zero_phase_response_db(sos, [450.0], FS)[0] == pytest.approx(-6.02, abs=0.1)
    assert zero_phase_response_db(sos, [2000.0], FS)[0] < -100


def test_preprocess_41k6_to_1khz_keeps_signal_and_removes_hum_and_noise():
    rng = np.random.default_rng(0)
    t = np.arange(int(3 * FS)) / FS
    sig = 0.01 * np.sin(2 * np.pi * 80.0 * t)
    det = np.stack([1 + sig, 1 - sig, 1 + sig, 1 - sig], 1)
    det += 0.2 * np.sin(2 * np.pi * 60 * t)[:, None]  # common-mode flicker
    det += rng.normal(0, 0.002, det.shape)  # wide-band noise
    out = preprocess(t, det)
    assert out["t"][1] - out["t"][0] == pytest.approx(1e-3)
    assert out["detectors"].shape == (out["t"].size, 4)
    ref = 0.02 * np.sin(2 * np.pi * 80.0 * out["t"])
    mid = slice(500, 2500)
    err = out["s_cos"][mid] - ref[mid]
    assert np.std(err) < 0.05 * np.std(ref[mid])
    # hum gone from the single channels too
    d0 = out["detectors"][mid, 0] - 1 - ref[mid] / 2
    assert np.std(d0) < 0.01


def test_resample_jittered_timestamps_uses_interpolation():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.8e-4, 1.2e-4, 30000))
    x = np.sin(2 * np.pi * 5 * t)
    to, xo = resample_uniform(t, x, 1000.0)
    np.testing.assert_allclose(np.diff(to), 1e-3, rtol=1e-9)
    np.testing.assert_allclose(xo, np.sin(2 * np.pi * 5 * to), atol=1e-5)


def test_windows_zero_mean_and_strides():
    assert STRIDE_MS == {1000: 1, 100: 10, 30: 33, 15: 67}
    n = 3000
    c = np.arange(n, dtype=float)
    s = 2 * np.arange(n, dtype=float) + 5
    idx, w = sliding_windows(c, s, stride=33)
    assert w.shape == (len(idx), 2, 1000) and idx[0] == 999 and np.all(np.diff(idx) == 33)
    assert idx[-1] <= n - 1 and idx[-1] + 33 > n - 1
    np.testing.assert_allclose(w.mean(axis=2), 0, atol=1e-3)
    # contents: the window ending at sample e holds samples e-999..e
    np.testing.assert_allclose(
        w[1, 0], c[idx[1] - 999 : idx[1] + 1] - c[idx[1] - 999 : idx[1] + 1].mean()
    )
    t = np.arange(n) / 1000.0
    np.testing.assert_allclose(estimate_times(t, [999]), [0.999 - 0.05 + 0.0005])
    with pytest.raises(SignalError):
        extract_windows(c, s, [10])


def test_gating_and_median_hand_made_sequence():
    t = np.arange(9, dtype=float)
    v = np.array([0.20, 0.21, 0.90, 0.22, 0.23, 5.00, 0.24, 0.25, 0.26])
    sigma = np.array([0.01, 0.01, 0.01, 0.01, 0.01, 0.50, 0.01, 0.01, 0.01])
    tk, vk, keep = gate_and_median(t, v, 2 * np.log(sigma), GateSettings(0.05, 3))
    # the uncertain 5.00 is dropped, the confident outlier 0.90 removed by the median
    assert keep.tolist() == [True] * 5 + [False] + [True] * 3
    np.testing.assert_array_equal(tk, [0, 1, 2, 3, 4, 6, 7, 8])
    np.testing.assert_allclose(vk, [0.205, 0.21, 0.22, 0.23, 0.23, 0.24, 0.25, 0.255])
    np.testing.assert_allclose(median_filter_1d([1, 9, 2], 3), [5, 2, 5.5])
    with pytest.raises(SignalError):
        median_filter_1d([1, 2], 2)


def test_gate_keeps_the_most_confident_share_when_all_are_uncertain():
    t = np.arange(10.0)
    v = np.full(10, 0.3)
    sigma = np.array([0.5, 0.2, 0.9, 0.3, 0.8, 0.1, 0.7, 0.6, 0.4, 1.0])  # all above 0.05
    tk, _, keep = gate_and_median(t, v, 2 * np.log(sigma), GateSettings(0.05, 1, 0.5))
    # the threshold rises to the median sigma: the five most confident survive
    assert keep.tolist() == (sigma <= np.quantile(sigma, 0.5)).tolist()
    assert keep.sum() == 5 and set(tk) == {1, 3, 5, 8, 0}
    # with the floor off, the absolute threshold alone drops everything
    _, _, none = gate_and_median(t, v, 2 * np.log(sigma), GateSettings(0.05, 1, 0.0))
    assert not none.any()
