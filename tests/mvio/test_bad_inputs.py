"""Hostile inputs through the ``mvio`` command line, in-process: a clear one-line error naming
the file or value, exit code 2, no traceback, and nothing left that looks like a result.

The table covers every subcommand's edge checks (missing files, folders for files, binary and
malformed TOML, empty files, wrong extensions, negative / NaN / inf numbers, unknown names);
the tests below it cover what needs a run folder or a second process (locks, resume flags,
overwriting a result).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from codesign.checkpoint import load_checkpoint
from mvio.cli import is_input_error, main

ROOT = Path(__file__).resolve().parents[2]


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``mvio ARGV`` run in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:  # argparse's own errors
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("hostile")
    (d / "binary.toml").write_bytes(b"\xff\xfe\x00\x81 not text")
    (d / "malformed.toml").write_text("[mask]\nkind = 'gabor'\nxi0 = \n")
    (d / "empty.toml").write_text("")
    (d / "good_mask.toml").write_text("[mask]\nkind = 'gabor'\nxi0 = 6.0\nsigma = 1.0\n")
    (d / "nan_mask.toml").write_text("[mask]\nkind = 'gabor'\nxi0 = nan\n")
    (d / "unknown_table.toml").write_text("name = 'x'\n[no_such_table]\na = 1\n")
    (d / "not_an_image.png").write_text("this is not a PNG\n")
    (d / "short_rows.csv").write_text("t,x,y,yaw,h\n0,0,0\n")
    (d / "empty.csv").write_text("")
    (d / "a_folder").mkdir()
    (d / "a_file").write_text("x")
    return d


# name: (argv with {d} for the files folder and {o} for a fresh output path, text the message
# must contain: the offending file or value)
CASES = {
    "simulate-duration-0": (
        ["simulate", "--out", "{o}.npz", "--duration-s", "0"],
        "argument --duration-s: must be > 0, got '0'",
    ),
    "simulate-duration-neg": (["simulate", "--out", "{o}.npz", "--duration-s", "-2"], "'-2'"),
    "simulate-duration-nan": (["simulate", "--out", "{o}.npz", "--duration-s", "nan"], "'nan'"),
    "simulate-speed-inf": (["simulate", "--out", "{o}.npz", "--speed-m-s", "inf"], "--speed-m-s"),
    "simulate-h-nom-0": (["simulate", "--out", "{o}.npz", "--h-nom-m", "0"], "--h-nom-m"),
    "simulate-texture-scale-neg": (
        ["simulate", "--out", "{o}.npz", "--texture-scale-m-per-px", "-1e-3"],
        "--texture-scale-m-per-px",
    ),
    "simulate-unknown-texture": (
        ["simulate", "--out", "{o}.npz", "--texture", "no_such_texture"],
        "no_such_texture",
    ),
    "simulate-png-not-image": (
        ["simulate", "--out", "{o}.npz", "--texture", "{d}/not_an_image.png"],
        "not_an_image.png",
    ),
    "simulate-mask-binary": (
        ["simulate", "--out", "{o}.npz", "--mask-params", "{d}/binary.toml"],
        "binary.toml",
    ),
    "simulate-mask-malformed": (
        ["simulate", "--out", "{o}.npz", "--mask-params", "{d}/malformed.toml"],
        "line 3",
    ),
    "simulate-mask-empty": (
        ["simulate", "--out", "{o}.npz", "--mask-params", "{d}/empty.toml"],
        "empty.toml",
    ),
    "simulate-mask-nan": (
        ["simulate", "--out", "{o}.npz", "--mask-params", "{d}/nan_mask.toml"],
        "nan",
    ),
    "simulate-mask-folder": (
        ["simulate", "--out", "{o}.npz", "--mask-params", "{d}/a_folder"],
        "a_folder",
    ),
    "simulate-trajectory-missing": (
        ["simulate", "--out", "{o}.npz", "--trajectory", "{d}/missing.csv"],
        "missing.csv",
    ),
    "simulate-trajectory-short-rows": (
        ["simulate", "--out", "{o}.npz", "--trajectory", "{d}/short_rows.csv"],
        "short_rows.csv",
    ),
    "simulate-trajectory-empty": (
        ["simulate", "--out", "{o}.npz", "--trajectory", "{d}/empty.csv"],
        "empty.csv",
    ),
    "simulate-out-is-folder": (
        ["simulate", "--out", "{d}/a_folder", "--duration-s", "0.01"],
        "a_folder",
    ),
    "simulate-calibration-binary": (
        ["simulate", "--out", "{o}.npz", "--calibration", "{d}/binary.toml"],
        "binary.toml",
    ),
    "simulate-device-bogus": (["simulate", "--out", "{o}.npz", "--device", "bogus"], "bogus"),
    "train-config-binary": (["train", "--config", "{d}/binary.toml", "--out", "{o}"], "binary"),
    "train-config-malformed": (
        ["train", "--config", "{d}/malformed.toml", "--out", "{o}"],
        "line 3",
    ),
    "train-config-empty": (["train", "--config", "{d}/empty.toml", "--out", "{o}"], "empty"),
    "train-config-folder": (["train", "--config", "{d}/a_folder", "--out", "{o}"], "a_folder"),
    "train-config-unknown-name": (["train", "--config", "no_such_cfg", "--out", "{o}"], "no_such"),
    "train-config-unknown-table": (
        ["train", "--config", "{d}/unknown_table.toml", "--out", "{o}"],
        "no_such_table",
    ),
    "train-stop-after-neg": (
        ["train", "--config", "tiny", "--out", "{o}", "--stop-after", "-1"],
        "--stop-after",
    ),
    "train-stop-after-0": (
        ["train", "--config", "tiny", "--out", "{o}", "--stop-after", "0"],
        "--stop-after",
    ),
    "train-epochs-0": (["train", "--config", "tiny", "--out", "{o}", "--epochs", "0"], "--epochs"),
    "train-size-factor-nan": (
        ["train", "--config", "tiny", "--out", "{o}", "--size-factor", "nan"],
        "argument --size-factor: must be finite, got 'nan'",
    ),
    "train-no-config": (["train", "--out", "{o}"], "--config"),
    "train-resume-nothing": (["train", "--out", "{o}", "--resume"], "checkpoint.pt"),
    "train-out-is-file": (["train", "--config", "tiny", "--out", "{d}/a_file"], "a_file"),
    "train-calibration-missing": (
        ["train", "--config", "tiny", "--out", "{o}", "--calibration", "{d}/nope.toml"],
        "nope.toml",
    ),
    "ablate-unknown-variant": (
        ["ablate", "--config", "tiny", "--out", "{o}", "--variants", "bogus"],
        "bogus",
    ),
    "evaluate-run-missing": (["evaluate", "--run", "{d}/no_run", "--out", "{o}"], "no_run"),
    "evaluate-duration-neg": (
        ["evaluate", "--run", "analytic", "--out", "{o}", "--duration-s", "-1"],
        "--duration-s",
    ),
    "evaluate-median-even": (
        ["evaluate", "--run", "analytic", "--out", "{o}", "--median", "4"],
        "4",
    ),
    "evaluate-rates-unknown": (
        ["evaluate", "--run", "analytic", "--out", "{o}", "--rates-hz", "7"],
        "7",
    ),
    "check-mask-binary": (["check-mask", "{d}/binary.toml"], "binary.toml"),
    "check-mask-missing": (["check-mask", "{d}/missing.toml"], "missing.toml"),
    "check-mask-decoder-no-module": (
        ["check-mask", "{d}/good_mask.toml", "--decoder", "no_such_mod:fn"],
        "no_such_mod",
    ),
    "check-mask-decoder-no-function": (
        ["check-mask", "{d}/good_mask.toml", "--decoder", "json:no_such_fn"],
        "no_such_fn",
    ),
    "check-mask-process-binary": (
        ["check-mask", "{d}/good_mask.toml", "--process", "{d}/binary.toml"],
        "binary.toml",
    ),
    "check-mask-process-malformed": (
        ["check-mask", "{d}/good_mask.toml", "--process", "{d}/malformed.toml"],
        "malformed.toml",
    ),
    "check-mask-mc-samples-0": (
        ["check-mask", "{d}/good_mask.toml", "--mc-samples", "0"],
        "--mc-samples",
    ),
    "export-mask-wrong-extension": (
        ["export-mask", "--params", "{d}/good_mask.toml", "--out", "{o}.xyz"],
        ".xyz",
    ),
    "render-pose-short": (["render", "--pose", "1,2", "--out", "{o}"], "1,2"),
    "render-spp-neg": (["render", "--pose", "0,0,0,0.06", "--out", "{o}", "--spp", "-5"], "-5"),
    "calibrate-unknown-light": (["calibrate", "--out", "{o}", "--lights", "moon"], "moon"),
    "calibrate-mask-binary": (
        ["calibrate", "--out", "{o}", "--mask-params", "{d}/binary.toml"],
        "binary.toml",
    ),
    "demo-out-is-file": (["demo", "--out", "{d}/a_file", "--scale", "smoke"], "a_file"),
}

# what a finished job leaves: none of it may exist after a refused one
RESULT_FILES = (
    "metrics.json",
    "checkpoint.pt",
    "config.toml",
    "summary.json",
    "table3.md",
    "calibration.toml",
    "signals.npz",
    "render.toml",
    "report.md",
)


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_input_gives_a_named_error(name, files, tmp_path):
    argv, needle = CASES[name]
    o = tmp_path / "out"
    argv = [a.format(d=files, o=o) for a in argv]
    rc, _, err = run_cli(argv)
    assert rc == 2, (name, rc, err)
    assert "Traceback" not in err, err
    assert needle in err, (name, err)
    assert err.startswith("mvio ") or "usage:" in err, err
    for p in (o, Path(f"{o}.npz"), Path(f"{o}.xyz")):
        assert not p.is_file(), p
        if p.is_dir():
            left = {q.name for q in p.rglob("*")}
            assert not left & set(RESULT_FILES), (name, left)


def test_a_bug_keeps_its_traceback(monkeypatch):
    # an exception that is not about the input (a library's ValueError, a KeyError) is not
    # hidden behind a one-line message
    import numpy as np

    try:
        np.zeros(3).reshape(2)
    except ValueError as e:
        library_error = e
    assert not is_input_error(library_error)
    assert not is_input_error(KeyError("x"))
    from codesign.config import ConfigError
    from common.io import OutputInUseError

    assert is_input_error(ConfigError("bad")) and is_input_error(OutputInUseError("busy"))
    assert is_input_error(FileNotFoundError(2, "No such file", "x.toml"))

    import mvio.cli.simulate

    def boom(args):
        raise KeyError("a genuine bug")

    monkeypatch.setattr(mvio.cli.simulate, "run_simulate", boom)
    with pytest.raises(KeyError, match="genuine bug"):
        main(["simulate", "--out", "unused.npz"])


# ---------------------------------------------------------------- output-folder locks

HOLDER = """
import sys, time
from common.io import lock_output_dir
with lock_output_dir(sys.argv[1]):
    print("locked", flush=True)
    sys.stdin.readline()
