"""``mvio odometry``: a recording log -> trajectory, speed with sigma, plots, ATE and drift."""

from __future__ import annotations

from odometry.signal_proc import STRIDE_MS


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "odometry",
        help="turn a recording log into a trajectory (TUM), a speed CSV with sigma, plots, "
        "and ATE/drift when the log holds reference poses",
        description="Run the odometry pipeline (notch, 450 Hz low-pass, 1 kHz, 1 s windows, "
        "decoder, uncertainty gate, median, gyro fusion) on a recording in the documented log "
        "format (docs/odometry.md). Writes trajectory.tum, speed.csv, plots/*.png and, with "
        "reference poses, reference.tum, trajectory_at_reference.tum and metrics.json, under "
        "--out only.",
    )
    p.add_argument(
        "--run",
        required=True,
        help="trained run folder, or 'analytical' for the phase decoder (Fixed Gabor mask)",
    )
    p.add_argument("--log", required=True, help="recording log: an NPZ file or a CSV folder")
    p.add_argument("--out", required=True, help="output folder (everything is written here)")
    p.add_argument(
        "--rate",
        type=int,
        choices=sorted(STRIDE_MS),
        default=30,
        help="update rate of the speed estimates, Hz (default 30)",
    )
    p.add_argument(
        "--mains-hz",
        type=float,
        default=None,
        help="notch frequency, Hz (default: the log's meta mains_hz, else 60)",
    )
    p.add_argument(
        "--static-s",
        type=float,
        default=None,
        help="seconds at rest at the start for the gyro bias (default: the log's meta "
        "static_s, else detected from the gyro)",
    )
    p.add_argument(
        "--max-sigma",
        type=float,
        default=None,
        help="drop estimates with predicted std above this (m/s; default 0.05)",
    )
    p.add_argument("--median", type=int, default=None, help="median filter length (odd)")
    p.add_argument("--device", default="cpu", help="torch device for a trained decoder")
    p.set_defaults(func=run_odometry_command)


def load_decoder(run: str, device: str):
    """The speed decoder of ``run`` (a run folder or ``analytical``): the one call into the
    trained-run loader."""
    from ..evaluation import resolve_run

    return resolve_run(run, device=device).decoder


def run_odometry_command(args) -> int:
    from dataclasses import replace

    from odometry.outputs import odometry_to_folder
    from odometry.pipeline import OdometrySettings

    s = OdometrySettings(rate_hz=args.rate)
    if args.max_sigma is not None:
        s = replace(s, gate=replace(s.gate, max_sigma_m_s=args.max_sigma))
    if args.median is not None:
        s = replace(s, gate=replace(s.gate, median_kernel=args.median))
    out = odometry_to_folder(
        args.log,
        load_decoder(args.run, args.device),
        args.out,
        s,
        mains_hz=args.mains_hz,
        static_s=args.static_s,
        decoder_name=str(args.run),
    )
    r = out.result
    print(
        f"{r.times_s.size} estimates at {r.rate_hz} Hz, {100 * r.kept_fraction:.1f} % kept, "
        f"gyro bias {r.gyro_bias_rad_s:.2e} rad/s -> {args.out}"
    )
    if out.metrics is not None:
        m = out.metrics
        print(
            f"ATE {m['ate_aligned_m']:.4f} m (aligned as evo_ape -a), {m['ate_unaligned_m']:.4f} m "
            f"(unaligned), drift {m['drift_percent']:.2f} % of {m['ref_length_m']:.2f} m"
        )
    return 0
