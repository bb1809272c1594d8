"""The evaluation's outdoor signals on terrain against the planar path, in one run.

``mvio.evaluation.simulator_signals``' simulation (``optics.simulator.simulate``, fast path,
the evaluation's default optics and lighting) on the first S seconds (from 3 s in) of the
suite's first outdoor trajectory, over its 1 mm / 5 cm height field with the chassis
resting on it, three ways:

* planar: the same motion over flat ground (the planar code path);
* rays: terrain model ``rays`` as shipped (``optics.terrain.cast_grid``: every
  ``GRID_STRIDE``-th row and column of the fast grid's rays cast exactly, the hits' heights
  in between by cubic spline);
* rays_exact: every ray cast exactly (``optics.terrain.intersect_rays``, the slow reference).

Prints seconds per simulated second of each (min of ``--repeats``), the ratios
``terrain / planar`` and ``exact / rays``, and the distance of ``rays`` from ``rays_exact``:
relative r.m.s. of the optical signals and of the mean-removed differential signals.

    PYTHONPATH=. python benchmarks/terrain_cast.py [--seconds 1] [--repeats 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import torch

from codesign.synth import chassis_attitude
from mvio import evaluation as ev
from optics.masks import FIXED_GABOR, Mask
from optics.simulator import Electronics, Illumination, simulate
from optics.trajectory import Trajectory


def rel_rms(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(((a - b).pow(2).mean() / b.pow(2).mean()).sqrt())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    cfg = ev.EvalConfig(n_indoor=0, n_outdoor=1, duration_s=12.0)
    spec = next(s for s in ev.suite(cfg) if s.scenario.environment == "outdoor")
    geo = ev.SensorGeometry()
    n, off = int(round(args.seconds * 1000)), 3000

    def head(traj):
        cols = (traj.t_s, traj.x_m, traj.y_m, traj.yaw_rad, traj.h_m)
        extra = {k: v[off : off + n] for k, v in traj.extra.items()}
        return Trajectory(*(a[off : off + n] for a in cols), extra, traj.source)

    on = head(ev.make_trajectory(spec, cfg, geo.h_nom_m))
    flat_cfg = dataclasses.replace(cfg, outdoor_terrain_amplitude_m=0.0)
    flat = head(ev.make_trajectory(spec, flat_cfg, geo.h_nom_m))
    field = ev.trajectory_terrain(spec, cfg, geo.h_nom_m)
    mask, ground = Mask(FIXED_GABOR, learnable=False), ev.heldout_ground(spec.seed, 1.0)
    light = Illumination(**spec.scenario.illumination)
    sim_s = n / 1000.0

    def run(traj, terrain, model):
        best, res = math.inf, None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            with torch.no_grad():
                res = simulate(
                    traj,
                    ground,
                    mask,
                    geo,
                    illumination=light,
                    electronics=Electronics(enabled=False),
                    terrain=terrain,
                    attitude=chassis_attitude(traj),
                    terrain_model=model,
                )
            best = min(best, time.perf_counter() - t0)
        return res, best / sim_s

    run(flat, None, "rays")  # warm-up: first-call costs out of the timings
    planar, t_planar = run(flat, None, "rays")
    grid, t_grid = run(on, field, "rays")
    exact, t_exact = run(on, field, "rays_exact")
    diff = [
        rel_rms(a - a.mean(), b - b.mean())
        for a, b in ((grid.s_cos, exact.s_cos), (grid.s_sin, exact.s_sin))
    ]
    print(
        f"outdoor run, {sim_s:g} s, {field.amplitude_m:g} m / {field.wavelength_m:g} m terrain: "
        f"seconds per simulated second: planar {t_planar:.3f}, rays {t_grid:.3f}, "
        f"rays_exact {t_exact:.3f}"
    )
    print(
        f"rays / planar: {t_grid / t_planar:.1f}x; rays_exact / planar: {t_exact / t_planar:.1f}x"
    )
    print(f"rays_exact / rays: {t_exact / t_grid:.1f}x")
    print(
        f"rays vs rays_exact: optical {rel_rms(grid.optical, exact.optical):.2e}, "
        f"differential {max(diff):.2e} (relative r.m.s.)"
    )


if __name__ == "__main__":
    main()
