"""The ``mvio`` command line: one subcommand per job, each a thin layer over library code.

Each package contributes its subcommands through a module with a
``register(subparsers) -> None`` function; the modules are listed in ``SUBCOMMAND_MODULES``.
Every subcommand writes only under the output path it is given.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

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


OUR_PACKAGES = ("optics", "codesign", "scenes", "mask_fab", "odometry")
_ROOT = Path(__file__).resolve().parent.parent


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
