"""What undulating ground costs the training data: fast-path preparation per window, planar
against terrain (``[synth] terrain_amplitude_m``), the same windows in the same run.

The windows are the config's own (``codesign.data.build_dataset``, validation split): the
same motion, textures and mosaics flat and on the terrain, where the chassis rests on
each trajectory's field (pitch, roll from the wheel contacts). Timed: ``prepare_windows``
(min of ``--repeats``), per window, for

* planar: the flat config (the planar code path);
* terrain: rays cast onto the height field (``optics.terrain``'s caster as shipped);
* terrain, dense steps: the same with ``optics.terrain.TAIL_FRACTION = 0`` (every ray
  stepped until all have converged: the caster before the stragglers were split off);
* terrain, baseline: the same with every ray cast by the caster of git revision
  ``--baseline`` (``optics/terrain.py``'s ``intersect_rays`` there, read with ``git show``;
  default 991beaa, the caster when issue 15's 10x goal was set; no grid interpolation and
  no plain-Newton first pass: :func:`baseline_casting`), timed interleaved with the
  shipped one; the last line ``speed-up: N.NNx`` is baseline / shipped terrain time (the
  same code measured 1.06x on the loaded 2-core machine: that is its noise).

With ``--outdoor-s S`` it also times the evaluation's outdoor simulation
(``mvio.evaluation.simulator_signals`` on the suite's first outdoor trajectory, its first S
seconds, over its terrain and flat, shipped and baseline caster), in seconds per simulated
second.

Preparation is paid once per window per data set (training reuses it every epoch), so the
last line projects the config's whole data set (train + val + test windows).

    PYTHONPATH=. python benchmarks/terrain_prepare.py [--config quick] [--windows 4]
        [--amplitude-m 1e-3] [--wavelength-m 0.05] [--repeats 2] [--baseline 991beaa]
        [--outdoor-s 0]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import subprocess
import sys
import time
import types
from pathlib import Path

import torch

import optics.terrain as T
from codesign import data as D
from codesign.config import load_config
from optics.masks import FIXED_GABOR, Mask


def timed(windows, mask, cfg, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        with torch.no_grad():
            D.prepare_windows(windows, mask, cfg)
        best = min(best, time.perf_counter() - t0)
    return best / len(windows)


@contextlib.contextmanager
def baseline_casting(old_caster):
    """Within: every ray cast by ``old_caster``, as the fast path did at the baseline
    revision (no grid interpolation, ``GRID_STRIDE`` 1; no plain-Newton first pass, which
    would leave the old caster only the rays Newton fails on)."""
    saved = (T.intersect_rays, T.newton_rays, T.GRID_STRIDE)
    T.intersect_rays, T.newton_rays, T.GRID_STRIDE = old_caster, lambda *a, **k: None, 1
    try:
        yield
    finally:
        T.intersect_rays, T.newton_rays, T.GRID_STRIDE = saved


def baseline_caster(rev: str):
    """``intersect_rays`` of ``optics/terrain.py`` at git revision ``rev`` (it runs on
    today's ``TerrainRaster``: the same lookups and bracket)."""
    root = Path(__file__).resolve().parents[1]
    try:
        src = subprocess.run(
            ["git", "show", f"{rev}:optics/terrain.py"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        sys.exit(f"terrain_prepare: cannot read optics/terrain.py at {rev!r}: {e}")
    mod = types.ModuleType("optics._terrain_baseline")
    mod.__package__ = "optics"
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    exec(compile(src, f"{rev}:optics/terrain.py", "exec"), mod.__dict__)
    return mod.intersect_rays


def outdoor_cost(seconds: float, old_caster) -> None:
    """Seconds per simulated second of the evaluation's outdoor simulation (default
    EvalConfig: 1 mm / 5 cm terrain), flat and on terrain, baseline and shipped caster."""
    import dataclasses

    from mvio import evaluation as ev
    from optics.trajectory import Trajectory

    cfg = ev.EvalConfig(n_indoor=0, n_outdoor=1, duration_s=max(12.0, seconds))
    spec = next(s for s in ev.suite(cfg) if s.scenario.environment == "outdoor")
    h = ev.SensorGeometry().h_nom_m
    n = int(round(seconds * 1000))

    def head(traj):
        cols = [a[:n] for a in (traj.t_s, traj.x_m, traj.y_m, traj.yaw_rad, traj.h_m)]
        return Trajectory(*cols, {k: v[:n] for k, v in traj.extra.items()}, traj.source)

    on = head(ev.make_trajectory(spec, cfg, h))
    field = ev.trajectory_terrain(spec, cfg, h)
    flat = head(
        ev.make_trajectory(spec, dataclasses.replace(cfg, outdoor_terrain_amplitude_m=0.0), h)
    )
    mask, geo = Mask(FIXED_GABOR), ev.SensorGeometry()
    ground = ev.heldout_ground(1, 1.0)
    sc = dataclasses.replace(spec.scenario, lighting_change=0.0)
    sim_s = len(on.t_s) / 1000.0

    def run(traj, terrain) -> float:
        t0 = time.perf_counter()
        ev.simulator_signals(traj, sc, mask, geo, 3, ground, terrain)
        return (time.perf_counter() - t0) / sim_s

    flat_s, terr_s = run(flat, None), run(on, field)
    with baseline_casting(old_caster):
        base_s = run(on, field)
    print(
        f"outdoor simulation ({sim_s:g} s, {field.amplitude_m:g} m / {field.wavelength_m:g} m "
        f"terrain): flat {flat_s:.2f} s per s, terrain {terr_s:.2f} s per s, baseline "
        f"{base_s:.2f} s per s; speed-up: {base_s / terr_s:.2f}x"
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="quick")
    ap.add_argument("--windows", type=int, default=4)
    ap.add_argument("--amplitude-m", type=float, default=1e-3)
    ap.add_argument("--wavelength-m", type=float, default=0.05)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--baseline", default="991beaa", help="git revision of the old caster")
    ap.add_argument("--outdoor-s", type=float, default=0.0, help="also time S s outdoors")
    args = ap.parse_args(argv)
    if args.outdoor_s < 0:
        sys.exit(f"terrain_prepare: --outdoor-s must be >= 0, got {args.outdoor_s!r}")
    old_caster = baseline_caster(args.baseline)
    cfg = load_config(args.config).resolved()
    d = cfg.data  # the data set the projection is for
    cfg = cfg.with_section("data", n_val_windows=args.windows)
    tcfg = cfg.with_section(
        "synth", terrain_amplitude_m=args.amplitude_m, terrain_wavelength_m=args.wavelength_m
    )
    flat = D.build_dataset(cfg, splits=("val",)).windows["val"]
    shaped = D.build_dataset(tcfg, splits=("val",)).windows["val"]
    mask = Mask(FIXED_GABOR)
    secs = {"planar": timed(flat, mask, cfg, args.repeats)}
    for _ in range(args.repeats):  # interleaved: the machine's load hits both alike
        secs["terrain"] = min(secs.get("terrain", math.inf), timed(shaped, mask, tcfg, 1))
        with baseline_casting(old_caster):
            base = min(secs.get("terrain, baseline", math.inf), timed(shaped, mask, tcfg, 1))
            secs["terrain, baseline"] = base
    tail = T.TAIL_FRACTION
    T.TAIL_FRACTION = 0.0
    try:
        secs["terrain, dense steps"] = timed(shaped, mask, tcfg, args.repeats)
    finally:
        T.TAIL_FRACTION = tail
    steps = cfg.data.window_samples
    print(
        f"config {args.config!r}: {len(flat)} windows of {steps} steps, fast_resolution "
        f"{cfg.optics.fast_resolution}; terrain {args.amplitude_m:g} m r.m.s., "
        f"{args.wavelength_m:g} m wavelength; min of {args.repeats}"
    )
    for name, s in secs.items():
        print(f"{name:>21}: {s:7.3f} s per window ({s / secs['planar']:6.2f}x planar)")
    n = d.n_train_windows + d.n_val_windows + d.n_test_windows
    print(
        f"whole data set ({n} windows): planar {n * secs['planar'] / 60:.1f} min, terrain "
        f"{n * secs['terrain'] / 60:.1f} min"
    )
    print(
        f"speed-up: {secs['terrain, baseline'] / secs['terrain']:.2f}x (baseline {args.baseline})"
    )
    if args.outdoor_s > 0:
        outdoor_cost(args.outdoor_s, old_caster)


if __name__ == "__main__":
    main()
