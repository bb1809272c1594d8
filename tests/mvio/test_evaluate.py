"""Evaluation suite: analytical decoder, pipeline physics on ideal signals, resume, CLI."""

import argparse
import dataclasses
import json

import numpy as np
import pytest
from evo_reference import evo_ape as _evo_ape

from mvio import evaluation as ev
from mvio.evaluation import EvalConfig, resolve_run, run_evaluation
from odometry.metrics import read_tum


def _cfg(**kw):
    base = dict(
        n_indoor=1,
        n_outdoor=1,
        duration_s=12.0,
        rates=(100, 15),
        flow_resolutions=(16,),
        flow_segment_s=2.0,
        n_flow=1,
        signals="toy",
    )
    base.update(kw)
    return EvalConfig(**base)


@pytest.mark.slow
def test_pipeline_on_ideal_signals_and_resume(tmp_path, monkeypatch):
    cfg = _cfg()
    run = resolve_run("analytic")
    s = run_evaluation(cfg, run, tmp_path / "ev", progress=False)
    recs = {r["id"]: r for r in s["trajectories"]}
    assert set(recs) == {"indoor_00", "outdoor_00"}
    for r in recs.values():
        m = r["methods"]
        # an exact decoder on ideal signals: only gyro noise and the update rate remain
        assert m["ours_100hz"]["ate_aligned_m"] < 0.02
        assert m["ours_100hz"]["drift_percent"] < 1.5
        # skid-steer scrub: yaw from the wheels is far worse than from the gyro
        assert m["encoders"]["drift_percent"] > 3 * m["encoders_imu"]["drift_percent"]
        assert m["ours_100hz"]["kept_fraction"] > 0.9
        # realistic wheels: the same run plus a per-run slip offset (none outdoors)
        real, ideal = m["encoders_imu_realistic"], m["encoders_imu"]
        if r["environment"] == "outdoor":
            assert real == ideal
        else:
            assert real["drift_percent"] != ideal["drift_percent"]
    flow = recs["indoor_00"]["flow"]
    assert flow["16"]["measurements_per_s"] == 16 * 16 * 30 and flow["ours"]["rate_hz"] == 15
    assert recs["outdoor_00"]["flow"] == {}
    # the ground of each environment, recorded: indoor flat, outdoor its seeded field
    terr = s["terrain"]
    assert terr["indoor"]["flat"] and terr["indoor"]["field_seeds"] == {"indoor_00": None}
    assert not terr["outdoor"]["flat"]
    assert terr["outdoor"]["terrain_amplitude_m"] == cfg.outdoor_terrain_amplitude_m
    assert isinstance(terr["outdoor"]["field_seeds"]["outdoor_00"], int)
    # every estimate as TUM, on the reference's timestamps
    tdir = tmp_path / "ev" / "tum" / "indoor_00"
    names = {p.name for p in tdir.glob("*.tum")}
    assert {
        "reference.tum",
        "ours_100hz.tum",
        "ours_15hz.tum",
        "encoders.tum",
        "encoders_imu.tum",
        "flow_16.tum",
    } <= names
    ref, est = read_tum(tdir / "reference.tum"), read_tum(tdir / "ours_100hz.tum")
    np.testing.assert_allclose(ref.t_s, est.t_s)
    # tables in the paper's layout
    t3 = (tmp_path / "ev" / "table3.md").read_text().splitlines()
    labels = [ln.split("|")[1].strip() for ln in t3 if ln.startswith("| ") and "Method" not in ln]
    assert labels == [
        "Encoders",
        "Encoders + IMU",
        "Encoders + IMU, realistic wheels",
        "4-Pixel + IMU (100 Hz)",
        "4-Pixel + IMU (15 Hz)",
    ]
    t4 = (tmp_path / "ev" / "table4.md").read_text()
    assert "| 256×256 | 1,966,080 | not run | not run |" in t4
    assert "| **4-Pixel + IMU (ours)** | 4,000 |" in t4 and "segments of 2 s" in t4
    for kind in ("trajectory", "speed"):
        png = tmp_path / "ev" / "plots" / f"{kind}_indoor_00.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # resume: cached trajectories are not recomputed
    def boom(*a, **k):
        raise AssertionError("recomputed a cached trajectory")

    monkeypatch.setattr(ev, "evaluate_trajectory", boom)
    s2 = run_evaluation(cfg, run, tmp_path / "ev", progress=False)
    assert s2["reused_from_cache"] == 2
    assert json.loads((tmp_path / "ev" / "summary.json").read_text())["ate_default"] == "aligned"
    # a changed configuration is recomputed
    with pytest.raises(AssertionError, match="recomputed"):
        run_evaluation(_cfg(rates=(30,)), run, tmp_path / "ev", progress=False)


