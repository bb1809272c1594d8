"""Noise per second of the direct differential estimator against independent renders.

    .venv/bin/python benchmarks/differential_render.py [--light daylight|led|ambient]
        [--spp N] [--poses N] [--small-budget] [--variant NAME]

Same scene, same poses, both estimators in the same run, alternating (stock first, then
the direct one, pose by pose), after a warm-up that compiles both. For each pose:
efficiency = (SE^2 x seconds of the independent renders' s_cos, s_sin) / (the same of
``scenes.differential.measure_differential``), SE^2 averaged over s_cos and s_sin; the
independent renders' SE of s = E+ - E- is the two detectors' SEs in quadrature. Reports the
geometric mean over poses with a 95 % t-interval of the log ratio, and as its last line
``efficiency: N.NNx``.

``--small-budget``: instead, the relative noise RMS(SE) / RMS(s) of s_cos and s_sin the
direct estimator reaches over held-out poses (the calibration's validation poses: x, y
uniform in +-5 cm, any yaw, h in [0.75, 1.25] h_nom, the four held-out textures of the
``small`` scale at 0.5 mm/px) at the ``small`` scale's differential budget
(``SCALE_SPECS['small'].diff_spp`` paths per detector, ``DAYLIGHT_SPP_FACTOR`` x that in
daylight).

Scene: Fixed Gabor masks, the calibration's lights (``scenes.calibrate.renders.light_config``:
ambient = unshadowed uniform light with baffles and no shield; led and daylight = the
default housing with its shield), the gravel texture at 0.5 mm/px.
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np


def _scene(light: str, texture: str, variant):
    from optics import Mask, SensorGeometry
    from optics.textures import builtin_texture
    from scenes.calibrate.renders import light_config
    from scenes.scene import SensorScene

    tex = builtin_texture(texture, pixel_size_m=0.5e-3)
    return SensorScene(SensorGeometry(), Mask(), tex, light_config(light), variant=variant)


def _poses(rng, n: int, h_nom: float = 0.06):
    from scenes.scene import Pose

    return [
        Pose(
            float(rng.uniform(-0.05, 0.05)),
            float(rng.uniform(-0.05, 0.05)),
            float(rng.uniform(-math.pi, math.pi)),
            float(rng.uniform(0.75, 1.25) * h_nom),
        )
        for _ in range(n)
    ]


def efficiency(args) -> None:
    from scipy import stats

    from scenes.differential import measure_differential
    from scenes.render import measure

    sc = _scene(args.light, "gravel", args.variant)
    poses = _poses(np.random.default_rng(args.seed), args.poses)
    measure(sc, poses[0], args.spp, 0)  # compile both
    measure_differential(sc, poses[0], args.spp, 0)
    ratios, rows = [], []
    for i, pose in enumerate(poses):
        m = measure(sc, pose, args.spp, 1000 + i)
        d = measure_differential(sc, pose, args.spp, 1000 + i)
        v_ind = 0.5 * (m.stderr[0] ** 2 + m.stderr[1] ** 2 + m.stderr[2] ** 2 + m.stderr[3] ** 2)
        v_new = 0.5 * (d.s_cos_stderr**2 + d.s_sin_stderr**2)
        r = (v_ind * m.seconds) / (v_new * d.seconds)
        ratios.append(r)
        rows.append((m.seconds, d.seconds, math.sqrt(v_ind), math.sqrt(v_new)))
        print(
            f"pose {i}: independent {m.seconds:.3f} s, SE(s) {math.sqrt(v_ind):.3e}; direct "
            f"{d.seconds:.3f} s, SE(s) {math.sqrt(v_new):.3e}; variance x time ratio {r:.2f}"
        )
    lr = np.log(ratios)
    half = stats.t.ppf(0.975, len(lr) - 1) * lr.std(ddof=1) / math.sqrt(len(lr))
    t_ind, t_new, s_ind, s_new = np.array(rows).T
    print(
        f"light {args.light}, {args.spp} paths per detector, {len(poses)} poses, load "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    se_ratio = np.exp(np.mean(np.log(s_ind / s_new)))
    t_ratio = np.exp(np.mean(np.log(t_ind / t_new)))
    print(f"SE ratio (independent / direct) at equal paths: {se_ratio:.2f}; time: {t_ratio:.2f}")
    print(
        f"95% CI of the efficiency (geometric): [{math.exp(lr.mean() - half):.2f}, "
        f"{math.exp(lr.mean() + half):.2f}]"
    )
    print(f"efficiency: {math.exp(lr.mean()):.2f}x")


def small_budget(args) -> None:
    from scenes.calibrate.pipeline import DAYLIGHT_SPP_FACTOR, SCALE_SPECS
    from scenes.differential import measure_differential

    small = SCALE_SPECS["small"]

    lights = [args.light] if args.light_given else ["ambient", "led", "daylight"]
    for li, light in enumerate(lights):
        spp = small.diff_spp * (DAYLIGHT_SPP_FACTOR if light == "daylight" else 1)
        rng = np.random.default_rng(args.seed + li)
        s, se, secs = [], [], []
        for tname in small.val_textures:
            sc = _scene(light, tname, args.variant)
            for pose in _poses(rng, args.poses_per_texture):
                d = measure_differential(sc, pose, spp, int(rng.integers(1 << 31)))
                s.append((d.s_cos, d.s_sin))
                se.append((d.s_cos_stderr, d.s_sin_stderr))
                secs.append(d.seconds)
        s, se = np.array(s), np.array(se)
        rel = np.sqrt(np.mean(se**2, 0) / np.mean(s**2, 0))
        print(
            f"{light}: {len(s)} held-out poses, {spp} paths per detector, "
            f"relative noise s_cos {100 * rel[0]:.2f} %, s_sin {100 * rel[1]:.2f} % "
            f"(RMS s = {np.sqrt(np.mean(s**2, 0))}, {np.median(secs):.2f} s per pose)"
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--light", default=None, choices=("ambient", "led", "daylight"))
    ap.add_argument("--spp", type=int, default=1 << 16)
    ap.add_argument("--poses", type=int, default=8)
    ap.add_argument("--poses-per-texture", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--small-budget", action="store_true")
    ap.add_argument("--variant", default=None)
    args = ap.parse_args(argv)
    args.light_given = args.light is not None
    if args.light is None:
        args.light = "daylight"
    if args.poses < 2:
        ap.error(f"--poses must be at least 2, got {args.poses}")
    if args.small_budget:
        small_budget(args)
    else:
        efficiency(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
