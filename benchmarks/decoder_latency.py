"""Latency per update of the two speed decoders on this CPU, side by side (issue 16).

    PYTHONPATH=. python benchmarks/decoder_latency.py [--tcn-run RUN] [--streaming-run RUN]
        [--reps N]

TCN: one update = one 1 s window (1000 samples) -> one estimate, in PyTorch and in
onnxruntime. Streaming: one update = one 1 kHz sample, in PyTorch (``step``), onnxruntime
(float32 and int8 weights) and the pure-NumPy reference (``codesign.stream_ref.step``, the
firmware's loop). One thread everywhere (torch.set_num_threads(1), onnxruntime intra-op 1).
Each figure is the median over 5 repeats of the mean over ``reps`` updates. The real-time
budget at 1 kHz is 1000 us per update. Without runs the default architectures are timed.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from codesign import stream_ref as R
from codesign.onnx_export import (
    OrtDecoder,
    export_streaming,
    export_tcn,
    quantize_onnx,
)
from codesign.run import load_run_decoder
from codesign.streaming import StreamingDecoder
from codesign.tcn import TCN


def _time_us(fn, reps: int) -> float:
    fn()
    out = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        out.append((time.perf_counter() - t0) / reps * 1e6)
    return statistics.median(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tcn-run", type=Path)
    ap.add_argument("--streaming-run", type=Path)
    ap.add_argument("--reps", type=int, default=200, help="streaming updates per repeat")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    tcn = load_run_decoder(args.tcn_run).tcn if args.tcn_run else TCN().eval()
    dec = load_run_decoder(args.streaming_run).tcn if args.streaming_run else StreamingDecoder()
    dec.eval()
    T = 1000
    g = np.random.default_rng(0)
    window = (0.01 * g.standard_normal((1, 2, T))).astype(np.float32)
    x = window[:, :, 0]
    state = np.zeros((1, dec.settings.state_size), np.float32)
    with tempfile.TemporaryDirectory() as d:
        pt, ps = export_tcn(tcn, Path(d) / "tcn.onnx", T), export_streaming(dec, Path(d) / "s.onnx")
        ps8 = quantize_onnx(ps, Path(d) / "s8.onnx")
        ort_t, ort_s, ort_s8 = OrtDecoder(pt), OrtDecoder(ps), OrtDecoder(ps8)
        wt = torch.from_numpy(window)
        xt, st = torch.from_numpy(x), torch.from_numpy(state)
        w, c = dec.weights(), dec.constants()
        rows = []
        with torch.no_grad():
            tcn_reps = max(3, args.reps // 100)
            rows.append(("TCN", "1 s window", "PyTorch", _time_us(lambda: tcn(wt), tcn_reps)))
            rows.append(
                (
                    "TCN",
                    "1 s window",
                    "onnxruntime",
                    _time_us(lambda: ort_t.window(window), tcn_reps),
                )
            )
            rows.append(
                (
                    "streaming",
                    "1 sample",
                    "PyTorch step",
                    _time_us(lambda: dec.step(xt, st), args.reps),
                )
            )
        rows.append(
            (
                "streaming",
                "1 sample",
                "onnxruntime",
                _time_us(lambda: ort_s.step(x, state), args.reps),
            )
        )
        rows.append(
            (
                "streaming",
                "1 sample",
                "onnxruntime int8",
                _time_us(lambda: ort_s8.step(x, state), args.reps),
            )
        )
        rows.append(
            (
                "streaming",
                "1 sample",
                "NumPy reference",
                _time_us(lambda: R.step(w, c, x, state), args.reps),
            )
        )
    ref = rows[1][3]
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, 1 thread, "
        f"torch {torch.__version__}, load average {os.getloadavg()[0]:.1f}\n"
    )
    print(
        "| decoder | update | runtime | us / update | TCN onnxruntime / this | 1 kHz budget used |"
    )
    print("|---|---|---|---:|---:|---:|")
    for name, upd, rt, us in rows:
        print(f"| {name} | {upd} | {rt} | {us:,.1f} | {ref / us:,.1f} | {us / 1000:.1%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
