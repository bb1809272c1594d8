"""``mvio train`` and ``mvio ablate``: thin command-line layers over codesign.train/ablate."""

from __future__ import annotations

import argparse
from pathlib import Path

from .config import load_config, with_calibration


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


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        required=True,
        help="experiment TOML (a path, or a shipped name: paper-sim, robot, quick, tiny)",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--scale", type=float, help="multiply the config's data scale")
    p.add_argument("--seed", type=int, help="override the config's seed")
    p.add_argument("--device", help="auto, cpu, cuda or cuda:N (default: the config's)")
    p.add_argument("--epochs", type=int, help="override [train] epochs")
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


def _train(args) -> int:
    from .train import train

    if args.resume:
        res = train(
            load_config(args.out / "config.toml"),
            args.out,
            resume=True,
            progress=not args.no_progress,
        )
    else:
        res = train(
            _load(args), args.out, progress=not args.no_progress, stop_after_steps=args.stop_after
        )
    if res.metrics.get("test"):
        print(f"run folder: {res.out_dir}")
    return 0


def _ablate(args) -> int:
    from .ablate import HEIGHT_RANGES, TABLES, ablate, ablation_markdown, height_markdown

    tables = (
        tuple(t.strip() for t in args.tables.split(",") if t.strip()) if args.tables else TABLES
    )
    variants = tuple(v.strip() for v in args.variants.split(",")) if args.variants else None
    res = ablate(
        _load(args),
        args.out,
        tables=tables,
        variants=variants,
        height_ranges=HEIGHT_RANGES,
        progress=not args.no_progress,
    )
    if res.get("ablation"):
        print(ablation_markdown(res))
    if res.get("height"):
        print(height_markdown(res))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "train",
        help="jointly train masks and the speed decoder (TCN, or streaming: docs/decoder.md)",
        description="Train the film masks and the TCN jointly through the differentiable "
        "simulator. Writes config.toml, split.json, mask_params.toml, checkpoint.pt, log.csv, "
        "tb/ and metrics.json under --out. Runs under torchrun for DistributedDataParallel.",
    )
    _common(p)
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument(
        "--stop-after",
        type=int,
        default=None,
        metavar="STEPS",
        help="stop with a checkpoint after this many steps (resume later)",
    )
    p.set_defaults(func=_train)

    a = sub.add_parser(
        "ablate",
        help="the paper's mask/component ablation and height tables",
        description="Train and test Learned Gabor, Fixed Gabor, Freeform, No sine masks, No "
        "Gaussian envelope and the analytical decoder on one data set, and the train x test "
        "height-range table; writes ablation.md, height.md and results.json under --out.",
    )
    _common(a)
    a.add_argument("--tables", help="comma-separated: ablation,height (default both)")
    a.add_argument(
        "--variants",
        help="comma-separated subset of learned_gabor,fixed_gabor,freeform,no_sine,"
        "no_envelope,analytic,streaming",
    )
    a.set_defaults(func=_ablate)
