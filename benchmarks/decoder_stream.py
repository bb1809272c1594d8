"""The streaming decoder over continuous recordings: per-sample ``stream`` vs window decoding.

    PYTHONPATH=. python benchmarks/decoder_stream.py --run STREAMING_RUN [--tcn-run RUN]
        [--seconds 8] [--recordings 4] [--stride 50]

Training sees 1 s windows, each from a zero state; odometry runs the update continuously.
This check simulates ``--recordings`` held-out recordings of ``--seconds`` (the run's test
trajectories and textures, its learned masks, electronics noise, the raw DC offsets kept)
and compares, at every ``--stride``-th sample after the first full window, the speed error
(against the mean true forward speed over the last 0.1 s) of:

* ``RunDecoder.stream`` over the whole recording (state carried from sample 0), the
  estimate at that sample;
* ``RunDecoder.predict`` on the zero-mean 1 s window ending at that sample (zero state per
  window, as in training);
* the TCN run's ``predict`` on the same windows (with ``--tcn-run``; trained on the same
  data with the same seed, its own masks).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from codesign import data as D
from codesign.run import load_run, load_run_decoder
from common.io import derive_seed
from odometry.signal_proc import extract_windows
from optics.simulator import apply_electronics


def recordings(run: Path, seconds: float, n: int, seed: int = 7):
    """(n, 2, N) raw differential volts through the run's masks, (n, N) true forward speed
    of held-out recordings, and (n,) the index of each one's (test split) trajectory."""
    r = load_run(run)
    cfg, model = r.config, r.model()
    L = int(round(seconds * 1000))
    trajs, _ = D.load_trajectories(cfg)
    tsplit = D.texture_split(cfg, D.load_textures(cfg))
    tidx = D.trajectory_split(cfg, len(trajs))
    if min(len(trajs[i]) for i in tidx["test"]) < L:
        raise SystemExit(f"--seconds {seconds}: longer than a test trajectory of {run}")
    w = D.make_windows(
        trajs,
        tidx["test"],
        tsplit.test,
        n,
        window=L,
        span=100,
        height_range=cfg.data.test_height_range_frac,
        tile_m=cfg.data.tile_m,
        seed=derive_seed(cfg.data_seed, "stream-check", seed),
        terrains=D.trajectory_terrains(cfg, len(trajs)),
    )
    prep = D.prepare_windows(w, model.mask, cfg, desc="prepare recordings")
    with torch.no_grad():
        opt = D.optical_signals(prep, model.mask, cfg)
        v = apply_electronics(opt, cfg.electronics, torch.Generator().manual_seed(seed))
    x = torch.stack([v[..., 0] - v[..., 1], v[..., 2] - v[..., 3]], dim=1).double().numpy()
    speed = np.stack([D.forward_speed(trajs[t])[s : s + L] for t, s in zip(w.traj, w.start)])
    return x, speed, np.asarray(w.traj)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, type=Path, help="streaming run folder")
    ap.add_argument("--tcn-run", type=Path, help="TCN run folder on the same data")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--recordings", type=int, default=4)
    ap.add_argument("--stride", type=int, default=50, help="samples between compared estimates")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    dec = load_run_decoder(args.run)
    x, v, _ = recordings(args.run, args.seconds, args.recordings)
    N = x.shape[2]
    ends = np.arange(999, N, args.stride)
    target = np.stack([np.convolve(vi, np.ones(100) / 100, mode="full")[:N] for vi in v])
    err = {"stream": [], "windows": [], "tcn windows": []}
    tcn = load_run_decoder(args.tcn_run) if args.tcn_run else None
    if tcn is not None:
        x_tcn, _, _ = recordings(args.tcn_run, args.seconds, args.recordings)
    t_stream = t_win = 0.0
    for i in range(x.shape[0]):
        t0 = time.perf_counter()
        sp, _ = dec.stream(x[i, 0], x[i, 1])
        t_stream += time.perf_counter() - t0
        err["stream"].append(sp[ends] - target[i, ends])
        win = extract_windows(x[i, 0], x[i, 1], ends)
        t0 = time.perf_counter()
        err["windows"].append(dec.predict(win)[0] - target[i, ends])
        t_win += time.perf_counter() - t0
        if tcn is not None:
            w_t = extract_windows(x_tcn[i, 0], x_tcn[i, 1], ends)
            err["tcn windows"].append(tcn.predict(w_t)[0] - target[i, ends])
    print(
        f"{x.shape[0]} held-out recordings of {args.seconds:g} s ({args.run}), estimates every "
        f"{args.stride} samples after the first 1 s: {len(ends)} per recording"
    )
    print("| decoding | RMSE (m/s) | MAE (m/s) |\n|---|---:|---:|")
    for k, e in err.items():
        if e:
            e = np.concatenate(e)
            print(f"| {k} | {np.sqrt(np.mean(e**2)):.4f} | {np.mean(np.abs(e)):.4f} |")
    print(
        f"\nstreaming decoder time: stream {t_stream:.2f} s for {x.shape[0] * N} samples "
        f"(every sample), predict {t_win:.2f} s for {x.shape[0] * len(ends)} windows"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
