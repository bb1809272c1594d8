"""The ``mvio`` command line: one subcommand per job, each a thin layer over library code.

One module of this package per subcommand (listed in ``SUBCOMMAND_MODULES``), each with a
``register(subparsers) -> None`` that builds its parser and a function that checks the
arguments and calls one library function. Every subcommand writes only under the output
path it is given.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

SUBCOMMAND_MODULES = (
    "demo",
    "simulate",
    "render",
    "calibrate",
    "train",
    "ablate",
    "fixed_map",
    "curve",
    "evaluate",
    "simulate_log",
    "odometry",
    "diagnose",
    "check_mask",
    "export_mask",
    "export_decoder",
)
"""The subcommand modules of this package, in the order ``mvio --help`` lists them: the
order of the work (the demo, which runs all of it; then signals, renders, calibration,
co-design, evaluation, odometry on a recording, and fabrication)."""

DESCRIPTION = """\
Minimalist visual-inertial odometry: simulate, render, calibrate, train, evaluate
and fabricate the four-photodiode Gabor sensor.

New here? Start with 'mvio demo --out runs/demo' (about 15 min on 2 cores): the
whole study on built-in data, written up in runs/demo/report.md."""

EPILOG = """\
The commands are listed in the order of the work. 'mvio COMMAND --help' gives a
command's options, each with its default and unit."""


def build_parser() -> argparse.ArgumentParser:
    from .parsing import CommandParser

    parser = CommandParser(
        prog="mvio",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    from optics import __version__

    parser.add_argument("--version", action="version", version=f"mvio {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


OUR_PACKAGES = ("common", "optics", "codesign", "scenes", "mask_fab", "odometry", "mvio")
_ROOT = Path(__file__).resolve().parents[2]


def _ours(path: str) -> bool:
    p = Path(path).resolve()
    return any(p.is_relative_to(_ROOT / pkg) for pkg in OUR_PACKAGES)


def is_input_error(e: BaseException) -> bool:
    """True for an error about the user's input, shown as a message; False for a bug.

    Input errors are the packages' own error classes (ConfigError, TrainError, ...), OS
    errors (missing, unreadable or locked files), and a ``ValueError`` raised by our own code
    (a flag checked at the edge). A ``ValueError`` from inside a library (numpy, torch) or
    any other exception is a bug and keeps its traceback.
    """
    import tomllib

    if isinstance(e, OSError | UnicodeDecodeError | tomllib.TOMLDecodeError):
        return True
    if type(e).__module__.split(".")[0] in OUR_PACKAGES:
        return True
    if isinstance(e, ValueError):
        tb = e.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        return tb is not None and _ours(tb.tb_frame.f_code.co_filename)
    return False


def _message(e: BaseException) -> str:
    if isinstance(e, OSError) and e.filename is not None and str(e.filename) not in str(e):
        return f"{e} ({e.filename})"
    return str(e) or type(e).__name__


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        print("mvio: interrupted; completed outputs are kept, rerun to resume", file=sys.stderr)
        return 130
    except Exception as e:
        if not is_input_error(e):
            raise
        print(f"mvio {args.command}: error: {_message(e)}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
