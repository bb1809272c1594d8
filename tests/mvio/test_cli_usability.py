"""The ``mvio`` command line a new user meets: one flag name per meaning, units in the flag
names, a default and a unit in every option's help, commands listed in the order of the
work, and one-line errors that say what to do (nearest command or flag, shipped config
names, the new name of a renamed flag, no usage block, no lock left by a refused job, no
silently ignored flag). ``mvio simulate`` records its settings in the NPZ it writes."""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

import mvio.cli.train as train_cli
from codesign.config import shipped_configs
from mvio.cli import SUBCOMMAND_MODULES, build_parser, main
from mvio.cli.parsing import SWITCH_ACTIONS


def run_cli(argv: list) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``mvio ARGV`` run in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:  # argparse's own errors, --help
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def subparsers(parser: argparse.ArgumentParser | None = None) -> dict:
    parser = parser or build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


# ------------------------------------------------------------------ every option's help

# A unit statement: a physical unit as its own word, or what a count or number counts.
UNIT = re.compile(
    r"(?<![\w/^])(m|s|m/s|m/px|Hz|rad|deg|V per W/m\^2)(?![\w/^])"
    r"|\b(samples?|steps|windows|epochs|trajectories|runs|processes|pixels|estimates"
    r"|integers?|dimensionless)\b"
)
# Flag-name suffix -> the unit its help must state after a comma ("nominal height, m").
SUFFIX_UNITS = {
    "-m-per-px": "m/px",
    "-m-s": "m/s",
    "-hz": "Hz",
    "-rad": "rad",
    "-deg": "deg",
    "-m": "m",
    "-s": "s",
}
PHYSICAL = re.compile(r", (m/px|m/s|Hz|rad|deg|m|s)(?![\w/^])")


def _numeric(action: argparse.Action) -> bool:
    """An option whose value is a number or a list of numbers."""
    if action.type is None:
        return False
    try:
        v = action.type("1")
    except (argparse.ArgumentTypeError, ValueError, TypeError):
        return False
    if isinstance(v, tuple):
        return bool(v) and all(isinstance(x, int | float) for x in v)
    return isinstance(v, int | float) and not isinstance(v, bool)


def help_problems(parser: argparse.ArgumentParser) -> list[str]:
    """What the rule finds wrong with ``parser``'s options' help.

    The rule: every option (hidden ones, -h and --version aside) has help; it states its
    default (the word "default", which the formatter appends for a plain default value),
    unless it is required or a pure switch (store_true / store_false: off unless given, the
    help saying what giving it does; a --x/--no-x pair states its default like any option);
    (required: also one of a required group, as render's --pose / --trajectory);
    a numeric option states its unit or what it counts (UNIT); and a flag whose name ends in
    a unit suffix states that unit after a comma, while a numeric flag whose help states a
    physical unit that way carries it in its name (units in every name or in none).
    """
    bad = []
    fmt = parser._get_formatter()
    one_of = {a for g in parser._mutually_exclusive_groups if g.required for a in g._group_actions}
    for a in parser._actions:
        if a.help is argparse.SUPPRESS or isinstance(
            a, argparse._HelpAction | argparse._VersionAction
        ):
            continue
        name = a.option_strings[0] if a.option_strings else a.dest
        text = fmt._expand_help(a) if a.help else ""
        if not text:
            bad.append(f"{name}: no help")
            continue
        switch = isinstance(a, SWITCH_ACTIONS)
        if not (a.required or a in one_of or switch) and "default" not in text.lower():
            bad.append(f"{name}: no default in {text!r}")
        if _numeric(a) and not UNIT.search(text):
            bad.append(f"{name}: no unit in {text!r}")
        suffix = next((s for s in SUFFIX_UNITS if name.endswith(s)), None)
        if _numeric(a) and suffix is not None and f", {SUFFIX_UNITS[suffix]}" not in text:
            bad.append(f"{name}: named in {SUFFIX_UNITS[suffix]} but its help does not say so")
        if _numeric(a) and suffix is None and (m := PHYSICAL.search(text)):
            bad.append(f"{name}: in {m.group(1)} but the name does not say so")
    return bad


def test_every_option_states_its_default_and_unit():
    problems = [f"mvio {cmd} {p}" for cmd, sp in subparsers().items() for p in help_problems(sp)]
    assert problems == []


