"""Baselines: skid-steer encoder model, encoders (+ IMU), SAD block matching and flow odometry."""

import math

import numpy as np
import pytest

from odometry.baselines import (
    DownwardCamera,
    SkidSteerRobot,
    block_match,
    encoder_body_speed,
    encoder_imu_odometry,
    encoder_odometry,
    flow_odometry,
    render_frames,
    simulate_wheel_encoders,
)
from odometry.fusion import integrate_unicycle
from optics.textures import Texture, builtin_texture
from optics.trajectory import straight_run

IDEAL = SkidSteerRobot(scrub_factor=1.0, slip_mean=0.0, slip_std=0.0, slip_per_accel_s2_m=0.0)


def _smooth_image(n, seed=0, cutoff=0.15):
    rng = np.random.default_rng(seed)
    f = np.fft.fft2(rng.normal(size=(n, n)))
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n)))
    return np.real(np.fft.ifft2(f * np.exp(-((k / cutoff) ** 2))))


def _fourier_shift(img, dc, dr):
    n = img.shape[0]
    kr, kc = np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n), indexing="ij")
    return np.real(np.fft.ifft2(np.fft.fft2(img) * np.exp(-2j * np.pi * (kc * dc + kr * dr))))


@pytest.mark.parametrize("shift", [(0.3, -0.2), (3.45, 1.7), (-6.6, 0.25)])
def test_block_matching_recovers_known_subpixel_shift(shift):
    big = _smooth_image(128, seed=1)
    moved = _fourier_shift(big, *shift)
    a, b = big[32:96, 32:96], moved[32:96, 32:96]
    dc, dr = block_match(a, b)
    assert dc == pytest.approx(shift[0], abs=0.08)
    assert dr == pytest.approx(shift[1], abs=0.08)


@pytest.mark.slow
def test_rendered_frames_give_metric_speed_and_mps():
    tex = builtin_texture("fractal", 3)
    cam = DownwardCamera(resolution=64)
    assert cam.measurements_per_s == 64 * 64 * 30
    assert DownwardCamera(resolution=256).measurements_per_s == 1_966_080
    tr = straight_run(0.25, 1.0, 1000, h_m=0.06, yaw_rad=0.8)
    t = np.arange(0, 1.0, 1 / 30)
    frames = render_frames(tex, tr, cam, t_frames=t)
    # displacement of the ground in the image: -v dt / pitch columns, no rows
    dc, dr = block_match(frames[3], frames[4])
    expect = -0.25 / 30 / cam.pitch_m(0.06)
    assert dc == pytest.approx(expect, rel=0.02) and abs(dr) < 0.1
    gt = np.arange(0, 1.0, 0.005)
    est = flow_odometry(frames, t, cam, 0.06, gt, 0 * gt, 0.0, start_pose=(0, 0, 0.8))
    d = math.hypot(est.x_m[-1], est.y_m[-1])
    assert d == pytest.approx(0.25 * t[-1], rel=0.02)
    assert math.atan2(est.y_m[-1], est.x_m[-1]) == pytest.approx(0.8, abs=1e-9)
    # a wrong calibrated height scales the distance by the height ratio
    est_h = flow_odometry(frames, t, cam, 0.066, gt, 0 * gt, 0.0)
    assert est_h.x_m[-1] / d == pytest.approx(1.1, rel=0.02)


def test_camera_pixel_pitch_and_antialiasing():
    cam = DownwardCamera(resolution=4)
    assert cam.pitch_m(0.06) == pytest.approx(2 * 0.06 * math.tan(math.radians(35)) / 4)
    # a texture with detail far finer than a pixel averages to its mean, without aliasing
    rng = np.random.default_rng(0)
    tex = Texture(rng.integers(0, 2, (512, 512)).astype(np.float32), 0.2e-3)
    f = render_frames(tex, straight_run(0.1, 0.2, 1000), cam, t_frames=[0.0, 0.1])
    assert np.all(np.abs(f - tex.mean) < 0.03)


