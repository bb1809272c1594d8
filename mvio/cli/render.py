"""``mvio render``: Mitsuba/Dr.Jit renders of the four detector irradiances (a thin layer
over :func:`scenes.render_folder.render_to_folder`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from optics.geometry import DETECTOR_NAMES
from optics.textures import DEFAULT_PIXEL_SIZE_M
from scenes.config import TERRAINS, Daylight, Housing, Led, SceneConfig, Terrain
from scenes.outputs import DEFAULT_VOLTS_PER_W_M2
from scenes.render_folder import MIN_SPP

from .argtypes import (
    finite_float,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
)
from .parsing import add_command, renamed


def register(sub) -> None:
    p = add_command(
        sub,
        "render",
        help="render the four detector irradiances with Mitsuba 3 / Dr.Jit",
        description="Physically render the sensor (photodiodes, films, housing, shield, LED, "
        "daylight, ground) and write the detector irradiance (W/m^2) with Monte Carlo "
        "standard errors, views through each film, and optionally response kernels.",
    )
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--pose", metavar="X,Y,YAW,H", help="one pose x,y,yaw,h (m, m, rad, m)")
    where.add_argument("--trajectory", type=Path, metavar="FILE", help="CSV (t,x,y,yaw,h) or NPZ")
    p.add_argument(
        "--texture",
        default="gravel",
        metavar="SPEC",
        help="built-in name, image file, or folder of images (random tiles)",
    )
    p.add_argument(
        "--texture-scale-m-per-px",
        type=positive_float,
        default=DEFAULT_PIXEL_SIZE_M,
        metavar="M",
        help="physical size of one texture pixel, m/px",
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
    p.add_argument(
        "--spp",
        type=positive_int,
        default=16384,
        metavar="N",
        help=f"Monte Carlo samples per detector and pose (at least {MIN_SPP})",
    )
    p.add_argument("--seed", type=int, default=0, metavar="N", help="render seed, an integer")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--led", action=argparse.BooleanOptionalAction, default=False, help="the LED shines"
    )
    p.add_argument(
        "--daylight",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the sky shines (uniform daylight)",
    )
    p.add_argument(
        "--shield",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the light shield (a black square tube around the array) is fitted",
    )
    p.add_argument(
        "--baffles",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="black walls between the four detector cells",
    )
    p.add_argument(
        "--terrain",
        choices=TERRAINS,
        default="planar",
        help="ground shape: planar (z = 0) or undulating (a seeded random height field)",
    )
    p.add_argument(
        "--terrain-amplitude-m",
        type=nonnegative_float,
        default=2e-3,
        metavar="M",
        help="r.m.s. height of the undulating ground, m",
    )
    p.add_argument(
        "--terrain-wavelength-m",
        type=positive_float,
        default=0.05,
        metavar="M",
        help="correlation length of the undulating ground, m",
    )
    p.add_argument(
        "--pitch-rad",
        type=finite_float,
        default=0.0,
        metavar="RAD",
        help="chassis pitch, rad (nose down > 0)",
    )
    p.add_argument(
        "--roll-rad",
        type=finite_float,
        default=0.0,
        metavar="RAD",
        help="chassis roll, rad (left side up > 0)",
    )
    p.add_argument(
        "--angular-exponent",
        type=nonnegative_float,
        default=1.0,
        metavar="N",
        help="photodiode response cos^n, the exponent n (dimensionless)",
    )
    p.add_argument(
        "--mask-resolution",
        type=positive_int,
        default=256,
        metavar="N",
        help="film image pixels per side",
    )
    p.add_argument(
        "--mask-supersample",
        type=positive_int,
        default=4,
        metavar="N",
        help="point samples per film pixel side; each pixel is their mean (1: the pixel centre)",
    )
    p.add_argument(
        "--rate-hz",
        type=positive_float,
        default=1000.0,
        metavar="HZ",
        help="rate the trajectory is resampled to, Hz",
    )
    p.add_argument(
        "--views",
        type=nonnegative_int,
        default=128,
        metavar="N",
        help="pixels per side of the views through each film (0: no view images)",
    )
    p.add_argument("--kernels", action="store_true", help="also write response kernels (EXR)")
    p.add_argument(
        "--volts-per-w-m2",
        type=positive_float,
        default=DEFAULT_VOLTS_PER_W_M2,
        metavar="GAIN",
        help="detector gain (responsivity x transimpedance), V per W/m^2 of irradiance "
        "(the default 1 is a placeholder)",
    )
    p.add_argument(
        "--variant",
        metavar="NAME",
        help="Mitsuba variant (default: $MVIO_MI_VARIANT, else a GPU variant, else CPU)",
    )
    for old, new in (
        ("--h-nom", "--h-nom-m"),
        ("--texture-scale", "--texture-scale-m-per-px"),
        ("--terrain-amplitude", "--terrain-amplitude-m"),
        ("--terrain-wavelength", "--terrain-wavelength-m"),
        ("--pitch", "--pitch-rad"),
        ("--roll", "--roll-rad"),
        ("--rate", "--rate-hz"),
    ):
        renamed(p, old, new)
    p.set_defaults(func=run_render)


def run_render(args: argparse.Namespace) -> int:
    """``mvio render``: the flags as a :class:`scenes.render_folder.RenderJob`."""
    from scenes.render_folder import RenderJob, render_to_folder
    from scenes.scene import Pose

    scene = SceneConfig(
        housing=Housing(shield=args.shield, baffles=args.baffles),
        led=Led(on=args.led),
        daylight=Daylight(on=args.daylight),
        terrain=Terrain(
            kind=args.terrain,
            amplitude_m=args.terrain_amplitude_m,
            wavelength_m=args.terrain_wavelength_m,
        ),
        angular_exponent=args.angular_exponent,
        mask_resolution=args.mask_resolution,
        mask_supersample=args.mask_supersample,
        pitch_rad=args.pitch_rad,
        roll_rad=args.roll_rad,
    )
    job = RenderJob(
        out=args.out,
        pose=Pose.parse(args.pose) if args.pose else None,
        trajectory=args.trajectory,
        scene=scene,
        texture=args.texture,
        texture_scale_m_per_px=args.texture_scale_m_per_px,
        mask_params=args.mask_params,
        h_nom_m=args.h_nom_m,
        spp=args.spp,
        seed=args.seed,
        rate_hz=args.rate_hz,
        view_resolution=args.views,
        kernels=args.kernels,
        volts_per_w_m2=args.volts_per_w_m2,
        variant=args.variant,
    )
    if not (args.led or args.daylight):
        print(
            "mvio render: note: no light (--no-led --no-daylight): signals are 0", file=sys.stderr
        )

    def progress(i, n):
        if i == n or i % max(1, n // 10) == 0:
            print(f"  step {i}/{n}", file=sys.stderr)

    r = render_to_folder(job, progress)
    print(
        f"rendered {r.steps} step(s) at {r.spp} spp ({r.seconds_per_step:.3g} s/step); mean "
        "irradiance "
        + ", ".join(f"{n} {v:.4g}" for n, v in zip(DETECTOR_NAMES, r.mean_irradiance_w_m2))
        + " W/m^2"
    )
    print(f"wrote {len(r.written)} files under {args.out}")
    return 0
