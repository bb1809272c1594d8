"""``mvio export-mask`` and ``mvio check-mask`` (thin layer over :mod:`mask_fab.export`)."""

from __future__ import annotations

import argparse
import sys

from .checks import CheckSettings
from .export import (
    FORMATS,
    export_mask,
    format_for,
    load_decoder,
    load_design,
    make_layout,
    resolve_process,
)
from .process import PRINT_SIDES, shipped_processes


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--process",
        help=f"process profile: a shipped name ({', '.join(shipped_processes())}) or a TOML file",
    )
    p.add_argument("--h-nom-m", type=float, help="override the nominal height h_nom (m)")
    p.add_argument("--print-side", choices=PRINT_SIDES, help="override the profile's print side")
    p.add_argument("--mc-samples", type=int, default=40, help="Monte Carlo samples (default 40)")
    p.add_argument(
        "--quadrature-tol-deg", type=float, default=2.0, help="quadrature tolerance (deg)"
    )
    p.add_argument(
        "--decoder",
        help="decoder for the Monte Carlo speed RMSE: 'analytic' or 'module:callable' "
        "(callable(s_cos, s_sin, fs) -> speed); without it only frequency/phase are reported",
    )


def _settings(args, layout) -> CheckSettings:
    dec, name = load_decoder(args.decoder, layout)
    if args.mc_samples < 1:
        raise ValueError(f"--mc-samples must be >= 1, got {args.mc_samples}")
    return CheckSettings(
        quadrature_tolerance_deg=args.quadrature_tol_deg,
        monte_carlo_samples=args.mc_samples,
        decoder=dec,
        decoder_name=name,
    )


def _export(args) -> int:
    fmt = format_for(args.out, args.format)
    design = load_design(run=args.run, params=args.params, h_nom_m=args.h_nom_m)
    proc = resolve_process(args.process, design, args.print_side)
    settings = _settings(args, make_layout(design, proc))
    report, path = export_mask(
        design, proc, args.out, fmt, settings=settings, force=args.force, title=args.title or ""
    )
    print(report.text())
    if path is None:
        print(
            "export-mask: hard rule(s) failed, no artwork written (use --force to write anyway)",
            file=sys.stderr,
        )
        return 1
    print(f"wrote {path}" + ("" if report.ok else " (forced despite failures)"))
    return 0 if report.ok else 1


def _check(args) -> int:
    from pathlib import Path

    from .artwork import ARTWORK_SUFFIXES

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
        from .export import check_artwork

        report = check_artwork(f, lambda lay: _settings(args, lay))
        print(report.text())
        return 0 if report.ok else 1
    if not (f.is_dir() or f.suffix.lower() == ".toml"):
        raise ValueError(
            f"check-mask: cannot tell what {str(f)!r} is from its extension "
            f"{f.suffix or '(none)'!r}: give a mask TOML, a run folder or artwork "
            f"({', '.join(ARTWORK_SUFFIXES)})"
        )
    design = load_design(params=args.file, h_nom_m=args.h_nom_m)
    proc = resolve_process(args.process, design, args.print_side)
    layout = make_layout(design, proc)
    from .checks import run_checks

    report = run_checks(layout, _settings(args, layout))
    print(report.text())
    return 0 if report.ok else 1


def register(subparsers) -> None:
    e = subparsers.add_parser(
        "export-mask",
        help="print-ready mask artwork (SVG/PDF/GDSII) with fabrication checks",
        description="Write the four masks at true size with marks and parameters, after the "
        "fabrication checks (see docs/mask_fab.md). A failing hard rule writes nothing "
        "unless --force; the exit code is then 1.",
    )
    src = e.add_mutually_exclusive_group(required=True)
    src.add_argument("--run", help="run folder with mask_params.toml (and config.toml)")
    src.add_argument("--params", help="mask parameter TOML ([mask] table)")
    e.add_argument("--format", choices=FORMATS, help="artwork format (default: from --out)")
    e.add_argument("--out", required=True, help="artwork file to write")
    e.add_argument("--title", help="free text printed in the text block")
    e.add_argument("--force", action="store_true", help="write even if a hard rule fails")
    _common(e)
    e.set_defaults(func=_export)
    c = subparsers.add_parser(
        "check-mask",
        help="fabrication checks of a mask design on a process",
        description="Run the fabrication checks of docs/mask_fab.md. FILE is a mask TOML, a "
        "run folder, or artwork written by export-mask (SVG, PDF, GDSII): artwork is checked "
        "from the geometry in the file, compared with the design embedded in it.",
    )
    c.add_argument("file", metavar="FILE")
    _common(c)
    c.set_defaults(func=_check)
