"""Accuracy of the fast path against its own grid resolution: the samples-per-cycle criterion.

    PYTHONPATH=. .venv/bin/python benchmarks/fast_resolution.py

For Gabor masks of several xi0 (cycles per mask width) and ``OpticsSettings.fast_resolution``
N (ground-grid samples per mask width), prints the relative RMS difference of the zero-mean
differential signals (s_cos, s_sin) from the N = 128 result, against the samples per cycle
N / xi0, averaged over built-in textures on a turning run (the accuracy benchmark's run).
The table backs ``optics.simulator.MIN_SAMPLES_PER_CYCLE`` (docs/optics.md).
"""

from __future__ import annotations

import argparse

import torch

import optics.simulator
from optics import Mask, SensorGeometry
from optics.crosscheck import NO_ELECTRONICS, curvy_run
from optics.masks import MaskParams
from optics.simulator import OpticsSettings, simulate
from optics.textures import builtin_texture

XI0 = (3.0, 6.0, 9.0, 12.0, 15.9)
RES = (16, 24, 32, 48, 64, 96)
TEXTURES = ("gravel", "brick", "grass")


def diff(mask, tex, geo, poses, n):
    with torch.no_grad():
        r = simulate(
            poses,
            tex,
            mask,
            geo,
            optics=OpticsSettings(fast_resolution=n),
            electronics=NO_ELECTRONICS,
        )
    return torch.cat([r.s_cos - r.s_cos.mean(), r.s_sin - r.s_sin.mean()], -1)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--xi0", type=float, nargs="+", default=XI0, help="mask carriers")
    ap.add_argument("--resolutions", type=int, nargs="+", default=RES, help="grids N")
    ap.add_argument("--textures", nargs="+", default=TEXTURES, help="built-in textures")
    ap.add_argument("--steps", type=int, default=200, help="poses of the turning run")
    args = ap.parse_args(argv)
    # measure the grids the simulator refuses / warns about too
    optics.simulator.check_fast_sampling = lambda xi0, opt: opt.fast_resolution / xi0
    geo = SensorGeometry()
    poses = curvy_run(args.steps)
    rows = []
    for xi0 in args.xi0:
        mask = Mask(MaskParams(xi0=xi0), learnable=False)
        errs = {n: [] for n in args.resolutions}
        for name in args.textures:
            tex = builtin_texture(name)
            ref = diff(mask, tex, geo, poses, 128)
            for n in args.resolutions:
                a = diff(mask, tex, geo, poses, n)
                errs[n].append(float((a - ref).norm() / ref.norm()))
        for n in args.resolutions:
            e = errs[n]
            rows.append((n / xi0, xi0, n, sum(e) / len(e), max(e)))
    print(f"{'samples/cycle':>13s} {'xi0':>5s} {'N':>4s} {'mean rRMS':>10s} {'max rRMS':>9s}")
    for spc, xi0, n, m, mx in sorted(rows):
        print(f"{spc:13.2f} {xi0:5.1f} {n:4d} {100 * m:9.1f}% {100 * mx:8.1f}%")


if __name__ == "__main__":
    main()
