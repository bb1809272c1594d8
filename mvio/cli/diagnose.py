"""``mvio diagnose``: the error budget of the speed estimate (which bias makes the drift)."""

from __future__ import annotations

import argparse
import shlex
import sys

from codesign.shipped import names_text

from .argtypes import positive_float, positive_int

SCENARIOS = ("indoor", "outdoor")


def scenario_list(text: str) -> tuple[str, ...]:
    """``indoor``, ``outdoor`` or ``indoor,outdoor``: the suite's scenarios to drive."""
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in names if s not in SCENARIOS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated list of {', '.join(SCENARIOS)}, got {text!r}"
        )
    return tuple(dict.fromkeys(names))


def register(subparsers) -> None:
    from odometry.signal_proc import STRIDE_MS

    from ..evaluation import SCALES
    from .parsing import add_command, add_gate_args, renamed

    p = add_command(
        subparsers,
        "diagnose",
        help="error budget of the speed estimate: scale per texture, a + b v, height, "
        "acceleration, turning, pipeline; the drift each term alone produces",
        description="Split a run's speed error into terms (per-texture scale, a + b v, "
        "height, attitude, acceleration, yaw rate, zero-mean rest) on its held-out test "
        "windows and along the odometry suite's trajectories, and give the endpoint drift "
        "each term alone produces (plus the gate/median/hold, the update-rate hold and the "
        "heading). Writes budget.md, budget.json, v_hat_vs_v.png, texture_scale.png and "
        "drift_terms.png under --out only (docs/diagnose.md).",
    )
    p.add_argument(
        "--run",
        required=True,
        metavar="RUN",
        help=f"trained run folder, a shipped model ({names_text()}; docs/models.md), or "
        "'analytic' (trajectories only: no test split)",
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (everything is written here)"
    )
    p.add_argument(
        "--scale",
        choices=tuple(SCALES),
        default="tiny",
        help="preset of the evaluation suite's trajectories (tiny: one 20 s run per scenario)",
    )
    p.add_argument(
        "--scenarios",
        type=scenario_list,
        default=SCENARIOS,
        metavar="LIST",
        help=f"scenarios to drive, among {','.join(SCENARIOS)} (default: both; outdoor's "
        "terrain is slow to simulate)",
    )
    p.add_argument(
        "--rate-hz",
        type=int,
        choices=sorted(STRIDE_MS),
        default=30,
        metavar="HZ",
        help=f"update rate of the speed estimates, Hz, one of "
        f"{', '.join(str(r) for r in sorted(STRIDE_MS))}",
    )
    p.add_argument(
        "--test-windows",
        type=positive_int,
        default=None,
        metavar="N",
        help="windows drawn from the run's test split (default: the run's own test windows)",
    )
    p.add_argument(
        "--duration-s",
        type=positive_float,
        default=None,
        metavar="S",
        help="moving duration of each trajectory, s (default: the preset's)",
    )
    add_gate_args(p)
    p.add_argument(
        "--signals",
        choices=("simulator", "toy"),
        default="simulator",
        help="detector signals: the optics simulator, or ideal quadrature (tests)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="the suite's seed, an integer (as mvio evaluate's)",
    )
    p.add_argument("--device", default="cpu", metavar="NAME", help="torch device for the decoder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    renamed(p, "--rate", "--rate-hz")
    p.set_defaults(func=run_diagnose_command)


def run_diagnose_command(args) -> int:
    from ..diagnose import DiagnoseSettings, run_diagnose
    from ..evaluation import resolve_run

    settings = DiagnoseSettings(
        scale=args.scale,
        scenarios=tuple(args.scenarios),
        rate_hz=args.rate_hz,
        test_windows=args.test_windows,
        duration_s=args.duration_s,
        seed=args.seed,
        max_sigma_m_s=args.max_sigma_m_s,
        median_kernel=args.median,
        signals=args.signals,
    )
    settings.eval_config()  # bad scenarios or settings: refused before anything runs
    run = resolve_run(args.run, device=args.device)
    command = "mvio " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["diagnose"] else ""
    result = run_diagnose(
        run, args.out, settings, command=command or "mvio diagnose", progress=not args.no_progress
    )
    t = result["trajectories"]
    print(f"error budget of {run.name} -> {args.out}/budget.md")
    print(t["verdict"].replace("**", ""))
    print(
        f"measured drift {t['measured_drift_pct']:.3f} %, sum of the terms "
        f"{t['mean']['total']['share_pct']:.3f} %"
    )
    return 0
