"""``mvio odometry`` on a log simulated with optics at the DAQ's 41.6 kHz with mains flicker."""

import json
from dataclasses import replace

import numpy as np
import pytest
from evo_reference import evo_ape as _evo_ape

from codesign.analytic import AnalyticalDecoder
from mvio.cli import main
from odometry.fusion import integrate_unicycle, pose_at
from odometry.logs import RecordingLog, load_log, save_log
from odometry.metrics import evaluate_pair, read_tum
from odometry.pipeline import OdometrySettings, run_odometry
from odometry.simlog import SimLogSettings, simulate_log
from optics.electronics import Electronics
from optics.masks import Mask
from optics.textures import builtin_texture

# the bounds the command must meet on this log; each is broken by a wrong sign (unaligned
# ATE 0.71 m), a wrong notch frequency or none (unaligned ATE 0.042 m: the 60 Hz flicker
# leaks into the phase), a 10 % scale error (0.037 m, drift 11 %) or a 4 % one (drift 6.4 %),
# a DAQ clock read as 40 kHz (0.032 m, drift 5.8 %); the right chain gives 0.018 m, 3.1 %.
# Measured at a gain of 18 V per (albedo x sr), the signal level the log is made at: at the
# published 10.2 V the right chain's drift is 5.9 % and these bounds no longer separate it
# from a 4 % scale error.
LOG_ELECTRONICS = Electronics(gain_v=18.0)
MAX_ATE_UNALIGNED_M = 0.025
MAX_ATE_ALIGNED_M = 0.02
MAX_DRIFT_PERCENT = 5.0


def _trajectory():
    """0.9 s at rest, a smooth start to 0.3 m/s, turning both ways: 4 s, 0.78 m."""
    t = np.arange(0, 4.0, 1e-3)
    ramp = np.clip((t - 1.0) / 0.8, 0, 1)
    v = 0.3 * ramp**2 * (3 - 2 * ramp)
    w = 0.4 * np.sin(0.8 * (t - 1.0)) * (t > 1.0)
    return integrate_unicycle(t, v, w, h_m=0.06)


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    log = simulate_log(
        _trajectory(),
        builtin_texture("gravel"),
        Mask(learnable=False),
        settings=SimLogSettings(
            flicker=0.05, mains_hz=60.0, static_s=0.9, electronics=LOG_ELECTRONICS
        ),
        seed=1,
        name="sim41k6",
    )
    return save_log(log, tmp_path_factory.mktemp("log") / "run.npz")


def test_the_simulated_log_is_a_41k6_recording_with_flicker(sim_log):
    log = load_log(sim_log)
    assert log.daq_rate_hz == pytest.approx(41_600.0, rel=1e-9)
    assert log.meta["mains_hz"] == 60.0 and log.meta["static_s"] == 0.9
    # the 5 % flicker at 60 Hz is in every detector (the common-mode light): its spectral
    # line over the 0.9 s at rest stands far above the neighbouring bins
    rest = log.t_s < 0.9
    x = log.detectors_v[rest, 0] - log.detectors_v[rest, 0].mean()
    f = np.fft.rfftfreq(x.size, 1 / 41_600.0)
    a = np.abs(np.fft.rfft(x * np.hanning(x.size)))
    line = a[np.argmin(np.abs(f - 60.0))]
    assert line > 30 * np.median(a[(f > 100) & (f < 1000)])


