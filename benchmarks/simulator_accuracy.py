"""Fast path against reference path: signal and gradient agreement on several textures.

    .venv/bin/python benchmarks/simulator_accuracy.py

Prints, per texture, the relative RMS difference of the four detector signals and of the
zero-mean differential signals, their correlation, and the cosine similarity of each column
of the Jacobian d(s_cos, s_sin)/d(xi0, sigma, alpha), on a turning, accelerating run with
height vibration (the same run the tests use).
"""

from __future__ import annotations

import argparse

import torch

from optics import Mask, SensorGeometry
from optics.crosscheck import NO_ELECTRONICS, curvy_run, mask_jacobian, rel_rms
from optics.simulator import simulate
from optics.textures import builtin_texture

TEXTURES = ("gravel", "brick", "grass", "fractal", "pebbles", "white")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--textures", nargs="+", default=TEXTURES, help="built-in textures")
    ap.add_argument("--steps", type=int, default=300, help="poses of the turning run")
    args = ap.parse_args(argv)
    geo = SensorGeometry()
    poses = curvy_run(args.steps)
    print(
        f"{'texture':10s} {'det rRMS':>9s} {'diff rRMS':>10s} {'diff corr':>10s} "
        f"{'J cos xi0':>10s} {'J cos sig':>10s} {'J cos alp':>10s}"
    )
    for name in args.textures:
        tex = builtin_texture(name)
        with torch.no_grad():
            f = simulate(poses, tex, Mask(), geo, electronics=NO_ELECTRONICS)
            r = simulate(poses, tex, Mask(), geo, electronics=NO_ELECTRONICS, path="reference")
        a = torch.cat([f.s_cos - f.s_cos.mean(), f.s_sin - f.s_sin.mean()], -1)
        b = torch.cat([r.s_cos - r.s_cos.mean(), r.s_sin - r.s_sin.mean()], -1)
        corr = float(torch.corrcoef(torch.stack([a[0], b[0]]))[0, 1])
        jf = mask_jacobian("fast", poses[:150], tex, geo)
        jr = mask_jacobian("reference", poses[:150], tex, geo)
        cos = torch.nn.functional.cosine_similarity(jf, jr, dim=1)
        print(
            f"{name:10s} {rel_rms(f.optical, r.optical):9.4f} {rel_rms(a, b):10.4f} "
            f"{corr:10.5f} {cos[0]:10.5f} {cos[1]:10.5f} {cos[2]:10.5f}"
        )


if __name__ == "__main__":
    main()
