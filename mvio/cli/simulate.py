"""``mvio simulate``: the analytic simulator on a trajectory file and a texture
(a thin layer over :func:`optics.signals.simulate_to_file`).

The NPZ it writes holds, besides the signals, ``settings``: a JSON object of every setting
the simulation used (:func:`settings_record`), so a signals file says how it was made.
"""

from __future__ import annotations

import argparse
import errno
import hashlib
import json
import os
from dataclasses import fields
from pathlib import Path

from optics.calibration import LIGHT_NAMES
from optics.simulator import PATHS
from optics.textures import BUILTIN_NAMES, DEFAULT_PIXEL_SIZE_M

from .argtypes import finite_float, positive_float
from .parsing import add_command, renamed

STRAIGHT_RUN = {"speed_m_s": 0.2, "duration_s": 2.0}
"""The straight run simulated without ``--trajectory``: its speed (m/s) and duration (s)."""

DEFAULT_LIGHT = "ambient"
"""The calibrated light used with ``--calibration`` and no ``--light``."""


def register(sub) -> None:
    p = add_command(
        sub,
        "simulate",
        help="simulate the four detector signals along a trajectory",
        description="Simulate the four detector voltages and s_cos, s_sin with the analytic "
        "simulator. The texture is centred on world (0, 0) and tiled beyond its edges. The "
        "NPZ records every setting used (key 'settings', a JSON object).",
    )
    p.add_argument(
        "--trajectory",
        type=Path,
        metavar="FILE",
        help="CSV (t,x,y,yaw,h) or NPZ (default: a straight run at --speed-m-s for "
        "--duration-s at --h-nom-m, 1 kHz)",
    )
    p.add_argument(
        "--texture",
        default="gravel",
        metavar="SPEC",
        help=f"built-in name ({', '.join(BUILTIN_NAMES)}; 'name-SEED' for a seed), an "
        "image file, or a folder of images (random tiles)",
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
        help="mask TOML ([mask] kind, xi0, sigma, alpha) (default: the paper's Fixed Gabor "
        "(6, 1, 1))",
    )
    p.add_argument(
        "--h-nom-m", type=positive_float, default=0.06, metavar="M", help="nominal height, m"
    )
    p.add_argument(
        "--speed-m-s",
        type=finite_float,
        metavar="V",
        help=f"straight-run speed, m/s (default: {STRAIGHT_RUN['speed_m_s']:g}; not with "
        "--trajectory)",
    )
    p.add_argument(
        "--duration-s",
        type=positive_float,
        metavar="S",
        help=f"straight-run duration, s (default: {STRAIGHT_RUN['duration_s']:g}; not with "
        "--trajectory)",
    )
    p.add_argument(
        "--calibration",
        type=Path,
        metavar="TOML",
        help="calibration.toml from mvio calibrate (default: none, the documented optics, "
        "gain and light)",
    )
    p.add_argument(
        "--light",
        choices=LIGHT_NAMES,
        help=f"which calibrated light to simulate; needs --calibration (default: "
        f"{DEFAULT_LIGHT} with --calibration)",
    )
    p.add_argument(
        "--path",
        choices=PATHS,
        default="fast",
        help="simulator path: fast, or reference (the slower, independent implementation "
        "the fast one is tested against; docs/optics.md)",
    )
    p.add_argument("--no-noise", action="store_true", help="switch off read/quantisation noise")
    p.add_argument(
        "--seed",
        type=int,
        metavar="N",
        help="noise seed, an integer (default: 0; not with --no-noise)",
    )
    p.add_argument(
        "--device",
        default="cpu",
        metavar="NAME",
        help="torch device to simulate on (cpu, cuda, cuda:1, ...; the noise is the same)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="NPZ", help="signals NPZ to write")
    p.add_argument(
        "--plot",
        type=Path,
        metavar="PNG",
        help="PNG plot of the detectors and s_cos, s_sin (default: none)",
    )
    renamed(p, "--h-nom", "--h-nom-m")
    renamed(p, "--speed", "--speed-m-s")
    renamed(p, "--duration", "--duration-s")
    renamed(p, "--texture-scale", "--texture-scale-m-per-px")
    p.set_defaults(func=run_simulate)


def _refuse_no_ops(args: argparse.Namespace) -> None:
    """Flags that would change nothing are refused, each saying what to pass instead."""
    if args.light is not None and args.calibration is None:
        raise ValueError(
            f"--light {args.light} needs --calibration CALIBRATION.toml (from mvio calibrate): "
            "without one the simulator uses its documented light and ignores --light"
        )
    if args.trajectory is not None:
        for flag, v in (("--speed-m-s", args.speed_m_s), ("--duration-s", args.duration_s)):
            if v is not None:
                raise ValueError(
                    f"{flag} {v:g} sets the straight run, which --trajectory "
                    f"{str(args.trajectory)!r} replaces: give one of them"
                )
    if args.no_noise and args.seed is not None:
        raise ValueError(f"--seed {args.seed} draws the noise, which --no-noise switches off")
    if args.out.is_dir():
        raise IsADirectoryError(errno.EISDIR, "--out is a folder; give the NPZ file", str(args.out))


def _sha256(path: Path | None) -> str | None:
    if path is None or not Path(path).is_file():
        return None
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def settings_record(job) -> dict:
    """Every setting of the :class:`optics.signals.SignalsJob` ``job`` as JSON values (its
    outputs, ``out`` and ``plot``, left out; paths as given), None for those that did not
    apply (the straight run's speed and duration with a trajectory, the light without a
    calibration, the seed without noise), and the SHA-256 of each input file."""
    from optics import __version__

    rec = {}
    for f in fields(job):
        if f.name in ("out", "plot"):
            continue
        v = getattr(job, f.name)
        rec[f.name] = str(v) if isinstance(v, Path) else v
    if job.trajectory is not None:
        rec["speed_m_s"] = rec["duration_s"] = None
    if job.calibration is None:
        rec["light"] = None
    if not job.noise:
        rec["seed"] = None
    for name in ("trajectory", "mask_params", "calibration", "texture"):
        rec[f"{name}_sha256"] = _sha256(Path(rec[name]) if rec[name] is not None else None)
    rec["mvio_version"] = __version__
    return rec


def run_simulate(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import numpy as np

    from common.io import save_npz_atomic
    from optics.signals import SignalsJob, simulate_to_file

    _refuse_no_ops(args)
    straight = args.trajectory is None
    job = SignalsJob(
        out=args.out,
        texture=args.texture,
        texture_scale_m_per_px=args.texture_scale_m_per_px,
        trajectory=args.trajectory,
        speed_m_s=STRAIGHT_RUN["speed_m_s"] if args.speed_m_s is None else args.speed_m_s,
        duration_s=STRAIGHT_RUN["duration_s"] if args.duration_s is None else args.duration_s,
        mask_params=args.mask_params,
        h_nom_m=args.h_nom_m,
        calibration=args.calibration,
        light=args.light or DEFAULT_LIGHT,
        path=args.path,
        noise=not args.no_noise,
        seed=0 if args.seed is None else args.seed,
        device=args.device,
        plot=args.plot,
    )
    record = settings_record(job)
    # the signals go to a hidden file first; the NPZ appears once, with its settings
    part = args.out.parent / f".{args.out.name}.{os.getpid()}.unrecorded.npz"
    try:
        f = simulate_to_file(replace(job, out=part))
        with np.load(part, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        save_npz_atomic(args.out, **arrays, settings=np.array(json.dumps(record)))
    finally:
        part.unlink(missing_ok=True)
    what = f"{job.path} path" + (", straight run" if straight else "")
    print(f"wrote {args.out} ({f.n_samples} samples, {what}; settings in its 'settings' key)")
    if f.plot is not None:
        print(f"wrote {f.plot}")
    return 0
