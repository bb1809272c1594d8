"""The one trained-run loader (codesign.run.load_run) and its users: evaluation, mask tools.

The fixture run is written by the training side's own writers (config, checkpoint, masks)
from a freshly initialised TCN, with masks that differ from the Fixed Gabor (xi0 = 4.2,
sigma = 0.8): evaluation must simulate those, not (6, 1, 1).
"""

import dataclasses
import json
import pickle
import re
import shutil

import numpy as np
import pytest
import torch

from codesign.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from codesign.config import load_config
from codesign.model import build_mask
from codesign.run import RunLoadError, fab_speed_decoder, load_run, mask_params_sha256
from codesign.tcn import TCN
from common.io import atomic_write_text
from mvio import evaluation as ev
from mvio.cli import main as mvio
from mvio.evaluation import EvalConfig, resolve_run, run_evaluation
from odometry.signal_proc import GateSettings
from optics.masks import FIXED_GABOR, MaskParams

XI0, SIGMA = 4.2, 0.8


def _write_checkpoint(run, cfg, seed):
    torch.manual_seed(seed)
    tcn = TCN(cfg.tcn, input_scale=50.0, speed_scale=0.4)
    mask = build_mask(cfg)
    state = {
        "format": 1,
        "step": 0,
        "model": tcn.state_dict(),
        "mask": mask.state_dict(),
        "config": cfg.dumps(),
        "split": "{}",
    }
    save_checkpoint(run / "checkpoint.pt", state)
    mask.to_params().save(run / "mask_params.toml")


def _make_run(run, seed=0):
    cfg = load_config("tiny").with_section("mask", xi0=XI0, sigma=SIGMA, learnable=False)
    cfg = cfg.resolved()
    run.mkdir(parents=True)
    cfg.save(run / "config.toml")
    split = {"textures": {"train": [], "val": [], "test": []}, "trajectories": {}}
    atomic_write_text(run / "split.json", json.dumps(split))
    _write_checkpoint(run, cfg, seed)
    return run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return _make_run(tmp_path_factory.mktemp("loader") / "run")


def _copy(run_dir, tmp_path, name="run"):
    dst = tmp_path / name
    shutil.copytree(run_dir, dst)
    return dst


def _eval_cfg(**kw):
    base = dict(
        n_indoor=1,
        n_outdoor=0,
        duration_s=1.5,
        rates=(15,),
        flow_resolutions=(),
        n_flow=0,
        signals="toy",
        gate=GateSettings(max_sigma_m_s=None),
    )
    base.update(kw)
    return EvalConfig(**base)


# ------------------------------------------------------------------------------ loader
def test_load_run_gives_the_runs_own_masks_weights_and_hashes(run_dir):
    r = load_run(run_dir)
    assert r.masks.kind == "gabor"
    assert r.masks.xi0 == pytest.approx(XI0, rel=1e-9) and r.masks.sigma == pytest.approx(SIGMA)
    assert float(r.mask().xi0) == pytest.approx(XI0, rel=1e-9)
    assert not any(p.requires_grad for p in r.mask().parameters())
    assert r.geometry.h_nom_m == 0.06 and r.config.name == "tiny"
    assert set(r.split["textures"]) == {"train", "val", "test"}
    import hashlib

    assert (
        r.checkpoint_sha256 == hashlib.sha256((run_dir / "checkpoint.pt").read_bytes()).hexdigest()
    )
    assert r.masks_sha256 == mask_params_sha256(MaskParams.load(run_dir / "mask_params.toml"))
    assert r.masks_sha256 != mask_params_sha256(FIXED_GABOR)
    # the decoder holds the checkpoint's weights
    sd = load_checkpoint(run_dir / "checkpoint.pt")["model"]
    for k, v in r.decoder.tcn.state_dict().items():
        assert torch.equal(v, sd[k]), k


def _break(run, what):
    ck = run / "checkpoint.pt"
    if what == "no mask_params.toml":
        (run / "mask_params.toml").unlink()
        return run / "mask_params.toml"
    if what == "no config.toml":
        (run / "config.toml").unlink()
        return run / "config.toml"
    if what == "no split.json":
        (run / "split.json").unlink()
        return run / "split.json"
    if what == "no checkpoint.pt":
        ck.unlink()
        return ck
    if what == "truncated checkpoint":
        ck.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
        return ck
    if what == "random-bytes checkpoint":
        ck.write_bytes(np.random.default_rng(0).bytes(4096))
        return ck
    if what == "foreign torch file":
        torch.save({"weights": torch.zeros(3)}, ck)
        return ck
    if what == "pickle with code":
        ck.write_bytes(pickle.dumps(np.random.default_rng))  # weights_only refuses it
        return ck
    if what == "weights of another TCN":
        st = load_checkpoint(ck)
        tcn_cfg = dataclasses.replace(load_config("tiny").tcn, channels=(4,) * 9)
        st["model"] = TCN(tcn_cfg).state_dict()
        save_checkpoint(ck, st)
        return ck
    if what == "masks of another training":
        MaskParams(xi0=5.0, sigma=SIGMA).save(run / "mask_params.toml")
        return run / "mask_params.toml"
    if what == "invalid config.toml":
        (run / "config.toml").write_text("[tcn\nchannels = 3\n")
        return run / "config.toml"
    raise AssertionError(what)


