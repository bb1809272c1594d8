"""What one ablation cell costs, and the projected time of a whole ``mvio ablate``.

Times the real training path (``codesign.train.train`` with ``stop_after_steps``) of Learned
Gabor, Fixed Gabor and Freeform at the config's batch size: each variant runs twice, with
``--steps-short`` and ``--steps-long`` steps, and the per-step cost is the difference over
the extra steps (setup, data caching and checkpoints cancel). It also times the
mask-independent preparation per window and a prediction per window. Both wall and process
CPU seconds are reported: on a shared machine the CPU seconds of a single-threaded run are
the stable figure. The last lines project Table I + Table II for ``--seeds`` seeds.

    .venv/bin/python benchmarks/study_cost.py --config study [--seeds 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from codesign import data as D
from codesign.config import load_config
from codesign.host import machine_description
from codesign.run import load_run
from codesign.splits import make_split_data, predict_split
from codesign.train import train
from codesign.variants import HEIGHT_RANGES, band_mask, seeded_config


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(t0: tuple[float, float]) -> tuple[float, float]:
    w, c = _clock()
    return w - t0[0], c - t0[1]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", default="study")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--windows", type=int, default=64, help="train windows for the timing")
    ap.add_argument("--steps-short", type=int, default=2)
    ap.add_argument("--steps-long", type=int, default=8)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    full = load_config(args.config).resolved()
    d = full.data
    # a small copy of the config: same sensor, model, batch; fewer windows
    cfg = full.with_section(
        "data", n_train_windows=args.windows, n_val_windows=8, n_test_windows=8
    ).with_section("train", checkpoint_every=10**6, log_every=10**6)
    print(f"machine: {machine_description(torch.device('cpu'))}; threads {args.threads}")
    ds = D.build_dataset(cfg)
    per_step, prep_s, mib = {}, {}, {}
    for key in ("learned_gabor", "fixed_gabor", "freeform"):
        vcfg = seeded_config(cfg, key, 0)
        band = band_mask("freeform" if key == "freeform" else "gabor", cfg)
        t0 = _clock()
        prepared = {s: D.prepare_windows(ds.windows[s], band, cfg, desc="") for s in D.SPLITS}
        w, c = _since(t0)
        n = sum(len(ds.windows[s]) for s in D.SPLITS)
        prep_s[key] = (w / n, c / n)
        mib[key] = sum(p.nbytes() for p in prepared.values()) / n / 2**20
        times = []
        for k in (args.steps_short, args.steps_long):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = _clock()
                train(
                    vcfg,
                    Path(tmp) / "run",
                    dataset=ds,
                    prepared=prepared,
                    progress=False,
                    stop_after_steps=k,
                    evaluate_test=False,
                )
                times.append(_since(t0))
                if k == args.steps_long:
                    model = load_run(Path(tmp) / "run").model()
                    sd = make_split_data(ds.windows["train"], model.mask, vcfg, prepared["train"])
                    t0 = _clock()
                    predict_split(model, sd, torch.device("cpu"), seed=0)
                    we, ce = _since(t0)
                    pred_s = (we / len(sd), ce / len(sd))
        # per step: the difference of the two runs, which cancels the fixed cost (set-up,
        # validation). On busy cores the difference can be lost in the noise (<= 0); then
        # the long run's time per step, which includes the fixed cost, is an upper bound.
        dk = args.steps_long - args.steps_short
        diff = [(times[1][j] - times[0][j]) / dk for j in (0, 1)]
        bound = not all(d > 0 for d in diff)
        if bound:
            diff = [times[1][j] / args.steps_long for j in (0, 1)]
        per_step[key] = tuple(diff)
        print(
            f"{key:14s}: step (batch {cfg.train.batch_size}) {per_step[key][0]:.3f} s wall, "
            f"{per_step[key][1]:.3f} s CPU; prepare {prep_s[key][0] * 1e3:.1f} ms wall, "
            f"{prep_s[key][1] * 1e3:.1f} ms CPU per window; predict {pred_s[0] * 1e3:.1f} ms "
            f"wall, {pred_s[1] * 1e3:.1f} ms CPU per window; views {mib[key]:.2f} MiB/window"
            + (
                " (step: upper bound, the two runs' difference was lost in the noise)"
                if bound
                else ""
            )
        )
    # projection (CPU seconds; a single-threaded run takes about as long in wall time)
    spe = -(-d.n_train_windows // full.train.batch_size)
    steps = full.train.epochs * spe
    n_win = d.n_train_windows + d.n_val_windows + d.n_test_windows
    evals = (full.train.epochs + 1) * d.n_val_windows + d.n_test_windows
    c_learn = steps * per_step["learned_gabor"][1] + evals * pred_s[1]
    c_fixed = steps * per_step["fixed_gabor"][1] + evals * pred_s[1]
    c_free = steps * per_step["freeform"][1] + evals * pred_s[1]
    base = (d.height_range_frac, d.test_height_range_frac)
    extra_rows = [r for r in HEIGHT_RANGES if (r, r) != base]
    per_seed_t1 = 3 * c_learn + c_fixed + c_free  # learned, no_sine, no_envelope learn masks
    per_seed_t2 = len(extra_rows) * (c_learn + len(HEIGHT_RANGES) * d.n_test_windows * pred_s[1])
    prep_total = (1 + len(extra_rows)) * n_win * prep_s["learned_gabor"][1]
    prep_total += (
        n_win * prep_s["freeform"][1]
        + len(HEIGHT_RANGES) * d.n_test_windows * (prep_s["learned_gabor"][1])
    )
    total = args.seeds * (per_seed_t1 + per_seed_t2) + prep_total
    print(
        f"config {full.name}: {steps} steps per cell ({full.train.epochs} epochs x {spe}); "
        f"cell CPU s: learned {c_learn:.0f}, fixed {c_fixed:.0f}, freeform {c_free:.0f}; "
        f"data preparation {prep_total:.0f} s"
    )
    print(
        f"projected Table I + Table II, {args.seeds} seeds: {total / 3600:.2f} h CPU "
        f"({len(extra_rows)} height rows besides Table I's); peak cached views about "
        f"{len(HEIGHT_RANGES) * n_win * mib['learned_gabor'] / 1024:.1f}"
        " GiB"
    )


if __name__ == "__main__":
    main()
