"""``mvio export-mask``: the fabrication checks, then print-ready artwork
(thin layer over :func:`mask_fab.export.export_mask`)."""

from __future__ import annotations

import sys

from codesign.shipped import names_text
from mask_fab.export import (
    FORMATS,
    export_mask,
    format_for,
    load_design,
    make_layout,
    resolve_process,
)

from .check_mask import add_design_args, check_settings, trained_from_args
from .parsing import add_command


def _export(args) -> int:
    fmt = format_for(args.out, args.format)
    trained = trained_from_args(args)
    if trained is not None:
        design = trained.design
    else:
        design = load_design(params=args.params, h_nom_m=args.h_nom_m)
    proc = resolve_process(args.process, design, args.print_side)
    settings = check_settings(args, make_layout(design, proc), trained)
    report, path = export_mask(
        design, proc, args.out, fmt, settings=settings, force=args.force, title=args.title or ""
    )
    print(report.text())
    if path is None:
        print(
            "mvio export-mask: hard rule(s) failed, no artwork written (--force writes it anyway)",
            file=sys.stderr,
        )
        return 1
    print(f"wrote {path}" + ("" if report.ok else " (forced despite failures)"))
    return 0 if report.ok else 1


def register(subparsers) -> None:
    e = add_command(
        subparsers,
        "export-mask",
        help="print-ready mask artwork (SVG/PDF/GDSII) with fabrication checks",
        description="Write the four masks at true size with marks and parameters, after the "
        "fabrication checks (see docs/mask_fab.md). A failing hard rule writes nothing "
        "unless --force; the exit code is then 1.",
    )
    src = e.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--run",
        metavar="RUN",
        help=f"trained run folder or shipped model ({names_text()}; docs/models.md): its masks "
        "and geometry, and its TCN for the Monte Carlo speed RMSE",
    )
    src.add_argument("--params", metavar="TOML", help="mask parameter TOML ([mask] table)")
    e.add_argument(
        "--format", choices=FORMATS, help="artwork format (default: from the --out suffix)"
    )
    e.add_argument("--out", required=True, metavar="FILE", help="artwork file to write")
    e.add_argument(
        "--title", metavar="TEXT", help="free text printed in the text block (default: none)"
    )
    e.add_argument("--force", action="store_true", help="write even if a hard rule fails")
    add_design_args(e)
    e.set_defaults(func=_export)
