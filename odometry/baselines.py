"""Baselines on the same runs and the same gyro: wheel encoders, encoders + IMU, optical flow.

Encoders (the paper's LeoRover, four-wheel skid steer). A skid-steer robot turns by
skidding: the wheel tracks on each side move faster apart than the geometric track width
requires, so the *kinematic* track width is ``scrub_factor`` (chi > 1) times the geometric
one. The wheel surface speeds are

    v_L = (v - omega chi B / 2) (1 + s_L),   v_R = (v + omega chi B / 2) (1 + s_R),

with s a per-wheel longitudinal slip (a slowly varying random process plus a term growing
with acceleration, plus an optional offset that is constant over one run), and, on undulating
ground, a factor 1 / cos(slope) (the wheels roll over the 3-D surface, longer than its plan).

Ideal and realistic wheels. The slow slip process averages out over a run, so the defaults
(1 +- 1 % slip) are the best case after calibration: learned instantaneous-centre-of-rotation
odometry predicted a tracked skid-steer vehicle's position to 0.42 m over 40.5 m of travel,
about 1 % (Pentzer, Brennan and Reichard, J. Field Robotics, 2014). An uncalibrated robot's
slip depends on the surface, the tyres and the load, and does not average out:
``run_slip_std`` draws one offset per run, the same for the four wheels
(:func:`realistic_robot`; ``mvio.evaluation`` fits it to the paper's Leo Rover).

Each wheel's encoder counts whole ticks of its
cumulative angle; speeds are tick differences over the encoder period. The *Encoders*
odometry takes v as the mean of the four wheels and omega as the right-minus-left difference
over the geometric track width (so it overestimates turning by chi); *Encoders + IMU* keeps
the encoder v and takes the yaw rate from the bias-corrected gyro.

Optical flow (PX4Flow-like). A pinhole camera at the sensor's mount, looking down at the
sensor's height with its 70 deg field of view across the image side, renders N x N frames
at 30 fps by area-sampling the ground (the ground is band-limited to the pixel pitch by
``Ground.raster`` and each pixel averages a 2 x 2 grid of bilinear samples over its
footprint); 8-bit quantisation and read noise are optional. Displacement between frames
comes from sum-of-absolute-differences block matching: a coarse-to-fine pyramid finds the
integer shift, a grid of blocks refines it at full resolution with an equiangular (V) fit
of the SAD around its minimum for the sub-pixel part, and the median over the blocks is
the frame's flow. Pixels become metres with the *calibrated* (nominal) height, and the
forward speed is integrated at the frame rate with the gyro.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage
from scipy.signal import lfilter

from optics.trajectory import Trajectory

from .fusion import fuse_speed_gyro, integrate_unicycle


class BaselineError(ValueError):
    """Invalid baseline input (names the argument and value)."""


# ------------------------------------------------------------------------------ encoders
@dataclass(frozen=True)
class SkidSteerRobot:
    """A four-wheel skid-steer robot with wheel encoders (defaults near the Leo Rover).

    Attributes:
        wheel_radius_m: wheel radius (m).
        track_width_m: geometric distance between left and right wheel centres B (m).
        ticks_per_rev: encoder ticks per wheel revolution (after the gearbox).
        encoder_rate_hz: rate of the wheel-speed readings.
        scrub_factor: kinematic / geometric track width chi when turning (> 1 skids).
        slip_mean: mean longitudinal slip ratio s (wheels turn faster than the ground moves).
        slip_std: standard deviation of the slip's slow random part.
        slip_corr_s: correlation time of the slip process (s).
        slip_per_accel_s2_m: extra slip per m/s^2 of |acceleration|.
        slope_rms_rad: RMS ground slope seen by the wheels (0 on a flat floor).
        slope_corr_s: correlation time of the slope process (s).
        run_slip_std: standard deviation of a slip offset drawn once per run (dimensionless
            ratio; 0: none, the calibrated robot). Drawn from its own random stream, so the
            other processes of a seed are the same with and without it.
    """

    wheel_radius_m: float = 0.0650
    track_width_m: float = 0.359
    ticks_per_rev: int = 878
    encoder_rate_hz: float = 50.0
    scrub_factor: float = 1.5
    slip_mean: float = 0.01
    slip_std: float = 0.01
    slip_corr_s: float = 2.0
    slip_per_accel_s2_m: float = 0.05
    slope_rms_rad: float = 0.0
    slope_corr_s: float = 3.0
    run_slip_std: float = 0.0

    def __post_init__(self) -> None:
        for name in ("slip_std", "slope_rms_rad", "run_slip_std"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise BaselineError(f"SkidSteerRobot.{name} must be finite and >= 0, got {v}")


def realistic_robot(robot: SkidSteerRobot, run_slip_std: float) -> SkidSteerRobot:
    """``robot`` with an uncalibrated per-run slip offset of standard deviation
    ``run_slip_std`` (the other parameters, hence every other random process, unchanged)."""
    return replace(robot, run_slip_std=float(run_slip_std))


def run_slip_offset(robot: SkidSteerRobot, seed: int) -> float:
    """The per-run slip offset of ``robot`` for ``seed``: N(0, run_slip_std^2), from a
    stream of its own (``SeedSequence([seed, 1])``); 0 when ``run_slip_std`` is 0."""
    if robot.run_slip_std == 0:
        return 0.0
    return float(np.random.default_rng([int(seed), 1]).normal(0.0, robot.run_slip_std))


def _ar1(rng, n: int, dt: float, corr_s: float, std: float) -> np.ndarray:
    """A stationary first-order Gauss-Markov process of ``std`` and correlation ``corr_s``."""
    if std == 0 or n == 0:
        return np.zeros(n)
    a = math.exp(-dt / corr_s)
    e = rng.normal(0.0, std * math.sqrt(1 - a * a), n)
    e[0] = rng.normal(0.0, std)
    return lfilter([1.0], [1.0, -a], e)


def simulate_wheel_encoders(traj: Trajectory, robot: SkidSteerRobot | None = None, seed: int = 0):
    """Quantised wheel-speed readings along ``traj``.

    Returns ``(t_s (K,), wheel_speeds (K, 4))`` in m/s, order FL, FR, RL, RR; reading k is
    the mean speed over the encoder period ending at ``t_s[k]``.
    """
    r = robot or SkidSteerRobot()
    rng = np.random.default_rng(seed)
    fine = traj.resample(1000.0)
    t = fine.t_s
    dt = float(np.mean(np.diff(t)))
    v, w = fine.body_speed()
    acc = np.gradient(v, t)
    half = 0.5 * r.scrub_factor * r.track_width_m
    side = np.stack([v - w * half, v + w * half, v - w * half, v + w * half], axis=1)
    # slow processes drawn at 20 Hz and interpolated onto the fine grid
    tc = np.arange(t[0], t[-1] + 0.05, 0.05)
    slip = np.stack(
        [
            np.interp(t, tc, r.slip_mean + _ar1(rng, tc.size, 0.05, r.slip_corr_s, r.slip_std))
            for _ in range(4)
        ],
        axis=1,
    )
    slip += r.slip_per_accel_s2_m * np.abs(acc)[:, None] + run_slip_offset(r, seed)
    slope = np.interp(t, tc, _ar1(rng, tc.size, 0.05, r.slope_corr_s, r.slope_rms_rad))
    surface = side * (1.0 + slip) / np.cos(slope)[:, None]
    angle = np.concatenate([np.zeros((1, 4)), np.cumsum(surface[:-1] * dt, axis=0)], axis=0)
    angle /= r.wheel_radius_m
    te = np.arange(t[0], t[-1] + 1e-12, 1.0 / r.encoder_rate_hz)
    ticks = np.floor(
        np.stack([np.interp(te, t, angle[:, k]) for k in range(4)], axis=1)
        * r.ticks_per_rev
        / (2 * np.pi)
    )
    per_tick = 2 * np.pi * r.wheel_radius_m / r.ticks_per_rev
    speeds = np.diff(ticks, axis=0) * per_tick / np.diff(te)[:, None]
    return te[1:], speeds


def encoder_body_speed(wheel_speeds, track_width_m: float):
    """(v, omega) from four wheel speeds FL, FR, RL, RR: mean, and (right - left) / B."""
    ws = np.asarray(wheel_speeds, dtype=np.float64)
    left = 0.5 * (ws[:, 0] + ws[:, 2])
    right = 0.5 * (ws[:, 1] + ws[:, 3])
    return ws.mean(axis=1), (right - left) / track_width_m


def encoder_odometry(
    enc_t_s, wheel_speeds, track_width_m: float, start_pose=(0.0, 0.0, 0.0), h_m: float = 0.06
) -> Trajectory:
    """*Encoders*: v and omega both from the wheels (reading k holds over the period before
    ``enc_t_s[k]``; the result starts one period before the first reading)."""
    te = np.asarray(enc_t_s, dtype=np.float64)
    v, w = encoder_body_speed(wheel_speeds, track_width_m)
    period = float(np.median(np.diff(te))) if te.size > 1 else 0.02
    t = np.concatenate([[te[0] - period], te])
    x0, y0, yaw0 = start_pose
    return integrate_unicycle(
        t, np.append(v, v[-1]), np.append(w, w[-1]), x0, y0, yaw0, h_m, source="encoders"
    )


def encoder_imu_odometry(
    enc_t_s,
    wheel_speeds,
    gyro_t_s,
    gyro_rad_s,
    gyro_bias_rad_s: float,
    start_pose=(0.0, 0.0, 0.0),
    t_start_s: float | None = None,
    h_m: float = 0.06,
) -> Trajectory:
    """*Encoders + IMU*: encoder forward speed with the bias-corrected gyro yaw rate."""
    te = np.asarray(enc_t_s, dtype=np.float64)
    v = np.asarray(wheel_speeds, dtype=np.float64).mean(axis=1)
    period = float(np.median(np.diff(te))) if te.size > 1 else 0.02
    # reading k is the mean over (te[k] - period, te[k]]: attribute it to its period start
    return fuse_speed_gyro(
        te - period,
        v,
        gyro_t_s,
        gyro_rad_s,
        start_pose=start_pose,
        gyro_bias_rad_s=gyro_bias_rad_s,
        t_start_s=t_start_s,
        h_m=h_m,
        source="encoders+imu",
    )


# ------------------------------------------------------------------------ optical flow
@dataclass(frozen=True)
class DownwardCamera:
    """A downward pinhole camera beside the sensor (same height and field of view).

    Attributes:
        resolution: N (square N x N image).
        fov_rad: full field of view across the image side (the detectors' 70 deg).
        fps: frame rate.
        read_noise: Gaussian noise per pixel, in albedo units.
        bits: quantisation of [0, 1] (None = none).
        supersample: samples per pixel per axis (area sampling of the pixel footprint).
    """

    resolution: int = 64
    fov_rad: float = math.radians(70.0)
    fps: float = 30.0
    read_noise: float = 0.0
    bits: int | None = 8
    supersample: int = 2

    def pitch_m(self, h_m: float) -> float:
        """Ground size of one pixel at height ``h_m``."""
        return 2.0 * h_m * math.tan(self.fov_rad / 2.0) / self.resolution

    @property
    def measurements_per_s(self) -> int:
        return int(round(self.resolution**2 * self.fps))


def render_frames(
    ground,
    traj: Trajectory,
    camera: DownwardCamera,
    mount_offset_m: float = 0.0,
    t_frames=None,
    gains=None,
    seed: int = 0,
):
    """Frames (F, N, N) float32 seen by ``camera`` along ``traj`` at times ``t_frames``.

    Image row 0 is the robot's left (+y body) edge, column 0 its rear; the camera centre is
    ``mount_offset_m`` ahead of the rotation centre on the longitudinal axis, at the
    trajectory's height h(t) (so height changes change the scale, as on real ground).
    ``gains`` (F,) scale the brightness (lighting changes). Default frame times: ``fps``.
    """
    n = int(camera.resolution)
    if n < 2:
        raise BaselineError(f"camera resolution must be >= 2, got {n}")
    if t_frames is None:
        t_frames = np.arange(traj.t_s[0], traj.t_s[-1] + 1e-9, 1.0 / camera.fps)
    tf = np.asarray(t_frames, dtype=np.float64)
    yaw_u = np.unwrap(traj.yaw_rad)
    xs = np.interp(tf, traj.t_s, traj.x_m)
    ys = np.interp(tf, traj.t_s, traj.y_m)
    th = np.interp(tf, traj.t_s, yaw_u)
    hs = np.interp(tf, traj.t_s, traj.h_m)
    ss = max(1, int(camera.supersample))
    # sample offsets inside a pixel, in pixel units, and pixel-centre grid (body frame)
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    u = np.arange(n)[:, None] + 0.5 - n / 2 + sub[None, :]  # (n, ss) pixel units
    bx = np.broadcast_to(u[None, :, None, :], (n, n, ss, ss))  # along columns: +x body
    by = np.broadcast_to(-u[:, None, :, None], (n, n, ss, ss))  # down the rows: -y body
    rng = np.random.default_rng(seed)
    frames = np.empty((tf.size, n, n), dtype=np.float32)
    for k in range(tf.size):
        p = camera.pitch_m(hs[k])
        cs, sn = math.cos(th[k]), math.sin(th[k])
        cx = xs[k] + mount_offset_m * cs
        cy = ys[k] + mount_offset_m * sn
        wx = cx + p * (cs * bx - sn * by)
        wy = cy + p * (sn * bx + cs * by)
        pr = p / ss
        x0 = wx.min() - 2 * pr
        y0 = wy.min() - 2 * pr
        nx = int(math.ceil((wx.max() - x0) / pr)) + 3
        ny = int(math.ceil((wy.max() - y0) / pr)) + 3
        img = ground.raster(x0, y0, nx, ny, pr)  # row i at y0 + i pr
        vals = ndimage.map_coordinates(
            img, [(wy - y0) / pr, (wx - x0) / pr], order=1, mode="nearest"
        )
        frames[k] = vals.mean(axis=(2, 3))
    if gains is not None:
        frames *= np.asarray(gains, dtype=np.float32)[:, None, None]
    if camera.read_noise > 0:
        frames += rng.normal(0.0, camera.read_noise, frames.shape).astype(np.float32)
    if camera.bits is not None:
        q = 2**camera.bits - 1
        frames = np.clip(np.round(frames * q), 0, q).astype(np.float32) / q
    return frames


def _downsample2(img: np.ndarray) -> np.ndarray:
    h, w = (img.shape[0] // 2) * 2, (img.shape[1] // 2) * 2
    a = img[:h, :w]
    return 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])


def _overlap_sad(prev: np.ndarray, cur: np.ndarray, dc: int, dr: int, min_frac: float) -> float:
    """Mean |cur(r, c) - prev(r - dr, c - dc)| over the overlap (inf if too small)."""
    h, w = cur.shape
    r0, r1 = max(0, dr), min(h, h + dr)
    c0, c1 = max(0, dc), min(w, w + dc)
    if (r1 - r0) * (c1 - c0) < max(1, min_frac * h * w):
        return math.inf
    a = cur[r0:r1, c0:c1]
    b = prev[r0 - dr : r1 - dr, c0 - dc : c1 - dc]
    return float(np.mean(np.abs(a - b)))


def _vfit(cm: float, c0: float, cp: float) -> float:
    """Equiangular (V-shaped) sub-sample offset of a SAD minimum at 0 (in [-0.5, 0.5])."""
    if not (math.isfinite(cm) and math.isfinite(cp)):
        return 0.0
    den = max(cm, cp) - c0
    if den <= 0:
        return 0.0
    return float(np.clip(0.5 * (cm - cp) / den, -0.5, 0.5))


def _search(prev, cur, centre, radius, min_frac):
    best, arg = math.inf, (0, 0)
    costs = {}
    for dr in range(centre[1] - radius, centre[1] + radius + 1):
        for dc in range(centre[0] - radius, centre[0] + radius + 1):
            c = _overlap_sad(prev, cur, dc, dr, min_frac)
            costs[(dc, dr)] = c
            if c < best:
                best, arg = c, (dc, dr)
    return arg, best, costs


def _bilinear_patch(img: np.ndarray, r: float, c: float, bh: int, bw: int) -> np.ndarray | None:
    """``img`` sampled at rows r + i, columns c + j (bilinear), or None if outside."""
    ir, ic = math.floor(r), math.floor(c)
    wr, wc = r - ir, c - ic
    if ir < 0 or ic < 0 or ir + bh + 1 > img.shape[0] or ic + bw + 1 > img.shape[1]:
        return None
    a = img[ir : ir + bh + 1, ic : ic + bw + 1]
    top = (1 - wc) * a[:-1, :-1] + wc * a[:-1, 1:]
    bot = (1 - wc) * a[1:, :-1] + wc * a[1:, 1:]
    return (1 - wr) * top + wr * bot


_SUB_STEPS = np.linspace(-0.75, 0.75, 13)


def _refine_subpixel(prev, blk, r0: int, c0: int, dc: float, dr: float):
    """Sub-pixel (dc, dr) of block ``blk`` (at r0, c0 in cur) by SAD on bilinear shifts.

    Separable line searches (x, then y, then x again) over +-0.75 px in 1/8 px steps, each
    finished by a parabola through the three lowest-cost neighbours. None if the shifted
    block leaves ``prev``.
    """
    bh, bw = blk.shape

    def cost(ddc, ddr):
        p = _bilinear_patch(prev, r0 - ddr, c0 - ddc, bh, bw)
        return math.inf if p is None else float(np.abs(blk - p).mean())

    est = [dc, dr]
    for axis in (0, 1, 0):
        base = est[axis]
        cs = []
        for s in _SUB_STEPS:
            trial = list(est)
            trial[axis] = base + s
            cs.append(cost(*trial))
        cs = np.asarray(cs)
        if not np.all(np.isfinite(cs)):
            return None
        i = int(np.clip(np.argmin(cs), 1, cs.size - 2))
        cm, c0_, cp = cs[i - 1], cs[i], cs[i + 1]
        den = cm - 2 * c0_ + cp
        off = 0.5 * (cm - cp) / den if den > 0 else 0.0
        step = _SUB_STEPS[1] - _SUB_STEPS[0]
        est[axis] = base + _SUB_STEPS[i] + float(np.clip(off, -1, 1)) * step
    return est[0], est[1]


def block_match(
    prev: np.ndarray,
    cur: np.ndarray,
    max_shift_px: float | None = None,
    block: int | None = None,
    min_overlap: float = 0.5,
) -> tuple[float, float]:
    """Image displacement (dc, dr) in pixels with cur(r, c) ~ prev(r - dr, c - dc).

    SAD block matching, coarse to fine (see the module docstring). ``max_shift_px`` bounds
    the search (default: half the image side).
    """
    prev = np.asarray(prev, dtype=np.float64)
    cur = np.asarray(cur, dtype=np.float64)
    if prev.shape != cur.shape or prev.ndim != 2:
        raise BaselineError(f"frames must be equal 2-D shapes, got {prev.shape}, {cur.shape}")
    n = min(prev.shape)
    smax = n / 2 if max_shift_px is None else float(max_shift_px)
    pyr = [(prev, cur)]
    while min(pyr[-1][0].shape) >= 32:
        pyr.append((_downsample2(pyr[-1][0]), _downsample2(pyr[-1][1])))
    # coarsest level: exhaustive search over the overlap
    lvl = len(pyr) - 1
    pa, ca = pyr[lvl]
    rad = int(min(math.ceil(smax / 2**lvl) + 1, min(pa.shape) - 1))
    (dc, dr), _, costs = _search(pa, ca, (0, 0), rad, min_overlap)
    for lvl in range(len(pyr) - 2, -1, -1):
        pa, ca = pyr[lvl]
        (dc, dr), _, costs = _search(pa, ca, (2 * dc, 2 * dr), 2, min_overlap)

    def global_vfit():
        c0 = costs[(dc, dr)]
        fx = _vfit(costs.get((dc - 1, dr), math.inf), c0, costs.get((dc + 1, dr), math.inf))
        fy = _vfit(costs.get((dc, dr - 1), math.inf), c0, costs.get((dc, dr + 1), math.inf))
        return float(dc + fx), float(dr + fy)

    h, w = cur.shape
    if n < 32:
        # one block: the centre of cur that stays inside prev for shifts around (dc, dr)
        m = max(abs(dc), abs(dr)) + 2
        if n - 2 * m < 2:
            return global_vfit()
        res = _refine_subpixel(prev, cur[m : h - m, m : w - m], m, m, dc, dr)
        return global_vfit() if res is None else (float(res[0]), float(res[1]))
    # full resolution: a grid of blocks, each refined to sub-pixel, median over blocks
    b = block or max(8, n // 4)
    ests = []
    for r0 in range(0, h - b + 1, b):
        for c0 in range(0, w - b + 1, b):
            blk = cur[r0 : r0 + b, c0 : c0 + b]
            # integer refinement +-1 around the global shift (rotation moves blocks apart)
            best, arg = math.inf, None
            for ddr in (-1, 0, 1):
                for ddc in (-1, 0, 1):
                    p = _bilinear_patch(prev, r0 - dr - ddr, c0 - dc - ddc, b, b)
                    if p is not None:
                        cst = float(np.abs(blk - p).mean())
                        if cst < best:
                            best, arg = cst, (dc + ddc, dr + ddr)
            if arg is None:
                continue
            res = _refine_subpixel(prev, blk, r0, c0, float(arg[0]), float(arg[1]))
            if res is not None:
                ests.append(res)
    if not ests:  # displacement too large for any block: the global estimate
        return global_vfit()
    e = np.asarray(ests)
    return float(np.median(e[:, 0])), float(np.median(e[:, 1]))


def flow_speeds(frames, t_frames, camera: DownwardCamera, h_calib_m: float):
    """Forward and lateral body speeds (m/s) between consecutive frames.

    Returns ``(t_start (F-1,), v_forward (F-1,), v_lateral (F-1,))``; ``t_start`` is the
    earlier frame of each pair (the speed holds from there to the next frame).
    """
    f = np.asarray(frames)
    tf = np.asarray(t_frames, dtype=np.float64)
    p = camera.pitch_m(h_calib_m)
    dt = np.diff(tf)
    vf = np.empty(f.shape[0] - 1)
    vl = np.empty(f.shape[0] - 1)
    for k in range(f.shape[0] - 1):
        dc, dr = block_match(f[k], f[k + 1])
        # the ground moves opposite to the camera: columns along +x, rows along -y
        vf[k] = -dc * p / dt[k]
        vl[k] = dr * p / dt[k]
    return tf[:-1], vf, vl


def flow_odometry(
    frames,
    t_frames,
    camera: DownwardCamera,
    h_calib_m: float,
    gyro_t_s,
    gyro_rad_s,
    gyro_bias_rad_s: float,
    start_pose=(0.0, 0.0, 0.0),
    h_m: float = 0.06,
) -> Trajectory:
    """Optical-flow forward speed at the frame rate integrated with the gyro."""
    t0, vf, _ = flow_speeds(frames, t_frames, camera, h_calib_m)
    return fuse_speed_gyro(
        t0,
        vf,
        gyro_t_s,
        gyro_rad_s,
        start_pose=start_pose,
        gyro_bias_rad_s=gyro_bias_rad_s,
        t_start_s=float(t_frames[0]),
        t_end_s=float(t_frames[-1]),
        h_m=h_m,
        source=f"flow{camera.resolution}",
    )
