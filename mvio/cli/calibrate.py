"""``mvio calibrate``: fit the analytic simulator to rendered irradiance and validate it."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from scenes.calibrate.pipeline import SCALES
from scenes.calibrate.renders import LIGHTS

from .argtypes import positive_float
from .parsing import add_command, renamed


def register(sub) -> None:
    p = add_command(
        sub,
        "calibrate",
        help="calibrate and validate the analytic simulator against Mitsuba renders",
        description="Render a calibration set (response kernels over heights h_nom +-25 % and "
        "yaws, LED and daylight separately, plus the simulator's idealised ambient light), fit "
        "the simulator's directional exponent, blur width, illumination and gain on the "
        "kernels, validate on other textures and poses (signals, a moving trajectory, mask "
        "gradients, undulating ground and tilt), and write DIR/calibration.toml and "
        "DIR/report.md with figures. Renders are cached by content (DIR/render_cache or "
        "--cache), so a second run with other fit settings renders nothing.",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--scale",
        choices=SCALES,
        default="small",
        help="preset size: tiny (~1-2 min on 2 cores: tests, demo), small or full "
        "(docs/calibration.md)",
    )
    p.add_argument(
        "--cache",
        type=Path,
        metavar="DIR",
        help="render cache directory (default: DIR/render_cache)",
    )
    p.add_argument(
        "--lights",
        default=",".join(LIGHTS),
        metavar="LIST",
        help=f"comma-separated subset of {','.join(LIGHTS)}",
    )
    p.add_argument(
        "--mask-params",
        type=Path,
        metavar="TOML",
        help="mask TOML (default: the paper's Fixed Gabor (6, 1, 1))",
    )
    p.add_argument(
        "--h-nom-m", type=positive_float, default=0.06, metavar="M", help="nominal height, m"
    )
    p.add_argument("--seed", type=int, default=0, metavar="N", help="render seed, an integer")
    p.add_argument(
        "--variant", metavar="NAME", help="Mitsuba variant (default: automatic, GPU if present)"
    )
    p.add_argument(
        "--no-crosstalk-term",
        action="store_true",
        help="fit without the crosstalk term (shows what ignoring it costs)",
    )
    p.add_argument(
        "--fit-exponent",
        action="store_true",
        help="fit the photodiodes' directional exponent n (default: the design's n = 1)",
    )
    p.add_argument(
        "--fit-blur",
        action="store_true",
        help="fit the photodiodes' effective side (default: the nominal side)",
    )
    p.add_argument(
        "--no-extras",
        action="store_true",
        help="skip the trajectory, gradient, recovery and terrain studies",
    )
    p.add_argument(
        "--fast-resolution",
        type=int,
        default=128,
        metavar="N",
        help="the calibrated simulator's fast-path grid, samples per mask width (8-512), "
        "validated and written into calibration.toml",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress messages")
    renamed(p, "--h-nom", "--h-nom-m")
    renamed(p, "--quiet", "--no-progress")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from optics.geometry import SensorGeometry
    from optics.masks import FIXED_GABOR, MaskParams
    from scenes.calibrate import CalibrationSettings, run_calibration

    lights = tuple(s.strip() for s in args.lights.split(",") if s.strip())
    params = MaskParams.load(args.mask_params) if args.mask_params else FIXED_GABOR
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not args.no_progress:
            print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)

    settings = CalibrationSettings(
        out_dir=args.out,
        scale=args.scale,
        cache_dir=args.cache,
        lights=lights,
        seed=args.seed,
        variant=args.variant,
        mask_params=params,
        geometry=SensorGeometry(h_nom_m=args.h_nom_m),
        crosstalk_term=not args.no_crosstalk_term,
        fit_exponent=args.fit_exponent,
        fit_blur=args.fit_blur,
        extras=not args.no_extras,
        fast_resolution=args.fast_resolution,
    )
    s = run_calibration(settings, progress=say)
    for name, label in (
        ("directional_exponent", "directional exponent n"),
        ("blur_scale", "blur scale"),
    ):
        if name in s.parameters:
            v, e = s.parameters[name]
            print(f"{label} = {v:.4f} +- {e:.4f} (fitted)")
        else:
            print(f"{label} = {s.held[name]:.4f} (held at the design's value)")
    for lt, d in s.validation.metrics.items():
        print(
            f"{lt}: detector rel. RMS before {100 * d['before']['rel_rms_detectors']:.2f} %, "
            f"after (optics) {100 * d['after_optics']['rel_rms_detectors']:.2f} %, "
            f"after (full) {100 * d['after_full']['rel_rms_detectors']:.2f} %"
        )
    for lt, m in s.differential.metrics.items():
        p = m["poses"]
        print(
            f"{lt}: s_cos, s_sin beyond noise {100 * p['s_cos']['excess_rel_rms']:.2f} %, "
            f"{100 * p['s_sin']['excess_rel_rms']:.2f} %; differential targets "
            + ("met" if m["all_pass"] else "NOT met")
        )
    print(
        f"renders: {s.renders['rendered']} rendered, {s.renders['cached']} cached; "
        f"{s.seconds:.0f} s"
    )
    print(f"wrote {s.calibration_path}, {s.report_path} and {s.summary_path}")
    return 0
