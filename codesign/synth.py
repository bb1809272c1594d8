"""Seeded synthetic differential-drive trajectories (when no recorded data set is at hand).

A differential-drive robot commands a forward speed and a yaw rate; the generator draws a
sequence of *segments* (cruise at a new speed, stop, reverse) and *turn* episodes and follows
them with acceleration and yaw-acceleration limits, so speeds ramp instead of jumping. On top:

* lateral slip: a slow Ornstein-Uhlenbeck lateral velocity in the body frame (larger while
  turning), so the rotation centre does not move exactly along its heading;
* chassis vibration: height oscillation at a few random frequencies (5-40 Hz), amplitude
  growing with speed;
* height changes: a slow random walk of the mask-plane height around h_nom (uneven ground),
  bounded to +-``height_change_frac``;
* undulating ground (``terrain_amplitude_m`` > 0): the robot drives over a seeded
  :class:`optics.terrain.HeightField` (:func:`trajectory_terrain`); the chassis rests on it
  (:func:`optics.terrain.chassis_on_terrain`: the plane through the four wheel contacts,
  ``wheelbase_m`` x ``track_m``, sets pitch and roll), so the attitude follows the ground
  under the wheels, and the generated height becomes the mask plane's clearance above that
  plane; optional pitch/roll vibration (``pitch_vibration_rad``, ``roll_vibration_rad``)
  on top. Without terrain and vibration the trajectory is bit for bit that of before.

Everything is sampled at ``rate_hz`` (1 kHz: the decoder's rate) and returned as an
:class:`optics.trajectory.Trajectory` with extra columns ``v_fwd`` (true forward speed of the
rotation centre along the body axis, m/s; the sensor sits on that axis so it shares it),
``yaw_rate`` (rad/s) and ``v_lat`` (slip, m/s). With terrain or attitude vibration it also
has ``pitch_rad``, ``roll_rad`` (:func:`chassis_attitude` reads them) and ``ground_m`` (the
wheel plane's height under the mask centre, m, world datum: h - ground_m is the clearance
part that height randomisation scales), and ``h`` is then above the datum z = 0.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from common.io import derive_seed
from optics.terrain import MAX_ATTITUDE_RAD, HeightField, chassis_on_terrain
from optics.trajectory import Trajectory

RATE_COLUMNS = ("v_fwd", "yaw_rate", "v_lat")
"""Extra columns that are rates (zero at rest); the others are states (held at rest)."""
MAX_SLOPE_RMS = 1.0
"""Bound of the terrain's r.m.s. slope per axis, 2 pi amplitude / wavelength: the view's rays
(|d_z| / |d_xy| >= 1.2 on the own films) must meet the ground once (optics.terrain)."""


@dataclass(frozen=True)
class SynthSettings:
    """Parameters of the synthetic motion (SI units).

    Attributes:
        duration_s: length of each trajectory, s.
        rate_hz: sample rate, Hz (1000: the decoder's rate).
        max_speed_m_s: top forward speed (|v| <= this), m/s.
        max_accel_m_s2: acceleration limit, m/s^2.
        max_yaw_rate_rad_s: top yaw rate, rad/s (paper: 1).
        max_yaw_accel_rad_s2: yaw-acceleration limit, rad/s^2.
        segment_s: (min, max) duration of one speed segment, s.
        p_stop: probability that a segment is a stop (v = 0).
        p_reverse: probability that a moving segment drives backwards.
        p_turn: probability that a segment turns (yaw rate drawn up to the limit).
        slip_std_m_s: standard deviation of the lateral slip velocity, m/s, plus
            ``slip_turn_gain`` x |v omega| while turning.
        slip_turn_gain: extra slip per unit centripetal acceleration (s).
        vibration_m: chassis vibration amplitude at top speed, m (plus 10 % at rest).
        height_change_frac: bound of the slow height change, fraction of h_nom.
        h_nom_m: nominal height of the mask plane above the ground, m.
        terrain_amplitude_m: r.m.s. height of the undulating ground, m, in [0, 0.01]
            (0: flat, the default: the planar model). A Gaussian-correlated field
            (:meth:`optics.terrain.HeightField.gaussian`), one seeded field per trajectory.
        terrain_wavelength_m: its correlation wavelength, m, in (0, 100]; the r.m.s.
            slope per axis, 2 pi amplitude / wavelength, must be <= 1.
        wheelbase_m: distance between the front and rear wheel contacts, m, in (0, 2]
            (the chassis rests on the terrain on four contacts; the sensor's position on the
            chassis is ``[geometry] mount_offset_m`` ahead of their centre).
        track_m: distance between the left and right wheel contacts, m, in (0, 2]
            (default: the Leo Rover's 0.359 m, ``odometry.baselines.SkidSteerRobot``).
        pitch_vibration_rad, roll_vibration_rad: r.m.s. of an extra chassis pitch / roll
            vibration at top speed, rad, in [0, 0.1] (three random tones of 5-40 Hz growing
            with speed like the height vibration; 0: none, the default).
    """

    duration_s: float = 10.0
    rate_hz: float = 1000.0
    max_speed_m_s: float = 0.4
    max_accel_m_s2: float = 1.0
    max_yaw_rate_rad_s: float = 1.0
    max_yaw_accel_rad_s2: float = 4.0
    segment_s: tuple[float, float] = (0.4, 2.5)
    p_stop: float = 0.12
    p_reverse: float = 0.2
    p_turn: float = 0.4
    slip_std_m_s: float = 0.005
    slip_turn_gain: float = 0.02
    vibration_m: float = 3e-4
    height_change_frac: float = 0.05
    h_nom_m: float = 0.06
    terrain_amplitude_m: float = 0.0
    terrain_wavelength_m: float = 0.05
    wheelbase_m: float = 0.3
    track_m: float = 0.359
    pitch_vibration_rad: float = 0.0
    roll_vibration_rad: float = 0.0

    #: the settings of the undulating ground and the chassis attitude; on flat, still ground
    #: (amplitude and both vibrations 0) none of them can change a trajectory or a signal
    GROUND_FIELDS = (
        "terrain_amplitude_m",
        "terrain_wavelength_m",
        "wheelbase_m",
        "track_m",
        "pitch_vibration_rad",
        "roll_vibration_rad",
    )

    def inert_fields(self) -> tuple[str, ...]:
        """The fields that cannot change the data these settings generate: all of
        :attr:`GROUND_FIELDS` on flat, still ground, none otherwise."""
        still = self.pitch_vibration_rad == 0.0 and self.roll_vibration_rad == 0.0
        return self.GROUND_FIELDS if self.terrain_amplitude_m == 0.0 and still else ()

    def __post_init__(self) -> None:
        for name in (
            "duration_s",
            "rate_hz",
            "max_speed_m_s",
            "max_accel_m_s2",
            "max_yaw_accel_rad_s2",
            "h_nom_m",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"SynthSettings.{name} must be positive, got {v!r}")
        for name in (
            "max_yaw_rate_rad_s",
            "slip_std_m_s",
            "slip_turn_gain",
            "vibration_m",
            "height_change_frac",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"SynthSettings.{name} must be >= 0, got {v!r}")
        for name in ("p_stop", "p_reverse", "p_turn"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 <= v <= 1):
                raise ValueError(f"SynthSettings.{name} must lie in [0, 1], got {v!r}")
        lo, hi = self.segment_s
        if not (0 < lo <= hi):
            raise ValueError(
                f"SynthSettings.segment_s must be (min, max) > 0, got {self.segment_s}"
            )
        if self.height_change_frac >= 0.9:
            raise ValueError("SynthSettings.height_change_frac must be < 0.9")
        bounds = {
            "terrain_amplitude_m": (0.0, 0.01, False),
            "terrain_wavelength_m": (0.0, 100.0, True),
            "wheelbase_m": (0.0, 2.0, True),
            "track_m": (0.0, 2.0, True),
            "pitch_vibration_rad": (0.0, 0.1, False),
            "roll_vibration_rad": (0.0, 0.1, False),
        }
        for name, (lo, hi, open_lo) in bounds.items():
            v = getattr(self, name)
            ok = isinstance(v, int | float) and math.isfinite(v)
            if not (ok and (v > lo if open_lo else v >= lo) and v <= hi):
                interval = f"{'(' if open_lo else '['}{lo:g}, {hi:g}]"
                raise ValueError(f"SynthSettings.{name} must lie in {interval}, got {v!r}")
        slope = 2 * math.pi * self.terrain_amplitude_m / self.terrain_wavelength_m
        if slope > MAX_SLOPE_RMS:
            raise ValueError(
                f"SynthSettings: terrain r.m.s. slope 2 pi terrain_amplitude_m / "
                f"terrain_wavelength_m = {slope:.3g} (terrain_amplitude_m = "
                f"{self.terrain_amplitude_m!r}, terrain_wavelength_m = "
                f"{self.terrain_wavelength_m!r}) must be <= {MAX_SLOPE_RMS}: steeper ground "
                "would hide itself from the sensor's rays"
            )

    @property
    def shaped(self) -> bool:
        """True when the trajectories carry a chassis attitude (terrain or vibration)."""
        return (
            self.terrain_amplitude_m > 0
            or self.pitch_vibration_rad > 0
            or self.roll_vibration_rad > 0
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["segment_s"] = list(self.segment_s)
        return d


def _rate_limited(target: np.ndarray, limit_per_sample: float, start: float = 0.0) -> np.ndarray:
    """Follow a piecewise-constant target with a slope limit (a ramp between levels)."""
    out = np.empty_like(target)
    v = start
    for i, tv in enumerate(target):
        v += float(np.clip(tv - v, -limit_per_sample, limit_per_sample))
        out[i] = v
    return out


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    """Moving average of n samples (edge-padded), to round the corners of the ramps."""
    if n <= 1:
        return x
    k = np.ones(n) / n
    pad = np.pad(x, (n // 2, n - 1 - n // 2), mode="edge")
    return np.convolve(pad, k, mode="valid")


def trajectory_terrain(settings: SynthSettings, seed: int) -> HeightField | None:
    """The ground of the trajectory with ``seed``: its own Gaussian field, or None when flat.

    The one place a trajectory's seed becomes its field: the generator (the attitude) and
    the data path (the optics) both call it."""
    if settings.terrain_amplitude_m == 0:
        return None
    return HeightField.gaussian(
        settings.terrain_amplitude_m,
        settings.terrain_wavelength_m,
        derive_seed(seed, "terrain", bits=32),
    )


def chassis_attitude(traj: Trajectory) -> np.ndarray | None:
    """(N, 2) (pitch_rad, roll_rad) of a trajectory's chassis, or None for a level one."""
    if "pitch_rad" not in traj.extra:
        return None
    return np.stack([traj.extra["pitch_rad"], traj.extra["roll_rad"]], -1)


def _vibration(rng, t: np.ndarray, speed_frac: np.ndarray, rms: float) -> np.ndarray:
    """Three tones of 5-40 Hz scaled to r.m.s. ``rms`` at top speed (10 % at rest)."""
    out = np.zeros_like(t)
    amp = rng.uniform(0.3, 1.0, 3)
    for a in amp:
        f = rng.uniform(5.0, 40.0)
        out += a * np.sin(2 * math.pi * f * t + rng.uniform(0, 2 * math.pi))
    # r.m.s. of sum a_i sin(.) is sqrt(sum a_i^2 / 2)
    return out * rms / math.sqrt(0.5 * float((amp * amp).sum())) * (0.1 + 0.9 * speed_frac)


def synth_trajectory(
    settings: SynthSettings | None = None, seed: int = 0, mount_offset_m: float = 0.0
) -> Trajectory:
    """One seeded synthetic trajectory (same seed and settings: same trajectory).

    ``mount_offset_m``: the sensor centre ahead of the wheel contacts' centre, m
    (``[geometry] mount_offset_m``); it matters only on terrain (the wheel plane's height
    under the sensor)."""
    s = settings or SynthSettings()
    rng = np.random.default_rng(seed)
    n = int(round(s.duration_s * s.rate_hz))
    dt = 1.0 / s.rate_hz
    t = np.arange(n) * dt

    # --- commanded speed and yaw-rate levels, piecewise constant over segments
    v_cmd = np.zeros(n)
    w_cmd = np.zeros(n)
    i = 0
    while i < n:
        length = int(rng.uniform(*s.segment_s) * s.rate_hz)
        r = rng.random()
        if r < s.p_stop:
            v = 0.0
        else:
            v = s.max_speed_m_s * rng.uniform(0.05, 1.0) ** 0.7
            if rng.random() < s.p_reverse:
                v = -v
        w = 0.0
        if rng.random() < s.p_turn:
            w = s.max_yaw_rate_rad_s * rng.uniform(-1.0, 1.0)
        v_cmd[i : i + length] = v
        w_cmd[i : i + length] = w
        i += length
    v_fwd = _rate_limited(v_cmd, s.max_accel_m_s2 * dt * rng.uniform(0.3, 1.0))
    v_fwd = _smooth(v_fwd, int(0.05 * s.rate_hz))
    yaw_rate = _rate_limited(w_cmd, s.max_yaw_accel_rad_s2 * dt)
    yaw_rate = _smooth(yaw_rate, int(0.05 * s.rate_hz))
    v_fwd = np.clip(v_fwd, -s.max_speed_m_s, s.max_speed_m_s)
    yaw_rate = np.clip(yaw_rate, -s.max_yaw_rate_rad_s, s.max_yaw_rate_rad_s)

    # --- lateral slip: OU process with 0.3 s correlation, scaled up while turning
    tau = 0.3
    a = math.exp(-dt / tau)
    e = rng.standard_normal(n) * math.sqrt(1 - a * a)
    ou = np.empty(n)
    acc = 0.0
    for k in range(n):
        acc = a * acc + e[k]
        ou[k] = acc
    v_lat = ou * (s.slip_std_m_s + s.slip_turn_gain * np.abs(v_fwd * yaw_rate))

    # --- pose integration (midpoint rule on yaw)
    yaw0 = rng.uniform(-math.pi, math.pi)
    yaw = yaw0 + np.concatenate([[0.0], np.cumsum(0.5 * (yaw_rate[1:] + yaw_rate[:-1]) * dt)])
    vx_w = v_fwd * np.cos(yaw) - v_lat * np.sin(yaw)
    vy_w = v_fwd * np.sin(yaw) + v_lat * np.cos(yaw)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vx_w[1:] + vx_w[:-1]) * dt)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (vy_w[1:] + vy_w[:-1]) * dt)])
    x += rng.uniform(-50.0, 50.0)
    y += rng.uniform(-50.0, 50.0)

    # --- height: slow bounded random walk + speed-dependent vibration
    walk = np.cumsum(rng.standard_normal(n)) * math.sqrt(dt)
    walk = _smooth(walk - walk.mean(), int(0.2 * s.rate_hz))
    span = np.max(np.abs(walk)) if np.any(walk) else 1.0
    slow = s.height_change_frac * s.h_nom_m * walk / max(span, 1e-12) * rng.uniform(0.3, 1.0)
    vib = np.zeros(n)
    for _ in range(3):
        f = rng.uniform(5.0, 40.0)
        vib += rng.uniform(0.3, 1.0) * np.sin(2 * math.pi * f * t + rng.uniform(0, 2 * math.pi))
    vib *= s.vibration_m / 3.0 * (0.1 + np.abs(v_fwd) / s.max_speed_m_s)
    h = np.maximum(s.h_nom_m + slow + vib, 0.1 * s.h_nom_m)
    extra = {"v_fwd": v_fwd, "yaw_rate": yaw_rate, "v_lat": v_lat}
    if s.shaped:
        h, extra = _on_terrain(s, seed, t, x, y, yaw, h, v_fwd, extra, mount_offset_m)
    return Trajectory(t, x, y, yaw, h, extra, source=f"synth(seed={seed})")


