"""``mvio render``: Mitsuba/Dr.Jit renders of the four detector irradiances (a thin layer
over :func:`scenes.render_folder.render_to_folder`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from optics.cliargs import (
    finite_float,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
)
from optics.geometry import DETECTOR_NAMES
from optics.textures import DEFAULT_PIXEL_SIZE_M
from scenes.config import TERRAINS, Daylight, Housing, Led, SceneConfig, Terrain
from scenes.outputs import DEFAULT_VOLTS_PER_W_M2


def register(sub) -> None:
    p = sub.add_parser(
        "render",
        help="render the four detector irradiances with Mitsuba 3 / Dr.Jit",
        description="Physically render the sensor (photodiodes, films, housing, shield, LED, "
        "daylight, ground) and write the detector irradiance (W/m^2) with Monte Carlo "
        "standard errors, views through each film, and optionally response kernels.",
    )
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--pose", help="one pose x,y,yaw,h (m, m, rad, m)")
    where.add_argument("--trajectory", type=Path, help="CSV (t,x,y,yaw,h) or NPZ")
    p.add_argument(
        "--texture",
        default="gravel",
        help="built-in name, image file, or folder of images (random tiles)",
    )
    p.add_argument(
        "--texture-scale",
        type=positive_float,
        default=None,
        metavar="M_PER_PX",
        help=f"physical pixel size of the texture (default {DEFAULT_PIXEL_SIZE_M})",
    )
    p.add_argument("--mask-params", type=Path, help="mask TOML; default: Fixed Gabor (6, 1, 1)")
    p.add_argument("--h-nom", type=positive_float, default=0.06, help="nominal height h_nom, m")
    p.add_argument("--spp", type=positive_int, default=16384, help="samples per detector and pose")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--led", action=argparse.BooleanOptionalAction, default=False)
    p.add_argument("--daylight", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--shield", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--baffles", action=argparse.BooleanOptionalAction, default=False)
    p.add_argument("--terrain", choices=TERRAINS, default="planar")
    p.add_argument(
        "--terrain-amplitude", type=nonnegative_float, default=2e-3, help="r.m.s. height, m"
    )
    p.add_argument("--terrain-wavelength", type=positive_float, default=0.05, help="m")
    p.add_argument(
        "--pitch", type=finite_float, default=0.0, help="chassis pitch, rad (nose down > 0)"
    )
    p.add_argument("--roll", type=finite_float, default=0.0, help="chassis roll, rad")
    p.add_argument(
        "--angular-exponent", type=nonnegative_float, default=1.0, help="response cos^n, n"
    )
    p.add_argument("--mask-resolution", type=positive_int, default=256, help="film pixels per side")
    p.add_argument(
        "--mask-supersample",
        type=positive_int,
        default=4,
        help="point samples per film pixel side; each pixel is their mean (1: the pixel centre)",
    )
    p.add_argument("--rate", type=positive_float, default=1000.0, help="trajectory rate, Hz")
    p.add_argument(
        "--views", type=nonnegative_int, default=128, metavar="RES", help="0: no view images"
    )
    p.add_argument("--kernels", action="store_true", help="also write response kernels (EXR)")
    p.add_argument("--volts-per-w-m2", type=positive_float, default=DEFAULT_VOLTS_PER_W_M2)
    p.add_argument("--variant", help="Mitsuba variant (default: $MVIO_MI_VARIANT, GPU, CPU)")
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
            amplitude_m=args.terrain_amplitude,
            wavelength_m=args.terrain_wavelength,
        ),
        angular_exponent=args.angular_exponent,
        mask_resolution=args.mask_resolution,
        mask_supersample=args.mask_supersample,
        pitch_rad=args.pitch,
        roll_rad=args.roll,
    )
    job = RenderJob(
        out=args.out,
        pose=Pose.parse(args.pose) if args.pose else None,
        trajectory=args.trajectory,
        scene=scene,
        texture=args.texture,
        texture_scale_m_per_px=args.texture_scale,
        mask_params=args.mask_params,
        h_nom_m=args.h_nom,
        spp=args.spp,
        seed=args.seed,
        rate_hz=args.rate,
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
