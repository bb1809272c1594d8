"""Measured cost of the two speed decoders, from their exported ONNX graphs (issue 16).

    PYTHONPATH=. python benchmarks/decoder_cost.py [--tcn-run RUN] [--streaming-run RUN]
        [--accuracy]

Exports each decoder (float32 and int8 weights; codesign.onnx_export), walks the graph's
nodes (Conv / MatMul / Gemm shapes after ONNX shape inference) for the MACs of one update,
and sums the initializers for the weight bytes. The TCN's update is a whole window (it
recomputes 1 s per estimate); the streaming decoder's is one 1 kHz sample. Without runs the
default architectures are exported (the cost does not depend on the weights' values).

``--accuracy`` (needs both runs, or either): the held-out test windows of each run
(``codesign.run.heldout_windows``, the windows its metrics.json was computed on) decoded
by onnxruntime with float32 and with int8 weights; RMSE of each against the targets and the
largest per-window change. The streaming graph is stepped sample by sample.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from codesign.onnx_export import (
    OPSET,
    OrtDecoder,
    export_decoder,
    graph_cost,
    quantize_onnx,
)
from codesign.run import load_run_decoder
from codesign.streaming import StreamingDecoder
from codesign.tcn import TCN

MAC_BUDGET = 1_000_000
INT8_BUDGET_BYTES = 64 * 1024


def _decoders(args) -> dict:
    out = {}
    for kind, run in (("tcn", args.tcn_run), ("streaming", args.streaming_run)):
        if run is not None:
            dec = load_run_decoder(run)
            if dec.kind != kind:
                raise SystemExit(f"{run}: a {dec.kind} run, not a {kind} run")
            out[kind] = (dec.tcn, dec.window_samples, run)
        else:
            net = TCN() if kind == "tcn" else StreamingDecoder()
            out[kind] = (net, 1000, None)
    return out


def _rmse(pred: np.ndarray, target: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(pred, np.float64) - target) ** 2)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tcn-run", type=Path, help="a TCN run folder (default: untrained TCN)")
    ap.add_argument("--streaming-run", type=Path, help="a streaming run folder")
    ap.add_argument("--accuracy", action="store_true", help="RMSE float32 vs int8 on held-out")
    ap.add_argument("--out", type=Path, help="keep the .onnx files here (default: temporary)")
    args = ap.parse_args(argv)
    tmp = tempfile.TemporaryDirectory()
    folder = args.out or Path(tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    decs = _decoders(args)
    files = {}
    print(f"ONNX opset {OPSET}; cost measured from the graphs (batch 1)\n")
    print(
        "| decoder | update | weights | MAC / update | MMAC/s at 1 kHz | matrix weights | "
        "matrix bytes | all bytes |"
    )
    print("|---|---|---|---:|---:|---:|---:|---:|")
    for kind, (net, T, _) in decs.items():
        fp = export_decoder(net, folder / f"{kind}.onnx", T)
        q = quantize_onnx(fp, folder / f"{kind}.int8.onnx")
        files[kind] = (fp, q)
        update = f"{T}-sample window" if kind == "tcn" else "1 sample"
        for label, p in (("float32", fp), ("int8", q)):
            c = graph_cost(p)
            print(
                f"| {kind} | {update} | {label} | {c.macs:,} | {c.macs * 1e-3:,.1f} | "
                f"{c.matrix_params:,} | {c.matrix_bytes:,} | {c.weight_bytes:,} |"
            )
    cs, cq = graph_cost(files["streaming"][0]), graph_cost(files["streaming"][1])
    ct = graph_cost(files["tcn"][0])
    print(
        f"\nstreaming: {cs.macs:,} MAC per update (budget {MAC_BUDGET:,}: "
        f"{'met' if cs.macs <= MAC_BUDGET else 'MISSED'}), int8 matrix weights "
        f"{cq.matrix_bytes:,} bytes = {cq.matrix_bytes / 1024:.1f} KiB (budget 64 KiB: "
        f"{'met' if cq.matrix_bytes <= INT8_BUDGET_BYTES else 'MISSED'}); "
        f"{cq.weight_bytes / 1024:.1f} KiB with float32 biases and scales"
    )
    print(
        f"TCN window update / streaming update: {ct.macs / cs.macs:,.0f} x the MACs; "
        f"at 1 kHz the TCN would need {ct.macs * 1e-6:,.0f} GMAC/s, the streaming decoder "
        f"{cs.macs * 1e-3:,.1f} MMAC/s"
    )
    if args.accuracy:
        from codesign.run import heldout_windows

        print(
            "\n| decoder | run | windows | RMSE float32 (m/s) | RMSE int8 (m/s) | "
            "int8 - float32 | max abs change (m/s) |"
        )
        print("|---|---|---:|---:|---:|---:|---:|")
        for kind, (_, _, run) in decs.items():
            if run is None:
                continue
            w, target = heldout_windows(run)
            preds = []
            for p in files[kind]:
                o = OrtDecoder(p)
                preds.append(o.window(w)[0] if kind == "tcn" else o.run(w)[0][:, -1])
            r32, r8 = _rmse(preds[0], target), _rmse(preds[1], target)
            dmax = float(np.max(np.abs(preds[1].astype(np.float64) - preds[0])))
            print(
                f"| {kind} | {run} | {len(target)} | {r32:.4f} | {r8:.4f} | "
                f"{r8 - r32:+.4f} | {dmax:.4f} |"
            )
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
