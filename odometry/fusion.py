"""Planar odometry: exact unicycle arc integration, the gyro model and speed + gyro fusion.

A differential-drive robot moves as a unicycle: forward speed v along its heading and yaw
rate omega. Over a step of length dt with v and omega held constant the robot follows a
circular arc of radius v / omega (Siegwart et al.); its exact displacement is the chord

    d = v dt sinc(omega dt / 2)   in the direction   yaw + omega dt / 2,

with sinc(x) = sin(x) / x (-> 1 as omega -> 0: a straight segment). Summing chords is exact
for piecewise-constant inputs, whatever the step, and has no singularity at omega = 0.

The gyro is modelled as the true yaw rate plus a constant bias, a slow bias random walk and
white noise; its bias is estimated from a static segment (the robot at rest at the start of
a run) and removed before integration, as for the calibrated gyro of the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from optics.trajectory import Trajectory


class OdometryError(ValueError):
    """Invalid odometry input (names the argument and value)."""


# --------------------------------------------------------------------------- integration
def integrate_unicycle(
    t_s,
    v_m_s,
    omega_rad_s,
    x0_m: float = 0.0,
    y0_m: float = 0.0,
    yaw0_rad: float = 0.0,
    h_m: float = 0.06,
    source: str = "unicycle",
) -> Trajectory:
    """Integrate forward speed and yaw rate, held constant over each [t_i, t_i+1).

    ``v_m_s[i]`` and ``omega_rad_s[i]`` apply from ``t_s[i]`` to ``t_s[i + 1]`` (the last value
    is unused). Returns the poses at every ``t_s`` starting from (x0, y0, yaw0); ``h_m`` only
    fills the trajectory's height column.
    """
    t = np.asarray(t_s, dtype=np.float64)
    v = np.broadcast_to(np.asarray(v_m_s, dtype=np.float64), t.shape)
    w = np.broadcast_to(np.asarray(omega_rad_s, dtype=np.float64), t.shape)
    if t.ndim != 1 or t.size < 2:
        raise OdometryError(f"t_s must be 1-D with at least 2 samples, got shape {t.shape}")
    for name, a in (("t_s", t), ("v_m_s", v), ("omega_rad_s", w)):
        if not np.all(np.isfinite(a)):
            raise OdometryError(f"{name} contains non-finite values")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise OdometryError("t_s must be strictly increasing")
    dth = w[:-1] * dt
    yaw = yaw0_rad + np.concatenate([[0.0], np.cumsum(dth)])
    chord = v[:-1] * dt * np.sinc(dth / (2.0 * np.pi))  # np.sinc(x) = sin(pi x)/(pi x)
    mid = yaw[:-1] + 0.5 * dth
    x = x0_m + np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
    y = y0_m + np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
    return Trajectory(t, x, y, yaw, np.full_like(t, float(h_m)), source=source)


# ---------------------------------------------------------------------------------- gyro
@dataclass(frozen=True)
class GyroModel:
    """A MEMS gyroscope's z axis (defaults about those of the D455's BMI055 IMU).

    Attributes:
        rate_hz: output rate.
        bias_rad_s: constant turn-on bias (rad/s); None draws it from N(0, bias_sigma_rad_s).
        bias_sigma_rad_s: spread of the turn-on bias when drawn.
        noise_density_rad_s_rthz: white rate noise density (rad/s/sqrt(Hz)).
        bias_walk_rad_s2_rthz: bias random-walk density (rad/s^2/sqrt(Hz)).
        scale_error: relative scale-factor error (0 = perfect).
    """

    rate_hz: float = 200.0
    bias_rad_s: float | None = None
    bias_sigma_rad_s: float = 0.005
    noise_density_rad_s_rthz: float = 2.4e-4  # 0.014 deg/s/sqrt(Hz)
    bias_walk_rad_s2_rthz: float = 2.0e-5
    scale_error: float = 0.0


def simulate_gyro(traj: Trajectory, model: GyroModel | None = None, seed: int = 0):
    """Gyro z readings along ``traj``: returns ``(t_s, omega_rad_s)`` at ``model.rate_hz``."""
    m = model or GyroModel()
    rng = np.random.default_rng(seed)
    t = np.arange(traj.t_s[0], traj.t_s[-1] + 1e-12, 1.0 / m.rate_hz)
    yaw = np.unwrap(traj.yaw_rad)
    true_w = np.interp(t, traj.t_s, np.gradient(yaw, traj.t_s))
    bias0 = m.bias_rad_s if m.bias_rad_s is not None else rng.normal(0, m.bias_sigma_rad_s)
    dt = 1.0 / m.rate_hz
    walk = np.cumsum(rng.normal(0.0, m.bias_walk_rad_s2_rthz * np.sqrt(dt), t.size))
    white = rng.normal(0.0, m.noise_density_rad_s_rthz * np.sqrt(m.rate_hz), t.size)
    return t, (1.0 + m.scale_error) * true_w + bias0 + walk + white


def detect_static(t_s, omega_rad_s, max_std_rad_s: float = 0.01, min_duration_s: float = 0.5):
    """The leading static segment: the longest prefix whose gyro readings stay quiet.

    Returns a boolean mask over the samples, True over the initial run of samples where a
    0.25 s running standard deviation is below ``max_std_rad_s`` (empty if it lasts less
    than ``min_duration_s``).
    """
    t = np.asarray(t_s, dtype=np.float64)
    w = np.asarray(omega_rad_s, dtype=np.float64)
    fs = (t.size - 1) / (t[-1] - t[0])
    k = max(3, int(round(0.25 * fs)))
    if w.size < k:
        return np.zeros(w.size, dtype=bool)
    view = np.lib.stride_tricks.sliding_window_view(w, k)
    sd = np.concatenate([view.std(axis=1), np.full(k - 1, np.inf)])
    dev = np.abs(w - np.median(w[:k]))
    quiet = (sd < max_std_rad_s) & (dev < 4 * max_std_rad_s + 1e-12)
    n = int(np.argmin(quiet)) if not quiet.all() else w.size
    mask = np.zeros(w.size, dtype=bool)
    if n > 0 and t[n - 1] - t[0] >= min_duration_s:
        mask[:n] = True
    return mask


def estimate_gyro_bias(t_s, omega_rad_s, static_mask=None, static_duration_s: float | None = None):
    """Gyro bias as the mean reading over a static segment.

    The segment is ``static_mask`` if given, else the first ``static_duration_s`` seconds if
    given, else :func:`detect_static`. Raises OdometryError if there is no static segment.
    """
    t = np.asarray(t_s, dtype=np.float64)
    w = np.asarray(omega_rad_s, dtype=np.float64)
    if static_mask is None:
        if static_duration_s is not None:
            static_mask = t <= t[0] + static_duration_s
        else:
            static_mask = detect_static(t, w)
    static_mask = np.asarray(static_mask, dtype=bool)
    if static_mask.sum() < 2:
        raise OdometryError(
            "no static segment to estimate the gyro bias from: record the robot at rest "
            "(>= 0.5 s) at the start, or pass static_duration_s / bias explicitly"
        )
    return float(w[static_mask].mean())


# -------------------------------------------------------------------------------- fusion
def fuse_speed_gyro(
    speed_t_s,
    speed_m_s,
    gyro_t_s,
    gyro_rad_s,
    start_pose=(0.0, 0.0, 0.0),
    gyro_bias_rad_s: float = 0.0,
    speed_hold: str = "zoh",
    t_start_s: float | None = None,
    t_end_s: float | None = None,
    h_m: float = 0.06,
    source: str = "fused",
) -> Trajectory:
    """Planar odometry from forward-speed estimates and gyro yaw rate.

    The integration runs on the gyro's timestamps (between ``t_start_s`` and ``t_end_s``,
    default the gyro's span). The speed at each gyro step is the latest estimate
    (``speed_hold="zoh"``, what a causal update-rate system sees) or interpolated linearly
    (``"linear"``); before the first estimate the first one is used. ``gyro_bias_rad_s`` is
    subtracted from the gyro. ``start_pose`` = (x, y, yaw) at ``t_start_s``.
    """
    ts = np.asarray(speed_t_s, dtype=np.float64)
    vs = np.asarray(speed_m_s, dtype=np.float64)
    tg = np.asarray(gyro_t_s, dtype=np.float64)
    wg = np.asarray(gyro_rad_s, dtype=np.float64) - gyro_bias_rad_s
    if ts.size == 0:
        raise OdometryError("no speed estimates to integrate (all gated out?)")
    if ts.shape != vs.shape or tg.shape != wg.shape:
        raise OdometryError("speed/gyro times and values must have equal shapes")
    t0 = tg[0] if t_start_s is None else float(t_start_s)
    t1 = tg[-1] if t_end_s is None else float(t_end_s)
    sel = (tg > t0) & (tg < t1)
    t = np.concatenate([[t0], tg[sel], [t1]])
    # gyro value over [t_i, t_i+1): the reading at or just before t_i (zero-order hold)
    gi = np.clip(np.searchsorted(tg, t, side="right") - 1, 0, tg.size - 1)
    w = wg[gi]
    if speed_hold == "zoh":
        si = np.searchsorted(ts, t, side="right") - 1
        v = vs[np.clip(si, 0, vs.size - 1)]
    elif speed_hold == "linear":
        v = np.interp(t, ts, vs)
    else:
        raise OdometryError(f"speed_hold must be 'zoh' or 'linear', got {speed_hold!r}")
    x0, y0, yaw0 = start_pose
    return integrate_unicycle(t, v, w, x0, y0, yaw0, h_m=h_m, source=source)


def pose_at(traj: Trajectory, t_s: float) -> tuple[float, float, float]:
    """(x, y, yaw) of ``traj`` linearly interpolated at ``t_s`` (yaw unwrapped)."""
    yaw = np.unwrap(traj.yaw_rad)
    return (
        float(np.interp(t_s, traj.t_s, traj.x_m)),
        float(np.interp(t_s, traj.t_s, traj.y_m)),
        float(np.interp(t_s, traj.t_s, yaw)),
    )
