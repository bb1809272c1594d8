"""``mvio evaluate``: the evaluation suite (Tables III and IV, plots, TUM files)."""

from __future__ import annotations

import sys

from codesign.shipped import names_text

from ..evaluation import SCALES, UPDATE_RATES_HZ, EvalConfig
from .argtypes import (
    comma_list,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
)
from .parsing import add_command, add_gate_args, renamed


def _per_scale(key: str, fmt=lambda v: f"{v:g}") -> str:
    """``"tiny 20, small 60, full 180"``: a field's value in each ``--scale`` preset."""
    return ", ".join(f"{name} {fmt(kw[key])}" for name, kw in SCALES.items())


def _commas(v) -> str:
    return ",".join(str(x) for x in v) or "none"


def register(subparsers) -> None:
    p = add_command(
        subparsers,
        "evaluate",
        help="odometry evaluation suite: Table III (ATE/drift vs encoders) and Table IV "
        "(optical flow), plots and TUM files",
        description="Evaluate a trained run on the synthetic indoor/outdoor suite: simulate the "
        "detector signals, decode speed at each update rate, fuse with the gyro, and compare "
        "with wheel encoders, encoders + IMU and block-matching optical flow. Writes "
        "table3.md, table3_unaligned.md, table4.md, summary.json, plots/*.png and tum/*/*.tum "
        "under --out only. Interrupted runs resume per trajectory. The options left out take "
        "the --scale preset's values.",
    )
    p.add_argument(
        "--run",
        required=True,
        metavar="RUN",
        help=f"trained run folder, a shipped model ({names_text()}; docs/models.md), or "
        "'analytic' for the phase decoder with the Fixed Gabor mask",
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (everything is written here)"
    )
    p.add_argument(
        "--scale",
        choices=tuple(SCALES),
        default="tiny",
        help="preset size of the suite: "
        + "; ".join(
            f"{name} {kw['n_indoor'] + kw['n_outdoor']} runs of {kw['duration_s']:g} s"
            for name, kw in SCALES.items()
        ),
    )
    n_runs = ", ".join(f"{n} {kw['n_indoor'] + kw['n_outdoor']}" for n, kw in SCALES.items())
    p.add_argument(
        "--n-trajectories",
        type=positive_int,
        default=None,
        metavar="N",
        help=f"total trajectories, split indoor/outdoor about 7:5 (default: {n_runs})",
    )
    p.add_argument(
        "--duration-s",
        type=positive_float,
        default=None,
        metavar="S",
        help=f"moving duration of each trajectory, s (default: {_per_scale('duration_s')})",
    )
    p.add_argument(
        "--rates-hz",
        type=comma_list(int),
        default=None,
        metavar="LIST",
        help=f"update rates, Hz, among {_commas(UPDATE_RATES_HZ)} (default: "
        f"{_per_scale('rates', _commas)})",
    )
    p.add_argument(
        "--flow-resolutions",
        type=comma_list(int, allow_empty=True),
        default=None,
        metavar="LIST",
        help="camera resolutions for Table IV, pixels per side, e.g. 256,128,64 (empty: no "
        f"flow baseline; default: {_per_scale('flow_resolutions', _commas)})",
    )
    p.add_argument(
        "--flow-segment-s",
        type=positive_float,
        default=None,
        metavar="S",
        help="length of the optical-flow segment per run, s (default: "
        f"{_per_scale('flow_segment_s')})",
    )
    p.add_argument(
        "--n-flow",
        type=nonnegative_int,
        default=None,
        metavar="N",
        help=f"indoor runs with the flow baseline (default: {_per_scale('n_flow')})",
    )
    add_gate_args(p)
    p.add_argument(
        "--signals",
        choices=("simulator", "toy"),
        default="simulator",
        help="detector signals: the optics simulator, or ideal quadrature (tests)",
    )
    p.add_argument(
        "--outdoor-terrain-amplitude-m",
        type=nonnegative_float,
        default=None,
        metavar="M",
        help="r.m.s. height of the outdoor runs' undulating ground, m, <= 0.01 (0: flat; "
        f"default: {EvalConfig.outdoor_terrain_amplitude_m:g}; indoor runs are flat)",
    )
    p.add_argument(
        "--outdoor-terrain-wavelength-m",
        type=positive_float,
        default=None,
        metavar="M",
        help="correlation wavelength of the outdoor ground, m (default: "
        f"{EvalConfig.outdoor_terrain_wavelength_m:g})",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="base seed of trajectories, textures and noise, an integer",
    )
    p.add_argument("--device", default="cpu", metavar="NAME", help="torch device for the decoder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    renamed(p, "--rates", "--rates-hz")
    p.set_defaults(func=run_evaluate)


def run_evaluate(args) -> int:
    from ..evaluation import resolve_run, run_evaluation

    cfg = EvalConfig.from_scale(
        args.scale,
        n_trajectories=args.n_trajectories,
        max_sigma_m_s=args.max_sigma_m_s,
        median_kernel=args.median,
        duration_s=args.duration_s,
        rates=args.rates_hz,
        flow_resolutions=args.flow_resolutions,
        flow_segment_s=args.flow_segment_s,
        n_flow=args.n_flow,
        seed=args.seed,
        signals=args.signals,
        outdoor_terrain_amplitude_m=args.outdoor_terrain_amplitude_m,
        outdoor_terrain_wavelength_m=args.outdoor_terrain_wavelength_m,
    )
    run = resolve_run(args.run, device=args.device)
    summary = run_evaluation(cfg, run, args.out, progress=not args.no_progress)
    n = len(summary["trajectories"])
    print(f"evaluated {n} trajectories ({summary['reused_from_cache']} from cache) -> {args.out}")
    print(open(f"{args.out}/table3.md").read())
    print(open(f"{args.out}/table4.md").read())
    sys.stdout.flush()
    return 0
