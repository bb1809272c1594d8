"""Recording logs: round trip in both formats and clear errors on bad input."""

import numpy as np
import pytest

from common.io import save_npz_atomic
from odometry.logs import LogError, RecordingLog, load_log, save_log


def _log(n=500, with_opt=True):
    t = np.arange(n) / 41600.0
    det = np.stack([np.sin(t), np.cos(t), 1 + t, 2 - t], 1)
    gt = np.arange(50) / 200.0
    kw = {}
    if with_opt:
        kw = dict(
            encoder_t_s=np.arange(5) / 50.0,
            wheel_speeds_m_s=np.full((5, 4), 0.1),
            ref_t_s=np.arange(3) * 0.1,
            ref_xy_yaw=np.array([[0, 0, 0], [0.01, 0, 0.1], [0.02, 0.001, 0.2]], float),
        )
    return RecordingLog(
        t, det, gt, 0.01 * gt, meta={"environment": "indoor", "mains_hz": 60.0}, **kw
    )


@pytest.mark.parametrize("name", ["run.npz", "run_dir"])
def test_round_trip(tmp_path, name):
    log = _log()
    p = save_log(log, tmp_path / name)
    back = load_log(p)
    np.testing.assert_allclose(back.detectors_v, log.detectors_v)
    np.testing.assert_allclose(back.gyro_z_rad_s, log.gyro_z_rad_s)
    np.testing.assert_allclose(back.wheel_speeds_m_s, log.wheel_speeds_m_s)
    assert back.meta["environment"] == "indoor"
    assert back.daq_rate_hz == pytest.approx(41600.0)
    ref = back.reference()
    assert ref.x_m[-1] == pytest.approx(0.02) and ref.yaw_rad[-1] == pytest.approx(0.2)
    minimal = load_log(save_log(_log(with_opt=False), tmp_path / ("min_" + name)))
    assert not minimal.has_encoders and minimal.reference() is None


def test_missing_channel_nan_and_time_errors(tmp_path):
    log = _log()
    base = dict(t=log.t_s, detectors=log.detectors_v, gyro_t=log.gyro_t_s, gyro_z=log.gyro_z_rad_s)
    for drop in ("detectors", "gyro_z"):
        d = {k: v for k, v in base.items() if k != drop}
        save_npz_atomic(tmp_path / "m.npz", **d)
        with pytest.raises(LogError, match=f"missing channel '{drop}'"):
            load_log(tmp_path / "m.npz")
    bad = dict(base, detectors=log.detectors_v.copy())
    bad["detectors"][17, 2] = np.nan
    save_npz_atomic(tmp_path / "n.npz", **bad)
    with pytest.raises(LogError, match="non-finite.*row 17"):
        load_log(tmp_path / "n.npz")
    t = log.t_s.copy()
    t[40] = t[39]
    save_npz_atomic(tmp_path / "t.npz", **dict(base, t=t))
    with pytest.raises(LogError, match="not strictly increasing at row 40"):
        load_log(tmp_path / "t.npz")
    with pytest.raises(LogError, match=r"expected \(500, 4\)"):
        RecordingLog(log.t_s, log.detectors_v[:, :3], log.gyro_t_s, log.gyro_z_rad_s)
    save_npz_atomic(tmp_path / "r.npz", **dict(base, ref_t=np.arange(3.0), ref_x=np.zeros(3)))
    with pytest.raises(LogError, match="incomplete"):
        load_log(tmp_path / "r.npz")
    d = save_log(log, tmp_path / "folder")
    (d / "gyro.csv").unlink()
    with pytest.raises(LogError, match="missing gyro.csv"):
        load_log(d)
    with pytest.raises(LogError, match="not found"):
        load_log(tmp_path / "nope.npz")


def test_an_empty_or_truncated_npz_is_a_one_line_log_error(tmp_path):
    import pytest

    from odometry.logs import LogError, load_log

    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match=r"empty\.npz: not a readable NPZ log"):
        load_log(empty)
    # a zip header cut short: numpy sees a zip file and zipfile refuses it
    cut = tmp_path / "cut.npz"
    cut.write_bytes(b"PK\x03\x04" + b"\0" * 10)
    with pytest.raises(LogError, match=r"cut\.npz: not a readable NPZ log"):
        load_log(cut)
