"""``mvio simulate-log``: a synthetic recording log (the documented format) through a run's
masks at its geometry, for ``mvio odometry`` (a thin layer over
:func:`odometry.simlog.simulate_log`)."""

from __future__ import annotations

from pathlib import Path

from codesign.shipped import names_text

from .argtypes import finite_float, positive_float
from .parsing import add_command

ACCEL_M_S2 = 2.0
"""The run's speed ramps up at this acceleration after the rest (m/s^2)."""


def register(sub) -> None:
    p = add_command(
        sub,
        "simulate-log",
        help="simulate a recording log (four detectors at 41.6 kHz, gyro, reference poses) "
        "through a run's masks",
        description="Simulate a recording in the log format mvio odometry reads "
        "(docs/odometry.md): --static-s at rest (for the gyro bias), then a ramp at "
        f"{ACCEL_M_S2:g} m/s^2 to --speed-m-s, turning by --turn-rad at a constant yaw rate, "
        "over a mosaic of the run's held-out test textures (split.json), seen through the "
        "run's masks at its height; mains flicker, read noise and quantisation at the DAQ "
        "rate; the reference poses are the true trajectory.",
    )
    p.add_argument(
        "--run",
        required=True,
        metavar="RUN",
        help=f"trained run folder, or a shipped model ({names_text()}; docs/models.md)",
    )
    p.add_argument("--out", required=True, type=Path, metavar="NPZ", help="log NPZ to write")
    p.add_argument(
        "--speed-m-s", type=finite_float, default=1.0, metavar="V", help="cruise speed, m/s"
    )
    p.add_argument(
        "--turn-rad",
        type=finite_float,
        default=0.6,
        metavar="A",
        help="heading change while driving (at a constant yaw rate), rad",
    )
    p.add_argument(
        "--duration-s", type=positive_float, default=4.0, metavar="S", help="log length, s"
    )
    p.add_argument(
        "--static-s", type=positive_float, default=1.0, metavar="S", help="rest at the start, s"
    )
    p.add_argument(
        "--seed", type=int, default=0, metavar="N", help="noise and mosaic seed, an integer"
    )
    p.set_defaults(func=run_simulate_log)


def run_simulate_log(args) -> int:
    import numpy as np

    from codesign.run import load_run
    from odometry.fusion import integrate_unicycle
    from odometry.logs import save_log
    from odometry.simlog import SimLogSettings, simulate_log
    from optics.textures import TileMosaic, resolve_texture

    if args.duration_s <= args.static_s:
        raise ValueError(
            f"--duration-s {args.duration_s:g} must exceed --static-s {args.static_s:g}"
        )
    if args.out.suffix.lower() != ".npz":
        raise ValueError(f"--out must name a .npz file, got {str(args.out)!r}")
    run = load_run(args.run)  # RunLoadError names the bad file or lists the shipped models
    cfg = run.config.resolved()
    names = run.split.get("textures", {}).get("test") or []
    if not names:
        raise ValueError(f"{run.name}: its split.json names no test textures")
    textures = tuple(resolve_texture(n, cfg.data.texture_pixel_size_m) for n in names)
    ground = TileMosaic(textures, cfg.data.tile_m, args.seed)
    t = np.arange(0.0, args.duration_s, 1e-3)
    moving = np.clip(t - args.static_s, 0.0, None)
    v = np.sign(args.speed_m_s) * np.minimum(ACCEL_M_S2 * moving, abs(args.speed_m_s))
    w = np.where(t < args.static_s, 0.0, args.turn_rad / (args.duration_s - args.static_s))
    truth = integrate_unicycle(t, v, w, h_m=run.geometry.h_nom_m, source="mvio simulate-log")
    settings = SimLogSettings(static_s=args.static_s)
    log = simulate_log(truth, ground, run.mask(), run.geometry, settings, seed=args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_log(log, args.out)
    print(
        f"wrote {args.out}: {args.duration_s:g} s at {log.daq_rate_hz:.0f} Hz through the masks "
        f"of {run.name} at h = {run.geometry.h_nom_m:g} m, {args.speed_m_s:g} m/s over "
        f"{', '.join(names)}"
    )
    return 0