"""


@contextlib.contextmanager
def lock_held_by_other_process(folder: Path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("RANK", None)
    p = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(folder)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        assert p.stdout.readline().strip() == "locked"
        yield p
    finally:
        if p.poll() is None:
            p.stdin.write("\n")
            p.stdin.flush()
        p.wait(timeout=30)


LOCKED_JOBS = {
    "train": ["train", "--config", "tiny", "--out", "{o}", "--no-progress"],
    "ablate": ["ablate", "--config", "tiny", "--out", "{o}", "--no-progress"],
    "curve": ["curve", "--config", "tiny", "--out", "{o}", "--windows", "8", "--no-progress"],
    "evaluate": ["evaluate", "--run", "analytic", "--out", "{o}", "--no-progress"],
    "odometry": ["odometry", "--run", "analytic", "--log", "{log}", "--out", "{o}"],
    "calibrate": ["calibrate", "--out", "{o}", "--scale", "tiny", "--no-progress"],
    "render": ["render", "--pose", "0,0,0,0.06", "--out", "{o}", "--spp", "32"],
    "demo": ["demo", "--out", "{o}", "--scale", "smoke", "--fresh"],
}


def _tiny_log(path: Path) -> Path:
    """A valid recording log (10 ms at rest), so that odometry's inputs pass their checks."""
    import numpy as np

    from odometry.logs import RecordingLog, save_log

    t = np.arange(10) * 1e-3
    return save_log(RecordingLog(t, np.ones((10, 4)), t, np.zeros(10)), path)


