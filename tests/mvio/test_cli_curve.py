"""``mvio curve`` at the command line: bad requests are one named error, ``--plan`` trains
nothing."""

from __future__ import annotations

import contextlib
import io

import pytest

from mvio.cli import main


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:  # argparse's own errors
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


BASE = ["curve", "--config", "tiny", "--no-progress"]
CASES = {
    "windows-0": (["--windows", "0"], "got 0"),
    "windows-too-many": (["--windows", "8,17"], "17 training windows asked for"),
    "windows-not-int": (
        ["--windows", "8,x"],
        "--windows: expected comma-separated integers, got 'x' in '8,x'",
    ),
    "unknown-schedule": (["--windows", "8", "--schedules", "base,slow"], "unknown schedule 'slow'"),
    "override-unknown-key": (
        ["--windows", "8", "--schedules", "x", "--overrides", "{d}/bad_key.toml"],
        "lrr",
    ),
    "override-data-table": (
        ["--windows", "8", "--schedules", "x", "--overrides", "{d}/data.toml"],
        "changes 'data'",
    ),
    "override-file-missing": (
        ["--windows", "8", "--overrides", "{d}/missing.toml"],
        "missing.toml",
    ),
    "noise-scale-1": (["--windows", "8", "--noise-scales", "1"], "got 1.0"),
    "noise-scale-word": (["--windows", "8", "--noise-scales", "low"], "got 'low' in 'low'"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_curve_requests_give_a_named_error_and_write_nothing(name, tmp_path):
    (tmp_path / "bad_key.toml").write_text("[x.train]\nlrr = 1e-3\n")
    (tmp_path / "data.toml").write_text("[x.data]\nn_train_windows = 4\n")
    extra, needle = CASES[name]
    out = tmp_path / "out"
    rc, _, err = run_cli(BASE + ["--out", out] + [a.format(d=tmp_path) for a in extra])
    assert rc == 2, (name, err)
    # one line, argparse's own refusals (a malformed list) too: no usage block above it
    assert err.count("\n") == 1 and err.startswith("mvio curve: error: "), err
    assert needle in err, (name, err)
    assert not out.exists()


def test_plan_lists_the_runs_and_their_steps_and_trains_nothing(tmp_path):
    (tmp_path / "sets.toml").write_text("[slow.train]\nlr = 1e-4\nepochs = 3\n")
    out = tmp_path / "out"
    argv = ["--out", out, "--windows", "16,4,8", "--schedules", "base,slow"]
    argv += ["--overrides", tmp_path / "sets.toml", "--noise-scales", "0.1", "--plan"]
    rc, stdout, err = run_cli(BASE + argv)
    assert rc == 0, err
    lines = stdout.splitlines()
    # tiny: batch 8, 2 epochs (slow: 3): steps = epochs x ceil(N / 8)
    want = {"base-n4": 2, "base-n8": 2, "base-n16": 4, "slow-n4": 3, "slow-n8": 3}
    want |= {"slow-n16": 6, "base-n16-noise0.1": 4}
    got = {ln.split()[0]: int(ln.split()[3]) for ln in lines[2:-1]}
    assert got == want
    assert all(ln.split()[4] == "new" for ln in lines[2:-1])
    assert lines[-1] == f"total {sum(want.values())} steps; {sum(want.values())} in runs not done"
    assert not out.exists()
