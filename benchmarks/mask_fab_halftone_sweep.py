"""How many random valid designs get DRC-clean artwork (the real measured min line/space
on the full sheet) on each binary process.

    PYTHONPATH=$PWD python benchmarks/mask_fab_halftone_sweep.py --n 40 --seed 0

Designs: ``mask_fab.feasibility.sample_designs`` (seeded; each inside the parameter ranges
and the process's transmittance range). Prints per process the designs whose artwork passes
``min-line-space`` and the narrowest line/space found.
"""

from __future__ import annotations

import argparse
import time

from mask_fab.checks import check_min_features
from mask_fab.feasibility import sample_designs
from mask_fab.layout import build_layout
from mask_fab.process import load_process
from optics import SensorGeometry


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--process", nargs="*", default=["film-20k", "film-10k"])
    a = ap.parse_args(argv)
    for name in a.process:
        pr = load_process(name)
        t0, ok, worst = time.perf_counter(), 0, []
        for p in sample_designs(pr, a.n, a.seed):
            r = check_min_features(build_layout(p, SensorGeometry(), pr))
            ok += r.passed
            worst.append(min(r.values["min_dark_m"], r.values["min_clear_m"]))
            if not r.passed:
                print(f"  FAIL {p.kind} xi0 {p.xi0:.4f} sigma {p.sigma:.4f}: {r.message[:90]}")
        print(
            f"{name}: {ok} of {a.n} designs DRC-clean; narrowest feature "
            f"{min(worst) * 1e6:.2f} um (rules {pr.min_line_m * 1e6:.0f}/"
            f"{pr.min_space_m * 1e6:.0f} um); {time.perf_counter() - t0:.0f} s"
        )


if __name__ == "__main__":
    main()