@pytest.mark.slow
def test_second_job_on_a_locked_folder_stops_and_touches_nothing(tmp_path):
    log = _tiny_log(tmp_path / "log.npz")
    o = tmp_path / "busy"
    o.mkdir()
    # a first job's files (demo --fresh would delete this folder's content)
    (o / "report.md").write_text("first run's report\n")
    (o / "metrics.json").write_text('{"first": true}\n')
    before = {p.name: p.read_bytes() for p in o.iterdir()}
    with lock_held_by_other_process(o) as holder:
        for job, argv in LOCKED_JOBS.items():
            rc, _, err = run_cli([a.format(o=o, log=log) for a in argv])
            assert rc == 2, (job, err)
            assert f"is in use by another mvio process (pid {holder.pid})" in err, (job, err)
            assert str(o) in err and "Traceback" not in err
        after = {p.name: p.read_bytes() for p in o.iterdir() if p.name != ".lock"}
        assert after == before
    # released with the holder: the folder can be locked again
    from common.io import lock_output_dir

    with lock_output_dir(o):
        pass


@pytest.mark.slow
def test_lock_is_reentrant_in_one_process_and_dies_with_its_holder(tmp_path):
    from common.io import OutputInUseError, lock_output_dir

    o = tmp_path / "run"
    with lock_output_dir(o), lock_output_dir(o), lock_output_dir(o / "sub"):
        pass  # demo -> ablate -> train: its own folder again, and sub-folders
    with lock_held_by_other_process(o) as holder:
        with pytest.raises(OutputInUseError, match=f"pid {holder.pid}"):
            with lock_output_dir(o):
                pass
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
        with lock_output_dir(o):  # no stale lock after SIGKILL
            pass


