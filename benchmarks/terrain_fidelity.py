"""How well the optics simulator's terrain and attitude model follows undulating and tilted
renders (issue 15's goals: <= 1 % at 1 mm r.m.s., <= 3 % at 8 mm, <= 1 % at 3 deg pitch).

Renders: Mitsuba (``scenes.render.measure``) under the ``ambient`` light (the simulator's
idealisation: uniform unshadowed light, baffled films), with the scene's own ``Terrain``
(``Terrain.height_field`` is what the simulator casts rays onto) and chassis pitch/roll, at
poses drawn like ``scenes.calibrate``'s terrain study. Simulation: ``optics.simulate`` of the
same poses, planar and with ``terrain=`` / ``attitude=``. One gain per detector is fitted to
the planar renders (least squares) and applied to every case, so the figures are what the
ground's shape leaves of the planar fit. Reported per case: relative RMS error of the four
detectors and of (s_cos, s_sin) for the planar and the terrain model, and the renders'
Monte Carlo noise on the same scale.

    PYTHONPATH=. python benchmarks/terrain_fidelity.py [--poses 8] [--spp 16384] [--path fast]
    PYTHONPATH=. python benchmarks/terrain_fidelity.py --frequency   # pitch vs dominant frequency
    PYTHONPATH=. python benchmarks/terrain_fidelity.py --speed       # fast path: terrain cost
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch

from optics import Mask, SensorGeometry
from optics.simulator import Electronics, OpticsSettings, SettingsError, simulate
from optics.terrain import HeightField
from optics.textures import builtin_texture
from scenes.calibrate.renders import light_config
from scenes.config import Terrain
from scenes.render import measure
from scenes.scene import Pose, SensorScene

EXTENT = (-0.25, 0.25, -0.25, 0.25)


def rr(ref, x):
    return float(np.sqrt(np.mean((x - ref) ** 2) / np.mean(ref**2)))


def diff(a):
    return np.stack([a[:, 0] - a[:, 1], a[:, 2] - a[:, 3]], 1)


def frequency_study(seconds: float = 2.0, v: float = 0.5) -> None:
    """Spectral centroid of s_cos over a white texture: pitched sensors at h against level
    ones at h and at h_eff = (h + f cos theta) / cos^2 theta - f (the central stretch)."""
    geo, mask = SensorGeometry(), Mask()
    tex = builtin_texture("white")
    n = int(seconds * 1000)
    t = np.arange(n) / 1000.0
    f, h = geo.mask_distance_m, geo.h_nom_m
    el = Electronics(enabled=False, gain_v=1.0)

    def centroid(hh, th):
        poses = np.stack([t, v * t, 0 * t, 0 * t, hh + 0 * t], 1)
        att = np.stack([th + 0 * t, 0 * t], 1) if th else None
        with torch.no_grad():
            s = simulate(poses, tex, mask, geo, electronics=el, attitude=att).s_cos[0].numpy()
        p = np.abs(np.fft.rfft((s - s.mean()) * np.hanning(n))) ** 2
        fr = np.fft.rfftfreq(n, 1e-3)
        return float((p * fr).sum() / p.sum())

    c0 = centroid(h, 0.0)
    print(f"spectral centroid of s_cos, level at h = {h} m: {c0:.3f} Hz ({v} m/s, {seconds} s)")
    for th in (0.1, 0.2):
        c = math.cos(th)
        h_eff = (h + c * f) / c**2 - f
        cp, ce = centroid(h, th), centroid(h_eff, 0.0)
        print(
            f"pitch {th} rad: {cp / c0 - 1:+.2%}; level at h_eff = {h_eff:.5f} m: "
            f"{ce / c0 - 1:+.2%}"
        )


def speed_study(steps: int = 500, repeats: int = 3) -> None:
    """Fast-path seconds for one window: planar, tilted over a 1 mm field by tangent planes
    (1.5 m wavelength) and by rays (5 cm); min of ``repeats``, ratios from the same run."""
    geo, mask = SensorGeometry(), Mask()
    tex = builtin_texture("gravel")
    t = np.arange(steps) / 1000.0
    poses = np.stack([t, 0.5 * t, 0 * t, 0 * t, geo.h_nom_m + 0 * t], 1)
    att = np.stack([0.05 + 0 * t, 0.02 + 0 * t], 1)
    el = Electronics(enabled=False, gain_v=1.0)
    runs = {
        "planar": {},
        "plane": dict(terrain=HeightField.gaussian(1e-3, 1.5), attitude=att, terrain_model="plane"),
        "rays": dict(terrain=HeightField.gaussian(1e-3, 0.05), attitude=att, terrain_model="rays"),
    }
    secs = {}
    for name, kw in runs.items():
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            with torch.no_grad():
                simulate(poses, tex, mask, geo, electronics=el, **kw)
            best = min(best, time.perf_counter() - t0)
        secs[name] = best
    for name, s in secs.items():
        print(f"{name:>7}: {s:6.2f} s for {steps} steps ({s / secs['planar']:.2f}x planar)")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=8)
    ap.add_argument("--spp", type=int, default=16384)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--path", choices=("fast", "reference"), default="reference")
    ap.add_argument("--model", choices=("rays", "plane"), default="rays")
    ap.add_argument("--frequency", action="store_true", help="the pitch-frequency study only")
    ap.add_argument("--speed", action="store_true", help="the fast path's cost only")
    args = ap.parse_args(argv)
    if args.frequency:
        frequency_study()
        return
    if args.speed:
        speed_study()
        return
    geo, mask = SensorGeometry(), Mask()
    tex = builtin_texture("gravel")
    rng = np.random.default_rng(args.seed + 999)
    n = args.poses
    poses = np.stack(
        [
            np.arange(n) * 1e-3,
            rng.uniform(-0.08, 0.08, n),
            rng.uniform(-0.08, 0.08, n),
            rng.uniform(-math.pi, math.pi, n),
            geo.h_nom_m * rng.uniform(0.9, 1.1, n),
        ],
        1,
    )
    cases = [("planar", None, 0.0, 0.0)]
    for a in (1e-3, 8e-3):
        cases.append(
            (
                f"{a * 1e3:g} mm rms",
                Terrain("undulating", a, 0.05, args.seed, extent_m=EXTENT),
                0,
                0,
            )
        )
    deg3 = math.radians(3.0)
    cases += [("3 deg pitch", None, deg3, 0.0), ("3 deg roll", None, 0.0, deg3)]
    opt = OpticsSettings() if args.path == "fast" else OpticsSettings(view_resolution=128)
    el = Electronics(enabled=False, gain_v=1.0)
    rows = []
    t0 = time.perf_counter()
    for name, terr, pitch, roll in cases:
        cfg = light_config("ambient", terrain=terr, pitch_rad=pitch, roll_rad=roll)
        scene = SensorScene(geo, mask, tex, cfg, terrain_extent_m=EXTENT)
        ms = [
            measure(scene, Pose(*(float(v) for v in p[1:])), args.spp, args.seed + 31 + i)
            for i, p in enumerate(poses)
        ]
        ren = np.stack([m.irradiance for m in ms])
        se = np.stack([m.stderr for m in ms])
        kw = {}
        if terr is not None:
            kw["terrain"] = terr.height_field()
        if pitch or roll:
            kw["attitude"] = np.tile([pitch, roll], (n, 1))
        with torch.no_grad():
            common = dict(electronics=el, optics=opt, path=args.path)
            planar = simulate(poses, tex, mask, geo, **common).optical[0].numpy()
            try:
                shaped = simulate(
                    poses, tex, mask, geo, terrain_model=args.model, **common, **kw
                ).optical[0]
                shaped = shaped.numpy()
            except SettingsError as e:  # the plane model refuses steep fields
                print(f"{name}: {e}")
                shaped = np.full_like(planar, np.nan)
        rows.append((name, ren, se, planar, shaped))
        print(f"rendered {name} ({time.perf_counter() - t0:.0f} s)", flush=True)
    _, ren0, _, sim0, _ = rows[0]
    gain = (ren0 * sim0).sum(0) / (sim0 * sim0).sum(0)  # per detector, on the planar renders
    print(
        f"\n{n} poses, {args.spp} spp, {args.path} path ({args.model}); rel. RMS vs renders, "
        "planar model -> terrain model [render noise]"
    )
    print(f"{'case':>12} | {'detectors':>26} | {'s_cos, s_sin':>26}")
    for name, ren, se, planar, shaped in rows:
        pl, sh = planar * gain, shaped * gain
        nd = float(np.sqrt(np.mean(se**2) / np.mean(ren**2)))
        sd = np.stack([np.hypot(se[:, 0], se[:, 1]), np.hypot(se[:, 2], se[:, 3])], 1)
        nf = float(np.sqrt(np.mean(sd**2) / np.mean(diff(ren) ** 2)))
        print(
            f"{name:>12} | {rr(ren, pl):7.2%} -> {rr(ren, sh):7.2%} [{nd:6.2%}] | "
            f"{rr(diff(ren), diff(pl)):7.2%} -> {rr(diff(ren), diff(sh)):7.2%} [{nf:6.2%}]"
        )
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