BROKEN = (
    "no mask_params.toml",
    "no config.toml",
    "no split.json",
    "no checkpoint.pt",
    "truncated checkpoint",
    "random-bytes checkpoint",
    "foreign torch file",
    "pickle with code",
    "weights of another TCN",
    "masks of another training",
    "invalid config.toml",
)


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")  # the 'pickle with code' case
@pytest.mark.parametrize("what", BROKEN)
def test_each_missing_or_damaged_piece_is_an_error_naming_its_file(run_dir, tmp_path, what):
    run = _copy(run_dir, tmp_path)
    bad = _break(run, what)
    with pytest.raises(RunLoadError) as e:
        load_run(run)
    assert str(bad) in str(e.value)
    # evaluation goes through the same loader, with the same message
    with pytest.raises(ev.EvaluationError, match=re.escape(str(bad))):
        resolve_run(run)


def test_not_a_run_folder(tmp_path):
    with pytest.raises(RunLoadError, match="run folder not found"):
        load_run(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RunLoadError, match="not a training run folder"):
        load_run(tmp_path / "empty")


@pytest.mark.parametrize("what", ["truncated checkpoint", "random-bytes checkpoint", "foreign"])
def test_load_checkpoint_names_the_bad_file(run_dir, tmp_path, what):
    ck = tmp_path / "checkpoint.pt"
    data = (run_dir / "checkpoint.pt").read_bytes()
    if what == "truncated checkpoint":
        ck.write_bytes(data[:1000])
    elif what == "random-bytes checkpoint":
        ck.write_bytes(np.random.default_rng(1).bytes(1000))
    else:
        torch.save([torch.ones(2)], ck)
    with pytest.raises(CheckpointError, match=re.escape(repr(str(ck)))) as e:
        load_checkpoint(ck)
    assert isinstance(e.value, ValueError)  # the CLI reports it as an error line
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "none.pt")