def test_the_help_rule_catches_a_missing_default_unit_or_unit_name():
    from mvio.cli.parsing import HelpFormatter

    p = argparse.ArgumentParser(formatter_class=HelpFormatter)
    p.add_argument("--speed", type=float, default=0.2, help="straight-run speed, m/s")
    p.add_argument("--gain", type=float, help="detector gain")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--plain", action="store_true", help="a switch")
    p.add_argument("--led", action=argparse.BooleanOptionalAction, default=False)
    p.add_argument("--rate-hz", type=float, default=30.0, help="update rate")
    assert help_problems(p) == [
        "--speed: in m/s but the name does not say so",
        "--gain: no default in 'detector gain'",
        "--gain: no unit in 'detector gain'",
        "--led: no help",
        "--rate-hz: no unit in 'update rate (default: 30)'",
        "--rate-hz: named in Hz but its help does not say so",
    ]


def test_the_formatter_appends_defaults_that_read_well():
    sp = subparsers()
    help_of = {
        cmd: {a.option_strings[0]: sp[cmd]._get_formatter()._expand_help(a) for a in
              sp[cmd]._actions if a.option_strings and a.help}
        for cmd in ("simulate", "render", "evaluate")
    }  # fmt: skip
    assert help_of["simulate"]["--h-nom-m"] == "nominal height, m (default: 0.06)"
    assert help_of["render"]["--led"] == "the LED shines (default: --no-led)"
    assert help_of["render"]["--shield"].endswith("is fitted (default: --shield)")
    assert help_of["render"]["--baffles"].endswith("(default: --no-baffles)")
    assert help_of["render"]["--volts-per-w-m2"].startswith("detector gain")
    # a preset's values, read from the presets themselves
    from mvio.evaluation import SCALES

    d = ", ".join(f"{k} {v['duration_s']:g}" for k, v in SCALES.items())
    assert help_of["evaluate"]["--duration-s"].endswith(f"(default: {d})")


# ---------------------------------------------------------------- names and their meaning


def test_scale_is_a_preset_everywhere_and_the_multiplier_is_size_factor():
    for cmd, sp in subparsers().items():
        opts = {o: a for a in sp._actions for o in a.option_strings}
        scale = opts.get("--scale")
        if scale is not None and scale.help is not argparse.SUPPRESS:
            assert scale.choices and all(isinstance(c, str) for c in scale.choices), cmd
            assert "preset" in scale.help, cmd
    for cmd in ("train", "ablate", "curve"):
        opts = {o: a for a in subparsers()[cmd]._actions for o in a.option_strings}
        assert opts["--size-factor"].type("0.5") == 0.5


def test_units_and_progress_are_spelled_one_way_in_every_subcommand():
    flags = {cmd: {o for a in sp._actions if a.help is not argparse.SUPPRESS
                   for o in a.option_strings} for cmd, sp in subparsers().items()}  # fmt: skip
    every = set().union(*flags.values())
    for old in ("--h-nom", "--duration", "--speed", "--rate", "--rates", "--max-sigma",
                "--quiet", "--pitch", "--roll", "--texture-scale"):  # fmt: skip
        assert old not in every, old
    for cmd in ("simulate", "render", "calibrate", "check-mask", "export-mask"):
        assert "--h-nom-m" in flags[cmd], cmd
    for cmd in ("calibrate", "train", "ablate", "curve", "evaluate"):
        assert "--no-progress" in flags[cmd], cmd


# cmd argv, the old flag with a value, its new name
RENAMED = [
    (["train", "--config", "tiny"], ["--scale", "0.5"], "--size-factor"),
    (["ablate", "--config", "tiny"], ["--scale", "0.5"], "--size-factor"),
    (["curve", "--config", "tiny", "--windows", "8"], ["--scale", "0.5"], "--size-factor"),
    (["simulate"], ["--h-nom", "0.05"], "--h-nom-m"),
    (["simulate"], ["--speed", "0.3"], "--speed-m-s"),
    (["simulate"], ["--duration", "1"], "--duration-s"),
    (["simulate"], ["--texture-scale", "1e-3"], "--texture-scale-m-per-px"),
    (["render", "--pose", "0,0,0,0.06"], ["--rate", "500"], "--rate-hz"),
    (["render", "--pose", "0,0,0,0.06"], ["--pitch", "0.1"], "--pitch-rad"),
    (["calibrate"], ["--quiet"], "--no-progress"),
    (["calibrate"], ["--h-nom", "0.05"], "--h-nom-m"),
    (["evaluate", "--run", "analytic"], ["--max-sigma", "0.1"], "--max-sigma-m-s"),
    (["evaluate", "--run", "analytic"], ["--rates", "30"], "--rates-hz"),
    (["odometry", "--run", "analytic", "--log", "x.npz"], ["--rate", "15"], "--rate-hz"),
]


