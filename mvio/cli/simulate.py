"""``mvio simulate``: the analytic simulator on a trajectory file and a texture
(a thin layer over :func:`optics.signals.simulate_to_file`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from optics.cliargs import finite_float, positive_float
from optics.simulator import PATHS
from optics.textures import DEFAULT_PIXEL_SIZE_M


def register(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate the four detector signals along a trajectory",
        description="Simulate the four detector voltages and s_cos, s_sin with the analytic "
        "simulator. The texture is centred on world (0, 0) and tiled beyond its edges.",
    )
    p.add_argument(
        "--trajectory",
        type=Path,
        help="CSV (t,x,y,yaw,h) or NPZ; default: a straight run at --speed for --duration at h_nom",
    )
    p.add_argument(
        "--texture",
        default="gravel",
        help="built-in name (brick, grass, gravel, fractal, pebbles, tiles, wood, "
        "carpet, white; 'name-SEED' for a seed), an image file, or a folder of "
        "images (random tiles)",
    )
    p.add_argument(
        "--texture-scale",
        type=positive_float,
        default=None,
        metavar="M_PER_PX",
        help=f"physical pixel size of the texture (default {DEFAULT_PIXEL_SIZE_M})",
    )
    p.add_argument(
        "--mask-params",
        type=Path,
        help="mask TOML ([mask] kind, xi0, sigma, "
        "alpha); default: the paper's Fixed Gabor (6, 1, 1)",
    )
    p.add_argument("--h-nom", type=positive_float, default=0.06, help="nominal height h_nom, m")
    p.add_argument(
        "--calibration",
        type=Path,
        help="calibration.toml from mvio calibrate (default: the documented defaults)",
    )
    p.add_argument(
        "--light",
        default="ambient",
        help="which calibrated light to use (ambient, led, daylight; with --calibration)",
    )
    p.add_argument("--speed", type=finite_float, default=0.2, help="straight-run speed, m/s")
    p.add_argument("--duration", type=positive_float, default=2.0, help="straight-run duration, s")
    p.add_argument("--path", choices=PATHS, default="fast")
    p.add_argument("--no-noise", action="store_true", help="switch off read/quantisation noise")
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument(
        "--device",
        default="cpu",
        help="torch device to simulate on (cpu, cuda, cuda:1, ...; the noise is the same)",
    )
    p.add_argument("--out", type=Path, required=True, help="signals NPZ to write")
    p.add_argument("--plot", type=Path, help="PNG plot of the detectors and s_cos, s_sin")
    p.set_defaults(func=run_simulate)


def run_simulate(args: argparse.Namespace) -> int:
    from optics.signals import SignalsJob, simulate_to_file

    job = SignalsJob(
        out=args.out,
        texture=args.texture,
        texture_scale_m_per_px=args.texture_scale,
        trajectory=args.trajectory,
        speed_m_s=args.speed,
        duration_s=args.duration,
        mask_params=args.mask_params,
        h_nom_m=args.h_nom,
        calibration=args.calibration,
        light=args.light,
        path=args.path,
        noise=not args.no_noise,
        seed=args.seed,
        device=args.device,
        plot=args.plot,
    )
    f = simulate_to_file(job)
    print(f"wrote {f.signals} ({f.n_samples} samples, {job.path} path)")
    if f.plot is not None:
        print(f"wrote {f.plot}")
    return 0
