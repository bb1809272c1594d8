"""``mvio train``: a thin command-line layer over :func:`codesign.train.train`, and the
config flags it shares with ``mvio ablate``."""

from __future__ import annotations

import argparse
from pathlib import Path

from codesign.config import load_config, with_calibration
from optics.cliargs import positive_float, positive_int


def _load(args) -> object:
    cfg = load_config(args.config)
    if args.scale is not None:
        if not args.scale > 0:
            raise ValueError(f"--scale must be positive, got {args.scale}")
        cfg = cfg.replace(scale=cfg.scale * args.scale)
    if args.seed is not None:
        cfg = cfg.replace(seed=args.seed)
    if args.device is not None:
        cfg = cfg.replace(device=args.device)
    if args.epochs is not None:
        if args.epochs < 1:
            raise ValueError(f"--epochs must be >= 1, got {args.epochs}")
        cfg = cfg.with_section("train", epochs=args.epochs)
    if args.calibration is not None:
        cfg = with_calibration(cfg, args.calibration, args.light)
        print(f"calibration {args.calibration} applied for the {args.light} light")
    return cfg


def _common(p: argparse.ArgumentParser, config_help: str = "") -> None:
    p.add_argument(
        "--config",
        required=not config_help,
        help="experiment TOML (a path, or a shipped name: paper-sim, robot, quick, tiny)"
        + config_help,
    )
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--scale", type=positive_float, help="multiply the config's data scale")
    p.add_argument("--seed", type=int, help="override the config's seed")
    p.add_argument("--device", help="auto, cpu, cuda or cuda:N (default: the config's)")
    p.add_argument("--epochs", type=positive_int, help="override [train] epochs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--calibration",
        type=Path,
        help="calibration.toml from mvio calibrate: train on the calibrated simulator "
        "(photodiode side, exponent, crosstalk, gain and light written into the run's config)",
    )
    p.add_argument(
        "--light",
        default="daylight",
        choices=("ambient", "led", "daylight"),
        help="which calibrated light (with --calibration; default daylight)",
    )


def _resume_conflicts(args, stored) -> list[str]:
    """The flags of ``train --resume`` that would change the stored run (a resume continues
    it exactly, so they are refused rather than ignored)."""
    bad = []
    if args.config is not None:
        given = load_config(args.config)
        if given.name != stored.name:
            bad.append(f"--config {args.config} (the run was trained with {stored.name!r})")
    if args.scale is not None:
        bad.append(f"--scale {args.scale:g} (the run's data scale is fixed: {stored.scale:g})")
    if args.seed is not None and args.seed != stored.seed:
        bad.append(f"--seed {args.seed} (the run's seed is {stored.seed})")
    if args.epochs is not None and args.epochs != stored.train.epochs:
        bad.append(f"--epochs {args.epochs} (the run has {stored.train.epochs} epochs)")
    if args.device is not None and args.device != stored.device:
        bad.append(f"--device {args.device} (the run's device is {stored.device!r})")
    if args.calibration is not None:
        bad.append(f"--calibration {args.calibration} (the run's calibration is in its config)")
    return bad


def _train(args) -> int:
    from codesign.train import resume_training, train

    out = args.out
    if not args.resume:
        if args.config is None:
            raise ValueError("--config is required (unless --resume)")
        cfg = _load(args)  # validated before the folder is created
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
    p = sub.add_parser(
        "train",
        help="jointly train masks and the speed decoder (TCN, or streaming: docs/decoder.md)",
        description="Train the film masks and the TCN jointly through the differentiable "
        "simulator. Writes config.toml, split.json, mask_params.toml, checkpoint.pt, log.csv, "
        "tb/ and metrics.json under --out. Runs under torchrun for DistributedDataParallel.",
    )
    _common(p, " (not needed with --resume)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out exactly (its stored config; --config, --scale, "
        "--seed, --epochs, --device, --calibration are refused if they would change it)",
    )
    p.add_argument(
        "--stop-after",
        type=positive_int,
        default=None,
        metavar="STEPS",
        help="stop with a checkpoint once the run has made this many steps in total "
        "(resume later; also with --resume)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the metrics.json of a folder that holds no checkpoint",
    )
    p.set_defaults(func=_train)
