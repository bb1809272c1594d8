"""``mvio evaluate``: the evaluation suite (Tables III and IV, plots, TUM files)."""

from __future__ import annotations

import sys

from optics.cliargs import (
    comma_list,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="odometry evaluation suite: Table III (ATE/drift vs encoders) and Table IV "
        "(optical flow), plots and TUM files",
        description="Evaluate a trained run on the synthetic indoor/outdoor suite: simulate the "
        "detector signals, decode speed at each update rate, fuse with the gyro, and compare "
        "with wheel encoders, encoders + IMU and block-matching optical flow. Writes "
        "table3.md, table3_unaligned.md, table4.md, summary.json, plots/*.png and tum/*/*.tum "
        "under --out only. Interrupted runs resume per trajectory.",
    )
    p.add_argument(
        "--run",
        required=True,
        help="trained run folder, or 'analytical' for the phase decoder with the Fixed Gabor mask",
    )
    p.add_argument("--out", required=True, help="output folder (everything is written here)")
    p.add_argument(
        "--scale",
        choices=("tiny", "small", "full"),
        default="tiny",
        help="preset size of the suite (default tiny: 2 short runs)",
    )
    p.add_argument(
        "--n-trajectories",
        type=positive_int,
        default=None,
        help="total trajectories (split indoor/outdoor about 7:5)",
    )
    p.add_argument(
        "--duration-s",
        type=positive_float,
        default=None,
        help="moving duration of each trajectory, s",
    )
    p.add_argument(
        "--rates",
        type=comma_list(int),
        default=None,
        help="update rates in Hz among 1000,100,30,15",
    )
    p.add_argument(
        "--flow-resolutions",
        type=comma_list(int, allow_empty=True),
        default=None,
        help="camera resolutions for Table IV, e.g. 256,128,64 (empty: none)",
    )
    p.add_argument(
        "--flow-segment-s",
        type=positive_float,
        default=None,
        help="length of the optical-flow segment per run, s",
    )
    p.add_argument(
        "--n-flow", type=nonnegative_int, default=None, help="indoor runs with the flow baseline"
    )
    p.add_argument(
        "--max-sigma",
        type=positive_float,
        default=None,
        help="drop estimates with predicted std above this (m/s; default 0.05)",
    )
    p.add_argument("--median", type=positive_int, default=None, help="median filter length (odd)")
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
        help="r.m.s. height of the outdoor runs' undulating ground, m, <= 0.01 (0: flat; "
        "default 1e-3; indoor runs are flat)",
    )
    p.add_argument(
        "--outdoor-terrain-wavelength-m",
        type=positive_float,
        default=None,
        help="correlation wavelength of the outdoor ground, m (default 0.05)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="torch device for the decoder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_evaluate)


def run_evaluate(args) -> int:
    from ..evaluation import EvalConfig, resolve_run, run_evaluation

    cfg = EvalConfig.from_scale(
        args.scale,
        n_trajectories=args.n_trajectories,
        max_sigma_m_s=args.max_sigma,
        median_kernel=args.median,
        duration_s=args.duration_s,
        rates=args.rates,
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