@pytest.mark.slow
def test_mvio_odometry_follows_the_reference_and_agrees_with_evo(sim_log, tmp_path):
    out = tmp_path / "odo"
    rc = main(["odometry", "--run", "analytic", "--log", str(sim_log), "--out", str(out)])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["rate_hz"] == 30 and m["ref_length_m"] == pytest.approx(0.78, abs=0.01)
    assert m["ate_unaligned_m"] < MAX_ATE_UNALIGNED_M
    assert m["ate_aligned_m"] < MAX_ATE_ALIGNED_M
    assert m["drift_percent"] < MAX_DRIFT_PERCENT
    # the ATE is evo's on the files written
    pytest.importorskip("evo")
    ref, est = out / "reference.tum", out / "trajectory_at_reference.tum"
    assert _evo_ape(ref, est, True) == pytest.approx(m["ate_aligned_m"], rel=1e-7, abs=1e-9)
    assert _evo_ape(ref, est, False) == pytest.approx(m["ate_unaligned_m"], rel=1e-7, abs=1e-9)
    # trajectory.tum is the fused estimate; metrics of its re-read equal metrics.json
    full = read_tum(out / "trajectory.tum")
    again = evaluate_pair(full, read_tum(ref))
    assert again["ate_aligned_m"] == pytest.approx(m["ate_aligned_m"], rel=1e-6)
    # the speed CSV: 30 Hz estimates with sigma and the gate's verdict
    a = np.genfromtxt(out / "speed.csv", delimiter=",", names=True)
    assert a.dtype.names == ("t", "speed_m_s", "sigma_m_s", "kept", "speed_filtered_m_s")
    np.testing.assert_allclose(np.diff(a["t"]), 0.033, atol=1e-6)
    assert np.mean(a["kept"]) == pytest.approx(m["kept_fraction"])
    assert np.all(a["sigma_m_s"] > 0) and np.all(np.isnan(a["speed_filtered_m_s"][a["kept"] == 0]))
    traj = _trajectory()
    k = a["kept"] == 1
    v_true = np.interp(a["t"][k], traj.t_s, traj.body_speed()[0])
    assert np.sqrt(np.mean((a["speed_filtered_m_s"][k] - v_true) ** 2)) < 0.03
    for png in ("trajectory", "speed"):
        assert (out / "plots" / f"{png}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.rglob("*.tmp*"))
    # the older spelling of the run name is the same decoder, and the files are the same
    old = tmp_path / "odo-old"
    assert main(["odometry", "--run", "analytical", "--log", str(sim_log), "--out", str(old)]) == 0
    assert (old / "metrics.json").read_text() == (out / "metrics.json").read_text()


def test_the_bounds_catch_a_wrong_sign_scale_or_notch(sim_log):
    log = load_log(sim_log)
    ref = log.reference()
    base = OdometrySettings(static_s=0.9)

    def metrics(decoder, settings=base):
        r = run_odometry(log, decoder, settings, start_pose=pose_at(ref, log.gyro_t_s[0]))
        return evaluate_pair(r.poses, ref)

    flipped = metrics(AnalyticalDecoder(direction=1.0))
    assert flipped["ate_unaligned_m"] > 10 * MAX_ATE_UNALIGNED_M
    scaled = metrics(AnalyticalDecoder(xi0=6.6))
    assert scaled["drift_percent"] > 2 * MAX_DRIFT_PERCENT
    notch_50 = metrics(
        AnalyticalDecoder(), replace(base, preprocess=replace(base.preprocess, mains_hz=50.0))
    )
    assert notch_50["ate_unaligned_m"] > 1.5 * MAX_ATE_UNALIGNED_M


def test_a_log_without_reference_and_a_missing_log(sim_log, tmp_path, capsys):
    log = load_log(sim_log)
    bare = RecordingLog(log.t_s, log.detectors_v, log.gyro_t_s, log.gyro_z_rad_s, meta=log.meta)
    bare_file = save_log(bare, tmp_path / "bare.npz")
    out = tmp_path / "odo"
    # an earlier run with a reference leaves metrics.json; this one must not keep it
    (out).mkdir()
    (out / "metrics.json").write_text("{}")
    assert main(["odometry", "--run", "analytic", "--log", str(bare_file), "--out", str(out)]) == 0
    assert not (out / "metrics.json").exists() and not (out / "reference.tum").exists()
    est = read_tum(out / "trajectory.tum")
    assert (est.x_m[0], est.y_m[0]) == (0.0, 0.0)
    missing = tmp_path / "nope.npz"
    rc = main(["odometry", "--run", "analytic", "--log", str(missing), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "recording log not found" in err and str(missing) in err
    assert "Traceback" not in err


@pytest.mark.slow
def test_simulate_log_passes_terrain_and_attitude_to_the_simulator():
    """A log over a field with a pitching chassis: its detectors are optics.simulate's at
    the attitude interpolated to the simulation rate (here the trajectory's own 1 kHz),
    times the gain, and an attitude of the wrong shape is refused, naming it."""
    import torch

    from odometry.logs import LogError
    from optics.simulator import simulate
    from optics.terrain import HeightField

    t = np.arange(0, 0.06, 1e-3)
    traj = integrate_unicycle(t, 0.2 + 0 * t, 0 * t, h_m=0.06)
    field = HeightField.gaussian(1e-3, 0.05, seed=2)
    att = np.stack([0.03 * np.sin(2 * np.pi * 5 * t), 0.01 + 0 * t], 1)
    s = SimLogSettings(flicker=0.0, static_s=0.0, electronics=Electronics(enabled=False))
    tex, mask = builtin_texture("gravel"), Mask(learnable=False)
    log = simulate_log(traj, tex, mask, settings=s, terrain=field, attitude=att)
    with torch.no_grad():
        ref = (
            simulate(
                traj, tex, mask, electronics=Electronics(enabled=False), terrain=field, attitude=att
            )
            .optical[0]
            .double()
            .numpy()
        )
        level = simulate(traj, tex, mask, electronics=Electronics(enabled=False)).optical[0]
    # the DAQ sample next to each simulated one (within 24 us), over the gain's volts
    idx = np.searchsorted(log.t_s, t[10:-10])
    ratio = log.detectors_v[idx] / ref[10:-10]
    assert ratio.std() < 1e-3 * ratio.mean()
    assert np.abs(level.double().numpy() - ref).max() > 1e-2 * np.abs(ref).max()
    with pytest.raises(LogError, match=r"attitude must be \(N, 2\).*60 samples, got \(3, 2\)"):
        simulate_log(traj, tex, mask, settings=s, attitude=np.zeros((3, 2)))
