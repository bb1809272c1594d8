"""Windows per second of the TCN decoding a long recording: torch against onnxruntime.

The evaluation suite decodes one 1 s window per millisecond at 1 kHz (62,000 windows per
62 s run); ``codesign.inference.RunDecoder.predict`` runs calls of at least
``ONNX_MIN_WINDOWS`` windows of a CPU TCN in onnxruntime. This times both backends on the
same ``--windows`` windows (random signals, batches of ``--batch``) in one run, prints the
milliseconds per window of each, the ratio, the one-off export and the largest output
difference. Without ``--run`` the paper's 184K-parameter TCN (random weights: the cost
does not depend on their values).

    PYTHONPATH=. python benchmarks/decoder_throughput.py [--run RUN] [--windows 512]
        [--batch 256]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

import codesign.inference as inf
from codesign.config import load_config
from codesign.tcn import TCN, TCNSettings


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default=None)
    ap.add_argument("--windows", type=int, default=512)
    ap.add_argument("--batch", type=int, default=256)
    args = ap.parse_args(argv)
    if args.run:
        from codesign.run import load_run

        dec = load_run(args.run).decoder
    else:
        torch.manual_seed(0)
        tcn = TCN(TCNSettings(), input_scale=40.0, speed_scale=0.3)
        dec = inf.RunDecoder(tcn, load_config("tiny"), None, Path("unused"))
    rng = np.random.default_rng(0)
    w = rng.normal(0, 0.02, (args.windows, 2, int(dec.window_samples)))
    saved = inf.ONNX_MIN_WINDOWS
    try:
        inf.ONNX_MIN_WINDOWS = 0  # torch
        dec.predict(w[: min(8, args.windows)])  # warm-up
        t0 = time.perf_counter()
        ref = dec.predict(w, batch_size=args.batch)
        t_torch = (time.perf_counter() - t0) / args.windows
        inf.ONNX_MIN_WINDOWS = 1
        t0 = time.perf_counter()
        dec.predict(w[:1])  # exports the graph
        t_export = time.perf_counter() - t0
        t0 = time.perf_counter()
        got = dec.predict(w, batch_size=args.batch)
        t_ort = (time.perf_counter() - t0) / args.windows
    finally:
        inf.ONNX_MIN_WINDOWS = saved
    diff = max(float(np.abs(a - b).max()) for a, b in zip(got, ref))
    print(f"torch: {1e3 * t_torch:.2f} ms per window ({torch.get_num_threads()} threads)")
    print(f"onnxruntime: {1e3 * t_ort:.2f} ms per window (export {t_export:.1f} s once)")
    print(f"torch / onnxruntime: {t_torch / t_ort:.2f}x; largest output difference {diff:.1e}")
    print(
        f"62,000 windows (a 62 s run at 1 kHz): torch {62000 * t_torch / 60:.1f} min, "
        f"onnxruntime {62000 * t_ort / 60:.1f} min"
    )


if __name__ == "__main__":
    main()
