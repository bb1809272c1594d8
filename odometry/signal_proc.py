"""Signal processing from recorded detector voltages to decoder windows and filtered speed.

The paper's real-world chain (Sec. V-C): the DAQ samples the four detectors at 41.6 kHz; a
60 Hz notch removes mains flicker of the lighting, a 450 Hz low-pass denoises (and is the
anti-alias filter), and the signals are resampled to the decoder's 1 kHz. The decoder reads
1 s windows (1000 samples) of the two zero-mean differential signals, slid with a stride of
1, 10, 33 or 67 ms (update rates 1 kHz, 100, 30, 15 Hz). Estimates whose predicted standard
deviation exceeds a threshold are dropped and a running median removes transient outliers.

All filters here are zero-phase (forward-backward, ``sosfiltfilt``): the processing is offline,
and a zero-phase filter does not delay the speed estimates relative to the gyro. The quoted
magnitude responses are those of the forward-backward cascade (the single-pass response
squared).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
from scipy import signal as sps

DECODER_RATE_HZ = 1000.0
WINDOW_SAMPLES = 1000
TARGET_SPAN_S = 0.1
"""The decoder's target is the mean speed over the last 0.1 s of its window."""

UPDATE_RATES_HZ: tuple[int, ...] = (1000, 100, 30, 15)
STRIDE_MS: dict[int, int] = {1000: 1, 100: 10, 30: 33, 15: 67}
"""Sliding-window strides (ms at 1 kHz) of the paper's four update rates."""


class SignalError(ValueError):
    """Invalid input to a signal-processing step (names the argument and value)."""


def _check_rate(name: str, fs: float) -> float:
    fs = float(fs)
    if not np.isfinite(fs) or fs <= 0:
        raise SignalError(f"{name} must be a positive sampling rate in Hz, got {fs!r}")
    return fs


# ------------------------------------------------------------------------------ filters
def notch_sos(fs_hz: float, mains_hz: float = 60.0, q: float = 30.0, harmonics: int = 1):
    """Second-order sections of a notch at ``mains_hz`` (and ``harmonics - 1`` overtones).

    ``q`` is the quality factor of each notch (centre / -3 dB bandwidth of one pass), so the
    default rejects 60 +- 1 Hz. Overtones at or above Nyquist are skipped.
    """
    fs_hz = _check_rate("fs_hz", fs_hz)
    if not 0 < mains_hz < fs_hz / 2:
        raise SignalError(f"mains_hz must be in (0, fs/2), got {mains_hz!r}")
    if harmonics < 1:
        raise SignalError(f"harmonics must be >= 1, got {harmonics!r}")
    sections = []
    for k in range(1, int(harmonics) + 1):
        f0 = k * float(mains_hz)
        if f0 >= 0.5 * fs_hz * 0.98:
            break
        b, a = sps.iirnotch(f0, q, fs=fs_hz)
        sections.append(sps.tf2sos(b, a))
    if not sections:
        raise SignalError(f"mains_hz={mains_hz!r} is above the Nyquist rate of fs={fs_hz!r}")
    return np.concatenate(sections, axis=0)


def lowpass_sos(fs_hz: float, cutoff_hz: float = 450.0, order: int = 8):
    """Butterworth low-pass of ``order`` at ``cutoff_hz`` (-3 dB per pass), as SOS."""
    fs_hz = _check_rate("fs_hz", fs_hz)
    if not 0 < cutoff_hz < fs_hz / 2:
        raise SignalError(
            f"low-pass cutoff must be in (0, fs/2) = (0, {fs_hz / 2:g}) Hz, got {cutoff_hz!r}"
        )
    return sps.butter(int(order), cutoff_hz, btype="low", fs=fs_hz, output="sos")


def zero_phase_response_db(sos, freqs_hz, fs_hz: float) -> np.ndarray:
    """Magnitude (dB) of the forward-backward application of ``sos`` at ``freqs_hz``."""
    _, h = sps.sosfreqz(sos, worN=np.asarray(freqs_hz, dtype=np.float64), fs=fs_hz)
    return 20.0 * np.log10(np.maximum(np.abs(h) ** 2, 1e-300))


