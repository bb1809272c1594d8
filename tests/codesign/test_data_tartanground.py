import numpy as np
import pytest

from codesign.synth import SynthSettings, synth_trajectory
from codesign.tartanground import (
    TartanGroundError,
    TartanGroundSettings,
    find_sequences,
    load_tartanground,
    load_tartanground_set,
    quaternion_yaw,
    write_tartanground,
)


@pytest.fixture(scope="module")
def truth():
    return synth_trajectory(SynthSettings(duration_s=6.0, max_speed_m_s=1.0), 2)


def test_loads_a_written_folder_at_1khz_with_speed_and_yaw_rate(tmp_path, truth):
    write_tartanground(tmp_path / "seqA", truth)
    tr = load_tartanground(tmp_path / "seqA", TartanGroundSettings(smooth_samples=1))
    assert np.allclose(np.diff(tr.t_s), 1e-3)
    v_ref = np.interp(tr.t_s, truth.t_s, truth.extra["v_fwd"])
    w_ref = np.interp(tr.t_s, truth.t_s, truth.extra["yaw_rate"])
    core = slice(100, -100)
    assert np.abs(tr.extra["v_fwd"] - v_ref)[core].max() < 0.01
    assert np.abs(tr.extra["yaw_rate"] - w_ref)[core].max() < 0.05
    # NED folder (y east, yaw clockwise) read back into the z-up frame
    assert np.abs(tr.y_m - np.interp(tr.t_s, truth.t_s, truth.y_m)).max() < 1e-3
    assert np.all(tr.h_m == pytest.approx(0.06))


def test_enu_frame_and_time_column(tmp_path, truth):
    f = tmp_path / "enu"
    write_tartanground(f, truth, frame="enu")
    pos = np.loadtxt(f / "imu" / "pos_global.txt")
    t = np.arange(len(pos)) * 0.01
    np.savetxt(f / "imu" / "pos_global.txt", np.column_stack([t, pos]))
    tr = load_tartanground(f, TartanGroundSettings(frame="enu", smooth_samples=1))
    assert np.abs(tr.y_m - np.interp(tr.t_s, truth.t_s, truth.y_m)).max() < 1e-3
    ned = load_tartanground(f, TartanGroundSettings(frame="ned", smooth_samples=1))
    assert np.allclose(ned.y_m, -tr.y_m)


def test_smoothing_and_top_speed_scaling(tmp_path, truth):
    write_tartanground(tmp_path / "s", truth)
    tr = load_tartanground(tmp_path / "s", TartanGroundSettings(top_speed_m_s=0.4))
    assert np.abs(tr.extra["v_fwd"]).max() == pytest.approx(0.4)
    num, _ = tr.body_speed()
    assert np.abs(num - tr.extra["v_fwd"])[10:-10].max() < 5e-3


def test_find_sequences_and_set(tmp_path, truth):
    write_tartanground(tmp_path / "env" / "P000", truth)
    write_tartanground(tmp_path / "env" / "P001", truth)
    assert [p.name for p in find_sequences(tmp_path)] == ["P000", "P001"]
    assert len(load_tartanground_set(tmp_path)) == 2
    (tmp_path / "empty").mkdir()
    with pytest.raises(TartanGroundError, match="no folder"):
        find_sequences(tmp_path / "empty")


def test_malformed_files_are_named(tmp_path, truth):
    f = write_tartanground(tmp_path / "bad", truth)
    (f / "imu" / "ori_global.txt").write_text("0 0 0 1\n0 0 x 1\n0 0 0 1\n0 0 0 1\n")
    with pytest.raises(TartanGroundError, match=r"ori_global.txt: line 2"):
        load_tartanground(f)
    (f / "imu" / "ori_global.txt").write_text("0 0 1\n" * 10)
    with pytest.raises(TartanGroundError, match="3 values"):
        load_tartanground(f)
    (f / "imu" / "pos_global.txt").unlink()
    with pytest.raises(TartanGroundError, match="pos_global.txt"):
        load_tartanground(f)


def test_quaternion_yaw():
    yaw = np.array([0.0, 0.5, -2.0, 3.0])
    q = np.stack([0 * yaw, 0 * yaw, np.sin(yaw / 2), np.cos(yaw / 2)], 1)
    assert np.allclose(quaternion_yaw(q), yaw)
