"""mvio diagnose: the error budget's fit recovers injected errors, its drifts are the closed
forms, its terms add up to the measured drift, and bad inputs give one-line errors."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math

import numpy as np
import pytest

from mvio import diagnose as dg
from mvio.cli import main
from mvio.evaluation import resolve_run


def run_cli(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


# ------------------------------------------------------------------------------ the fit
def _synthetic(n=6000, seed=1, k=(1.05, 0.97), a=0.004, b=0.95, c_yaw=-0.012, sigma=0.03):
    rng = np.random.default_rng(seed)
    v = rng.uniform(-0.15, 0.4, n)
    tex = rng.integers(0, 2, n)
    regs = {
        "height": rng.normal(0, 0.02, n),
        "attitude": np.zeros(n),
        "accel": rng.normal(0, 0.2, n),
        "abs_accel": np.abs(rng.normal(0, 0.2, n)),
        "abs_yaw_rate": rng.uniform(0, 1.0, n),
    }
    kt = np.asarray(k)[tex]
    v_hat = kt * v + a + (b - 1) * v + c_yaw * regs["abs_yaw_rate"] + rng.normal(0, sigma, n)
    return v_hat, v, tex, regs


def test_the_fit_recovers_texture_scales_speed_bias_and_a_regressor():
    k, a, b, c_yaw = (1.05, 0.97), 0.004, 0.95, -0.012
    v_hat, v, tex, regs = _synthetic(k=k, a=a, b=b, c_yaw=c_yaw)
    m = dg.fit_error_model(v_hat, v, tex, regs, ["carpet", "tiles"])
    # each texture's own scale: its injected factor on top of the common b - 1
    assert m.k_tex == pytest.approx([k[0] + b - 1, k[1] + b - 1], abs=0.004)
    assert m.k_tex[0] - m.k_tex[1] == pytest.approx(0.08, abs=0.005)
    # the common scale is the textures' mean weighted by sum v^2
    w = np.array([np.sum(v[tex == t] ** 2) for t in (0, 1)])
    assert m.b == pytest.approx(np.dot(w, m.k_tex) / w.sum(), rel=1e-12)
    assert m.b == pytest.approx(np.dot(w, k) / w.sum() + b - 1, abs=0.003)
    # the regressors are centred: their mean effect is in a
    assert m.a == pytest.approx(a + c_yaw * regs["abs_yaw_rate"].mean(), abs=0.002)
    assert m.slopes["abs_yaw_rate"] == pytest.approx(c_yaw, abs=0.003)
    for name in ("height", "accel", "abs_accel"):
        assert abs(m.slopes[name]) < 4 * m.se[name] + 1e-9, name
    assert "attitude" in m.dropped  # constant: no column
    assert m.rest_rms == pytest.approx(0.03, rel=0.05) and abs(m.rest_mean) < 1e-12
    # the raw per-texture ratio sum(v_hat v)/sum(v^2) carries a's share
    t0 = tex == 0
    assert m.k_tex_raw[0] == pytest.approx(np.sum(v_hat[t0] * v[t0]) / np.sum(v[t0] ** 2))
    # the terms add up to the error
    terms = dg.decompose(v_hat, v, tex, regs, m)
    assert set(terms) == set(dg.DECODER_TERMS)
    np.testing.assert_allclose(sum(terms.values()), v_hat - v, atol=1e-12)
    np.testing.assert_allclose(terms["offset"] + terms["scale"], m.a + (m.b - 1) * v)
    np.testing.assert_allclose(terms["offset"], m.a)
    np.testing.assert_allclose(terms["texture"], (np.asarray(m.k_tex)[tex] - m.b) * v)
    assert np.sqrt(np.mean(terms["rest"] ** 2)) == pytest.approx(0.03, rel=0.05)


def test_regression_to_the_mean_shows_as_b_below_one():
    rng = np.random.default_rng(3)
    v = rng.uniform(0, 0.4, 2000)
    v_hat = 0.2 + 0.5 * (v - 0.2) + rng.normal(0, 0.01, v.size)  # pulled to the mean 0.2
    m = dg.fit_error_model(v_hat, v, np.zeros(v.size, int), {}, ["only"])
    assert m.b == pytest.approx(0.5, abs=0.01) and m.a == pytest.approx(0.1, abs=0.005)
    assert m.plain_b == pytest.approx(m.b) and m.k_tex_spread == 0.0
    assert set(m.dropped) == set(dg.REGRESSORS)


def test_the_fit_refuses_bad_input():
    with pytest.raises(dg.DiagnoseError, match="equal 1-D"):
        dg.fit_error_model(np.zeros(3), np.zeros(4), np.zeros(3, int), {}, ["a"])
    with pytest.raises(dg.DiagnoseError, match="no moving estimate"):
        dg.fit_error_model(np.zeros(9), np.zeros(9), np.zeros(9, int), {}, ["a"])
    with pytest.raises(dg.DiagnoseError, match="texture labels"):
        dg.fit_error_model(np.ones(9), np.ones(9), np.full(9, 2), {}, ["a", "b"])


# ----------------------------------------------------------------------------- regressors
def test_series_regressors_of_known_motion_and_windows_as_one_series():
    fs, T, span = 1000.0, 1000, 100
    t = np.arange(3000) / fs
    v = 0.1 + 0.2 * t  # 0.2 m/s^2
    yaw = 0.5 * t  # 0.5 rad/s
    h = np.full(t.size, 0.066)  # 10 % above h_nom
    att = np.stack([np.full(t.size, 0.03), np.full(t.size, 0.04)], -1)
    end = np.array([999, 1999, 2999])
    target, r = dg.series_regressors(
        v, yaw, h, att, end, window=T, span=span, h_nom_m=0.06, fs_hz=fs
    )
    np.testing.assert_allclose(target, [v[e - span + 1 : e + 1].mean() for e in end])
    np.testing.assert_allclose(r["accel"], 0.2, rtol=1e-6)
    np.testing.assert_allclose(r["abs_accel"], 0.2, rtol=1e-6)
    np.testing.assert_allclose(r["abs_yaw_rate"], 0.5, rtol=1e-6)
    np.testing.assert_allclose(r["height"], 0.1, rtol=1e-9)
    np.testing.assert_allclose(r["attitude"], 0.05, rtol=1e-9)
    # separate windows concatenated: each window's values as if it were alone, although the
    # joins jump (the speed and yaw restart)
    w = np.concatenate([v[:T], v[:T][::-1], v[:T]])
    y = np.concatenate([yaw[:T], yaw[:T] + 7.0, yaw[:T]])
    _, rw = dg.series_regressors(w, y, h, None, end, window=T, span=span, h_nom_m=0.06, fs_hz=fs)
    np.testing.assert_allclose(rw["accel"], [0.2, -0.2, 0.2], rtol=1e-6)
    np.testing.assert_allclose(rw["abs_accel"], 0.2, rtol=1e-6)
    np.testing.assert_allclose(rw["abs_yaw_rate"], 0.5, rtol=1e-6)
    np.testing.assert_allclose(rw["attitude"], 0.0)


def test_span_majority_labels():
    lab = np.array([0, 0, 1, 1, 1, 2, 2, 2, 2, 0])  # [0, 4): 0, 0, 1, 1
    assert dg.span_majority(lab, [4, 9, 3], 5, 3).tolist() == [1, 2, 0]  # tie: lower


# -------------------------------------------------------------------------------- drifts
def _straight(T=60.0, yaw0=0.7):
    tg = np.arange(0.0, T + 1e-9, 0.005)
    return dg.Fusion(tg, np.zeros(tg.size), 0.0, yaw0, 0.0, T)


def test_a_scale_error_drifts_by_its_closed_form():
    T, v0, k = 60.0, 0.3, 1.05
    f = _straight(T)
    t = np.arange(0.0, T, 1 / 30)
    e = (k - 1) * v0 * np.ones(t.size)
    p = dg.endpoint_displacement(t, e, f)
    np.testing.assert_allclose(p, (k - 1) * v0 * T * np.array([np.cos(0.7), np.sin(0.7)]))
    d = dg.term_drifts({"speed": p}, {"speed": dg.held_integral(t, e, 0.0, T)}, v0 * T)
    assert d["speed"]["drift_alone_pct"] == pytest.approx(100 * abs(k - 1), rel=1e-9)
    assert d["speed"]["odometer_pct"] == pytest.approx(100 * (k - 1), rel=1e-9)
    assert d["total"]["share_pct"] == pytest.approx(100 * abs(k - 1), rel=1e-9)


def test_zero_mean_white_noise_drifts_within_its_bound():
    T, v0, sigma, dt = 60.0, 0.3, 0.05, 1 / 30
    f = _straight(T)
    t = np.arange(0.0, T, dt)
    e = np.random.default_rng(5).normal(0, sigma, t.size)
    e -= e.mean()  # zero-mean, as the model's rest is
    L = v0 * T
    d = dg.term_drifts({"rest": dg.endpoint_displacement(t, e, f)}, {}, L)
    bound = 100 * sigma * math.sqrt(dt * T) / L
    assert d["rest"]["drift_alone_pct"] < bound  # zero-mean: far inside even this bound
    e2 = np.random.default_rng(5).normal(0, sigma, t.size)  # white, not made zero-mean
    d2 = dg.term_drifts({"rest": dg.endpoint_displacement(t, e2, f)}, {}, L)
    assert d2["rest"]["drift_alone_pct"] < 4 * bound
    # far below the 5 % of a 5 % scale error over the same drive
    assert 4 * bound < 0.4 * 5.0


def test_correlation_time_of_white_and_of_smoothed_noise():
    rng = np.random.default_rng(2)
    dt = 1 / 30
    white = rng.normal(0, 1, 20000)
    assert dg.correlation_time_s(white, dt) == pytest.approx(dt, rel=0.3)
    smooth = np.convolve(white, np.ones(30) / 30, mode="same")  # a 1 s moving mean
    assert dg.correlation_time_s(smooth, dt) == pytest.approx(1.0, rel=0.2)


def test_the_shares_add_up_to_the_total_drift():
    rng = np.random.default_rng(0)
    vecs = {f"t{i}": rng.normal(0, 0.1, 2) for i in range(5)}
    d = dg.term_drifts(vecs, {}, 10.0)
    total = np.hypot(*sum(vecs.values()))
    assert sum(d[n]["share_pct"] for n in vecs) == pytest.approx(10 * total, rel=1e-12)
    with pytest.raises(dg.DiagnoseError, match="does not move"):
        dg.term_drifts(vecs, {}, 0.0)


# ------------------------------------------------------------------- the suite, end to end
class _Scaled:
    """A decoder with a known speed error: the analytical decoder's speed times k plus a."""

    def __init__(self, inner, k, a):
        self.inner, self.k, self.a = inner, k, a
        self.window_samples = inner.window_samples

    def predict(self, windows):
        sp, lv = self.inner.predict(windows)
        return self.k * np.asarray(sp) + self.a, lv


