"""From a recording to a trajectory, with any speed decoder.

The chain (docs/odometry.md): pre-processing (notch, 450 Hz low-pass, resampling to the
decoder's 1 kHz) -> 1 s windows at the update rate's stride -> decoding (speed and
log-variance per window) -> uncertainty gate and running median -> fusion with the
bias-corrected gyro. :func:`run_odometry` runs all of it on a :class:`~odometry.logs.RecordingLog`;
the evaluation suite runs the same stages (:func:`decode_signals`, :func:`odometry_from_decoded`)
so that it can decode the union of several update rates' windows once and cache it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from optics.trajectory import Trajectory

from .decoder import SpeedDecoder, StreamingSpeedDecoder, check_decoder
from .fusion import OdometryError, estimate_gyro_bias, fuse_speed_gyro
from .logs import RecordingLog
from .signal_proc import (
    STRIDE_MS,
    GateSettings,
    PreprocessSettings,
    estimate_times,
    extract_windows,
    gate_and_median,
    preprocess,
    window_end_indices,
)


@dataclass(frozen=True)
class OdometrySettings:
    """How a recording becomes a trajectory.

    Attributes:
        rate_hz: update rate of the speed estimates, Hz, one of 1000, 100, 30, 15 (the
            window stride is 1, 10, 33 or 67 samples at the decoder's 1 kHz).
        preprocess: notch (mains frequency), low-pass and output rate.
        gate: uncertainty gate and median filter.
        static_s: the first ``static_s`` seconds of the gyro are at rest (gyro bias = their
            mean), s > 0; None: the static segment is detected (``fusion.detect_static``).
        gyro_bias_rad_s: a known gyro bias (rad/s); when given, ``static_s`` is not used.
        batch: windows per decoder call (>= 1).
    """

    rate_hz: int = 30
    preprocess: PreprocessSettings = PreprocessSettings()
    gate: GateSettings = GateSettings()
    static_s: float | None = None
    gyro_bias_rad_s: float | None = None
    batch: int = 256

    def __post_init__(self) -> None:
        if self.rate_hz not in STRIDE_MS:
            raise OdometryError(f"rate_hz must be one of {sorted(STRIDE_MS)}, got {self.rate_hz!r}")
        if self.static_s is not None and not self.static_s > 0:
            raise OdometryError(f"static_s must be > 0 seconds (or None), got {self.static_s!r}")
        if self.gyro_bias_rad_s is not None and not np.isfinite(self.gyro_bias_rad_s):
            raise OdometryError(f"gyro_bias_rad_s must be finite, got {self.gyro_bias_rad_s!r}")
        if int(self.batch) < 1:
            raise OdometryError(f"batch must be >= 1, got {self.batch!r}")


@dataclass(frozen=True)
class Decoded:
    """Decoder outputs for windows of one recording.

    Attributes:
        t_s: (N,) times of the pre-processed samples (decoder rate).
        end_idx: (B,) index of each window's last sample.
        speed_m_s, logvar: (B,) the decoder's outputs for those windows.
        window_samples: the decoder's window length (samples).
    """

    t_s: np.ndarray
    end_idx: np.ndarray
    speed_m_s: np.ndarray
    logvar: np.ndarray
    window_samples: int

    def at_rate(self, rate_hz: int) -> np.ndarray:
        """Boolean mask over the windows that belong to ``rate_hz``'s stride."""
        if rate_hz not in STRIDE_MS:
            raise OdometryError(f"rate_hz must be one of {sorted(STRIDE_MS)}, got {rate_hz!r}")
        return (self.end_idx - (self.window_samples - 1)) % STRIDE_MS[rate_hz] == 0


@dataclass(frozen=True)
class OdometryResult:
    """A trajectory and the speed estimates it was integrated from.

    Attributes:
        rate_hz: update rate of the estimates.
        times_s: (K,) time each estimate refers to (``signal_proc.estimate_times``).
        speed_m_s: (K,) the decoder's forward speed per window.
        sigma_m_s: (K,) its predicted standard deviation exp(logvar / 2).
        kept: (K,) True where the estimate passed the uncertainty gate.
        speed_filtered_m_s: (K,) the median-filtered speed the fusion used; NaN where dropped.
        gyro_bias_rad_s: the gyro bias removed before integration.
        poses: the fused trajectory (on the gyro's timestamps).
    """

    rate_hz: int
    times_s: np.ndarray
    speed_m_s: np.ndarray
    sigma_m_s: np.ndarray
    kept: np.ndarray
    speed_filtered_m_s: np.ndarray
    gyro_bias_rad_s: float
    poses: Trajectory = field(repr=False)

    @property
    def kept_fraction(self) -> float:
        return float(self.kept.mean()) if self.kept.size else 0.0


def decode_windows(decoder: SpeedDecoder, s_cos, s_sin, end_idx, batch: int = 256):
    """``decoder``'s (speed, logvar) for the windows ending at ``end_idx``, in batches; a
    streaming decoder runs once over the whole recording, and its per-sample estimates at
    ``end_idx`` are taken (its state carried from the start, not reset per window)."""
    decoder = check_decoder(decoder)
    end_idx = np.asarray(end_idx, dtype=np.int64)
    if isinstance(decoder, StreamingSpeedDecoder):
        sp, lv = decoder.stream(np.asarray(s_cos), np.asarray(s_sin))
        return np.asarray(sp, np.float64)[end_idx], np.asarray(lv, np.float64)[end_idx]
    speed = np.empty(end_idx.size)
    logvar = np.empty(end_idx.size)
    for i in range(0, end_idx.size, batch):
        sl = slice(i, i + batch)
        w = extract_windows(s_cos, s_sin, end_idx[sl], window=int(decoder.window_samples))
        sp, lv = decoder.predict(w)
        speed[sl] = np.asarray(sp, dtype=np.float64).reshape(-1)
        logvar[sl] = np.asarray(lv, dtype=np.float64).reshape(-1)
    return speed, logvar


def decode_signals(
    t_s,
    detectors_v,
    decoder: SpeedDecoder,
    preprocess_settings: PreprocessSettings,
    rates_hz=(30,),
    batch: int = 256,
) -> Decoded:
    """Pre-process (N, 4) detector volts and decode the union of ``rates_hz``'s windows."""
    decoder = check_decoder(decoder)
    bad = [r for r in rates_hz if r not in STRIDE_MS]
    if bad or not len(rates_hz):
        raise OdometryError(f"rates_hz must be among {sorted(STRIDE_MS)}, got {rates_hz!r}")
    pre = preprocess(t_s, detectors_v, preprocess_settings)
    n, w = pre["t"].size, int(decoder.window_samples)
    if n < w:
        raise OdometryError(
            f"the recording is {n} samples long at the decoder rate, shorter than one "
            f"{w}-sample window"
        )
    end_idx = np.unique(np.concatenate([window_end_indices(n, STRIDE_MS[r], w) for r in rates_hz]))
    speed, logvar = decode_windows(decoder, pre["s_cos"], pre["s_sin"], end_idx, batch)
    return Decoded(pre["t"], end_idx, speed, logvar, w)


def odometry_from_decoded(
    decoded: Decoded,
    rate_hz: int,
    gate: GateSettings,
    gyro_t_s,
    gyro_rad_s,
    gyro_bias_rad_s: float,
    start_pose=(0.0, 0.0, 0.0),
    t_start_s: float | None = None,
    t_end_s: float | None = None,
) -> OdometryResult:
    """Gate ``rate_hz``'s estimates and fuse them with the bias-corrected gyro."""
    sel = decoded.at_rate(rate_hz)
    t = estimate_times(decoded.t_s, decoded.end_idx[sel])
    v, lv = decoded.speed_m_s[sel], decoded.logvar[sel]
    tk, vk, keep = gate_and_median(t, v, lv, gate)
    if tk.size == 0:
        raise OdometryError(f"every {rate_hz} Hz estimate was gated out (threshold too low?)")
    poses = fuse_speed_gyro(
        tk,
        vk,
        gyro_t_s,
        gyro_rad_s,
        start_pose=start_pose,
        gyro_bias_rad_s=gyro_bias_rad_s,
        t_start_s=t_start_s,
        t_end_s=t_end_s,
        source=f"ours{rate_hz}",
    )
    filtered = np.full(t.size, np.nan)
    filtered[keep] = vk
    return OdometryResult(
        rate_hz, t, v, np.exp(0.5 * lv), keep, filtered, float(gyro_bias_rad_s), poses
    )


def gyro_bias(recording: RecordingLog, settings: OdometrySettings) -> float:
    """The bias removed from the gyro: given, or the mean over the static start."""
    if settings.gyro_bias_rad_s is not None:
        return float(settings.gyro_bias_rad_s)
    return estimate_gyro_bias(
        recording.gyro_t_s, recording.gyro_z_rad_s, static_duration_s=settings.static_s
    )


def run_odometry(
    recording: RecordingLog,
    decoder: SpeedDecoder,
    settings: OdometrySettings | None = None,
    start_pose=(0.0, 0.0, 0.0),
) -> OdometryResult:
    """The trajectory of ``recording`` from ``decoder``'s speed and the log's gyro.

    ``start_pose`` (x, y, yaw) is the pose at the gyro's first timestamp.
    """
    s = settings or OdometrySettings()
    decoded = decode_signals(
        recording.t_s, recording.detectors_v, decoder, s.preprocess, (s.rate_hz,), s.batch
    )
    bias = gyro_bias(recording, s)
    return odometry_from_decoded(
        decoded,
        s.rate_hz,
        s.gate,
        recording.gyro_t_s,
        recording.gyro_z_rad_s,
        bias,
        start_pose=start_pose,
    )