# ---------------------------------------------------------------- train: refuse, never lose


@pytest.mark.slow
def test_train_refuses_to_overwrite_a_result_without_a_checkpoint(tmp_path):
    o = tmp_path / "result"
    o.mkdir()
    (o / "metrics.json").write_text('{"test": {"rmse_m_s": 0.01}}\n')
    rc, _, err = run_cli(["train", "--config", "tiny", "--out", o, "--no-progress"])
    assert rc == 2 and "--overwrite" in err and "metrics.json" in err and "Traceback" not in err
    assert (o / "metrics.json").read_text() == '{"test": {"rmse_m_s": 0.01}}\n'
    assert not (o / "config.toml").exists()
    # asked for: the old result goes at once, never left beside a new, unfinished run
    argv = ["train", "--config", "tiny", "--out", o, "--no-progress", "--epochs", "1"]
    rc, _, err = run_cli([*argv, "--stop-after", "1", "--overwrite"])
    assert rc == 0, err
    assert not (o / "metrics.json").exists() and (o / "checkpoint.pt").is_file()


@pytest.fixture(scope="module")
def part_run(tmp_path_factory):
    """A tiny run stopped after 1 of its 2 steps (epochs 1)."""
    o = tmp_path_factory.mktemp("part") / "run"
    argv = ["train", "--config", "tiny", "--out", o, "--no-progress", "--epochs", "1"]
    rc, _, err = run_cli([*argv, "--stop-after", "1"])
    assert rc == 0, err
    return o