def _settings(**kw):
    base = dict(scenarios=("indoor",), duration_s=8.0, signals="toy")
    base.update(kw)
    return dg.DiagnoseSettings(**base)


@pytest.mark.slow
def test_on_the_suite_the_terms_add_up_and_an_injected_scale_dominates(tmp_path):
    exact = resolve_run("analytic")
    run = dataclasses.replace(exact, decoder=_Scaled(exact.decoder, 1.06, 0.0))
    r = dg.run_diagnose(run, tmp_path / "d", _settings(), command="test", progress=False)
    t = r["trajectories"]
    assert r["test_windows"] is None  # analytical: no test split
    assert t["model"]["b"] == pytest.approx(1.06, abs=0.01)
    mean = t["mean"]
    assert set(mean) == {*dg.TRAJECTORY_TERMS, "total"}
    # the endpoint error splits exactly into the terms
    assert mean["total"]["share_pct"] == pytest.approx(t["measured_drift_pct"], abs=1e-6)
    assert sum(mean[n]["share_pct"] for n in dg.TRAJECTORY_TERMS) == pytest.approx(
        t["measured_drift_pct"], abs=1e-6
    )
    rec = t["per_trajectory"][0]
    assert rec["decoder_error_sum_check_m"] < 1e-9
    # the injected 6 % scale is the largest term, near its closed form on this path
    order = sorted(dg.TRAJECTORY_TERMS, key=lambda n: -mean[n]["drift_alone_pct"])
    assert order[0] == "scale", order
    assert 3.0 < mean["scale"]["drift_alone_pct"] < 6.5
    assert mean["offset"]["drift_alone_pct"] < 0.5
    sb = t["speed_bias"]
    assert sb["share_pct"] == pytest.approx(
        mean["offset"]["share_pct"] + mean["scale"]["share_pct"]
    )
    assert abs(mean["texture"]["drift_alone_pct"]) < 0.5
    # the files
    d = tmp_path / "d"
    for f in ("budget.md", "budget.json", "v_hat_vs_v.png", "texture_scale.png", "drift_terms.png"):
        assert (d / f).is_file(), f
    assert json.loads((d / "budget.json").read_text())["provenance"]["command"] == "test"
    md = (d / "budget.md").read_text()
    assert "The speed-dependent bias a + (b - 1) v" in md
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and "% of path)" not in ln]
    assert rows[0].startswith("| common scale (b - 1) v"), rows[:2]
    assert "\\|acceleration\\|" in md  # a cell's bars escaped: the table keeps its columns
    for key in ("machine", "date", "config_hash", "decoder_sha256"):
        assert r["provenance"][key]


