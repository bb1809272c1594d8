"""Odometry: exact arc integration, gyro bias, fusion of speed and yaw rate."""

import numpy as np
import pytest

from odometry.fusion import (
    GyroModel,
    OdometryError,
    detect_static,
    estimate_gyro_bias,
    fuse_speed_gyro,
    integrate_unicycle,
    simulate_gyro,
)
from optics.trajectory import Trajectory


def _circle(t, v, w, x0=0.0, y0=0.0, th0=0.0):
    th = th0 + w * t
    return x0 + v / w * (np.sin(th) - np.sin(th0)), y0 - v / w * (np.cos(th) - np.cos(th0)), th


@pytest.mark.parametrize("step_s", [0.001, 0.1, 1.7])
def test_constant_v_omega_is_the_closed_form_circle(step_s):
    v, w = 0.3, 0.4
    t = np.arange(0.0, 40.0, step_s)
    tr = integrate_unicycle(t, v, w, x0_m=1.0, y0_m=-2.0, yaw0_rad=0.5)
    x, y, th = _circle(t, v, w, 1.0, -2.0, 0.5)
    # exact for piecewise-constant input, whatever the step
    np.testing.assert_allclose(tr.x_m, x, atol=1e-9)
    np.testing.assert_allclose(tr.y_m, y, atol=1e-9)
    np.testing.assert_allclose(tr.yaw_rad, th, atol=1e-12)
    # radius v / omega about the centre
    cx, cy = 1.0 - v / w * np.sin(0.5), -2.0 + v / w * np.cos(0.5)
    np.testing.assert_allclose(np.hypot(tr.x_m - cx, tr.y_m - cy), v / w, atol=1e-9)


def test_zero_omega_is_straight_and_tiny_omega_is_continuous():
    t = np.linspace(0, 10, 11)
    tr = integrate_unicycle(t, 0.2, 0.0, yaw0_rad=np.pi / 3)
    np.testing.assert_allclose(tr.x_m[-1], 2.0 * np.cos(np.pi / 3), atol=1e-12)
    np.testing.assert_allclose(tr.y_m[-1], 2.0 * np.sin(np.pi / 3), atol=1e-12)
    tr2 = integrate_unicycle(t, 0.2, 1e-9)
    assert abs(tr2.x_m[-1] - 2.0) < 1e-9 and abs(tr2.y_m[-1] - 0.2 * 1e-9 * 100 / 2) < 1e-12


def test_variable_inputs_match_fine_euler():
    t = np.linspace(0, 20, 2001)
    v = 0.2 + 0.1 * np.sin(t)
    w = 0.5 * np.cos(0.3 * t)
    tr = integrate_unicycle(t, v, w)
    tf = np.linspace(0, 20, 200001)
    vf = np.interp(tf, t, v)
    wf = np.interp(tf, t, w)
    # piecewise-constant reference: hold the coarse values
    idx = np.minimum(np.searchsorted(t, tf, side="right") - 1, t.size - 1)
    th = np.concatenate([[0], np.cumsum(w[idx][:-1] * np.diff(tf))])
    x = np.concatenate([[0], np.cumsum(v[idx][:-1] * np.cos(th[:-1]) * np.diff(tf))])
    assert abs(x[-1] - tr.x_m[-1]) < 2e-3
    assert vf.shape == wf.shape


def test_gyro_bias_from_static_segment_and_fusion_recovers_circle():
    t = np.arange(0, 30.0, 0.001)
    moving = t >= 2.0
    v = np.where(moving, 0.25, 0.0)
    w = np.where(moving, 0.3, 0.0)
    ref = integrate_unicycle(t, v, w)
    gt, gw = simulate_gyro(ref, GyroModel(bias_rad_s=0.02, bias_walk_rad_s2_rthz=0.0), seed=3)
    static = detect_static(gt, gw)
    assert static.any() and gt[static][-1] < 2.05 and gt[static][-1] > 1.5
    bias = estimate_gyro_bias(gt, gw, static)
    assert abs(bias - 0.02) < 5e-4
    est = fuse_speed_gyro(t[::10], v[::10], gt, gw, gyro_bias_rad_s=bias)
    p_ref = np.stack([np.interp(est.t_s, ref.t_s, ref.x_m), np.interp(est.t_s, ref.t_s, ref.y_m)])
    err = np.hypot(*(np.stack([est.x_m, est.y_m]) - p_ref))
    assert err.max() < 0.05
    # without the bias correction the heading error 0.02 rad/s * 28 s is large
    est_b = fuse_speed_gyro(t[::10], v[::10], gt, gw)
    err_b = np.hypot(*(np.stack([est_b.x_m, est_b.y_m]) - p_ref))
    assert err_b.max() > 0.4 and err_b.max() > 10 * err.max()


def test_no_static_segment_and_bad_input_raise():
    t = np.arange(0, 5, 0.01)
    with pytest.raises(OdometryError, match="static"):
        estimate_gyro_bias(t, np.sin(5 * t))
    with pytest.raises(OdometryError, match="increasing"):
        integrate_unicycle([0, 1, 1], 1, 0)
    with pytest.raises(OdometryError, match="no speed"):
        fuse_speed_gyro([], [], t, 0 * t)
    assert isinstance(integrate_unicycle(t, 0, 0), Trajectory)
