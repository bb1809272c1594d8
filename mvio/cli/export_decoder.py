"""``mvio export-decoder``: a run's speed decoder as an ONNX graph (and its int8 form)."""

from __future__ import annotations

from pathlib import Path

from codesign.onnx_export import OPSET
from codesign.shipped import names_text

from .parsing import add_command


def _export(args) -> int:
    from codesign.onnx_export import export_decoder, graph_cost, quantize_onnx
    from codesign.run import load_run

    if args.out.suffix != ".onnx":
        raise ValueError(f"--out must name a .onnx file, got {str(args.out)!r}")
    if args.int8 is not None and args.int8.suffix != ".onnx":
        raise ValueError(f"--int8 must name a .onnx file, got {str(args.int8)!r}")
    dec = load_run(args.run).decoder  # RunLoadError names the bad file
    args.out.parent.mkdir(parents=True, exist_ok=True)
    written = [export_decoder(dec.tcn, args.out, dec.window_samples)]
    if args.int8 is not None:
        args.int8.parent.mkdir(parents=True, exist_ok=True)
        written.append(quantize_onnx(args.out, args.int8))
    what = "one update (x, state) -> (speed, logvar, new_state)"
    if dec.kind != "streaming":
        what = f"one window of {dec.window_samples} samples x -> (speed, logvar)"
    for p in written:
        c = graph_cost(p)
        print(
            f"{p}: {dec.kind} decoder, {what}, opset {OPSET}; {c.macs:,} MAC per update, "
            f"{c.matrix_params:,} matrix weights in {c.matrix_bytes:,} bytes "
            f"({c.weight_bytes:,} bytes with biases and scales)"
        )
    return 0


def register(sub) -> None:
    p = add_command(
        sub,
        "export-decoder",
        help=f"export a run's speed decoder to ONNX (opset {OPSET}), optionally int8",
        description=f"Export the speed decoder of a training run to ONNX, opset {OPSET}. A "
        "streaming run (decoder = 'streaming') gives one update: inputs x (B, 2) volts "
        "(s_cos, s_sin) and state (B, 4 + hidden), outputs speed (B,) m/s, logvar (B,) and "
        "new_state; start from a zero state and feed new_state back at every 1 kHz sample. A "
        "TCN run gives one window: x (B, 2, T) zero-mean volts -> speed, logvar. --int8 also "
        "writes the int8 form (per-channel symmetric weights, DequantizeLinear). Prints the "
        "MACs per update and weight bytes measured from each graph.",
    )
    p.add_argument(
        "--run",
        required=True,
        type=Path,
        metavar="RUN",
        help=f"run folder of mvio train, or a shipped model ({names_text()}; docs/models.md)",
    )
    p.add_argument(
        "--out", required=True, type=Path, metavar="ONNX", help="output .onnx file (float32)"
    )
    p.add_argument(
        "--int8",
        type=Path,
        metavar="ONNX",
        help="also write the int8-weight graph to this .onnx (default: none)",
    )
    p.set_defaults(func=_export)
