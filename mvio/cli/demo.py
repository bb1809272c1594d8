"""``mvio demo``: the whole study on built-in data (thin layer over :mod:`mvio.demo`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..demo import DEMO_SCALES, run_demo
from .parsing import add_command


def register(sub) -> None:
    p = add_command(
        sub,
        "demo",
        help="start here: run the whole study on built-in data and write report.md / report.html",
        description="Render and calibrate, co-design masks and TCN on the quick config with "
        "its baselines, evaluate odometry, export print-ready masks, and write a report. A "
        "second run reuses every finished step; an interrupted run resumes.",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (e.g. runs/demo)")
    p.add_argument(
        "--scale",
        choices=sorted(DEMO_SCALES),
        default="standard",
        help="preset size: standard (~15 min on 2 cores) or smoke (a tiny check run)",
    )
    p.add_argument("--fresh", action="store_true", help="delete a previous demo in --out first")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    s = run_demo(args.out, args.scale, fresh=args.fresh)
    print(f"report: {s.report_md} ({s.seconds:.0f} s; reused: {', '.join(s.reused) or 'none'})")
    return 0
