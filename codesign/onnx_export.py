"""ONNX export of a run's speed decoder, int8 post-training quantisation, and the measured
cost of a graph (MACs per update and weight bytes, read from the graph itself).

Graphs (ONNX opset ``OPSET`` = 17, the legacy TorchScript exporter of torch):

* streaming decoder: one update, inputs ``x`` (B, 2) volts (s_cos, s_sin) and ``state``
  (B, 4 + hidden); outputs ``speed`` (B,) m/s, ``logvar`` (B,) log (m/s)^2 and ``new_state``.
  A stream starts from a zero state and feeds ``new_state`` back at every sample.
* TCN: one window update, input ``x`` (B, 2, T) zero-mean volts, outputs ``speed``,
  ``logvar`` (B,).

int8 (``quantize_onnx``): every weight matrix of a MatMul / Gemm / Conv becomes an int8
initializer with one float32 scale per output channel (``codesign.stream_ref
.quantize_per_channel``: symmetric, zero point 0) and a DequantizeLinear node in front of
its consumer; activations stay float32 (weight-only quantisation: what a microcontroller
stores in flash is the int8 table, the arithmetic can stay float or become int8 x int8 -> int32
with the same scales).

``graph_cost`` walks the nodes after ONNX shape inference, symbolic (batch) sizes taken as 1:
MACs of Conv = numel(output) x (C_in / groups) x kernel size, of MatMul / Gemm = numel(output)
x the contracted size K. Other nodes (gates, activations, norms, pooling) are counted as the
values they produce, not as MACs.
"""

from __future__ import annotations

import io
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from common.io import atomic_write_bytes

from .stream_ref import quantize_per_channel
from .streaming import StreamingDecoder, StreamStep
from .tcn import TCN

OPSET = 17
MAC_OPS = ("Conv", "MatMul", "Gemm")


class _WindowGraph(torch.nn.Module):
    def __init__(self, tcn: TCN):
        super().__init__()
        self.tcn = tcn

    def forward(self, x: torch.Tensor):
        return self.tcn(x)


def _export(module: torch.nn.Module, args: tuple, path, inputs, outputs, dynamic) -> Path:
    return atomic_write_bytes(path, _graph_bytes(module, args, inputs, outputs, dynamic))


def _graph_bytes(module: torch.nn.Module, args: tuple, inputs, outputs, dynamic) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings():  # the legacy exporter's notices
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # shape checks in forward
        torch.onnx.export(
            module.eval(),
            args,
            buf,
            dynamo=False,
            opset_version=OPSET,
            input_names=list(inputs),
            output_names=list(outputs),
            dynamic_axes=dynamic,
            do_constant_folding=True,
        )
    return buf.getvalue()


def export_streaming(decoder: StreamingDecoder, path: str | Path) -> Path:
    """Write the one-update graph (x, state) -> (speed, logvar, new_state) to ``path``."""
    dec = decoder.eval().cpu()
    x = torch.zeros(1, 2)
    state = dec.initial_state(1)
    names_in, names_out = ("x", "state"), ("speed", "logvar", "new_state")
    dyn = {n: {0: "batch"} for n in names_in + names_out}
    return _export(StreamStep(dec), (x, state), path, names_in, names_out, dyn)


def tcn_graph(tcn: TCN, window_samples: int) -> bytes:
    """The window graph x (B, 2, T) -> (speed, logvar) of a TCN, serialised (a copy of the
    model is exported: ``tcn`` keeps its device and mode)."""
    import copy

    x = torch.zeros(1, 2, int(window_samples))
    names_in, names_out = ("x",), ("speed", "logvar")
    dyn = {n: {0: "batch"} for n in names_in + names_out}
    model = copy.deepcopy(tcn).eval().cpu()
    return _graph_bytes(_WindowGraph(model), (x,), names_in, names_out, dyn)


