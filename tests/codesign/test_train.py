import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from codesign import data as D
from codesign.checkpoint import load_checkpoint
from codesign.config import load_config
from codesign.model import CodesignModel, build_mask
from codesign.run import load_run_decoder
from codesign.run_folder import TrainError
from codesign.tcn import TCN, gaussian_nll
from codesign.train import train
from optics.masks import MaskParams


@pytest.fixture(scope="module")
def cfg():
    return load_config("tiny")


@pytest.fixture(scope="module")
def run(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    res = train(cfg, out, progress=False)
    return out, res


def test_mask_parameters_get_gradients_through_the_simulator(cfg):
    ds = D.build_dataset(cfg, splits=("val",))
    mask = build_mask(cfg)
    prep = D.prepare_windows(ds.windows["val"], mask, cfg)
    model = CodesignModel(TCN(cfg.tcn, input_scale=50.0, speed_scale=0.4), mask, cfg)
    speed, logvar = model(prep.views([0, 1, 2]), None, torch.Generator().manual_seed(0))
    loss = gaussian_nll(speed, logvar, ds.windows["val"].target[:3].float(), 0.4)
    loss.backward()
    for name in ("raw_xi0", "raw_sigma", "raw_alpha"):
        g = getattr(mask, name).grad
        assert g is not None and torch.isfinite(g) and g.abs() > 0, name


@pytest.mark.slow
def test_run_folder_layout_and_masks_move(run, cfg):
    out, res = run
    for f in (
        "config.toml",
        "split.json",
        "mask_params.toml",
        "checkpoint.pt",
        "log.csv",
        "metrics.json",
    ):
        assert (out / f).is_file(), f
    assert any((out / "tb").iterdir())
    resolved = load_config(out / "config.toml")
    assert resolved.geometry == cfg.geometry
    assert "h_nom_m" in (out / "config.toml").read_text()
    m = json.loads((out / "metrics.json").read_text())
    assert m["test"]["n"] == cfg.data.n_test_windows and m["test"]["rmse_m_s"] > 0
    learned = MaskParams.load(out / "mask_params.toml")
    assert learned.kind == "gabor"
    assert abs(learned.xi0 - 6.0) > 1e-3 or abs(learned.sigma - 1.0) > 1e-3
    split = json.loads((out / "split.json").read_text())
    assert set(split["textures"]) == {"train", "val", "test"}
    rows = (out / "log.csv").read_text().splitlines()
    assert rows[0].startswith("step,epoch,loss,rmse")
    assert len(rows) - 1 == res.steps  # log_every = 1 in tiny
    ck = load_checkpoint(out / "checkpoint.pt")  # weights_only=True
    assert ck["step"] == res.steps and isinstance(ck["config"], str)
    assert isinstance(ck["rng"]["torch"], torch.Tensor)


@pytest.mark.slow
def test_inference_api(run, cfg):
    out, _ = run
    dec = load_run_decoder(out)
    w = np.random.default_rng(0).standard_normal((5, 2, 1000)) * 0.01
    speed, logvar = dec.predict(w)
    assert speed.shape == (5,) and logvar.shape == (5,)
    assert speed.dtype == np.float64 and np.all(np.isfinite(logvar))
    s2, _ = dec.predict(w + 3.0)  # zero-mean per window: offsets do not matter
    assert np.allclose(speed, s2, atol=1e-5)
    with pytest.raises(ValueError, match="1000 samples"):
        dec.predict(w[:, :, :500])
    assert dec.mask_params is not None and dec.geometry.h_nom_m == cfg.geometry.h_nom_m


@pytest.mark.slow
def test_resume_after_interruption_is_bit_identical(run, cfg, tmp_path):
    # also: the same seed reproduces the same run (two independent runs end identical)
    out_full, res_full = run
    part = tmp_path / "part"
    r1 = train(cfg, part, stop_after_steps=1, progress=False)
    assert r1.steps == 1 and not (part / "metrics.json").exists()
    with pytest.raises(TrainError, match="--resume"):
        train(cfg, part, progress=False)
    r2 = train(cfg, part, resume=True, progress=False)
    assert r2.steps == res_full.steps
    a = load_checkpoint(out_full / "checkpoint.pt")
    b = load_checkpoint(part / "checkpoint.pt")
    for key in ("model", "mask"):
        assert a[key].keys() == b[key].keys()
        for k in a[key]:
            assert torch.equal(a[key][k], b[key][k]), (key, k)
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    for i in sa:
        assert torch.equal(sa[i]["exp_avg"], sb[i]["exp_avg"])
    ma = json.loads((out_full / "metrics.json").read_text())
    mb = json.loads((part / "metrics.json").read_text())
    assert ma["test"] == mb["test"]
    assert len((part / "log.csv").read_text().splitlines()) == res_full.steps + 1


@pytest.mark.slow
def test_cli_train_resume(tmp_path):
    from mvio.cli import main

    out = tmp_path / "cli"
    assert (
        main(
            [
                "train",
                "--config",
                "tiny",
                "--out",
                str(out),
                "--no-progress",
                "--epochs",
                "1",
                "--stop-after",
                "1",
            ]
        )
        == 0
    )
    assert main(["train", "--config", "tiny", "--out", str(out), "--resume", "--no-progress"]) == 0
    assert json.loads((out / "metrics.json").read_text())["steps"] == 2


@pytest.mark.slow
def test_ddp_two_cpu_processes_stay_in_sync(tmp_path):
    torchrun = Path(sys.executable).parent / "torchrun"
    if not torchrun.exists():
        torchrun = shutil.which("torchrun")
    out = tmp_path / "ddp"
    cmd = [
        str(torchrun),
        "--standalone",
        "--nproc_per_node=2",
        "-m",
        "mvio.cli",
        "train",
        "--config",
        "tiny",
        "--out",
        str(out),
        "--no-progress",
        "--epochs",
        "1",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=170)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.count("run folder:") == 1, p.stdout  # rank 0 reports, once
    m = json.loads((out / "metrics.json").read_text())
    assert m["world_size"] == 2
    fps = m["ddp"]["rank_fingerprints"]
    assert len(fps) == 2 and fps[0] == fps[1] and m["ddp"]["in_sync"]
    mp = MaskParams.load(out / "mask_params.toml")
    assert abs(mp.xi0 - 6.0) > 1e-4


def test_bf16_step_keeps_the_mask_gradients(cfg):
    """bf16 autocast covers only the TCN's blocks: the mask part stays float64 / float32 and
    its gradients agree with the fp32 path's. Measured here: cosine similarity 0.99, norm
    difference 20 %, less than one other electronics-noise draw changes them (40 %)."""
    import copy

    ds = D.build_dataset(cfg, splits=("val",))
    mask = build_mask(cfg)
    prep = D.prepare_windows(ds.windows["val"], mask, cfg)
    tcn = TCN(cfg.tcn, input_scale=50.0, speed_scale=0.4)
    grads = {}
    for precision in ("fp32", "bf16"):
        t = copy.deepcopy(tcn)
        t.precision = precision
        m = copy.deepcopy(mask)
        model = CodesignModel(t, m, cfg)
        torch.manual_seed(3)
        speed, logvar = model(prep.views([0, 1, 2, 3]), None, torch.Generator().manual_seed(0))
        assert speed.dtype == logvar.dtype == torch.float32
        gaussian_nll(speed, logvar, ds.windows["val"].target[:4].float(), 0.4).backward()
        grads[precision] = torch.stack([m.raw_xi0.grad, m.raw_sigma.grad, m.raw_alpha.grad])
    g32, g16 = grads["fp32"], grads["bf16"]
    assert g32.dtype == g16.dtype == torch.float64
    assert torch.nn.functional.cosine_similarity(g16, g32, dim=0) > 0.95
    assert (g16 - g32).norm() < 0.3 * g32.norm()


def test_automatic_threads_leave_busy_cores_alone(capsys, monkeypatch):
    import codesign.threads as T
    from codesign.threads import configure_threads

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    cores = len(os.sched_getaffinity(0))
    before = torch.get_num_threads()
    try:
        assert configure_threads(0, load=0.0) == cores == torch.get_num_threads()
        assert "warning" not in capsys.readouterr().out
        if cores > 1:
            assert configure_threads(0, load=float(cores) + 3) == 1 == torch.get_num_threads()
            out = capsys.readouterr().out
            assert "warning: other processes keep" in out and f"of {cores} cores busy" in out
            # the automatic choice probes the other processes' busy cores
            monkeypatch.setattr(T, "other_busy_cores", lambda: (cores - 1.0, "probe"))
            assert configure_threads(0) == 1
            assert "(probe)" in capsys.readouterr().out
        assert configure_threads(3, load=99.0) == 3  # an explicit count is obeyed

        def no_probe():
            raise AssertionError("probed on one core")

        monkeypatch.setattr(T, "other_busy_cores", no_probe)
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        # OMP_NUM_THREADS caps the choice; one core: nothing to probe or warn about
        assert configure_threads(0) == 1 and configure_threads(0, load=5.0) == 1
        assert capsys.readouterr().out == ""
    finally:
        torch.set_num_threads(before)


@pytest.mark.slow
def test_read_log_gives_every_column_of_log_csv(run):
    import csv
    import math

    from codesign.run_folder import LOG_FIELDS, read_log

    out, res = run
    log = read_log(out)
    with open(out / "log.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(log) == len(rows) == res.steps
    for k in LOG_FIELDS:
        want = [float(r[k]) if r[k] != "" else math.nan for r in rows]
        assert np.array_equal(log.columns[k], want, equal_nan=True), k
    steps, val = log.validation()  # the end-of-epoch rows, exactly as written
    assert steps.tolist() == [int(r["step"]) for r in rows if r["val_rmse"]]
    assert val.tolist() == [float(r["val_rmse"]) for r in rows if r["val_rmse"]]
    m = json.loads((out / "metrics.json").read_text())
    assert val[-1] == m["val"]["rmse_m_s"]  # the last epoch's validation is the final model's


@pytest.mark.slow
def test_read_log_names_the_file_and_the_bad_cell(run, tmp_path):
    from codesign.run_folder import read_log

    with pytest.raises(TrainError, match="no training log at .*log.csv"):
        read_log(tmp_path)
    text = (run[0] / "log.csv").read_text().splitlines()
    (tmp_path / "log.csv").write_text("step,loss\n1,0.5\n")
    with pytest.raises(TrainError, match="not a training log: header \\['step', 'loss'\\]"):
        read_log(tmp_path)
    cells = text[2].split(",")
    cells[3] = "oops"
    (tmp_path / "log.csv").write_text("\n".join([text[0], text[1], ",".join(cells)]) + "\n")
    with pytest.raises(TrainError, match="line 3: rmse = 'oops' is not a number"):
        read_log(tmp_path)


@pytest.mark.slow
def test_resume_refuses_windows_other_than_the_checkpoints(cfg, tmp_path):
    part = tmp_path / "part"
    ds = D.build_dataset(cfg)
    train(cfg, part, dataset=ds, stop_after_steps=1, progress=False)
    other = D.build_dataset(cfg.with_section("data", seed=cfg.data_seed + 1))
    with pytest.raises(TrainError, match="not the ones this run was trained on"):
        train(cfg, part, resume=True, dataset=other, progress=False)
    assert not (part / "metrics.json").exists()
    r = train(cfg, part, resume=True, dataset=ds, progress=False)  # its own windows: continues
    assert r.steps == 4 and (part / "metrics.json").exists()


@pytest.mark.parametrize(
    ("cores", "busy", "threads", "warns"),
    [
        (2, 0.0, 2, False),
        (2, 0.4, 2, False),  # a short blip of another process: both cores
        (2, 1.2, 1, True),
        (2, 1.9, 1, True),
        (2, 7.0, 1, True),
        (4, 1.6, 2, True),
        (4, 0.3, 4, False),
        (1, 3.0, 1, False),  # one core: no choice, nothing to warn about
    ],
)
def test_automatic_thread_count_from_the_busy_cores(cores, busy, threads, warns):
    from codesign.threads import auto_threads

    n, warning = auto_threads(cores, busy, "sampled")
    assert n == threads and (warning is not None) == warns
    if warns:
        assert f"{busy:.1f} of {cores} cores busy (sampled)" in warning
        assert f"training with {threads} thread(s)" in warning


_STAT0 = """cpu  300 0 100 500 10 0 0 7 3 0
cpu0 100 0 50 250 5 0 0 0 0 0
cpu1 200 0 50 250 5 0 0 7 3 0
intr 12345 0 0
ctxt 999
"""
# 25 ticks later per CPU: cpu0 fully busy (user 20, system 3, irq 1, softirq 1); cpu1 idle
# 5 and stolen 20 (the hypervisor's, not this machine's processes), its 9 guest ticks
# already counted in user
_STAT1 = """cpu  320 0 103 505 10 1 1 27 12 0
cpu0 120 0 53 250 5 1 1 0 0 0
cpu1 200 0 50 255 5 0 0 27 12 0
"""


def test_busy_cores_from_two_proc_stat_samples():
    from codesign.threads import busy_cores, cpu_times

    # cpu0: busy 150 of 405 ticks; cpu1: busy 250 of 512 (steal 7 in the total, guest 3 not)
    assert cpu_times(_STAT0) == (400, 917, 2)
    assert cpu_times(_STAT0, {1}) == (250, 512, 1)
    assert busy_cores(cpu_times(_STAT0), cpu_times(_STAT1)) == pytest.approx(1.0)
    assert busy_cores(cpu_times(_STAT0, {0}), cpu_times(_STAT1, {0})) == pytest.approx(1.0)
    assert busy_cores(cpu_times(_STAT0, {1}), cpu_times(_STAT1, {1})) == 0.0
    assert busy_cores(cpu_times(_STAT0), cpu_times(_STAT0)) == 0.0  # no tick elapsed
    with pytest.raises(ValueError, match="no per-CPU lines"):
        cpu_times(_STAT0, {5})


def test_without_proc_stat_the_load_average_is_the_fallback(monkeypatch, tmp_path):
    import codesign.threads as T

    monkeypatch.setattr(T, "PROC_STAT", tmp_path / "no-proc-stat")
    monkeypatch.setattr(T.os, "getloadavg", lambda: (5.0, 5.0, 5.0))
    busy, source = T.other_busy_cores()
    assert source == "1-min load average"
    assert busy == pytest.approx(T.other_load(), abs=0.05) and 0.0 <= busy <= 5.0
