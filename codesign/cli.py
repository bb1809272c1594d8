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
    "codesign.train_cli",
    "codesign.export_decoder_cli",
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
        importlib.import_module(name).register(sub)
    return parser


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
