"""Held-out accuracy of the fast training path against the old fp32 path, paired over seeds.

For each seed, one data set and its prepared views are built once, and two runs train on
them from the same initialisation: the old path (``precision = "fp32"``, with
``torch.nn.Dropout``'s Bernoulli draw in place of :class:`codesign.tcn.Dropout`) and the
default path (``[train]`` defaults: bf16 autocast, cheap dropout mask). Prints the held-out
(test) RMSE of each, mean +- sample std over seeds, and the paired difference (default - old)
with its 95 % Student-t confidence interval over the seeds.

    PYTHONPATH=. .venv/bin/python benchmarks/train_accuracy.py [--config quick]
        [--scale 0.25] [--seeds 0,1,2] [--out /tmp/train_accuracy]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import torch

from codesign import data as D
from codesign import tcn as T
from codesign.config import load_config
from codesign.model import build_mask
from codesign.train import train

# two-sided 95 % Student-t quantiles by degrees of freedom
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306}


def run(cfg, out: Path, ds, prepared, old_path: bool) -> tuple[float, float]:
    """(test RMSE m/s, wall s) of one run; old_path swaps in torch's dropout and fp32."""
    fast_forward = T.Dropout.forward
    if old_path:
        cfg = cfg.with_section("train", precision="fp32")
        T.Dropout.forward = torch.nn.Dropout.forward
    try:
        t0 = time.perf_counter()
        res = train(cfg, out, dataset=ds, prepared=prepared, progress=False)
        return res.metrics["test"]["rmse_m_s"], time.perf_counter() - t0
    finally:
        T.Dropout.forward = fast_forward


def mean_std(x: list[float]) -> str:
    s = statistics.stdev(x) if len(x) > 1 else float("nan")
    return f"{statistics.mean(x):.4f} +- {s:.4f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", default="quick")
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--out", default="/tmp/train_accuracy")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    base = load_config(args.config)
    rows = []
    for seed in seeds:
        cfg = base.replace(seed=seed, scale=base.scale * args.scale).resolved()
        ds = D.build_dataset(cfg)
        mask = build_mask(cfg)
        prepared = {s: D.prepare_windows(ds.windows[s], mask, cfg) for s in D.SPLITS}
        r_old, w_old = run(cfg, Path(args.out) / f"seed{seed}_fp32", ds, prepared, True)
        r_new, w_new = run(cfg, Path(args.out) / f"seed{seed}_default", ds, prepared, False)
        rows.append((r_old, r_new))
        print(
            f"seed {seed}: test RMSE old fp32 path {r_old:.4f} m/s ({w_old:.0f} s), default "
            f"path {r_new:.4f} m/s ({w_new:.0f} s)",
            flush=True,
        )
    old = [r[0] for r in rows]
    new = [r[1] for r in rows]
    diff = [b - a for a, b in rows]
    n = len(diff)
    print(f"{args.config} at scale {args.scale}, {n} seeds, test RMSE (m/s):")
    print(f"  old fp32 path : {mean_std(old)}")
    print(f"  default path  : {mean_std(new)}")
    if n > 1:
        m, s = statistics.mean(diff), statistics.stdev(diff)
        h = T975.get(n - 1, 1.96) * s / math.sqrt(n)
        print(
            f"  paired difference default - old: {m:+.4f} m/s, 95 % CI [{m - h:+.4f}, {m + h:+.4f}]"
        )


if __name__ == "__main__":
    main()
