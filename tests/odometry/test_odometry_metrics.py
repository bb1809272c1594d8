"""Metrics: ATE (aligned and not), endpoint drift, TUM files and agreement with evo."""

import numpy as np
import pytest
from evo_reference import evo_ape as _evo_ape

from odometry.fusion import integrate_unicycle
from odometry.metrics import (
    ATE_ALIGN_DEFAULT,
    MetricsError,
    align_planar,
    align_se2,
    ate,
    endpoint_drift_percent,
    on_reference,
    path_length,
    read_tum,
    write_estimate_tum,
    write_tum,
)
from optics.trajectory import Trajectory


def _traj(t, x, y, yaw=None):
    yaw = np.zeros_like(t) if yaw is None else yaw
    return Trajectory(t, x, y, yaw, np.full_like(t, 0.06))


def _loop():
    t = np.linspace(0, 60, 3001)
    return integrate_unicycle(t, 0.3 + 0.05 * np.sin(t), 0.2 * np.cos(0.1 * t))


def test_identical_trajectories_give_zero():
    r = _loop()
    assert ate(r, r, align=True) == pytest.approx(0.0, abs=1e-12)
    assert ate(r, r, align=False) == 0.0
    assert endpoint_drift_percent(r, r) == 0.0


def test_drift_hand_made_case():
    # reference: 3 m east then 4 m north (length 7 m); estimate ends 0.35 m off
    t = np.array([0.0, 1.0, 2.0])
    ref = _traj(t, np.array([0.0, 3.0, 3.0]), np.array([0.0, 0.0, 4.0]))
    est = _traj(t, np.array([0.0, 3.0, 3.21]), np.array([0.0, 0.0, 4.28]))
    assert path_length(ref) == pytest.approx(7.0)
    assert endpoint_drift_percent(est, ref) == pytest.approx(100 * 0.35 / 7.0)
    # unaligned ATE: errors 0, 0, 0.35 -> sqrt(0.35^2/3)
    assert ate(est, ref, align=False) == pytest.approx(0.35 / np.sqrt(3))


def test_alignment_removes_a_rigid_motion_only():
    r = _loop()
    th, tx, ty = 0.7, 2.0, -1.0
    c, s = np.cos(th), np.sin(th)
    moved = _traj(r.t_s, c * r.x_m - s * r.y_m + tx, s * r.x_m + c * r.y_m + ty, r.yaw_rad + th)
    assert ate(moved, r, align=True) == pytest.approx(0.0, abs=1e-9)
    p = np.stack([r.x_m, r.y_m], 1)
    expected = np.sqrt(np.mean(np.sum((np.stack([moved.x_m, moved.y_m], 1) - p) ** 2, 1)))
    assert ate(moved, r, align=False) == pytest.approx(expected)
    rot, tr = align_se2(np.stack([moved.x_m, moved.y_m], 1), p)
    np.testing.assert_allclose(rot, [[c, s], [-s, c]], atol=1e-9)
    # a scaled copy is not fully explained by SE(2)
    scaled = _traj(r.t_s, 1.1 * r.x_m, 1.1 * r.y_m)
    assert ate(scaled, r, align=True) > 0.01
    assert ATE_ALIGN_DEFAULT is True and ate(moved, r) == pytest.approx(0.0, abs=1e-9)


def test_association_interpolates_and_rejects_disjoint():
    r = _loop()
    coarse = Trajectory(r.t_s[::7], r.x_m[::7], r.y_m[::7], r.yaw_rad[::7], r.h_m[::7])
    assert ate(coarse, r, align=False) < 1e-3
    late = Trajectory(r.t_s + 100, r.x_m, r.y_m, r.yaw_rad, r.h_m)
    with pytest.raises(MetricsError, match="share fewer"):
        ate(late, r)


def test_tum_round_trip(tmp_path):
    r = _loop()
    p = write_tum(tmp_path / "a.tum", r)
    back = read_tum(p)
    np.testing.assert_allclose(back.x_m, r.x_m, atol=1e-9)
    np.testing.assert_allclose(np.unwrap(back.yaw_rad), np.unwrap(r.yaw_rad), atol=1e-8)
    first = p.read_text().splitlines()[1].split()
    assert len(first) == 8 and float(first[3]) == 0.0


def _noisy_estimates(ref):
    """Estimates unlike the reference in every way the association must handle."""
    rng = np.random.default_rng(3)
    t = ref.t_s
    v = 0.3 + 0.05 * np.sin(t)
    w = 0.2 * np.cos(0.1 * t)
    out = {}
    # scale error and gyro bias (drift), on the reference clock
    out["drift"] = integrate_unicycle(t, 1.03 * v, w + 0.004)
    # white speed and yaw-rate noise, a 50 Hz clock offset by 3 ms from the reference's
    tn = np.arange(t[0] + 0.003, t[-1], 0.02)
    vn = np.interp(tn, t, v) * (1 + 0.05 * rng.normal(size=tn.size))
    out["noise_offset_clock"] = integrate_unicycle(
        tn, vn, np.interp(tn, t, w) + 0.01 * rng.normal(size=tn.size)
    )
    # starts 1.37 s late (from the true pose there) and stops 2.5 s early: an estimate
    # shorter than its reference, as the encoder odometry that ends one period early
    ts = np.arange(1.37, t[-1] - 2.5, 1 / 200)
    p0 = (np.interp(1.37, t, ref.x_m), np.interp(1.37, t, ref.y_m), np.interp(1.37, t, ref.yaw_rad))
    out["late_short"] = integrate_unicycle(
        ts, 0.98 * np.interp(ts, t, v), np.interp(ts, t, w) - 0.003, *p0
    )
    return out