def _on_terrain(s, seed, t, x, y, yaw, clearance, v_fwd, extra, mount_offset_m):
    """Heights above the datum and the chassis attitude of a robot on its terrain.

    chassis_on_terrain with clearance 1 gives h1 = ground + N with N = sqrt(1 + b^2 + c^2) =
    1 / (cos pitch cos roll) (b, c the wheel plane's slopes), so the generated clearance c(t)
    sits at h = ground + c N: c along the chassis's -z above the wheel plane."""
    field = trajectory_terrain(s, seed)
    if field is None:
        ground = np.zeros_like(t)
        att = np.zeros((t.size, 2))
        h = clearance
    else:
        h1, att = chassis_on_terrain(
            field, x, y, yaw, 1.0, mount_offset_m, s.wheelbase_m, s.track_m
        )
        n = 1.0 / (np.cos(att[:, 0]) * np.cos(att[:, 1]))
        ground = h1 - n
        h = ground + clearance * n
    # a separate stream: the motion is the same with and without vibration
    rng = np.random.default_rng([seed % 2**63, 2])
    frac = np.abs(v_fwd) / s.max_speed_m_s
    pitch = att[:, 0] + _vibration(rng, t, frac, s.pitch_vibration_rad)
    roll = att[:, 1] + _vibration(rng, t, frac, s.roll_vibration_rad)
    if np.any(h <= 0):  # poses' h is above the datum z = 0 and must stay positive
        raise ValueError(
            f"synthetic trajectory (seed {seed}): the ground dips {float(-ground.min()):.3g} m "
            f"below the datum, more than the sensor's height; lower [synth] "
            f"terrain_amplitude_m ({s.terrain_amplitude_m!r}) or raise h_nom_m"
        )
    worst = float(max(np.abs(pitch).max(), np.abs(roll).max()))
    if worst > MAX_ATTITUDE_RAD:
        raise ValueError(
            f"synthetic trajectory (seed {seed}): chassis attitude reaches {worst:.3g} rad "
            f"> {MAX_ATTITUDE_RAD} rad; lower [synth] terrain_amplitude_m or the vibration"
        )
    return h, {**extra, "pitch_rad": pitch, "roll_rad": roll, "ground_m": ground}


def synth_seeds(n: int, seed: int = 0) -> list[int]:
    """The seeds of the ``n`` trajectories of :func:`synth_set` (each also seeds its terrain)."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n)]


def synth_set(
    settings: SynthSettings | None, n: int, seed: int = 0, mount_offset_m: float = 0.0
) -> list[Trajectory]:
    """``n`` independent trajectories with seeds derived from ``seed`` (:func:`synth_seeds`)."""
    return [synth_trajectory(settings, s, mount_offset_m) for s in synth_seeds(n, seed)]