def export_tcn(tcn: TCN, path: str | Path, window_samples: int) -> Path:
    """Write the window graph x (B, 2, T) -> (speed, logvar) to ``path``."""
    x = torch.zeros(1, 2, int(window_samples))
    names_in, names_out = ("x",), ("speed", "logvar")
    dyn = {n: {0: "batch"} for n in names_in + names_out}
    return _export(_WindowGraph(tcn.eval().cpu()), (x,), path, names_in, names_out, dyn)


def window_session(graph: bytes, threads: int | None = None):
    """An onnxruntime CPU session of a serialised window graph, with ``threads`` intra-op
    threads (None: torch's thread count)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads or torch.get_num_threads())
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(graph, opts, providers=["CPUExecutionProvider"])


def export_decoder(decoder, path: str | Path, window_samples: int) -> Path:
    """The run decoder's graph: one update for a streaming decoder, one window for a TCN."""
    if isinstance(decoder, StreamingDecoder):
        return export_streaming(decoder, path)
    if isinstance(decoder, TCN):
        return export_tcn(decoder, path, window_samples)
    raise TypeError(f"cannot export a decoder of type {type(decoder).__name__}")


def _load(path):
    import onnx

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no ONNX file at {str(p)!r}")
    return onnx.load(str(p))


def quantize_onnx(src: str | Path, dst: str | Path) -> Path:
    """int8 per-output-channel weights of every MatMul / Gemm / Conv of ``src`` (see the
    module docstring), written to ``dst``."""
    import onnx
    from onnx import helper, numpy_helper

    model = _load(src)
    g = model.graph
    inits = {t.name: t for t in g.initializer}
    done: dict[str, str] = {}
    dq_nodes = []
    for node in g.node:
        if node.op_type not in MAC_OPS or len(node.input) < 2:
            continue
        name = node.input[1]
        if name in done or name not in inits:
            continue
        w = numpy_helper.to_array(inits[name])
        if w.dtype != np.float32 or w.ndim < 2:
            continue
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        if node.op_type == "Conv":
            axis = 0  # (C_out, C_in / groups, k...)
        elif node.op_type == "Gemm":
            axis = 0 if attrs.get("transB", 0) else 1  # output channel of B
        else:
            axis = w.ndim - 1  # MatMul: (K, N)
        q, scale = quantize_per_channel(w, axis=axis)
        g.initializer.remove(inits[name])
        g.initializer.extend(
            [
                numpy_helper.from_array(q, f"{name}_int8"),
                numpy_helper.from_array(scale, f"{name}_scale"),
                numpy_helper.from_array(np.zeros_like(scale, dtype=np.int8), f"{name}_zero"),
            ]
        )
        dq_nodes.append(
            helper.make_node(
                "DequantizeLinear",
                [f"{name}_int8", f"{name}_scale", f"{name}_zero"],
                [name],
                axis=axis,
                name=f"{name}_dequantize",
            )
        )
        done[name] = name
    nodes = dq_nodes + list(g.node)
    del g.node[:]
    g.node.extend(nodes)
    onnx.checker.check_model(model)
    return atomic_write_bytes(dst, model.SerializeToString())


@dataclass(frozen=True)
class GraphCost:
    """Cost of one run of a graph (one update), measured from its nodes and initializers.

    Attributes:
        macs: multiply-accumulates of its Conv / MatMul / Gemm nodes per run (batch 1).
        other_values: values produced by every other node (gates, activations, norms).
        weight_bytes: bytes of all initializers and Constant tensors (weights, biases, scales).
        matrix_bytes: bytes of the MatMul / Gemm / Conv weight tensors (int8 after
            quantisation, float32 before), the part the 64 KiB budget is about.
        matrix_params: number of those weights.
        macs_by_op: MACs per op type.
    """

    macs: int
    other_values: int
    weight_bytes: int
    matrix_bytes: int
    matrix_params: int
    macs_by_op: dict = field(default_factory=dict)


BATCH = "batch"  # the one symbolic size of an exported graph, counted as 1 (one stream)


def _dims(type_proto) -> tuple[int | str, ...]:
    shape = type_proto.tensor_type.shape
    return tuple(
        d.dim_value if d.HasField("dim_value") else (1 if d.dim_param == BATCH else d.dim_param)
        for d in shape.dim
    )