def test_wheel_encoders_quantised_and_exact_without_slip():
    tr = straight_run(0.3, 10.0, 1000)
    t, ws = simulate_wheel_encoders(tr, IDEAL)
    per = 2 * math.pi * IDEAL.wheel_radius_m / IDEAL.ticks_per_rev * IDEAL.encoder_rate_hz
    q = ws / per
    np.testing.assert_allclose(q, np.round(q), atol=1e-9)  # whole ticks per period
    assert np.mean(ws) == pytest.approx(0.3, rel=2e-3)
    est = encoder_odometry(t, ws, IDEAL.track_width_m)
    assert est.x_m[-1] == pytest.approx(3.0, abs=0.01)


def test_turning_scrub_overestimates_encoder_yaw_rate():
    t = np.arange(0, 20, 0.001)
    tr = integrate_unicycle(t, 0.2, 0.5)
    robot = SkidSteerRobot(scrub_factor=1.6, slip_mean=0.0, slip_std=0.0, slip_per_accel_s2_m=0)
    te, ws = simulate_wheel_encoders(tr, robot)
    v, w = encoder_body_speed(ws, robot.track_width_m)
    assert np.mean(w[10:-10]) == pytest.approx(1.6 * 0.5, rel=0.01)
    assert np.mean(v[10:-10]) == pytest.approx(0.2, rel=0.01)
    # Encoders + IMU with a perfect gyro follows the circle; Encoders alone does not
    gt = np.arange(0, 20, 0.005)
    good = encoder_imu_odometry(te, ws, gt, np.full(gt.size, 0.5), 0.0, t_start_s=0.0)
    bad = encoder_odometry(te, ws, robot.track_width_m)
    ref_end = np.array([tr.x_m[-1], tr.y_m[-1]])
    assert np.hypot(*(np.array([good.x_m[-1], good.y_m[-1]]) - ref_end)) < 0.05
    # the encoder heading turns chi times too fast: 0.6 x 0.5 rad/s x 20 s = 6 rad too far
    assert bad.yaw_rad[-1] - tr.yaw_rad[-1] == pytest.approx(6.0, abs=0.1)
    assert good.yaw_rad[-1] == pytest.approx(tr.yaw_rad[-1], abs=0.02)


def test_slip_makes_encoders_overestimate_distance():
    tr = straight_run(0.3, 10.0, 1000)
    robot = SkidSteerRobot(slip_mean=0.05, slip_std=0.0, slip_per_accel_s2_m=0.0)
    t, ws = simulate_wheel_encoders(tr, robot, seed=2)
    assert np.mean(ws) == pytest.approx(0.3 * 1.05, rel=3e-3)


def test_run_slip_offset_scales_distance_and_leaves_other_processes_alone():
    """A per-run slip offset d multiplies every wheel's mean speed by (1 + d) on a straight
    run; the slow slip process and the slope stay those of the same seed without it."""
    from odometry.baselines import realistic_robot, run_slip_offset

    tr = straight_run(0.3, 10.0, 1000)
    base = SkidSteerRobot(slip_mean=0.0, slip_std=0.01, slip_per_accel_s2_m=0.0)
    real = realistic_robot(base, 0.02)
    assert run_slip_offset(base, 7) == 0.0
    d = run_slip_offset(real, 7)
    assert d != 0.0 and d == run_slip_offset(real, 7)  # one value per (robot, seed)
    _, w0 = simulate_wheel_encoders(tr, base, seed=7)
    _, w1 = simulate_wheel_encoders(tr, real, seed=7)
    # surface speed v (1 + s + d): the ratio of the means is (1 + s + d) / (1 + s) ~ 1 + d
    assert np.mean(w1) / np.mean(w0) == pytest.approx(1 + d, abs=2e-4)
    # offsets over seeds: zero mean, the requested spread
    ds = np.array([run_slip_offset(real, s) for s in range(4000)])
    assert abs(ds.mean()) < 4 * 0.02 / math.sqrt(ds.size)
    assert ds.std() == pytest.approx(0.02, rel=0.05)


@pytest.mark.parametrize("field", ["run_slip_std", "slip_std", "slope_rms_rad"])
def test_skid_steer_robot_rejects_negative_spreads(field):
    from odometry.baselines import BaselineError

    with pytest.raises(BaselineError, match=field):
        SkidSteerRobot(**{field: -0.01})
