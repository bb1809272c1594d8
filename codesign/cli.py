"""The ``mvio`` command line: one subcommand per job, each a thin layer over library code.

Each package contributes its subcommands through a module with a
``register(subparsers) -> None`` function; the modules are listed in ``SUBCOMMAND_MODULES``.
Every subcommand writes only under the output path it is given.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMAND_MODULES = (
    "optics.cli",
    "mask_fab.cli",
    "codesign.eval_cli",
    "codesign.odometry_cli",
    "codesign.train_cli",
    "scenes.cli",
    "codesign.demo_cli",
    "scenes.calibration_cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mvio",
        description="Minimalist visual-inertial odometry: simulate, render, calibrate, train, "
        "evaluate and fabricate the four-photodiode Gabor sensor.",
    )
    from optics import __version__

    parser.add_argument("--version", action="version", version=f"mvio {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMAND_MODULES:
        mod = importlib.import_module(name)
        if name in RUN_LOADER_USERS:
            mod.register(sub, load_run=mask_fab_run)
        else:
            mod.register(sub)
    return parser


RUN_LOADER_USERS = ("mask_fab.cli",)
"""Subcommand modules of packages that cannot import codesign: given its run loader."""


def mask_fab_run(run_dir):
    """A trained run for ``mvio check-mask/export-mask --run``
    (:class:`mask_fab.export.TrainedDesign`, from :func:`codesign.run.load_run`)."""
    from mask_fab.export import Design, TrainedDesign

    from .run import MASK_FILE, fab_speed_decoder, load_run

    r = load_run(run_dir)
    return TrainedDesign(
        design=Design(r.masks, r.geometry, str(r.run_dir / MASK_FILE)),
        decoder=fab_speed_decoder(r.decoder),
        decoder_name=f"TCN of {r.name} (checkpoint sha256 {r.checkpoint_sha256[:12]})",
        window_samples=int(r.decoder.window_samples),
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        print("mvio: interrupted; completed outputs are kept, rerun to resume", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, OSError) as e:
        print(f"mvio {args.command}: error: {e}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