def _filtfilt(sos, x: np.ndarray, axis: int, settle_samples: int) -> np.ndarray:
    """Forward-backward filter with an odd extension long enough for the filter to settle."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[axis]
    padlen = int(min(max(settle_samples, 3 * (2 * sos.shape[0] + 1)), n - 1))
    return sps.sosfiltfilt(sos, x, axis=axis, padlen=padlen)


def notch_filter(
    x, fs_hz: float, mains_hz: float = 60.0, q: float = 30.0, harmonics: int = 1, axis: int = 0
) -> np.ndarray:
    """Zero-phase mains notch (60 Hz default, 50 Hz selectable) along ``axis``."""
    settle = 5.0 * q / (np.pi * mains_hz) * fs_hz  # five time constants of the notch
    return _filtfilt(notch_sos(fs_hz, mains_hz, q, harmonics), x, axis, int(settle))


def lowpass_filter(
    x, fs_hz: float, cutoff_hz: float = 450.0, order: int = 8, axis: int = 0
) -> np.ndarray:
    """Zero-phase Butterworth low-pass along ``axis``."""
    settle = 5.0 * order / (2 * np.pi * cutoff_hz) * fs_hz
    return _filtfilt(lowpass_sos(fs_hz, cutoff_hz, order), x, axis, int(settle))


# ---------------------------------------------------------------------------- resampling
def is_uniform(t_s, rtol: float = 1e-3) -> bool:
    """True when the sample spacing of ``t_s`` deviates from its mean by < ``rtol``."""
    dt = np.diff(np.asarray(t_s, dtype=np.float64))
    if dt.size == 0:
        return True
    m = dt.mean()
    return bool(np.all(np.abs(dt - m) <= rtol * m))


def resample_uniform(t_s, x, rate_hz: float = DECODER_RATE_HZ):
    """Resample samples ``x`` (N, ...) taken at times ``t_s`` onto a uniform grid.

    The output grid is ``t_s[0] + k / rate_hz`` up to ``t_s[-1]``. For uniformly sampled input
    whose rate ratio is a fraction with a small denominator (41.6 kHz -> 1 kHz is 5/208) a
    polyphase resampler is used (it carries its own anti-alias filter); otherwise (jittered
    timestamps, odd ratios) linear interpolation, which is accurate only for input already
    low-passed well below the output Nyquist rate (as after :func:`preprocess`).

    Returns ``(t_out (M,), x_out (M, ...))``.
    """
    rate_hz = _check_rate("rate_hz", rate_hz)
    t = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if t.ndim != 1 or x.shape[0] != t.shape[0]:
        raise SignalError(f"t_s (N,) and x (N, ...) disagree: {t.shape} vs {x.shape}")
    if t.size < 2:
        raise SignalError("need at least 2 samples to resample")
    n_out = int(np.floor((t[-1] - t[0]) * rate_hz + 1e-9)) + 1
    t_out = t[0] + np.arange(n_out) / rate_hz
    if is_uniform(t):
        fs_in = (t.size - 1) / (t[-1] - t[0])
        frac = Fraction(rate_hz / fs_in).limit_denominator(1000)
        if abs(float(frac) * fs_in - rate_hz) <= 1e-6 * rate_hz:
            if frac == 1:
                y = x
            else:
                y = sps.resample_poly(x, frac.numerator, frac.denominator, axis=0, padtype="line")
            if y.shape[0] >= n_out:
                return t_out, y[:n_out]
            pad = np.repeat(y[-1:], n_out - y.shape[0], axis=0)
            return t_out, np.concatenate([y, pad], axis=0)
    flat = x.reshape(x.shape[0], -1)
    out = np.stack([np.interp(t_out, t, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return t_out, out.reshape((n_out,) + x.shape[1:])


@dataclass(frozen=True)
class PreprocessSettings:
    """The paper's pre-processing chain; every field can be changed.

    Attributes:
        mains_hz: notch frequency (60 in the paper; 50 for 50 Hz grids); None disables it.
        notch_q: notch quality factor (centre / bandwidth).
        notch_harmonics: how many multiples of ``mains_hz`` are notched (1 = fundamental).
        lowpass_hz: low-pass cutoff (450 Hz); None disables it.
        lowpass_order: Butterworth order.
        out_rate_hz: output rate (the decoder's 1 kHz).
    """

    mains_hz: float | None = 60.0
    notch_q: float = 30.0
    notch_harmonics: int = 1
    lowpass_hz: float | None = 450.0
    lowpass_order: int = 8
    out_rate_hz: float = DECODER_RATE_HZ


def preprocess(t_s, detectors, settings: PreprocessSettings | None = None) -> dict:
    """Notch, low-pass and resample the four detector channels (N, 4) sampled at ``t_s``.

    Returns a dict with ``t`` (M,), ``detectors`` (M, 4), ``s_cos`` and ``s_sin`` (M,) at
    ``settings.out_rate_hz`` (detector order cos+, cos-, sin+, sin-).
    """
    s = settings or PreprocessSettings()
    t = np.asarray(t_s, dtype=np.float64)
    d = np.asarray(detectors, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 4 or d.shape[0] != t.shape[0]:
        raise SignalError(f"detectors must be (N, 4) with N = len(t_s), got {d.shape}")
    if t.size < 16:
        raise SignalError(f"need at least 16 samples to filter, got {t.size}")
    fs_in = (t.size - 1) / (t[-1] - t[0])
    if s.mains_hz is not None:
        d = notch_filter(d, fs_in, s.mains_hz, s.notch_q, s.notch_harmonics)
    if s.lowpass_hz is not None and s.lowpass_hz < fs_in / 2:
        d = lowpass_filter(d, fs_in, s.lowpass_hz, s.lowpass_order)
    t_out, d_out = resample_uniform(t, d, s.out_rate_hz)
    return {
        "t": t_out,
        "detectors": d_out,
        "s_cos": d_out[:, 0] - d_out[:, 1],
        "s_sin": d_out[:, 2] - d_out[:, 3],
    }


# ------------------------------------------------------------------------------ windows
def window_end_indices(n_samples: int, stride: int, window: int = WINDOW_SAMPLES) -> np.ndarray:
    """Indices of the last sample of every full window with the given stride (samples)."""
    if stride < 1 or window < 1:
        raise SignalError(f"stride and window must be >= 1, got {stride!r}, {window!r}")
    if n_samples < window:
        return np.zeros(0, dtype=np.int64)
    return np.arange(window - 1, n_samples, int(stride), dtype=np.int64)


def extract_windows(
    s_cos, s_sin, end_idx, window: int = WINDOW_SAMPLES, zero_mean: bool = True
) -> np.ndarray:
    """(B, 2, window) float32 windows of (s_cos, s_sin) ending at ``end_idx`` (inclusive).

    Each window is made zero-mean per channel (docs/conventions.md: the decoder's input).
    """
    x = np.stack([np.asarray(s_cos, np.float64), np.asarray(s_sin, np.float64)], axis=0)
    end_idx = np.asarray(end_idx, dtype=np.int64)
    if end_idx.size and (end_idx.min() < window - 1 or end_idx.max() >= x.shape[1]):
        raise SignalError(f"window end indices out of range for {x.shape[1]} samples")
    view = np.lib.stride_tricks.sliding_window_view(x, window, axis=1)  # (2, N-w+1, w)
    w = view[:, end_idx - (window - 1), :].transpose(1, 0, 2)
    w = np.array(w, dtype=np.float32)
    if zero_mean:
        w -= w.mean(axis=2, keepdims=True)
    return w


def sliding_windows(s_cos, s_sin, stride: int, window: int = WINDOW_SAMPLES):
    """All full windows at ``stride``: returns ``(end_idx (B,), windows (B, 2, window))``."""
    idx = window_end_indices(len(s_cos), stride, window)
    return idx, extract_windows(s_cos, s_sin, idx, window)


def estimate_times(t_s, end_idx, target_span_s: float = TARGET_SPAN_S) -> np.ndarray:
    """Time each window's estimate refers to: the middle of its last ``target_span_s``.

    The decoder is trained to output the mean speed over the window's last 0.1 s, so its
    estimate is attributed to ``t[end] - 0.05 s`` (offline processing; a causal system would
    use ``t[end]`` and accept the 50 ms lag).
    """
    t = np.asarray(t_s, dtype=np.float64)
    dt = (t[-1] - t[0]) / max(t.size - 1, 1)
    return t[np.asarray(end_idx)] - 0.5 * target_span_s + 0.5 * dt


# ------------------------------------------------------------------- gating and median
def median_filter_1d(x, kernel: int) -> np.ndarray:
    """Running median of odd length ``kernel``; the ends use a shrinking window."""
    x = np.asarray(x, dtype=np.float64)
    k = int(kernel)
    if k < 1 or k % 2 == 0:
        raise SignalError(f"median kernel must be a positive odd integer, got {kernel!r}")
    if k == 1 or x.size == 0:
        return x.copy()
    r = k // 2
    pad = np.pad(x, r, mode="constant", constant_values=np.nan)
    view = np.lib.stride_tricks.sliding_window_view(pad, k)
    return np.nanmedian(view, axis=1)


@dataclass(frozen=True)
class GateSettings:
    """Uncertainty gate and outlier filter applied to the decoder's estimates.

    Attributes:
        max_sigma_m_s: estimates whose predicted standard deviation exp(logvar / 2) exceeds
            this are dropped (m/s); None keeps all.
        median_kernel: length of the running median over the kept estimates (odd; 1 = off).
        min_keep_fraction: the gate never drops more than 1 - this fraction of a run: if
            the absolute threshold would, it rises to that quantile of the run's predicted
            sigmas (a decoder whose uncertainties are all above the threshold still yields
            odometry, from its most confident estimates), in [0, 1]; 0 disables it.
    """

    max_sigma_m_s: float | None = 0.05
    median_kernel: int = 5
    min_keep_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_keep_fraction <= 1.0:
            raise SignalError(
                f"min_keep_fraction must be in [0, 1], got {self.min_keep_fraction!r}"
            )
        k = self.median_kernel
        if isinstance(k, bool) or not isinstance(k, numbers.Integral) or k < 1 or k % 2 == 0:
            raise SignalError(f"median kernel must be a positive odd integer, got {k!r}")
        m = self.max_sigma_m_s
        if m is not None and not (isinstance(m, numbers.Real) and 0 < m < float("inf")):
            raise SignalError(f"max_sigma_m_s must be a positive number or None, got {m!r}")


def gate_and_median(t_s, speed, logvar, settings: GateSettings | None = None):
    """Drop uncertain estimates, then median-filter the rest.

    Returns ``(t_kept, speed_filtered, keep_mask)``: the times and filtered speeds of the
    estimates that passed the gate (in their original order) and the boolean mask over the
    input. The median runs over consecutive *kept* estimates.
    """
    s = settings or GateSettings()
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(speed, dtype=np.float64)
    lv = np.asarray(logvar, dtype=np.float64)
    if not (t.shape == v.shape == lv.shape) or t.ndim != 1:
        raise SignalError(f"t, speed, logvar must be equal 1-D shapes: {t.shape} {v.shape}")
    keep = np.isfinite(v) & np.isfinite(lv)
    if s.max_sigma_m_s is not None:
        sigma = np.exp(0.5 * lv)
        limit = s.max_sigma_m_s
        if keep.any() and s.min_keep_fraction > 0:
            q = float(np.quantile(sigma[keep], s.min_keep_fraction))
            limit = max(limit, q)
        keep &= sigma <= limit
    vk = median_filter_1d(v[keep], s.median_kernel)
    return t[keep], vk, keep
