"""``mvio simulate``: the analytic simulator on a trajectory file and a texture."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from optics.cliargs import finite_float, positive_float
from optics.geometry import DETECTOR_NAMES, SensorGeometry
from optics.io import save_npz_atomic
from optics.masks import FIXED_GABOR, Mask, MaskParams
from optics.simulator import PATHS, Electronics, OpticsSettings, simulate
from optics.textures import DEFAULT_PIXEL_SIZE_M, TileMosaic, resolve_texture
from optics.trajectory import load_trajectory, straight_run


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


def _device(name: str) -> torch.device:
    try:
        dev = torch.device(name)
    except RuntimeError as e:
        raise ValueError(f"--device {name!r} is not a torch device ({e})") from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {name!r} asked for, but CUDA is not available")
    return dev


def run_simulate(args: argparse.Namespace) -> int:
    from optics.calibration import apply_calibration, calibrated_geometry

    geometry = calibrated_geometry(args.calibration, SensorGeometry(h_nom_m=args.h_nom))
    params = MaskParams.load(args.mask_params) if args.mask_params else FIXED_GABOR
    device = _device(args.device)
    mask = Mask(params, learnable=False).to(device)
    tex = resolve_texture(args.texture, args.texture_scale)
    ground = TileMosaic(tex) if isinstance(tex, list) else tex
    if args.trajectory:
        traj = load_trajectory(args.trajectory)
    else:
        traj = straight_run(args.speed, args.duration, 1000.0, geometry.h_nom_m)
    el = Electronics(read_noise=not args.no_noise, quantisation=not args.no_noise)
    opt, el, illum = apply_calibration(
        args.calibration, args.light, optics=OpticsSettings(), electronics=el
    )
    gen = torch.Generator().manual_seed(args.seed)
    with torch.no_grad():
        res = simulate(
            torch.as_tensor(traj.poses, device=device),
            ground,
            mask,
            geometry,
            optics=opt,
            electronics=el,
            illumination=illum,
            path=args.path,
            generator=gen,
        )
    sig = res.numpy(0)
    save_npz_atomic(args.out, **sig, detector_names=np.array(DETECTOR_NAMES))
    print(f"wrote {args.out} ({len(sig['t'])} samples, {args.path} path)")
    if args.plot:
        plot_signals(sig, args.plot, title=f"{ground.name}, {params.kind} xi0={params.xi0:g}")
        print(f"wrote {args.plot}")
    return 0


def plot_signals(sig: dict, path: Path, title: str = "") -> Path:
    """The four detectors and s_cos, s_sin against time, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from optics.io import atomic_write_bytes

    fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for k, name in enumerate(DETECTOR_NAMES):
        ax[0].plot(sig["t"], sig["detectors"][:, k], lw=0.8, label=name)
    ax[0].set_ylabel("detector (V)")
    ax[0].legend(ncol=4, fontsize=8)
    ax[1].plot(sig["t"], 1e3 * sig["s_cos"], lw=0.8, label="s_cos")
    ax[1].plot(sig["t"], 1e3 * sig["s_sin"], lw=0.8, label="s_sin")
    ax[1].set_ylabel("differential (mV)")
    ax[1].set_xlabel("t (s)")
    ax[1].legend(fontsize=8)
    if title:
        ax[0].set_title(title)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
