"""mvio simulate-log: a recording through a run's masks that mvio odometry reads, and
--run NAME taking a shipped model wherever a run folder is taken."""

import numpy as np
import pytest

from codesign.shipped import shipped_model_names
from mvio.cli import build_parser, main
from odometry.logs import load_log


def test_simulate_log_writes_a_log_odometry_reads(tmp_path, capsys):
    out = tmp_path / "rec.npz"
    rc = main(
        ["simulate-log", "--run", "paper-tcn", "--out", str(out), "--duration-s", "1.3",
         "--static-s", "1", "--speed-m-s", "0.5"]
    )  # fmt: skip
    assert rc == 0 and "paper-tcn" in capsys.readouterr().out
    log = load_log(out)
    assert log.detectors_v.shape[1] == 4 and log.daq_rate_hz == pytest.approx(41_600.0)
    assert log.meta["static_s"] == 1.0
    assert np.isclose(log.t_s[-1], 1.3, atol=1e-3)


def test_simulate_log_refuses_a_rest_longer_than_the_log(tmp_path, capsys):
    rc = main(["simulate-log", "--run", "paper-tcn", "--out", str(tmp_path / "r.npz"),
               "--duration-s", "1", "--static-s", "2"])  # fmt: skip
    assert rc == 2 and "--static-s" in capsys.readouterr().err
    assert not (tmp_path / "r.npz").exists()


def test_an_unknown_run_name_lists_the_shipped_models(tmp_path, capsys):
    rc = main(["simulate-log", "--run", "no-such", "--out", str(tmp_path / "r.npz")])
    assert rc == 2 and "paper-tcn" in capsys.readouterr().err


@pytest.mark.parametrize(
    "cmd", ["evaluate", "odometry", "diagnose", "check-mask", "export-mask", "export-decoder",
            "simulate-log"]
)  # fmt: skip
def test_every_run_flag_lists_the_shipped_models(cmd):
    sub = next(
        a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction"
    ).choices[cmd]
    run = next(a for a in sub._actions if "--run" in a.option_strings)
    assert all(name in run.help for name in shipped_model_names())
