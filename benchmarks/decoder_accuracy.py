"""Paired accuracy of the streaming decoder against the paper's TCN over seeds (issue 16).

    PYTHONPATH=. python benchmarks/decoder_accuracy.py DIR [DIR ...] [--candidate LABEL=RUN]

Each DIR is an ``mvio ablate --variants learned_gabor,streaming --seed N`` folder: the two
decoders trained with learned Gabor masks on the same windows, the same steps and the same
seed, tested on the same held-out windows (``DIR/<variant>/metrics.json``). Prints each
seed's test RMSE, mean +- sample std, the paired difference streaming - TCN with its 95 %
Student-t interval, and the ratio against the issue's target (streaming <= 1.10 x TCN).
``--candidate`` adds single runs (other front ends, sizes) to the table, unpaired.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy import stats

PAIR = ("learned_gabor", "streaming")


def _test(run: Path) -> dict:
    f = run / "metrics.json"
    if not f.is_file():
        raise SystemExit(f"{run}: no metrics.json (an unfinished run?)")
    m = json.loads(f.read_text())
    return {
        "rmse": m["test"]["rmse_m_s"],
        "mae": m["test"]["mae_m_s"],
        "n": m["test"]["n"],
        "decoder": m.get("decoder", "tcn"),
        "seed_cfg": m.get("config"),
        "wall": m["wall_s"],
    }


def _ci(d: np.ndarray) -> tuple[float, float]:
    if len(d) < 2:
        return math.nan, math.nan
    h = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / math.sqrt(len(d))
    return float(d.mean() - h), float(d.mean() + h)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--candidate", action="append", default=[], metavar="LABEL=RUN")
    args = ap.parse_args(argv)
    rows = {k: [] for k in PAIR}
    print(
        "| seed folder | TCN RMSE (m/s) | streaming RMSE (m/s) | streaming / TCN | "
        "TCN train (s) | streaming train (s) |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for d in args.dirs:
        r = {k: _test(d / k) for k in PAIR}
        if r["streaming"]["decoder"] != "streaming" or r["learned_gabor"]["decoder"] != "tcn":
            raise SystemExit(f"{d}: expected a TCN and a streaming run")
        for k in PAIR:
            rows[k].append(r[k]["rmse"])
        print(
            f"| {d} | {r['learned_gabor']['rmse']:.4f} | {r['streaming']['rmse']:.4f} | "
            f"{r['streaming']['rmse'] / r['learned_gabor']['rmse']:.3f} | "
            f"{r['learned_gabor']['wall']:.0f} | {r['streaming']['wall']:.0f} |"
        )
    tcn, st = np.array(rows["learned_gabor"]), np.array(rows["streaming"])
    n = len(tcn)
    sd = (lambda a: a.std(ddof=1)) if n > 1 else (lambda a: math.nan)
    print(f"\n{n} seed(s), {_test(args.dirs[0] / 'streaming')['n']} held-out windows each")
    print(f"TCN        RMSE {tcn.mean():.4f} +- {sd(tcn):.4f} m/s (mean +- sample std)")
    print(f"streaming  RMSE {st.mean():.4f} +- {sd(st):.4f} m/s")
    print(f"ratio of the mean RMSEs, streaming / TCN: {st.mean() / tcn.mean():.3f}")
    diff = st - tcn
    lo, hi = _ci(diff)
    print(f"paired streaming - TCN: {diff.mean():+.4f} m/s, 95 % CI [{lo:+.4f}, {hi:+.4f}]")
    ratio = st / tcn
    rlo, rhi = _ci(ratio)
    per_seed = ", ".join(f"{x:.3f}" for x in ratio)
    print(
        f"ratio streaming / TCN: {ratio.mean():.3f} (per seed {per_seed}), "
        f"95 % CI [{rlo:.3f}, {rhi:.3f}]; target <= 1.10: "
        f"{'met by the mean' if ratio.mean() <= 1.10 else 'NOT met by the mean'}"
        + ("" if math.isnan(rhi) else f", {'and' if rhi <= 1.10 else 'not'} by the CI's upper end")
    )
    for c in args.candidate:
        label, _, run = c.partition("=")
        r = _test(Path(run))
        print(f"candidate {label}: test RMSE {r['rmse']:.4f} m/s, MAE {r['mae']:.4f} ({run})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
