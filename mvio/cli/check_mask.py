"""``mvio check-mask`` (thin layer over :mod:`mask_fab.checks`), and the flags and design
resolution it shares with ``mvio export-mask``."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from codesign.shipped import names_text
from mask_fab.checks import CheckSettings
from mask_fab.export import (
    Design,
    TrainedDesign,
    decoder_from_spec,
    load_design,
    make_layout,
    resolve_process,
)
from mask_fab.process import PRINT_SIDES, shipped_processes

from ..runs import trained_design
from .argtypes import positive_float, positive_int
from .parsing import add_command, renamed


def add_design_args(p: argparse.ArgumentParser) -> None:
    """The flags check-mask and export-mask share: the process profile, height and print
    side of the design, and the Monte Carlo's samples, tolerance and decoder."""
    p.add_argument(
        "--process",
        metavar="NAME",
        help=f"process profile: a shipped name ({', '.join(shipped_processes())}) or a TOML "
        "file (default: the design's own process, else inkjet)",
    )
    p.add_argument(
        "--h-nom-m",
        type=positive_float,
        metavar="M",
        help="nominal height, m (default: the design's)",
    )
    p.add_argument(
        "--print-side",
        choices=PRINT_SIDES,
        help="side the films are printed on (default: the process profile's)",
    )
    p.add_argument(
        "--mc-samples",
        type=positive_int,
        default=40,
        metavar="N",
        help="Monte Carlo samples of fabrication error",
    )
    p.add_argument(
        "--quadrature-tol-deg",
        type=positive_float,
        default=2.0,
        metavar="DEG",
        help="allowed error of the printed cos-sin phase difference from 90 deg, deg",
    )
    p.add_argument(
        "--decoder",
        metavar="SPEC",
        help="decoder for the Monte Carlo speed RMSE: 'analytic' or 'module:callable' "
        "(callable(s_cos, s_sin, fs) -> speed); default: none, only frequency/phase are "
        "reported (with --run: the run's own decoder)",
    )
    renamed(p, "--h-nom", "--h-nom-m")


def trained_from_args(args) -> TrainedDesign | None:
    """The run of ``--run`` (:func:`mvio.runs.trained_design`; None without ``--run``)."""
    if not args.run:
        return None
    if args.decoder:
        raise ValueError(
            f"--run {args.run!r} decodes with the run's own TCN; --decoder {args.decoder!r} "
            "would replace it: give one of them"
        )
    tr = trained_design(Path(args.run))
    if args.h_nom_m is not None:
        d = tr.design
        geo = d.geometry.replace(h_nom_m=float(args.h_nom_m))
        tr = replace(tr, design=Design(d.params, geo, d.source, d.process))
    return tr


def check_settings(args, layout, trained: TrainedDesign | None = None) -> CheckSettings:
    """The fabrication checks' settings from the flags: the decoder of ``trained`` (the
    run of ``--run``), else that of ``--decoder``."""
    if args.mc_samples < 1:
        raise ValueError(f"--mc-samples must be >= 1, got {args.mc_samples}")
    if trained is not None:
        dec, name, n_t = trained.decoder, trained.decoder_name, trained.window_samples
    else:
        (dec, name), n_t = decoder_from_spec(args.decoder, layout), 1000
    return CheckSettings(
        quadrature_tolerance_deg=args.quadrature_tol_deg,
        monte_carlo_samples=args.mc_samples,
        decoder=dec,
        decoder_name=name,
        decoder_window_samples=n_t,
    )


def _check(args) -> int:
    if (args.file is None) == (args.run is None):
        raise ValueError("give exactly one of FILE or --run RUN")
    trained = trained_from_args(args)
    if trained is not None:
        design = trained.design
    else:
        from pathlib import Path

        from mask_fab.artwork import ARTWORK_SUFFIXES

        f = Path(args.file)
        if f.suffix.lower() in ARTWORK_SUFFIXES:
            given = [
                o
                for o, v in (
                    ("--process", args.process),
                    ("--h-nom-m", args.h_nom_m),
                    ("--print-side", args.print_side),
                )
                if v is not None
            ]
            if given:
                raise ValueError(
                    f"{' '.join(given)} do(es) not apply to the artwork {str(f)!r}: its design and "
                    "process are embedded in it (check the mask TOML to try another process)"
                )
            from mask_fab.export import check_artwork

            report = check_artwork(f, lambda lay: check_settings(args, lay))
            print(report.text())
            return 0 if report.ok else 1
        if not (f.is_dir() or f.suffix.lower() == ".toml"):
            raise ValueError(
                f"cannot tell what {str(f)!r} is from its extension "
                f"{f.suffix or '(none)'!r}: give a mask TOML, a run folder or artwork "
                f"({', '.join(ARTWORK_SUFFIXES)})"
            )
        design = load_design(params=args.file, h_nom_m=args.h_nom_m)
    proc = resolve_process(args.process, design, args.print_side)
    layout = make_layout(design, proc)
    from mask_fab.checks import run_checks

    report = run_checks(layout, check_settings(args, layout, trained))
    print(report.text())
    return 0 if report.ok else 1


def register(subparsers) -> None:
    c = add_command(
        subparsers,
        "check-mask",
        help="fabrication checks of a mask design on a process",
        description="Run the fabrication checks of docs/mask_fab.md. FILE is a mask TOML, a "
        "run folder, or artwork written by export-mask (SVG, PDF, GDSII): artwork is checked "
        "from the geometry in the file, compared with the design embedded in it; --run RUN "
        "checks a trained run's masks and evaluates their speed RMSE with the run's own TCN.",
    )
    c.add_argument(
        "file",
        metavar="FILE",
        nargs="?",
        help="mask TOML, run folder, or artwork (SVG, PDF, GDSII); default: none, give --run",
    )
    c.add_argument(
        "--run",
        metavar="RUN",
        help=f"trained run folder or shipped model ({names_text()}; docs/models.md): its masks "
        "and geometry, and its TCN for the Monte Carlo speed RMSE (default: none, give FILE)",
    )
    add_design_args(c)
    c.set_defaults(func=_check)
