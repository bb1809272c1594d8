"""``mvio train``: a thin command-line layer over :func:`codesign.train.train`, and the
config flags it shares with ``mvio ablate``."""

from __future__ import annotations

import argparse
from pathlib import Path

from codesign.config import load_config, shipped_configs, with_calibration
from optics.calibration import LIGHT_NAMES

from .argtypes import positive_float, positive_int
from .parsing import add_command, did_you_mean, renamed

DEFAULT_LIGHT = "daylight"
"""The calibrated light trained on with ``--calibration`` and no ``--light``."""


def shipped_config_names() -> list[str]:
    """The names ``--config`` takes besides a path: the TOML files in ``configs/``."""
    return [p.stem for p in shipped_configs()]


def config_arg(text: str) -> str:
    """``--config``: a path (checked when it is loaded), or a shipped config's name; any
    other bare name is refused with the shipped names."""
    if Path(text).exists() or Path(text).suffix:
        return text
    names = shipped_config_names()
    if text in names:
        return text
    raise argparse.ArgumentTypeError(
        f"unknown config {text!r}: no such file, and the shipped configs are "
        f"{', '.join(names)}{did_you_mean(text, names)}"
    )


def config_from_args(args) -> object:
    """The experiment config the flags of :func:`add_config_args` select (``--config`` with
    ``--size-factor``, ``--seed``, ``--device``, ... applied), shared by train, ablate and
    curve."""
    if args.light is not None and args.calibration is None:
        raise ValueError(
            f"--light {args.light} needs --calibration CALIBRATION.toml (from mvio calibrate): "
            "without one the config's own simulator settings are used and --light is ignored"
        )
    cfg = load_config(args.config)
    if args.size_factor is not None:
        cfg = cfg.replace(scale=cfg.scale * args.size_factor)
    if args.seed is not None:
        cfg = cfg.replace(seed=args.seed)
    if args.device is not None:
        cfg = cfg.replace(device=args.device)
    if args.epochs is not None:
        if args.epochs < 1:
            raise ValueError(f"--epochs must be >= 1, got {args.epochs}")
        cfg = cfg.with_section("train", epochs=args.epochs)
    if args.calibration is not None:
        light = args.light or DEFAULT_LIGHT
        cfg = with_calibration(cfg, args.calibration, light)
        print(f"calibration {args.calibration} applied for the {light} light")
    return cfg


def add_config_args(p: argparse.ArgumentParser, config_help: str = "") -> None:
    """The experiment flags of train, ablate and curve (``--config``, ``--out`` and what
    :func:`config_from_args` applies to the config)."""
    p.add_argument(
        "--config",
        required=not config_help,
        type=config_arg,
        metavar="CONFIG",
        help=f"experiment TOML: a path, or a shipped name ({', '.join(shipped_config_names())})"
        + config_help,
    )
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument(
        "--size-factor",
        type=positive_float,
        metavar="F",
        help="multiply the config's data scale (its window and trajectory counts) by this "
        "dimensionless factor (default: 1, the config's own)",
    )
    p.add_argument(
        "--seed", type=int, metavar="N", help="training seed, an integer (default: the config's)"
    )
    p.add_argument(
        "--device", metavar="NAME", help="auto, cpu, cuda or cuda:N (default: the config's)"
    )
    p.add_argument(
        "--epochs",
        type=positive_int,
        metavar="N",
        help="training epochs (default: the config's [train] epochs)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--calibration",
        type=Path,
        metavar="TOML",
        help="calibration.toml from mvio calibrate: train on the calibrated simulator "
        "(photodiode side, exponent, crosstalk, gain and light written into the run's config; "
        "default: the config's own simulator settings)",
    )
    p.add_argument(
        "--light",
        choices=LIGHT_NAMES,
        help=f"which calibrated light; needs --calibration (default: {DEFAULT_LIGHT} with "
        "--calibration)",
    )
    renamed(
        p,
        "--scale",
        "--size-factor",
        "a multiplier of the config's data scale; --scale names a preset in demo, calibrate "
        "and evaluate",
    )


def _resume_conflicts(args, stored) -> list[str]:
    """The flags of ``train --resume`` that would change the stored run (a resume continues
    it exactly, so they are refused rather than ignored)."""
    bad = []
    if args.config is not None:
        given = load_config(args.config)
        if given.name != stored.name:
            bad.append(f"--config {args.config} (the run was trained with {stored.name!r})")
    if args.size_factor is not None:
        bad.append(
            f"--size-factor {args.size_factor:g} (the run's data scale is fixed: {stored.scale:g})"
        )
    if args.seed is not None and args.seed != stored.seed:
        bad.append(f"--seed {args.seed} (the run's seed is {stored.seed})")
    if args.epochs is not None and args.epochs != stored.train.epochs:
        bad.append(f"--epochs {args.epochs} (the run has {stored.train.epochs} epochs)")
    if args.device is not None and args.device != stored.device:
        bad.append(f"--device {args.device} (the run's device is {stored.device!r})")
    if args.calibration is not None:
        bad.append(f"--calibration {args.calibration} (the run's calibration is in its config)")
    if args.light is not None:
        bad.append(f"--light {args.light} (the run's light is in its config)")
    return bad


def _train(args) -> int:
    from codesign.train import resume_training, train

    out = args.out
    if not args.resume:
        if args.config is None:
            raise ValueError("--config is required (unless --resume)")
        cfg = config_from_args(args)  # validated before the folder is created
        res = train(
            cfg,
            out,
            progress=not args.no_progress,
            stop_after_steps=args.stop_after,
            overwrite=args.overwrite,
        )
    else:
        res = resume_training(
            out,
            refuse=lambda stored: _resume_conflicts(args, stored),
            stop_after_steps=args.stop_after,
            progress=not args.no_progress,
            overwrite=args.overwrite,
        )
        if res is None:
            print(f"{out} is a finished run (metrics.json): nothing to resume")
            return 0
    if res.main and res.metrics.get("test"):
        print(f"run folder: {res.out_dir}")
    return 0


def register(sub) -> None:
    p = add_command(
        sub,
        "train",
        help="jointly train masks and the speed decoder (TCN, or streaming: docs/decoder.md)",
        description="Train the film masks and the TCN jointly through the differentiable "
        "simulator. Writes config.toml, split.json, mask_params.toml, checkpoint.pt, log.csv, "
        "tb/ and metrics.json under --out. Runs under torchrun for DistributedDataParallel.",
    )
    add_config_args(p, " (no default: needed unless --resume)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out exactly (its stored config; --config, --size-factor, "
        "--seed, --epochs, --device, --calibration, --light are refused if they would change "
        "it)",
    )
    p.add_argument(
        "--stop-after",
        type=positive_int,
        default=None,
        metavar="STEPS",
        help="stop with a checkpoint once the run has made this many training steps in "
        "total (resume later; also with --resume; default: run to the end)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the metrics.json of a folder that holds no checkpoint",
    )
    p.set_defaults(func=_train)