def _snapshot(o: Path) -> dict:
    return {p.name: p.read_bytes() for p in o.iterdir() if p.is_file() and p.name != ".lock"}


def test_train_onto_an_existing_run_is_refused_without_a_traceback(part_run):
    before = _snapshot(part_run)
    rc, _, err = run_cli(["train", "--config", "tiny", "--out", part_run, "--no-progress"])
    assert rc == 2 and "--resume" in err and str(part_run) in err and "Traceback" not in err
    assert _snapshot(part_run) == before


@pytest.mark.parametrize(
    "flags, named",
    [
        (["--seed", "99"], "--seed 99"),
        (["--epochs", "7"], "--epochs 7"),
        (["--size-factor", "2"], "--size-factor 2"),
        (["--light", "led"], "--light led"),
        (["--config", "quick"], "--config quick"),
        (["--device", "cuda:3"], "--device cuda:3"),
        (["--seed", "99", "--epochs", "7"], "--epochs 7"),
        (["--stop-after", "1"], "already at step 1"),
        (["--overwrite"], "--overwrite"),
    ],
)
def test_resume_refuses_flags_it_would_ignore(part_run, flags, named):
    before = _snapshot(part_run)
    argv = ["train", "--out", part_run, "--resume", "--no-progress", *flags]
    rc, _, err = run_cli(argv)
    assert rc == 2 and named in err and "Traceback" not in err, err
    assert _snapshot(part_run) == before


@pytest.mark.slow
def test_resume_keeps_total_wall_time_and_leaves_a_finished_run_alone(part_run, tmp_path):
    import shutil

    o = tmp_path / "run"
    shutil.copytree(part_run, o)
    (o / ".lock").unlink()
    w1 = float(load_checkpoint(o / "checkpoint.pt")["wall_s"])
    assert w1 > 0
    t0 = time.time()
    # the same config named again (as the run was started) is accepted
    rc, _, err = run_cli(["train", "--config", "tiny", "--out", o, "--resume", "--no-progress"])
    t_resume = time.time() - t0
    assert rc == 0, err
    m = json.loads((o / "metrics.json").read_text())
    assert m["steps"] == 2
    # the total over both invocations: more than this invocation alone took
    assert m["wall_s"] > t_resume and m["wall_s"] >= round(w1, 2)
    before = _snapshot(o)
    rc, out, err = run_cli(["train", "--out", o, "--resume", "--no-progress"])
    assert rc == 0 and "nothing to resume" in out, (out, err)
    assert _snapshot(o) == before  # metrics.json not re-evaluated or rewritten
    ck = load_checkpoint(o / "checkpoint.pt")
    assert isinstance(ck["wall_s"], float) and isinstance(ck["rng"]["torch"], torch.Tensor)


# ------------------------------------------------------------- damaged run folders


@pytest.mark.parametrize(
    "content", [b"", b"\x00" * 100, b"PK\x03\x04truncated"], ids=["empty", "zeros", "truncated"]
)
def test_damaged_checkpoint_is_named(part_run, tmp_path, content):
    import shutil

    o = tmp_path / "run"
    shutil.copytree(part_run, o)
    (o / "checkpoint.pt").write_bytes(content)
    rc, _, err = run_cli(["evaluate", "--run", o, "--out", tmp_path / "ev", "--no-progress"])
    assert rc == 2 and "checkpoint.pt" in err and "Traceback" not in err
    assert not (tmp_path / "ev" / "summary.json").exists()
    rc, _, err = run_cli(["train", "--out", o, "--resume", "--no-progress"])
    assert rc == 2 and "checkpoint.pt" in err and "Traceback" not in err
    assert (o / "checkpoint.pt").read_bytes() == content  # nothing overwritten


def test_evaluate_on_a_folder_that_is_not_a_run(files, tmp_path):
    rc, _, err = run_cli(["evaluate", "--run", files / "a_folder", "--out", tmp_path / "ev"])
    assert rc == 2 and "a_folder" in err and "Traceback" not in err