def test_cli_reports_a_damaged_checkpoint_without_traceback(run_dir, tmp_path, capsys):
    run = _copy(run_dir, tmp_path)
    bad = _break(run, "truncated checkpoint")
    rc = mvio(["evaluate", "--run", str(run), "--out", str(tmp_path / "ev"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and str(bad) in err and "Traceback" not in err


# -------------------------------------------------------------------------- evaluation
def _ground_frequency(traj, det):
    """Cycles per metre of the quadrature signal: least-squares slope of the phase
    increments against the distance increments (a reversal turns both)."""
    z = (det[:, 0] - det[:, 1]) + 1j * (det[:, 2] - det[:, 3])
    dph = np.diff(np.unwrap(np.angle(z - z.mean())))
    v = traj.body_speed()[0]
    dd = 0.5 * (v[1:] + v[:-1]) * np.diff(traj.t_s)
    return abs(np.sum(dph * dd) / np.sum(dd * dd)) / (2 * np.pi)


@pytest.mark.slow
def test_evaluation_simulates_the_runs_masks(run_dir, tmp_path, monkeypatch):
    run = resolve_run(run_dir)
    seen = []
    real = ev.toy_signals

    def spy(traj, scenario, mask, geometry, seed, **kw):
        det = real(traj, scenario, mask, geometry, seed, **kw)
        seen.append((float(mask.xi0), float(mask.sigma), _ground_frequency(traj, det), geometry))
        return det

    monkeypatch.setattr(ev, "toy_signals", spy)
    s = run_evaluation(_eval_cfg(), run, tmp_path / "ev", progress=False)
    assert s["masks"]["kind"] == "gabor"
    assert s["masks"]["xi0"] == pytest.approx(XI0) and s["masks"]["sigma"] == pytest.approx(SIGMA)
    on_disk = json.loads((tmp_path / "ev" / "summary.json").read_text())
    assert on_disk["masks"] == s["masks"] and on_disk["decoder_sha256"] == run.decoder_sha256
    ((xi0, sigma, f_cpm, geo),) = seen
    assert (xi0, sigma) == pytest.approx((XI0, SIGMA))
    # the signal's spatial frequency is the run's xi0 on the ground, not the Fixed Gabor's 6
    assert f_cpm == pytest.approx(geo.ground_frequency_cpm(XI0, geo.h_nom_m), rel=0.02)
    assert geo.ground_frequency_cpm(6.0, geo.h_nom_m) > 1.3 * f_cpm
    for table in ("table3.md", "table4.md"):
        text = (tmp_path / "ev" / table).read_text()
        assert f"xi0 = {XI0:.4f}" in text and f"sigma = {SIGMA:.4f}" in text


@pytest.mark.slow
def test_the_optics_simulator_gets_the_runs_masks(run_dir, tmp_path, monkeypatch):
    # the same on the simulator path: the mask handed to simulate() is the run's
    import optics.simulator as sim

    run = resolve_run(run_dir)
    seen = []
    real = sim.simulate

    def spy(traj, ground, mask, *a, **k):
        seen.append((float(mask.xi0), float(mask.sigma)))
        return real(traj, ground, mask, *a, **k)

    monkeypatch.setattr(sim, "simulate", spy)
    cfg = _eval_cfg(signals="simulator", duration_s=1.2)
    s = run_evaluation(cfg, run, tmp_path / "ev", progress=False)
    assert seen == [pytest.approx((XI0, SIGMA))]
    assert s["config"]["signals"] == "simulator" and s["masks"]["xi0"] == pytest.approx(XI0)


@pytest.mark.slow
def test_cache_keys_follow_content_not_the_folder_name(run_dir, tmp_path, monkeypatch):
    run = _copy(run_dir, tmp_path)
    out = tmp_path / "ev"
    cfg = _eval_cfg()
    s1 = run_evaluation(cfg, resolve_run(run), out, progress=False)
    with np.load(out / "cache" / "indoor_00_pred.npz") as z:
        speed1 = z["speed"]
    key1 = s1["trajectories"][0]["cache_key"]
    # the same content under another folder name: reused
    moved = run.rename(tmp_path / "renamed")
    s2 = run_evaluation(cfg, resolve_run(moved), out, progress=False)
    assert s2["reused_from_cache"] == 1 and s2["trajectories"][0]["cache_key"] == key1
    # a retrained run in the same folder (other weights, same masks): recomputed
    cfg_run = load_config(moved / "config.toml")
    _write_checkpoint(moved, cfg_run, seed=1)
    calls = []
    real = ev.evaluate_trajectory
    monkeypatch.setattr(ev, "evaluate_trajectory", lambda *a, **k: calls.append(1) or real(*a, **k))
    s3 = run_evaluation(cfg, resolve_run(moved), out, progress=False)
    assert calls == [1] and s3["reused_from_cache"] == 0
    assert s3["trajectories"][0]["cache_key"] != key1
    with np.load(out / "cache" / "indoor_00_pred.npz") as z:
        assert not np.allclose(z["speed"], speed1)  # the new weights' predictions
    # other masks with the same weights: another key too
    other = resolve_run(moved)
    from dataclasses import replace

    assert (
        ev._cache_key(cfg, replace(other, masks_sha256="0" * 64), ev.suite(cfg)[0])
        != (s3["trajectories"][0]["cache_key"])
    )


# ----------------------------------------------------------------------- mask tools
def _printed(text, label):
    m = re.search(label, text)
    assert m, text
    return float(m.group(1))


@pytest.mark.slow
def test_check_mask_run_uses_the_runs_decoder(run_dir, capsys):
    from mask_fab.export import Design, make_layout
    from mask_fab.montecarlo import run_monte_carlo, simulate_pairs
    from mask_fab.process import load_process
    from mask_fab.signal import Perturbation

    rc = mvio(["check-mask", "--run", str(run_dir), "--process", "inkjet", "--mc-samples", "2"])
    out = capsys.readouterr().out
    assert rc == 0 and "no trained decoder given" not in out
    assert f"TCN of {run_dir}" in out
    mean = _printed(out, r"speed RMSE ([0-9.]+) m/s \(95")
    nominal = _printed(out, r"vs ([0-9.]+) m/s unperturbed")
    # the same numbers from the run's own TCN, computed here
    r = load_run(run_dir)
    layout = make_layout(Design(r.masks, r.geometry, "run"), load_process("inkjet"))
    mc = run_monte_carlo(layout, n=2, seed=0, decoder=fab_speed_decoder(r.decoder))
    assert mean == pytest.approx(mc.speed_rmse_mean, abs=1e-5)
    speeds = np.random.default_rng(1).uniform(-0.4, 0.4, 8)  # run_monte_carlo's draw
    sc, ss = simulate_pairs(layout, Perturbation(), speeds, seed=2)
    est, _ = r.decoder.predict(np.stack([sc, ss], 1))
    assert nominal == pytest.approx(np.sqrt(np.mean((est - speeds) ** 2)), abs=1e-5)


@pytest.mark.slow
def test_export_mask_run_prints_the_runs_masks_with_its_decoder(run_dir, tmp_path, capsys):
    out = tmp_path / "m.svg"
    argv = ["export-mask", "--run", str(run_dir), "--process", "inkjet", "--out", str(out)]
    rc = mvio([*argv, "--mc-samples", "1", "--h-nom-m", "0.05"])
    text = capsys.readouterr().out
    assert rc == 0 and out.exists()
    assert "speed RMSE" in text and f"TCN of {run_dir}" in text
    from mask_fab.export import read_artwork_design

    d = read_artwork_design(out)
    assert d.params.xi0 == pytest.approx(XI0) and d.params.sigma == pytest.approx(SIGMA)
    assert d.geometry.h_nom_m == 0.05  # the run's geometry, with the override
    # --run decodes with the run's own TCN: another decoder is refused, by name
    rc = mvio([*argv, "--decoder", "analytic"])
    assert rc == 2 and "--decoder" in capsys.readouterr().err
