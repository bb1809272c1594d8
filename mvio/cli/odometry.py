"""``mvio odometry``: a recording log -> trajectory, speed with sigma, plots, ATE and drift."""

from __future__ import annotations

from codesign.shipped import names_text
from odometry.pipeline import OdometrySettings
from odometry.signal_proc import STRIDE_MS, PreprocessSettings

from .argtypes import positive_float
from .parsing import add_command, add_gate_args, renamed


def register(subparsers) -> None:
    p = add_command(
        subparsers,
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
        metavar="RUN",
        help=f"trained run folder, a shipped model ({names_text()}; docs/models.md), or "
        "'analytic' for the phase decoder (Fixed Gabor mask)",
    )
    p.add_argument(
        "--log", required=True, metavar="LOG", help="recording log: an NPZ file or a CSV folder"
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (everything is written here)"
    )
    p.add_argument(
        "--rate-hz",
        type=int,
        choices=sorted(STRIDE_MS),
        default=OdometrySettings.rate_hz,
        metavar="HZ",
        help=f"update rate of the speed estimates, Hz, one of "
        f"{', '.join(str(r) for r in sorted(STRIDE_MS))}",
    )
    p.add_argument(
        "--mains-hz",
        type=positive_float,
        default=None,
        metavar="HZ",
        help="notch frequency, Hz (default: the log's meta mains_hz, else "
        f"{PreprocessSettings.mains_hz:g})",
    )
    p.add_argument(
        "--static-s",
        type=positive_float,
        default=None,
        metavar="S",
        help="seconds at rest at the start for the gyro bias, s (default: the log's meta "
        "static_s, else detected from the gyro)",
    )
    add_gate_args(p)
    p.add_argument(
        "--device", default="cpu", metavar="NAME", help="torch device for a trained decoder"
    )
    renamed(p, "--rate", "--rate-hz")
    p.set_defaults(func=run_odometry_command)


def load_decoder(run: str, device: str):
    """``(decoder, name)`` of ``run`` (a run folder, a shipped model or ``analytic``): the
    one call into the trained-run loader; ``name`` is ``run`` as given, but with an older
    spelling of a run name replaced by today's (``analytical`` -> ``analytic``)."""
    from ..evaluation import OLD_RUN_SPELLINGS, resolve_run

    return resolve_run(run, device=device).decoder, OLD_RUN_SPELLINGS.get(str(run), str(run))


def run_odometry_command(args) -> int:
    from dataclasses import replace

    from odometry.logs import load_log
    from odometry.outputs import odometry_to_folder

    # every input is checked before odometry_to_folder locks (and creates) --out
    load_log(args.log)
    decoder, decoder_name = load_decoder(args.run, args.device)
    s = OdometrySettings(rate_hz=args.rate_hz)
    if args.max_sigma_m_s is not None:
        s = replace(s, gate=replace(s.gate, max_sigma_m_s=args.max_sigma_m_s))
    if args.median is not None:
        s = replace(s, gate=replace(s.gate, median_kernel=args.median))
    out = odometry_to_folder(
        args.log,
        decoder,
        args.out,
        s,
        mains_hz=args.mains_hz,
        static_s=args.static_s,
        decoder_name=decoder_name,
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
