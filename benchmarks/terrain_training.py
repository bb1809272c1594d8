"""What undulating ground does to the speed RMSE, with and without training on it.

Two data sets from one config and one data seed: flat (the config as it is) and undulating
(``[synth] terrain_amplitude_m`` / ``terrain_wavelength_m`` set; each trajectory on its own
seeded field, the chassis resting on it). They hold the same windows (trajectories, start
samples, textures, mosaics, targets); only the ground's shape, the heights above the datum
and the chassis attitude differ. For every seed (initialisation, batching, noise; the data
seed stays fixed), one model trains on each; each model is then tested on both test sets
with the same electronics noise draws, so the four test RMSEs of a seed are paired over the
same windows. Printed: each cell's RMSE, mean +- sample std over seeds, and the paired
differences with their 95 % intervals over seeds (Student t) and over test windows (delta
method, ``codesign.stats``). ``summary.json`` in ``--out`` holds every number. The runs
live in ``--out/train_<ground>_seed<s>``: an interrupted measurement resumes them (finished
runs are loaded, not retrained).

Each data set is prepared once (mask-independent views) and shared by all seeds; terrain
windows cost more to prepare (``benchmarks/terrain_prepare.py``).

    PYTHONPATH=. python benchmarks/terrain_training.py [--config quick] [--scale 0.25]
        [--seeds 0,1] [--amplitude-m 1e-3] [--wavelength-m 0.05] [--epochs N]
        [--out /tmp/terrain_training]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from codesign import data as D
from codesign.config import load_config
from codesign.model import build_mask
from codesign.run import load_run
from codesign.run_folder import has_checkpoint, is_finished
from codesign.splits import make_split_data, predict_split
from codesign.stats import mean_std, paired_delta_rmse_ci, paired_t_ci
from codesign.train import train
from common.io import atomic_write_text, derive_seed

GROUNDS = ("flat", "undulating")


def prepared_sets(cfg, ds) -> dict:
    """Every split's mask-independent views (they depend on the mask kind only)."""
    mask = build_mask(cfg)
    return {s: D.prepare_windows(ds.windows[s], mask, cfg, desc=f"prepare {s}") for s in D.SPLITS}


def test_errors(model, cfg, ds, prepared, seed: int) -> np.ndarray:
    """(N,) speed errors on a test set, with the noise draws ``train.evaluate`` makes."""
    sd = make_split_data(ds.windows["test"], model.mask, cfg, prepared["test"])
    # the seed train.evaluate draws its noise from (rank 0)
    pred, _ = predict_split(model, sd, "cpu", seed=derive_seed(seed, 0, "eval"))
    return pred - sd.windows.target.numpy()


def trained(cfg, run_dir: Path, ds, prepared):
    """The model of a run: trained, resumed from its checkpoint, or loaded when finished."""
    if is_finished(run_dir):
        return load_run(run_dir).model()
    resume = has_checkpoint(run_dir)
    return train(cfg, run_dir, resume=resume, dataset=ds, prepared=prepared, progress=False).model


def rmse(e) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="quick")
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--amplitude-m", type=float, default=1e-3)
    ap.add_argument("--wavelength-m", type=float, default=0.05)
    ap.add_argument("--epochs", type=int, default=None, help="override [train] epochs")
    ap.add_argument(
        "--window-samples", type=int, default=None, help="override [data] window_samples"
    )
    ap.add_argument("--out", default="/tmp/terrain_training")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    if len(seeds) < 2:
        ap.error("--seeds needs at least 2 seeds (mean +- std and paired intervals)")
    base = load_config(args.config).replace(scale=args.scale).resolved()
    base = base.with_section("data", seed=base.data_seed)  # the same windows for every seed
    if args.epochs is not None:
        base = base.with_section("train", epochs=args.epochs)
    if args.window_samples is not None:
        base = base.with_section("data", window_samples=args.window_samples)
    cfgs = {
        "flat": base,
        "undulating": base.with_section(
            "synth",
            terrain_amplitude_m=args.amplitude_m,
            terrain_wavelength_m=args.wavelength_m,
        ),
    }
    out = Path(args.out)
    t0 = time.perf_counter()
    data, prep = {}, {}
    for g, cfg in cfgs.items():
        data[g] = D.build_dataset(cfg)
        prep[g] = prepared_sets(cfg, data[g])
        print(f"prepared {g} ({time.perf_counter() - t0:.0f} s)", flush=True)
    # err[train ground][test ground]: (seeds, windows)
    err = {a: {b: [] for b in GROUNDS} for a in GROUNDS}
    for seed in seeds:
        for g, cfg in cfgs.items():
            c = cfg.replace(seed=seed)
            run_dir = out / f"train_{g}_seed{seed}"
            model = trained(c, run_dir, data[g], prep[g])
            for h in GROUNDS:
                err[g][h].append(test_errors(model, c, data[h], prep[h], seed))
            print(f"seed {seed}, trained {g} ({time.perf_counter() - t0:.0f} s)", flush=True)
    n_test = len(data["flat"].windows["test"])
    print(
        f"\nconfig {args.config!r} at scale {args.scale}: {n_test} test windows, seeds {seeds}; "
        f"undulating = {args.amplitude_m:g} m r.m.s., {args.wavelength_m:g} m wavelength"
    )
    print("test speed RMSE, m/s, mean +- std over seeds:")
    summary: dict = {
        "config": args.config,
        "scale": args.scale,
        "seeds": seeds,
        "terrain_amplitude_m": args.amplitude_m,
        "terrain_wavelength_m": args.wavelength_m,
        "test_windows": n_test,
        "rmse_m_s": {},
        "differences": {},
    }
    for a in GROUNDS:
        for b in GROUNDS:
            per_seed = [rmse(e) for e in err[a][b]]
            summary["rmse_m_s"][f"trained {a}, tested {b}"] = per_seed
            print(f"  trained {a:>10}, tested {b:>10}: {mean_std(per_seed).format()}")
    pairs = [
        ("flat-trained: undulating - flat test", ("flat", "undulating"), ("flat", "flat")),
        (
            "undulating test: flat-trained - undulating-trained",
            ("flat", "undulating"),
            ("undulating", "undulating"),
        ),
        (
            "flat test: undulating-trained - flat-trained",
            ("undulating", "flat"),
            ("flat", "flat"),
        ),
    ]
    print("paired differences of RMSE, m/s [95 % over seeds] [95 % over test windows]:")
    for name, (a1, b1), (a2, b2) in pairs:
        ea, eb = np.stack(err[a1][b1]), np.stack(err[a2][b2])
        over_seeds = paired_t_ci([rmse(e) for e in ea], [rmse(e) for e in eb])
        over_windows = paired_delta_rmse_ci(ea, eb)
        summary["differences"][name] = {
            "over_seeds": over_seeds.to_dict(),
            "over_windows": over_windows.to_dict(),
        }
        print(f"  {name}: {over_seeds.format()} {over_windows.format()}")
    summary["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    print(f"({summary['wall_s']:.0f} s) -> {out / 'summary.json'}")


if __name__ == "__main__":
    main()