@pytest.mark.slow
def test_interrupted_trajectory_resumes_from_its_predictions(tmp_path, monkeypatch):
    cfg = _cfg(n_outdoor=0, flow_resolutions=())
    run = resolve_run("analytic")
    calls = {"n": 0}
    real = ev.decode_signals

    def counting(*a, **k):
        calls["n"] += 1
        return real(*a, **k)

    monkeypatch.setattr(ev, "decode_signals", counting)
    out = tmp_path / "ev"
    real_enc = ev.bl.simulate_wheel_encoders

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(ev.bl, "simulate_wheel_encoders", interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_evaluation(cfg, run, out, progress=False)
    assert (out / "cache" / "indoor_00_pred.npz").exists()
    assert not (out / "cache" / "indoor_00.json").exists()
    monkeypatch.setattr(ev.bl, "simulate_wheel_encoders", real_enc)
    s = run_evaluation(cfg, run, out, progress=False)
    assert calls["n"] == 1 and len(s["trajectories"]) == 1


@pytest.mark.slow
def test_cli_evaluate_with_the_simulator(tmp_path):
    from mvio.cli import evaluate as eval_cli

    parser = argparse.ArgumentParser(prog="mvio")
    sub = parser.add_subparsers(dest="command")
    eval_cli.register(sub)
    out = tmp_path / "cli"
    args = parser.parse_args(
        [
            "evaluate",
            "--run",
            "analytic",
            "--out",
            str(out),
            "--n-trajectories",
            "2",
            "--duration-s",
            "2",
            "--rates-hz",
            "30",
            "--flow-resolutions",
            "8",
            "--flow-segment-s",
            "1",
            "--outdoor-terrain-amplitude-m",
            "0",  # flat: rays cast onto the terrain made this test 87 s instead of 14 s
            "--no-progress",
        ]
    )
    assert args.func(args) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["terrain"]["outdoor"]["flat"] and s["config"]["outdoor_terrain_amplitude_m"] == 0
    assert [r["environment"] for r in s["trajectories"]] == ["indoor", "outdoor"]
    assert s["config"]["signals"] == "simulator"
    for rec in s["trajectories"]:
        m = rec["methods"]
        assert set(m) == {"ours_30hz", "encoders", "encoders_imu", "encoders_imu_realistic"}
        # simulated signals through the whole chain: the decoded speed follows the
        # reference (a wrong sign or a time shift would decorrelate it) and the trajectory
        # stays within 10 % of the path length of the reference (2.3 % and 6.6 % measured)
        with np.load(out / "cache" / f"{rec['id']}_plot.npz") as z:
            v_ref = np.interp(z["speed_t"], z["ref_t"], z["ref_v"])
            assert np.corrcoef(z["speed_v"], v_ref)[0, 1] > 0.8
        ours = m["ours_30hz"]
        assert ours["ate_unaligned_m"] < 0.1 * ours["ref_length_m"]
        # every ATE in the summary is evo's on the TUM files written
        tum = out / "tum" / rec["id"]
        for name, v in m.items():
            for align, key in ((True, "ate_aligned_m"), (False, "ate_unaligned_m")):
                evo = _evo_ape(tum / "reference.tum", tum / f"{name}.tum", align)
                assert evo == pytest.approx(v[key], rel=1e-6, abs=1e-9), (rec["id"], name, key)
    # everything under --out
    assert {p.name for p in out.iterdir()} == {
        ".lock",  # the output-folder lock (common.io.lock_output_dir)
        "cache",
        "plots",
        "tum",
        "summary.json",
        "table3.md",
        "table3_unaligned.md",
        "table4.md",
    }
    with pytest.raises(ev.EvaluationError, match="run folder not found"):
        resolve_run(tmp_path / "missing")


def test_table_cells_show_sample_spread_and_never_a_fake_zero():
    assert ev._mean_std([1.0, 2.0, 3.0]) == "2.00 ± 1.00"  # sample std (ddof 1)
    assert ev._mean_std([0.153]) == "0.15 (1 run)"
    assert ev._mean_std([None, float("nan")]) == "n/a"


def test_from_scale_splits_trajectories_7_to_5_and_overrides_the_gate():
    split = {
        n: (c.n_indoor, c.n_outdoor)
        for n in (1, 2, 5, 12)
        for c in [EvalConfig.from_scale("tiny", n_trajectories=n)]
    }
    assert split == {1: (1, 0), 2: (1, 1), 5: (3, 2), 12: (7, 5)}
    with pytest.raises(ev.EvaluationError, match="--n-trajectories must be >= 1, got 0"):
        EvalConfig.from_scale("tiny", n_trajectories=0)
    base = EvalConfig.from_scale("tiny")
    c = EvalConfig.from_scale("tiny", max_sigma_m_s=0.2, median_kernel=5)
    assert (c.gate.max_sigma_m_s, c.gate.median_kernel) == (0.2, 5)
    assert c.gate == dataclasses.replace(base.gate, max_sigma_m_s=0.2, median_kernel=5)


def _head(traj, n):
    """The first n samples of a trajectory, extra columns included."""
    from optics.trajectory import Trajectory

    cols = [a[:n] for a in (traj.t_s, traj.x_m, traj.y_m, traj.yaw_rad, traj.h_m)]
    return Trajectory(*cols, {k: v[:n] for k, v in traj.extra.items()}, traj.source)


@pytest.mark.slow
def test_outdoor_runs_rest_on_their_terrain_and_indoor_runs_on_flat_ground():
    from codesign.synth import SynthSettings, chassis_attitude
    from optics.masks import FIXED_GABOR, Mask
    from optics.terrain import chassis_on_terrain

    cfg = _cfg(duration_s=1.5)
    specs = {s.scenario.environment: s for s in ev.suite(cfg)}
    h = 0.06
    indoor = ev.make_trajectory(specs["indoor"], cfg, h)
    assert chassis_attitude(indoor) is None
    assert ev.trajectory_terrain(specs["indoor"], cfg, h) is None
    outdoor = ev.make_trajectory(specs["outdoor"], cfg, h)
    field = ev.trajectory_terrain(specs["outdoor"], cfg, h)
    assert (field.amplitude_m, field.wavelength_m) == (1e-3, 0.05)
    att = chassis_attitude(outdoor)
    s = SynthSettings()
    _, ref = chassis_on_terrain(
        field, outdoor.x_m, outdoor.y_m, outdoor.yaw_rad, h, 0.0, s.wheelbase_m, s.track_m
    )
    np.testing.assert_allclose(att, ref, atol=1e-12)  # pitch and roll from the wheels
    # the static start rests at the first pose: its attitude held, its speeds zero
    n0 = int(round(specs["outdoor"].scenario.static_s * 1000))
    assert np.array_equal(att[:n0], np.broadcast_to(att[n0], (n0, 2)))
    assert not outdoor.extra["v_fwd"][:n0].any()
    # the simulated outdoor signals see that ground (120 samples: the rays cost)
    mask, geo = Mask(FIXED_GABOR), ev.SensorGeometry()
    short = _head(outdoor, 120)
    ground = ev.heldout_ground(1, 1.0)
    sc = dataclasses.replace(specs["outdoor"].scenario, lighting_change=0.0)
    on = ev.simulator_signals(short, sc, mask, geo, 3, ground, field)
    flat = ev.simulator_signals(
        _head(
            ev.make_trajectory(
                specs["outdoor"], dataclasses.replace(cfg, outdoor_terrain_amplitude_m=0.0), h
            ),
            120,
        ),
        sc,
        mask,
        geo,
        3,
        ground,
    )
    assert np.abs(on - flat).max() > 10 * 175e-6  # far beyond the read noise
    # no terrain: the outdoor run is the flat one
    flat_cfg = dataclasses.replace(cfg, outdoor_terrain_amplitude_m=0.0)
    assert chassis_attitude(ev.make_trajectory(specs["outdoor"], flat_cfg, h)) is None
    with pytest.raises(ev.EvaluationError, match=r"terrain_amplitude_m must lie in .*-0.001"):
        _cfg(outdoor_terrain_amplitude_m=-1e-3)
    with pytest.raises(ev.EvaluationError, match=r"slope"):
        _cfg(outdoor_terrain_amplitude_m=0.01, outdoor_terrain_wavelength_m=0.01)