@pytest.mark.slow
def test_an_exact_decoder_leaves_the_heading_and_the_hold_indoors_and_out(tmp_path):
    s = _settings(scenarios=("indoor", "outdoor"), duration_s=6.0)
    r = dg.run_diagnose(resolve_run("analytic"), tmp_path / "d", s, command="t", progress=False)
    t = r["trajectories"]
    assert t["ids"] == ["indoor_00", "outdoor_00"]
    assert t["model"]["b"] == pytest.approx(1.0, abs=0.01)
    assert "attitude" in t["model"]["slopes"]  # the outdoor chassis pitches and rolls
    mean = t["mean"]
    # toy signals do not depend on the texture: its term is the fit's noise
    assert mean["scale"]["drift_alone_pct"] < 0.5 and mean["texture"]["drift_alone_pct"] < 0.3
    for rec in t["per_trajectory"]:  # per trajectory too, the shares add up
        assert rec["terms"]["total"]["share_pct"] == pytest.approx(
            rec["measured_drift_pct"], abs=1e-6
        )


# ------------------------------------------------------------------------- a trained run
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    o = tmp_path_factory.mktemp("diag") / "run"
    rc, _, err = run_cli(["train", "--config", "tiny", "--out", o, "--no-progress"])
    assert rc == 0, err
    return o


