import numpy as np
import pytest

from codesign.synth import SynthSettings, synth_set, synth_trajectory


def test_same_seed_same_trajectory_different_seed_differs():
    s = SynthSettings(duration_s=4.0)
    a, b, c = synth_trajectory(s, 5), synth_trajectory(s, 5), synth_trajectory(s, 6)
    assert np.array_equal(a.poses, b.poses)
    assert not np.allclose(a.poses[:, 1:], c.poses[:, 1:])
    assert len(synth_set(s, 3, seed=1)) == 3


def test_motion_respects_limits_and_has_stops_reversals_turns():
    s = SynthSettings(duration_s=60.0, max_speed_m_s=0.4, max_yaw_rate_rad_s=1.0)
    tr = synth_trajectory(s, 0)
    v = tr.extra["v_fwd"]
    w = tr.extra["yaw_rate"]
    assert len(tr) == 60000 and np.allclose(np.diff(tr.t_s), 1e-3)
    assert np.abs(v).max() <= 0.4 + 1e-12
    assert np.abs(w).max() <= 1.0 + 1e-12
    assert (v < -0.05).mean() > 0.02  # reversals
    assert (v > 0.05).mean() > 0.2
    assert (np.abs(v) < 1e-3).mean() > 0.01  # stops
    assert np.abs(w).max() > 0.3  # turns
    acc = np.abs(np.diff(v)) * 1000
    assert acc.max() <= s.max_accel_m_s2 * 1.01
    # lateral slip exists and is small
    assert 0 < np.abs(tr.extra["v_lat"]).max() < 0.1
    # height: vibration + slow change, bounded
    h = tr.h_m
    assert h.std() > 0
    assert np.all(np.abs(h / s.h_nom_m - 1) < s.height_change_frac + 0.02)


def test_v_fwd_is_the_body_frame_forward_speed():
    tr = synth_trajectory(SynthSettings(duration_s=5.0, max_speed_m_s=2.0), 3)
    v_num, w_num = tr.body_speed()
    assert np.abs(v_num - tr.extra["v_fwd"])[5:-5].max() < 2e-3
    assert np.abs(w_num - tr.extra["yaw_rate"])[5:-5].max() < 2e-3


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="max_speed_m_s"):
        SynthSettings(max_speed_m_s=-1.0)
    with pytest.raises(ValueError, match="p_stop"):
        SynthSettings(p_stop=1.5)
