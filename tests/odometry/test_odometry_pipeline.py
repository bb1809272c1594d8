"""The pipeline recording -> trajectory with any decoder following the protocol."""

import numpy as np
import pytest

from codesign.analytic import AnalyticalDecoder
from odometry.decoder import DecoderError, SpeedDecoder
from odometry.fusion import OdometryError
from odometry.logs import RecordingLog
from odometry.pipeline import OdometrySettings, run_odometry
from odometry.signal_proc import PreprocessSettings, estimate_times, window_end_indices


class ConstantDecoder:
    """Speed ``v`` everywhere; sigma 0.01 m/s except on every third window (1 m/s)."""

    def __init__(self, v, window_samples=1000):
        self.v, self.window_samples, self.shapes, self.calls = v, window_samples, [], 0

    def predict(self, windows):
        self.shapes.append(windows.shape)
        b = windows.shape[0]
        sigma = np.full(b, 0.01)
        idx = np.arange(self.calls, self.calls + b)
        self.calls += b
        sigma[idx % 3 == 0] = 1.0
        return np.full(b, self.v), 2 * np.log(sigma)


def _log(duration_s=3.0, fs=2000.0, yaw_rate=0.0):
    t = np.arange(0, duration_s, 1 / fs)
    rng = np.random.default_rng(0)
    det = 1 + 0.01 * rng.normal(size=(t.size, 4))
    tg = np.arange(0, duration_s, 1 / 200)
    return RecordingLog(t, det, tg, np.full(tg.size, yaw_rate + 0.002))


def test_constant_speed_decoder_gives_the_closed_form_line_and_gates_exactly():
    log = _log()
    dec = ConstantDecoder(0.2, window_samples=500)
    s = OdometrySettings(
        rate_hz=100,
        preprocess=PreprocessSettings(mains_hz=None),
        gyro_bias_rad_s=0.002,
    )
    r = run_odometry(log, dec, s, start_pose=(1.0, 2.0, np.pi / 2))
    # the windows have the decoder's length, at the 10 ms stride of 100 Hz
    n = int(np.floor(log.t_s[-1] * 1000 + 1e-9)) + 1
    idx = window_end_indices(n, 10, 500)
    assert all(sh[1:] == (2, 500) for sh in dec.shapes) and r.times_s.size == idx.size
    np.testing.assert_allclose(r.times_s, estimate_times(np.arange(n) / 1000.0, idx))
    # every third window is gated out (sigma 1 m/s > 0.05); sigma is exp(logvar / 2)
    np.testing.assert_array_equal(r.kept, np.arange(idx.size) % 3 != 0)
    np.testing.assert_allclose(r.sigma_m_s, np.where(r.kept, 0.01, 1.0))
    assert np.all(np.isnan(r.speed_filtered_m_s[~r.kept]))
    # bias removed exactly: a straight line north of length v * (gyro span)
    p = r.poses
    span = log.gyro_t_s[-1] - log.gyro_t_s[0]
    assert p.x_m[-1] == pytest.approx(1.0, abs=1e-12)
    assert p.y_m[-1] - 2.0 == pytest.approx(0.2 * span, rel=1e-12)


def test_the_gyro_bias_comes_from_the_static_start():
    log = _log(yaw_rate=0.0)
    r = run_odometry(
        log,
        ConstantDecoder(0.0),
        OdometrySettings(preprocess=PreprocessSettings(mains_hz=None), static_s=1.0),
    )
    assert r.gyro_bias_rad_s == pytest.approx(0.002, abs=1e-12)
    assert np.allclose(r.poses.yaw_rad, 0.0, atol=1e-12)


def test_decoders_follow_the_protocol_and_others_get_a_clear_error():
    assert isinstance(AnalyticalDecoder(), SpeedDecoder)
    assert isinstance(ConstantDecoder(0.1), SpeedDecoder)

    class NoWindow:
        def predict(self, w):
            return w[:, 0, 0], w[:, 0, 0]

    with pytest.raises(DecoderError, match=r"NoWindow .*lacks \['window_samples'\]"):
        run_odometry(_log(), NoWindow())
    with pytest.raises(OdometryError, match="shorter than one 1000-sample window"):
        run_odometry(_log(duration_s=0.5), ConstantDecoder(0.1))
    with pytest.raises(OdometryError, match="rate_hz must be one of"):
        OdometrySettings(rate_hz=50)


def test_odometry_imports_optics_only():
    import ast
    from pathlib import Path

    import odometry

    ours = {"optics", "scenes", "mask_fab", "codesign", "odometry"}
    found = {}
    for f in Path(odometry.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue
            for n in names:
                if n.split(".")[0] in ours:
                    found.setdefault(n.split(".")[0], set()).add(f.name)
    assert set(found) <= {"optics", "odometry"}, found
    assert "optics" in found