def graph_cost(path: str | Path) -> GraphCost:
    """MACs per run and weight bytes of the ONNX graph at ``path`` (module docstring)."""
    import onnx
    from onnx import helper, numpy_helper

    model = onnx.shape_inference.infer_shapes(_load(path), strict_mode=True, data_prop=True)
    g = model.graph
    shapes: dict[str, tuple] = {}
    for vi in list(g.value_info) + list(g.input) + list(g.output):
        shapes[vi.name] = _dims(vi.type)
    sizes: dict[str, int] = {}
    for t in g.initializer:
        shapes[t.name] = tuple(t.dims)
        sizes[t.name] = numpy_helper.to_array(t).nbytes
    for node in g.node:
        if node.op_type == "Constant":
            for a in node.attribute:
                if a.name == "value":
                    arr = numpy_helper.to_array(helper.get_attribute_value(a))
                    shapes[node.output[0]] = arr.shape
                    sizes[node.output[0]] = arr.nbytes
    producer = {o: n for n in g.node for o in n.output}

    def stored(name: str) -> str:  # the initializer behind a (dequantised) weight
        n = producer.get(name)
        return n.input[0] if n is not None and n.op_type == "DequantizeLinear" else name

    def shape(name: str, node) -> tuple[int, ...]:
        s = shapes.get(name)
        if s is None or any(not isinstance(d, int) for d in s):
            raise ValueError(
                f"{path}: shape of {name!r} (node {node.name!r}, {node.op_type}) is not known "
                f"after shape inference ({s}); export the graph with static sizes"
            )
        return s

    macs: dict[str, int] = {}
    other = 0
    matrix: set[str] = set()
    for node in g.node:
        op = node.op_type
        if op in MAC_OPS:
            out = shape(node.output[0], node)
            w = shape(node.input[1], node)
            if op == "Conv":
                k = math.prod(w[1:])  # C_in / groups x kernel
            elif op == "Gemm":
                attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
                a_shape = shape(node.input[0], node)
                k = a_shape[0] if attrs.get("transA", 0) else a_shape[1]
            else:
                k = shape(node.input[0], node)[-1]
            macs[op] = macs.get(op, 0) + math.prod(out) * k
            src = stored(node.input[1])
            if src in sizes:
                matrix.add(src)
        elif op not in ("Constant", "DequantizeLinear"):
            other += sum(math.prod(shape(o, node)) for o in node.output if o)
    return GraphCost(
        macs=sum(macs.values()),
        other_values=int(other),
        weight_bytes=int(sum(sizes.values())),
        matrix_bytes=int(sum(sizes[n] for n in matrix)),
        matrix_params=int(sum(math.prod(shapes[n]) for n in matrix)),
        macs_by_op=macs,
    )


class OrtDecoder:
    """An exported graph in onnxruntime (one thread): ``step`` for a streaming graph,
    ``window`` for a TCN graph."""

    def __init__(self, path: str | Path):
        import onnxruntime as ort

        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"no ONNX file at {str(p)!r}")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])
        self.inputs = [i.name for i in self.session.get_inputs()]

    def step(self, x: np.ndarray, state: np.ndarray):
        return self.session.run(
            None, {"x": np.asarray(x, np.float32), "state": np.asarray(state, np.float32)}
        )

    def run(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(speed (B, T), logvar (B, T)) of x (B, 2, T), one ``step`` per sample from zeros."""
        x = np.asarray(x, np.float32)
        B, _, T = x.shape
        n_state = self.session.get_inputs()[1].shape[1]
        state = np.zeros((B, n_state), np.float32)
        sp = np.empty((B, T), np.float32)
        lv = np.empty((B, T), np.float32)
        for t in range(T):
            sp[:, t], lv[:, t], state = self.step(x[:, :, t], state)
        return sp, lv

    def window(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s, v = self.session.run(None, {"x": np.asarray(x, np.float32)})
        return s, v