@pytest.mark.parametrize("case", ["drift", "noise_offset_clock", "late_short"])
def test_evo_ape_equals_our_ate_on_the_written_files(tmp_path, case):
    pytest.importorskip("evo")
    ref = _loop()
    est = _noisy_estimates(ref)[case]
    write_tum(tmp_path / "ref.tum", ref)
    write_estimate_tum(tmp_path / "est.tum", est, ref)
    ours_u, ours_a = ate(est, ref, align=False), ate(est, ref, align=True)
    assert ours_u > 0.01 and 1e-3 < ours_a < ours_u
    assert _evo_ape(tmp_path / "ref.tum", tmp_path / "est.tum", False) == pytest.approx(
        ours_u, rel=1e-7, abs=1e-8
    )
    assert _evo_ape(tmp_path / "ref.tum", tmp_path / "est.tum", True) == pytest.approx(
        ours_a, rel=1e-7, abs=1e-8
    )


def test_holding_the_last_pose_is_what_made_evo_disagree(tmp_path):
    # the old writer interpolated the estimate on *every* reference timestamp, so the
    # reference samples after the estimate's end got its last pose held (np.interp clamps):
    # evo then scored poses the metric (rightly) never compared
    pytest.importorskip("evo")
    ref = _loop()
    est = _noisy_estimates(ref)["late_short"]
    yaw = np.unwrap(est.yaw_rad)
    held = Trajectory(
        ref.t_s, *(np.interp(ref.t_s, est.t_s, a) for a in (est.x_m, est.y_m, yaw, est.h_m))
    )
    write_tum(tmp_path / "ref.tum", ref)
    write_tum(tmp_path / "held.tum", held)
    assert (
        abs(_evo_ape(tmp_path / "ref.tum", tmp_path / "held.tum", True) / ate(est, ref) - 1) > 0.01
    )
    n = on_reference(est, ref)[0].t_s.size
    assert n == np.sum((ref.t_s >= est.t_s[0]) & (ref.t_s <= est.t_s[-1])) < ref.t_s.size


def test_aligned_ate_turns_a_mirror_image_over_as_evo_does(tmp_path):
    # evo's SE(3) Umeyama on planar points may turn the estimate over (a half turn about an
    # in-plane axis, a proper rotation in 3-D): a mirror image (wrong sign of the yaw rate)
    # scores near zero aligned, in evo and here; a proper SE(2) fit cannot undo it, and the
    # unaligned ATE keeps the error
    pytest.importorskip("evo")
    ref = _loop()
    mirror = Trajectory(ref.t_s, ref.x_m, -ref.y_m, -ref.yaw_rad, ref.h_m)
    write_tum(tmp_path / "ref.tum", ref)
    write_estimate_tum(tmp_path / "m.tum", mirror, ref)
    assert _evo_ape(tmp_path / "ref.tum", tmp_path / "m.tum", True) < 1e-6
    assert ate(mirror, ref, align=True) < 1e-6
    assert ate(mirror, ref, align=False) > 1.0
    pm, pr = np.stack([mirror.x_m, mirror.y_m], 1), np.stack([ref.x_m, ref.y_m], 1)
    r, t = align_se2(pm, pr)
    assert np.sqrt(np.mean(np.sum((pm @ r.T + t - pr) ** 2, 1))) > 1.0
    r, t = align_planar(pm, pr)
    np.testing.assert_allclose(r, [[1, 0], [0, -1]], atol=1e-9)


def test_planar_alignment_is_evo_s_on_a_nearly_straight_noisy_path(tmp_path):
    # nearly straight: the mirror about the path's axis fits about as well as the path, and
    # noise decides which one is best; the proper SE(2) fit then differs from evo's
    pytest.importorskip("evo")
    rng = np.random.default_rng(5)
    t = np.linspace(0, 10, 501)
    ref = integrate_unicycle(t, 0.1, 0.0002)
    est = Trajectory(
        t,
        ref.x_m + 0.004 * rng.normal(size=t.size),
        ref.y_m + 0.004 * rng.normal(size=t.size),
        ref.yaw_rad,
        ref.h_m,
    )
    write_tum(tmp_path / "ref.tum", ref)
    write_estimate_tum(tmp_path / "e.tum", est, ref)
    evo = _evo_ape(tmp_path / "ref.tum", tmp_path / "e.tum", True)
    assert ate(est, ref) == pytest.approx(evo, rel=1e-7)
    pe, pr = np.stack([est.x_m, est.y_m], 1), np.stack([ref.x_m, ref.y_m], 1)
    r, t = align_se2(pe, pr)
    se2 = np.sqrt(np.mean(np.sum((pe @ r.T + t - pr) ** 2, 1)))
    assert se2 > evo * (1 + 1e-4)  # this seed's best fit is the mirror (measured: 5e-4)
