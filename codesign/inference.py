"""A trained run's decoder on windows: the interface the odometry code depends on.

    dec = load_run("runs/robot").decoder   # codesign.run.load_run: the one run loader
    speed, logvar = dec.predict(windows)    # windows: (B, 2, 1000) np.ndarray of volts

``windows`` are (s_cos, s_sin) in volts at 1 kHz (:func:`odometry.signal_proc.extract_windows`
makes them); each window is made zero-mean per channel here as well (idempotent), as in
training. ``speed`` (B,) is the forward speed in m/s, ``logvar`` (B,) the log of its
predicted variance in (m/s)^2, both float64 numpy arrays. On the CPU a TCN decodes large
calls in onnxruntime (``ONNX_MIN_WINDOWS``): the same window graph as
:mod:`codesign.onnx_export`'s, faster than torch's eager kernels. The decoder also carries what the
run was trained for: ``config``, ``geometry``, ``mask_params``, ``window_samples``, and
``kind``, the run's decoder (``"tcn"`` or ``"streaming"``, the config's ``decoder``).

A streaming run (``decoder = "streaming"``, docs/decoder.md) also decodes a whole recording
causally, one estimate per sample:

    speed, logvar = dec.stream(s_cos, s_sin)  # (N,) each, volts at 1 kHz -> (N,) m/s

``speed[t]`` uses samples 0..t only (the state carried from sample to sample, from zeros at
sample 0); its target is the mean speed over (t - 0.1 s, t], as the window's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from optics.masks import MaskParams

from .config import Config
from .streaming import StreamingDecoder
from .tcn import TCN

ONNX_MIN_WINDOWS = 256
"""A CPU TCN decodes calls of at least this many windows (and every call after the first
such) in onnxruntime: the same graph, exported once per decoder, 2-3x faster per window
than torch on the 2-core EPYC (``benchmarks/decoder_throughput.py``), outputs equal to
~1e-6 (``tests/codesign/test_inference.py``). 0: always torch."""


class RunDecoder:
    """A run's decoder (TCN or streaming) in evaluation mode (CPU unless a device is given)."""

    def __init__(
        self,
        tcn: TCN | StreamingDecoder,
        config: Config,
        mask_params: MaskParams | None,
        run_dir: Path,
    ):
        self.tcn = tcn.eval()
        self.kind = config.decoder
        self.config = config
        self.geometry = config.geometry
        self.mask_params = mask_params
        self.run_dir = run_dir
        self.window_samples = config.data.window_samples
        self._ort = None

    def _onnx(self, n_windows: int) -> bool:
        """Whether a call of ``n_windows`` windows runs in onnxruntime: a CPU TCN, once
        calls are big enough to pay for the export (``ONNX_MIN_WINDOWS``), or always after."""
        if self.kind != "tcn" or self.device.type != "cpu" or not ONNX_MIN_WINDOWS:
            return False
        return self._ort is not None or n_windows >= ONNX_MIN_WINDOWS

    def _session(self):
        """The TCN's window graph in onnxruntime, exported on first use (from the model as
        it is then: a decoder is not trained further)."""
        if self._ort is None:
            from .onnx_export import tcn_graph, window_session

            self._ort = window_session(tcn_graph(self.tcn, self.window_samples))
        return self._ort

    @property
    def device(self) -> torch.device:
        return self.tcn.input_scale.device

    @property
    def label(self) -> str:
        """What to call this decoder in captions: ``TCN`` or ``streaming decoder``."""
        return "streaming decoder" if self.kind == "streaming" else "TCN"

    def predict(self, windows, batch_size: int = 256) -> tuple[np.ndarray, np.ndarray]:
        w = np.asarray(windows, dtype=np.float32)
        if w.ndim == 2:
            w = w[None]
        if w.ndim != 3 or w.shape[1] != 2:
            raise ValueError(f"windows must be (B, 2, T) = (s_cos, s_sin), got {w.shape}")
        if w.shape[2] != self.window_samples:
            raise ValueError(
                f"windows must have {self.window_samples} samples (the run's window), got "
                f"{w.shape[2]}"
            )
        if not np.all(np.isfinite(w)):
            raise ValueError("windows contain non-finite values")
        w = w - w.mean(axis=2, keepdims=True)
        sp, lv = [], []
        if self._onnx(w.shape[0]):
            session = self._session()
            for i in range(0, w.shape[0], batch_size):
                s, v = session.run(None, {"x": np.ascontiguousarray(w[i : i + batch_size])})
                sp.append(np.asarray(s, dtype=np.float64).reshape(-1))
                lv.append(np.asarray(v, dtype=np.float64).reshape(-1))
            return np.concatenate(sp), np.concatenate(lv)
        with torch.no_grad():
            for i in range(0, w.shape[0], batch_size):
                x = torch.from_numpy(w[i : i + batch_size]).to(self.device)
                s, v = self.tcn(x)
                sp.append(s.double().cpu().numpy())
                lv.append(v.double().cpu().numpy())
        if not sp:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(sp), np.concatenate(lv)


class StreamingRunDecoder(RunDecoder):
    """A streaming run's decoder: also :meth:`stream`, one causal estimate per sample
    (:class:`odometry.decoder.StreamingSpeedDecoder`)."""

    def stream(self, s_cos, s_sin) -> tuple[np.ndarray, np.ndarray]:
        """Causal per-sample (speed (N,) m/s, logvar (N,) log (m/s)^2) of a recording's
        differential signals (N,) in volts at the decoder rate (1 kHz), from zero state: the
        streaming update run over every sample (``StreamingDecoder.run``). The DC tracker
        takes the raw offsets out (time constant ``[streaming] highpass_tau_s``); treat the
        first window (1 s) as warm-up, as for the TCN, which needs a full window."""
        c = np.asarray(s_cos, dtype=np.float32)
        s = np.asarray(s_sin, dtype=np.float32)
        if c.ndim != 1 or c.shape != s.shape:
            raise ValueError(
                f"s_cos and s_sin must be 1-D of one length, got {c.shape} and {s.shape}"
            )
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(s))):
            raise ValueError("s_cos / s_sin contain non-finite values")
        if c.size == 0:
            return np.zeros(0), np.zeros(0)
        x = torch.from_numpy(np.stack([c, s])[None]).to(self.device)
        with torch.no_grad():
            sp, lv, _ = self.tcn.run(x)
        return sp[0].double().cpu().numpy(), lv[0].double().cpu().numpy()


def run_decoder(
    model: TCN | StreamingDecoder, config: Config, mask_params: MaskParams | None, run_dir: Path
) -> RunDecoder:
    """The run's decoder object for its config's ``decoder``: a streaming run also streams."""
    cls = StreamingRunDecoder if config.decoder == "streaming" else RunDecoder
    return cls(model, config, mask_params, run_dir)
