"""Seconds per four-detector measurement against spp, with its relative noise.

    .venv/bin/python benchmarks/render.py [--variant cuda_ad_mono] [--out FILE.json]

Default scene: Fixed Gabor masks, the ``gravel`` texture at 0.5 mm/px, daylight only, the
shield fitted, planar ground, h = 6 cm. Each spp is measured at several poses along a line
(the sensor moves, nothing recompiles) after a warm-up; the table gives the median wall time
per measurement and the mean relative standard error over the four detectors. Also timed:
one reverse-mode response-kernel pass and the mask-parameter gradients.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default=None)
    ap.add_argument("--spp", type=int, nargs="+", default=[4096, 16384, 65536, 262144, 1048576])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    ap.add_argument("--kernel-spp", type=int, default=1 << 18, help="response-kernel paths")
    ap.add_argument("--gradient-spp", type=int, default=1 << 16, help="gradient paths per pass")
    args = ap.parse_args(argv)

    from optics import Mask, SensorGeometry
    from optics.textures import builtin_texture
    from scenes.render import mask_parameter_gradients, measure, response_kernel
    from scenes.scene import Pose, SensorScene

    scene = SensorScene(SensorGeometry(), Mask(), builtin_texture("gravel"), variant=args.variant)
    import drjit as dr

    device = platform.processor() or platform.machine()
    if scene.variant.startswith("cuda"):
        device = "CUDA GPU"
    rows = []
    measure(scene, Pose(0, 0, 0, 0.06), 4096, 0)  # compile
    for spp in args.spp:
        measure(scene, Pose(-0.01, 0, 0, 0.06), spp, 0)  # warm (pass size may differ)
        secs, rel = [], []
        for i in range(args.repeats):
            m = measure(scene, Pose(0.002 * i, 0.0, 0.0, 0.06), spp, seed=100 + i)
            secs.append(m.seconds)
            rel.append(float(np.mean(m.stderr / m.irradiance)))
        rows.append(
            {
                "spp": spp,
                "seconds": statistics.median(secs),
                "rel_stderr": float(np.mean(rel)),
                "crosstalk": m.crosstalk.round(4).tolist(),
            }
        )
        print(
            f"spp {spp:>8d}: {rows[-1]['seconds']:.4f} s per 4-detector measurement, "
            f"relative stderr {rows[-1]['rel_stderr']:.2e}"
        )
    t0 = time.perf_counter()
    response_kernel(scene, Pose(0, 0, 0, 0.06), 0, spp=args.kernel_spp, seed=0)
    t_k0 = time.perf_counter() - t0
    t0 = time.perf_counter()
    response_kernel(scene, Pose(0.001, 0, 0, 0.06), 0, spp=args.kernel_spp, seed=1)
    t_k = time.perf_counter() - t0
    t0 = time.perf_counter()
    mask_parameter_gradients(scene, Pose(0, 0, 0, 0.06), spp=args.gradient_spp, passes=2)
    t_g = time.perf_counter() - t0
    print(
        f"response kernel, {args.kernel_spp} spp, one detector: {t_k:.3f} s "
        f"(first call {t_k0:.3f} s)"
    )
    print(
        f"mask-parameter gradients, 4 detectors x 2 passes x {args.gradient_spp} spp: {t_g:.3f} s"
    )
    res = {
        "variant": scene.variant,
        "device": device,
        "drjit": dr.__version__,
        "rows": rows,
        "kernel_seconds_262144spp": t_k,
        "gradients_seconds": t_g,
    }
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