@pytest.mark.slow
def test_the_test_windows_are_the_runs_own(tiny_run):
    run = resolve_run(tiny_run)
    d = dg.test_window_data(run, None, progress=False)
    metrics = json.loads((tiny_run / "metrics.json").read_text())
    rmse = float(np.sqrt(np.mean((d["v_hat"] - d["v"]) ** 2)))
    assert rmse == pytest.approx(metrics["test"]["rmse_m_s"], rel=1e-5)
    assert d["own_windows"] and d["v"].size == metrics["test"]["n"]
    split = json.loads((tiny_run / "split.json").read_text())
    assert d["textures"] == split["textures"]["test"]
    assert d["trajectories"] == split["trajectories"]["test"]
    np.testing.assert_allclose(d["target_check"], d["v"], atol=1e-9)
    assert set(d["tex"].tolist()) <= set(range(len(d["textures"])))


@pytest.mark.slow
def test_cli_on_a_trained_run(tiny_run, tmp_path):
    o = tmp_path / "budget"
    argv = ["diagnose", "--run", tiny_run, "--out", o, "--scenarios", "indoor"]
    argv += ["--duration-s", "4", "--signals", "toy", "--test-windows", "24", "--no-progress"]
    rc, out, err = run_cli(argv)
    assert rc == 0, err
    assert "measured drift" in out
    r = json.loads((o / "budget.json").read_text())
    w = r["test_windows"]
    assert w["n"] == 24 and "drawn from the same split" in w["windows_note"]
    assert len(w["model"]["textures"]) == len(w["textures"])
    assert r["provenance"]["config_hash"] != "n/a (analytical decoder)"
    assert "## 1. The run's held-out test windows" in (o / "budget.md").read_text()


# ----------------------------------------------------------------------------- bad input
def test_a_run_folder_that_does_not_exist_is_named(tmp_path):
    missing = tmp_path / "no_such_run"
    rc, _, err = run_cli(["diagnose", "--run", missing, "--out", tmp_path / "o"])
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and str(missing) in err, err
    assert not (tmp_path / "o").exists()


def test_an_out_folder_under_a_file_is_named(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    rc, _, err = run_cli(["diagnose", "--run", "analytic", "--out", f / "out"])
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and str(f) in err, err
    rc, _, err = run_cli(["diagnose", "--run", "analytic", "--out", f])
    assert rc == 2 and str(f) in err and len(err.strip().splitlines()) == 1


def test_bad_scenarios_are_refused_before_anything_runs(tmp_path):
    rc, _, err = run_cli(
        ["diagnose", "--run", "analytic", "--out", tmp_path / "o", "--scenarios", "moon"]
    )
    assert rc == 2 and "moon" in err and not (tmp_path / "o").exists()
