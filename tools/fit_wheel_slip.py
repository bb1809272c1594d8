"""Fit the realistic wheels' per-run slip offset to the paper's Leo Rover (mvio.wheels).

    .venv/bin/python tools/fit_wheel_slip.py            # 24 runs of 60 s per environment
    .venv/bin/python tools/fit_wheel_slip.py --check    # exit 1 if the suite's values differ

Prints, per environment, the paper's Encoders + IMU drift (arXiv 2605.19990, Table III), the
ideal wheels' drift on the same runs, the fitted sigma and the drift it gives. The suite's
``Scenario.realistic_run_slip_std`` (mvio/evaluation.py) holds the fitted values.
"""

from __future__ import annotations

import argparse
import sys
import time

from mvio.evaluation import SCENARIOS
from mvio.wheels import fit_run_slip_std


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=24, help="trajectories per environment")
    ap.add_argument("--duration-s", type=float, default=60.0, help="moving part of each run, s")
    ap.add_argument("--check", action="store_true", help="exit 1 if the suite's values differ")
    a = ap.parse_args(argv)
    stale = []
    print("| environment | paper drift (%) | ideal wheels (%) | fitted sigma | realistic (%) |")
    print("|:--|:-:|:-:|:-:|:-:|")
    for env in ("indoor", "outdoor"):
        t0 = time.perf_counter()
        f = fit_run_slip_std(env, n_runs=a.runs, duration_s=a.duration_s)
        print(
            f"| {env} | {f.target_drift_pct:.2f} | {f.ideal_drift_pct:.2f} | "
            f"{f.run_slip_std:.4f} | {f.fitted_drift_pct:.2f} +- {f.fitted_drift_std_pct:.2f} |"
            f"  ({f.n_runs} runs of {f.duration_s:g} s, {time.perf_counter() - t0:.0f} s)"
        )
        if abs(SCENARIOS[env].realistic_run_slip_std - f.run_slip_std) > 5e-4:
            stale.append(
                f"{env}: suite {SCENARIOS[env].realistic_run_slip_std}, fit {f.run_slip_std}"
            )
    if a.check and stale:
        print("stale realistic_run_slip_std: " + "; ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
