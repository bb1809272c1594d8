"""Where a trained decoder's held-out error comes from (issue 16): speed, steadiness, texture.

    PYTHONPATH=. python benchmarks/decoder_errors.py RUN [RUN ...]

For each run folder (a TCN or a streaming decoder, e.g. the cells of ``mvio ablate``) the
held-out test windows are decoded exactly as the run's final evaluation decoded them
(:func:`codesign.run.heldout_windows`), and the error is split by the true speed and by
whether the robot moved steadily through the whole window (forward speed within 0.02 m/s of
the target over all 1000 samples, |target| > 0.05 m/s). For the steady windows it also
prints what the signals themselves allow a phase-rate estimator: the quadrature phase
advance over each 0.1 s block of the window (z = s_cos + i s_sin, amplitude weighted, as
Kay's estimator and the streaming front end take it) should be constant at constant speed;
its coefficient of variation across the ten blocks, median over windows, is the spread of
the local carrier frequency that the texture under the mask imposes. Last, the error a
phase-rate estimator with one best gain (the median phase advance per m/s over the steady
windows) would make from the window's last 0.1 s and from the whole window: what averaging
over the window is worth at constant speed.

Then a second cue: the envelope's correlation. The texture takes sigma_g / v to cross the
mask's Gaussian envelope, so the coherence of z over a lag of l samples,
c_l = |sum z_t conj z_(t-l)| / sum |z_t|^2, falls as v grows whatever the texture's carrier
frequency. For the steady windows it prints the median relative error of log |v| fitted
(least squares, half the windows; scored on the other half, 50 random halvings) from the
log phase rate alone, from log(-log c_l) alone, and from both: the information a decoder
can combine at constant speed (``[streaming] bank_lags`` gives the streaming decoder c_l).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from codesign import data as D
from codesign.run import heldout_windows, load_run

STEADY_M_S = 0.02  # the window's speed range below which it counts as steady
MOVING_M_S = 0.05
BLOCK = 100  # samples: the target's span
LAGS = (8, 16, 32)


def block_phase_advance(x: np.ndarray, block: int = BLOCK) -> np.ndarray:
    """(B, T // block) amplitude-weighted phase advance, rad per block, of (B, 2, T) pairs:
    arg sum_t z_t conj(z_{t-1}) times the samples per block (the per-sample step, scaled)."""
    z = x[:, 0] + 1j * x[:, 1]
    p = z[:, 1:] * np.conj(z[:, :-1])
    n = p.shape[1] // block
    return np.angle(p[:, : n * block].reshape(len(p), n, block).sum(-1)) * block


def report(run: Path) -> None:
    r = load_run(run)
    cfg, model = r.config, r.model()
    x, target = heldout_windows(run)
    speed = D.build_dataset(cfg, splits=("test",)).windows["test"].speed.numpy()
    model.eval()
    with torch.no_grad():
        pred = model.tcn(torch.from_numpy(x))[0].double().numpy()
    err = pred - target
    a = np.abs(target)
    steady = (np.ptp(speed, axis=1) < STEADY_M_S) & (a > MOVING_M_S)

    def rmse(m) -> str:
        return f"{np.sqrt(np.mean(err[m] ** 2)):.4f} (n {int(m.sum())})"

    print(f"{run} ({cfg.decoder}): test RMSE {rmse(np.ones_like(a, bool))} m/s")
    print(
        f"  |v| < 0.02: {rmse(a < 0.02)}; 0.02-0.2: {rmse((a >= 0.02) & (a < 0.2))}; "
        f">= 0.2: {rmse(a >= 0.2)}"
    )
    moving = a > MOVING_M_S
    rel = np.abs(err[moving] / target[moving])
    print(
        f"  moving (|v| > {MOVING_M_S}): median |error| / |v| {np.median(rel):.3f}, "
        f"90th percentile {np.quantile(rel, 0.9):.3f}"
    )
    if steady.any():
        adv = block_phase_advance(x[steady])
        cv = np.abs(adv.std(1) / adv.mean(1))
        rel_s = np.abs(err[steady] / target[steady])
        print(
            f"  steady windows: RMSE {rmse(steady)} m/s, median |error| / |v| "
            f"{np.median(rel_s):.3f}; phase advance per 0.1 s block varies by "
            f"{np.median(cv):.3f} (median coefficient of variation over the window)"
        )
        for label, n in (("last 0.1 s", 1), ("whole window", adv.shape[1])):
            r = adv[:, -n:].mean(1) / target[steady]  # rad per block per m/s
            dev = np.abs(r / np.median(r) - 1.0)
            print(
                f"  phase-rate estimate at one best gain from the {label}: median "
                f"|error| / |v| {np.median(dev):.3f}"
            )
        cues = envelope_cues(x[steady])
        speed_abs = np.abs(target[steady])
        for label, cols in (
            [("log phase rate", ["phase"])]
            + [(f"log(-log c_{lag})", [f"c{lag}"]) for lag in LAGS]
            + [("phase rate and all c_l", ["phase"] + [f"c{lag}" for lag in LAGS])]
        ):
            f = np.stack([cues[c] for c in cols], axis=1)
            print(f"  from {label}: median |error| / |v| {cross_validated(f, speed_abs):.3f}")


def envelope_cues(x: np.ndarray) -> dict[str, np.ndarray]:
    """Per window of (B, 2, T) pairs: log |whole-window phase step| ("phase") and
    log(-log c_l) at each of LAGS ("c8", ..)."""
    z = x[:, 0] + 1j * x[:, 1]
    z = z - z.mean(1, keepdims=True)
    e = (np.abs(z) ** 2).sum(1)

    def lagged(lag):
        return (z[:, lag:] * np.conj(z[:, :-lag])).sum(1)

    out = {"phase": np.log(np.abs(np.angle(lagged(1))) + 1e-9)}
    for lag in LAGS:
        c = np.clip(np.abs(lagged(lag)) / e, 1e-6, 1 - 1e-6)
        out[f"c{lag}"] = np.log(-np.log(c))
    return out


def cross_validated(f: np.ndarray, speed: np.ndarray, reps: int = 50, seed: int = 0) -> float:
    """Median |v_hat / v - 1| of log v ~ f w + b fitted on half the windows, scored on the
    other half, averaged over ``reps`` random halvings."""
    rng = np.random.default_rng(seed)
    a = np.c_[f, np.ones(len(f))]
    y = np.log(speed)
    out = []
    for _ in range(reps):
        p = rng.permutation(len(y))
        i, j = p[: len(p) // 2], p[len(p) // 2 :]
        w, *_ = np.linalg.lstsq(a[i], y[i], rcond=None)
        out.append(np.median(np.abs(np.exp(a[j] @ w - y[j]) - 1.0)))
    return float(np.mean(out))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="trained run folders")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    for r in args.runs:
        report(r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