@pytest.mark.parametrize("argv, old, new", RENAMED, ids=[f"{r[0][0]}{r[1][0]}" for r in RENAMED])
def test_an_old_spelling_fails_with_one_line_naming_the_new_flag(argv, old, new, tmp_path):
    out = tmp_path / "out"
    rc, _, err = run_cli([*argv, "--out", out, *old])
    assert rc == 2
    assert err.count("\n") == 1 and f"mvio {argv[0]}: error: {old[0]} is now {new}" in err, err
    assert not out.exists()


def test_the_old_multiplier_spelling_explains_both_meanings(tmp_path):
    rc, _, err = run_cli(["train", "--config", "tiny", "--out", tmp_path / "o", "--scale", "2"])
    assert rc == 2 and err == (
        "mvio train: error: --scale is now --size-factor (a multiplier of the config's data "
        "scale; --scale names a preset in demo, calibrate and evaluate) (see 'mvio train "
        "--help')\n"
    )
    # a preset's --scale refuses a number, naming the presets
    rc, _, err = run_cli(["demo", "--out", tmp_path / "d", "--scale", "2"])
    assert (
        rc == 2 and "argument --scale: invalid choice: '2' (choose from 'smoke', 'standard')" in err
    )


def test_no_abbreviation_is_silently_taken_for_a_flag(tmp_path):
    out = tmp_path / "o.npz"
    rc, _, err = run_cli(["simulate", "--out", out, "--dur", "0.1"])
    assert rc == 2 and err == (
        "mvio simulate: error: unrecognized arguments: --dur 0.1; did you mean "
        "'--duration-s'? (see 'mvio simulate --help')\n"
    )
    rc, _, err = run_cli(["train", "--config", "tiny", "--out", tmp_path / "t", "--size", "2"])
    assert rc == 2 and "unrecognized arguments: --size 2; did you mean '--size-factor'?" in err
    rc, _, err = run_cli(["simulate", "--out", out, "--durration-s", "0.1"])
    assert rc == 2 and "--durration-s 0.1; did you mean '--duration-s'?" in err
    assert not out.exists() and not (tmp_path / "t").exists()


# ------------------------------------------------------------------------ the top level


def test_top_level_help_lists_the_work_in_order_and_starts_with_demo():
    rc, out, _ = run_cli(["--help"])
    assert rc == 0
    names = set(subparsers())
    listed = [ln.split()[0] for ln in out.splitlines() if ln.startswith("    ") and ln.split()]
    listed = [n for n in listed if n in names]
    assert listed == [m.replace("_", "-") for m in SUBCOMMAND_MODULES]
    work = ["demo", "simulate", "render", "calibrate", "train", "ablate", "fixed-map", "curve",
            "evaluate", "odometry", "check-mask", "export-mask", "export-decoder"]  # fmt: skip
    assert [n for n in listed if n in work] == work
    assert "Start with 'mvio demo --out runs/demo'" in out


@pytest.mark.parametrize(
    "typo, nearest",
    [("simluate", "simulate"), ("odometri", "odometry"), ("chek-mask", "check-mask")],
)
def test_a_misspelled_command_names_the_nearest(typo, nearest):
    rc, _, err = run_cli([typo, "--out", "x"])
    assert rc == 2 and err == (
        f"mvio: error: unknown command {typo!r}; did you mean {nearest!r}? (see 'mvio --help')\n"
    )


def test_an_unknown_command_far_from_any_gets_no_guess():
    rc, _, err = run_cli(["xyzzy"])
    assert rc == 2 and err == "mvio: error: unknown command 'xyzzy' (see 'mvio --help')\n"


def test_a_misspelled_choice_names_the_nearest(tmp_path):
    rc, _, err = run_cli(
        ["render", "--pose", "0,0,0,0.06", "--out", tmp_path, "--terrain", "planr"]
    )
    assert rc == 2 and err.rstrip().endswith(
        "argument --terrain: invalid choice: 'planr' (choose from 'planar', 'undulating'); "
        "did you mean 'planar'? (see 'mvio render --help')"
    )


# ---------------------------------------------------------------------- one-line errors


@pytest.mark.parametrize("cmd", sorted(set(subparsers()) - {"check-mask"}))
def test_a_missing_required_flag_is_one_line(cmd):
    rc, _, err = run_cli([cmd])
    assert rc == 2
    assert err.count("\n") == 1 and "usage:" not in err, err
    assert err.startswith(f"mvio {cmd}: error: the following arguments are required: ")
    assert err.endswith(f" (see 'mvio {cmd} --help')\n")


