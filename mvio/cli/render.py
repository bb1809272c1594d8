"""``mvio render``: Mitsuba/Dr.Jit renders of the four detector irradiances."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from optics.cliargs import (
    finite_float,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
)
from optics.geometry import DETECTOR_NAMES, SensorGeometry
from optics.io import atomic_write_text, dumps_toml
from optics.masks import FIXED_GABOR, Mask, MaskParams
from optics.textures import DEFAULT_PIXEL_SIZE_M, TileMosaic, resolve_texture
from optics.trajectory import Trajectory, load_trajectory
from scenes.config import TERRAINS, Daylight, Housing, Led, SceneConfig, Terrain
from scenes.outputs import (
    DEFAULT_VOLTS_PER_W_M2,
    save_signals,
    signals_dict,
    write_exr,
    write_views,
)

MARGIN_M = 0.25  # ground meshed / rasterised around the poses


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
    p.add_argument("--rate", type=positive_float, default=1000.0, help="trajectory rate, Hz")
    p.add_argument(
        "--views", type=nonnegative_int, default=128, metavar="RES", help="0: no view images"
    )
    p.add_argument("--kernels", action="store_true", help="also write response kernels (EXR)")
    p.add_argument("--volts-per-w-m2", type=positive_float, default=DEFAULT_VOLTS_PER_W_M2)
    p.add_argument("--variant", help="Mitsuba variant (default: $MVIO_MI_VARIANT, GPU, CPU)")
    p.set_defaults(func=run_render)


def _poses(args) -> tuple[Trajectory | None, list]:
    from scenes.scene import Pose

    if args.pose:
        return None, [Pose.parse(args.pose)]
    traj = load_trajectory(args.trajectory)
    return traj, [Pose(traj.x_m[0], traj.y_m[0], traj.yaw_rad[0], traj.h_m[0])]


def _extent(traj: Trajectory | None, pose) -> tuple[float, float, float, float]:
    xs = np.array([pose.x_m]) if traj is None else traj.x_m
    ys = np.array([pose.y_m]) if traj is None else traj.y_m
    return (xs.min() - MARGIN_M, xs.max() + MARGIN_M, ys.min() - MARGIN_M, ys.max() + MARGIN_M)


def _ground_texture(tex, extent):
    """A single Texture; a folder becomes the mosaic rasterised around world (0, 0)."""
    from optics.textures import Texture

    if not isinstance(tex, list):
        return tex
    mosaic = TileMosaic(tex)
    ps = mosaic.finest_pixel_m
    half = max(abs(v) for v in extent)
    n = int(math.ceil(2 * half / ps / 2) * 2)
    if n > 8192:
        raise ValueError(
            f"a tiled ground of {n}x{n} px at {ps} m/px is too large to render; "
            "use a coarser --texture-scale or a shorter trajectory"
        )
    img = mosaic.raster(-n / 2 * ps + ps / 2, -n / 2 * ps + ps / 2, n, n, ps)[::-1]
    return Texture(np.ascontiguousarray(img), ps, name=mosaic.name)


def run_render(args: argparse.Namespace) -> int:
    """``mvio render`` with ``--out`` locked against a second process."""
    from optics.io import lock_output_dir

    with lock_output_dir(args.out):
        return _render(args)


def _render(args: argparse.Namespace) -> int:
    from scenes.render import measure, render_trajectory, render_views, response_kernel
    from scenes.scene import SensorScene

    if args.spp < 32:
        raise ValueError(f"--spp must be at least 32, got {args.spp}")
    geometry = SensorGeometry(h_nom_m=args.h_nom)
    params = MaskParams.load(args.mask_params) if args.mask_params else FIXED_GABOR
    mask = Mask(params, learnable=False)
    traj, first = _poses(args)
    extent = _extent(traj, first[0])
    ground = _ground_texture(resolve_texture(args.texture, args.texture_scale), extent)
    config = SceneConfig(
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
        pitch_rad=args.pitch,
        roll_rad=args.roll,
    )
    if not (args.led or args.daylight):
        print(
            "mvio render: note: no light (--no-led --no-daylight): signals are 0", file=sys.stderr
        )
    scene = SensorScene(
        geometry, mask, ground, config, variant=args.variant, terrain_extent_m=extent
    )
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if traj is None:
        m = measure(scene, first[0], args.spp, args.seed)
        sig = signals_dict([0.0], m.irradiance[None], m.stderr[None], args.volts_per_w_m2)
        crosstalk, per_step, spp = m.crosstalk, m.seconds, m.spp
    else:

        def progress(i, n):
            if i == n or i % max(1, n // 10) == 0:
                print(f"  step {i}/{n}", file=sys.stderr)

        ts = render_trajectory(scene, traj, args.spp, args.seed, args.rate, progress)
        sig = signals_dict(ts.t_s, ts.irradiance, ts.stderr, args.volts_per_w_m2)
        crosstalk, per_step, spp = ts.crosstalk, ts.seconds_per_step, ts.spp
    sig["crosstalk"] = crosstalk
    save_signals(out / "signals.npz", sig)
    written = [out / "signals.npz"]
    if args.views > 0:
        views = render_views(scene, first[0], args.views, spp=8, seed=args.seed)
        written += write_views(out / "views", views, title=f"{ground.name}, {params.kind}")
    if args.kernels:
        for k, name in enumerate(DETECTOR_NAMES):
            K, meta = response_kernel(
                scene, first[0], k, spp=max(args.spp, 1 << 18), seed=args.seed
            )
            tag = name.replace("+", "p").replace("-", "m")
            written.append(write_exr(out / "kernels" / f"kernel_{tag}.exr", K))
        grid = {
            k: v for k, v in meta.items() if k not in ("detector", "detector_name", "irradiance")
        }
    meta = {
        "render": {
            "spp": int(spp),
            "seed": args.seed,
            "seconds_total": time.perf_counter() - t0,
            "seconds_per_step": per_step,
            "steps": int(len(sig["t"])),
            "volts_per_w_m2": args.volts_per_w_m2,
            "crosstalk": {n: float(c) for n, c in zip(DETECTOR_NAMES, crosstalk)},
        },
        **scene.describe(),
    }
    if args.kernels:
        meta["kernels"] = grid
    atomic_write_text(out / "render.toml", dumps_toml(meta))
    written.append(out / "render.toml")
    e = sig["irradiance"].mean(0)
    print(
        f"rendered {len(sig['t'])} step(s) at {spp} spp ({per_step:.3g} s/step); mean irradiance "
        + ", ".join(f"{n} {v:.4g}" for n, v in zip(DETECTOR_NAMES, e))
        + " W/m^2"
    )
    print(f"wrote {len(written)} files under {out}")
    return 0
