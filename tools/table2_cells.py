"""Table II from committed Table II cells (``height_cell.json`` files), finished rows only.

    .venv/bin/python tools/table2_cells.py docs/results/paper-study/height_cells

Each file is one (training height range r, seed) cell of ``mvio ablate --tables height``
named ``learned_gabor-r<r>-s<seed>.json``, with its per-window test errors on every test
range. Prints the test RMSE (mean +- std over seeds, the paper's figure in brackets, arXiv
2605.19990 Table II) and, for every trained range against h_nom (r = 0), the paired RMSE
difference with its 95 % intervals over seeds (paired t) and over test windows (paired
bootstrap, 4000 resamples). A row is shown only when all its seeds are present.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from codesign.paper import TABLE_II_RMSE_M_S
from codesign.stats import paired_bootstrap_rmse_ci, paired_t_ci

NAME = re.compile(r"learned_gabor-r([0-9.]+)-s(\d+)\.json$")


def load_cells(folder: Path) -> dict:
    """{r: {seed: cell}} of the folder's cell files (r as written, e.g. '0.25')."""
    cells: dict = {}
    for p in sorted(folder.glob("*.json")):
        m = NAME.search(p.name)
        if not m:
            raise ValueError(f"not a Table II cell file name: {p}")
        cells.setdefault(m.group(1), {})[int(m.group(2))] = json.loads(p.read_text())
    if "0" not in cells:
        raise ValueError(f"{folder}: no h_nom row (learned_gabor-r0-s*.json)")
    return cells


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    a = ap.parse_args(argv)
    cells = load_cells(a.folder)
    seeds = sorted(cells["0"])
    rows = [r for r in sorted(cells, key=float) if sorted(cells[r]) == seeds]
    qs = list(cells["0"][seeds[0]]["test"])
    head = " | ".join(f"± {100 * float(q):g} %" for q in qs)
    print(f"Test RMSE, m/s, mean ± std over seeds {seeds} (paper):\n")
    print(f"| trained on \\ tested on | {head} |\n|---|" + "---|" * len(qs))
    for r in rows:
        out = []
        for q in qs:
            v = [cells[r][s]["test"][q]["rmse_m_s"] for s in seeds]
            p = TABLE_II_RMSE_M_S[f"{float(r):g}"][q]
            out.append(f"{np.mean(v):.3f} ± {np.std(v, ddof=1):.3f} ({p:.3f})")
        print(f"| ± {100 * float(r):g} % | " + " | ".join(out) + " |")
    print("\nRow − h_nom row: ΔRMSE [95 % CI over seeds] / [95 % CI over test windows]:\n")
    print(f"| trained on | {head} |\n|---|" + "---|" * len(qs))
    for r in rows[1:]:
        out = []
        for q in qs:
            t = paired_t_ci(
                [cells[r][s]["test"][q]["rmse_m_s"] for s in seeds],
                [cells["0"][s]["test"][q]["rmse_m_s"] for s in seeds],
            )
            w = paired_bootstrap_rmse_ci(
                np.array([cells[r][s]["test_err_m_s"][q] for s in seeds]),
                np.array([cells["0"][s]["test_err_m_s"][q] for s in seeds]),
                n_boot=4000,
                seed=0,
            )
            out.append(f"{t.estimate:+.3f} [{t.lo:+.3f}, {t.hi:+.3f}] / [{w.lo:+.3f}, {w.hi:+.3f}]")
        print(f"| ± {100 * float(r):g} % | " + " | ".join(out) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