def test_train_without_out_names_out():
    rc, _, err = run_cli(["train", "--config", "tiny"])
    assert rc == 2 and err == (
        "mvio train: error: the following arguments are required: --out (see 'mvio train --help')\n"
    )


def test_check_mask_names_itself_once(tmp_path):
    rc, _, err = run_cli(["check-mask"])
    assert rc == 2 and err == "mvio check-mask: error: give exactly one of FILE or --run RUN\n"
    f = tmp_path / "mask.xyz"
    f.write_text("x")
    rc, _, err = run_cli(["check-mask", f])
    assert rc == 2 and err.count("check-mask") == 1 and err.count("\n") == 1, err
    assert f"cannot tell what {str(f)!r} is" in err


# -------------------------------------------------------------------------- --config


def test_an_unknown_config_name_lists_the_shipped_ones(tmp_path):
    names = [p.stem for p in shipped_configs()]
    assert {"decoder", "paper-sim", "quick", "robot", "study", "tiny"} <= set(names)
    out = tmp_path / "o"
    rc, _, err = run_cli(["train", "--config", "no_such_cfg", "--out", out])
    assert rc == 2 and err == (
        "mvio train: error: argument --config: unknown config 'no_such_cfg': no such file, and "
        f"the shipped configs are {', '.join(names)} (see 'mvio train --help')\n"
    )
    rc, _, err = run_cli(["ablate", "--config", "quik", "--out", out])
    assert rc == 2 and "; did you mean 'quick'?" in err
    assert not out.exists()
    # a path is a path: a missing file is named as one
    rc, _, err = run_cli(["train", "--config", tmp_path / "nope.toml", "--out", out])
    assert rc == 2 and "nope.toml" in err and "shipped" not in err


def test_the_config_names_in_help_and_errors_come_from_configs(monkeypatch, tmp_path):
    real = shipped_configs()
    monkeypatch.setattr(train_cli, "shipped_configs", lambda: [*real, Path("configs/zeta.toml")])
    help_text = subparsers()["train"].format_help()
    assert "zeta" in help_text and all(p.stem in " ".join(help_text.split()) for p in real)
    rc, _, err = run_cli(["curve", "--config", "nope", "--out", tmp_path / "o", "--windows", "8"])
    assert rc == 2 and err.rstrip().endswith(", zeta (see 'mvio curve --help')")


# -------------------------------------------------------------- refused before any output


def test_odometry_with_a_bad_log_leaves_no_folder_and_no_lock(tmp_path):
    out = tmp_path / "odo"
    missing = tmp_path / "nope.npz"
    rc, _, err = run_cli(["odometry", "--run", "analytic", "--log", missing, "--out", out])
    assert rc == 2 and err == f"mvio odometry: error: recording log not found: {str(missing)!r}\n"
    assert not out.exists()
    garbage = tmp_path / "garbage.npz"
    garbage.write_text("not an NPZ file\n")
    rc, _, err = run_cli(["odometry", "--run", "analytic", "--log", garbage, "--out", out])
    assert rc == 2 and err.startswith(f"mvio odometry: error: {garbage}: not a readable NPZ log")
    assert not out.exists()
    # an existing folder is left as it was: no .lock appears in it
    out.mkdir()
    rc, _, _ = run_cli(["odometry", "--run", "analytic", "--log", missing, "--out", out])
    assert rc == 2 and list(out.iterdir()) == []


def test_simulate_refuses_flags_it_would_ignore(tmp_path):
    out = tmp_path / "s.npz"
    traj = tmp_path / "t.csv"
    traj.write_text("t,x,y,yaw,h\n0,0,0,0,0.06\n0.001,0.0002,0,0,0.06\n")
    cases = {
        ("--light", "led"): "--light led needs --calibration CALIBRATION.toml (from mvio "
        "calibrate): without one the simulator uses its documented light and ignores --light",
        ("--light", "ambient"): "--light ambient needs --calibration",
        ("--trajectory", traj, "--speed-m-s", "0.3"): f"--speed-m-s 0.3 sets the straight run, "
        f"which --trajectory {str(traj)!r} replaces: give one of them",
        ("--trajectory", traj, "--duration-s", "1"): "--duration-s 1 sets the straight run",
        ("--no-noise", "--seed", "3"): "--seed 3 draws the noise, which --no-noise switches off",
    }
    for flags, msg in cases.items():
        rc, _, err = run_cli(["simulate", "--out", out, *flags])
        assert rc == 2 and err.startswith(f"mvio simulate: error: {msg}"), (flags, err)
        assert err.count("\n") == 1
    rc, _, err = run_cli(["simulate", "--out", out, "--light", "sunlight"])
    assert rc == 2 and "invalid choice: 'sunlight'" in err and "did you mean 'daylight'?" in err
    assert not out.exists() and list(tmp_path.iterdir()) == [traj]


def test_train_refuses_a_light_without_a_calibration(tmp_path):
    out = tmp_path / "run"
    rc, _, err = run_cli(["train", "--config", "tiny", "--out", out, "--light", "led"])
    assert rc == 2 and err == (
        "mvio train: error: --light led needs --calibration CALIBRATION.toml (from mvio "
        "calibrate): without one the config's own simulator settings are used and --light is "
        "ignored\n"
    )
    assert not out.exists()


# ------------------------------------------------------------- simulate records settings


def _sha256(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _settings(npz: Path) -> dict:
    with np.load(npz, allow_pickle=False) as z:
        return json.loads(z["settings"].item())


def test_simulate_records_every_setting_in_the_npz(tmp_path):
    from optics import __version__
    from optics.calibration import Calibration, LightCalibration

    mask = tmp_path / "mask.toml"
    mask.write_text("[mask]\nkind = 'gabor'\nxi0 = 5.0\nsigma = 1.0\n")
    cal = Calibration(1.1, 0.9e-3, lights={"led": LightCalibration(30.0)}).save(
        tmp_path / "calibration.toml"
    )
    out = tmp_path / "sig" / "s.npz"
    argv = ["simulate", "--out", out, "--texture", "pebbles-3", "--texture-scale-m-per-px",
            "0.001", "--mask-params", mask, "--h-nom-m", "0.05", "--speed-m-s", "0.3",
            "--duration-s", "0.05", "--calibration", cal, "--light", "led",
            "--seed", "7"]  # fmt: skip
    rc, stdout, err = run_cli(argv)
    assert rc == 0, err
    assert _settings(out) == {
        "texture": "pebbles-3",
        "texture_scale_m_per_px": 0.001,
        "trajectory": None,
        "speed_m_s": 0.3,
        "duration_s": 0.05,
        "mask_params": str(mask),
        "h_nom_m": 0.05,
        "calibration": str(cal),
        "light": "led",
        "path": "fast",
        "noise": True,
        "seed": 7,
        "device": "cpu",
        "trajectory_sha256": None,
        "mask_params_sha256": _sha256(mask),
        "calibration_sha256": _sha256(cal),
        "texture_sha256": None,
        "mvio_version": __version__,
    }
    with np.load(out) as z:
        assert z["detectors"].shape == (50, 4)  # 0.05 s at 1 kHz
    assert sorted(p.name for p in out.parent.iterdir()) == ["s.npz"]  # no partial file left

    # defaults, and a trajectory file: what did not apply is None
    traj = tmp_path / "t.csv"
    traj.write_text(
        "t,x,y,yaw,h\n" + "".join(f"{i / 1000},{2e-4 * i},0,0,0.06\n" for i in range(20))
    )
    out2 = tmp_path / "s2.npz"
    rc, _, err = run_cli(["simulate", "--out", out2, "--trajectory", traj, "--no-noise"])
    assert rc == 0, err
    s = _settings(out2)
    assert (s["trajectory"], s["trajectory_sha256"]) == (str(traj), _sha256(traj))
    assert s["speed_m_s"] is s["duration_s"] is s["light"] is s["seed"] is None
    assert (s["noise"], s["h_nom_m"], s["texture"], s["calibration"]) == (
        False,
        0.06,
        "gravel",
        None,
    )
    assert s["texture_scale_m_per_px"] == 5e-4


def test_fixed_map_refuses_a_grid_point_outside_the_mask_bounds_in_one_line(tmp_path):
    """A bad grid value is a user error (rc 2, one line naming the value), found before any
    data are prepared, and nothing is written that looks like a map."""
    out = tmp_path / "map"
    rc, _, err = run_cli(
        ["fixed-map", "--config", "tiny", "--out", str(out), "--xi0", "4,99", "--sigma", "1"]
    )
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "xi0 = 99 is outside" in err
    assert not (out / "fixed_map.json").exists()
    rc, _, err = run_cli(
        ["fixed-map", "--config", "tiny", "--out", str(out), "--xi0", "4,4", "--sigma", "1"]
    )
    assert rc == 2 and "distinct" in err
