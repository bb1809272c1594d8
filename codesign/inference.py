"""Load a trained run and decode windows: the interface the odometry code depends on.

    dec = load_run("runs/robot").decoder   # codesign.run.load_run: the one run loader
    speed, logvar = dec.predict(windows)    # windows: (B, 2, 1000) np.ndarray of volts

``windows`` are (s_cos, s_sin) in volts at 1 kHz (:func:`odometry.signal_proc.extract_windows`
makes them); each window is made zero-mean per channel here as well (idempotent), as in
training. ``speed`` (B,) is the forward speed in m/s, ``logvar`` (B,) the log of its
predicted variance in (m/s)^2, both float64 numpy arrays. The decoder also carries what the
run was trained for: ``config``, ``geometry``, ``mask_params``, ``window_samples``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from optics.masks import MaskParams

from .config import Config
from .tcn import TCN


class RunDecoder:
    """A run's TCN in evaluation mode (CPU unless a device is given)."""

    def __init__(self, tcn: TCN, config: Config, mask_params: MaskParams | None, run_dir: Path):
        self.tcn = tcn.eval()
        self.config = config
        self.geometry = config.geometry
        self.mask_params = mask_params
        self.run_dir = run_dir
        self.window_samples = config.data.window_samples

    @property
    def device(self) -> torch.device:
        return self.tcn.input_scale.device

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
        with torch.no_grad():
            for i in range(0, w.shape[0], batch_size):
                x = torch.from_numpy(w[i : i + batch_size]).to(self.device)
                s, v = self.tcn(x)
                sp.append(s.double().cpu().numpy())
                lv.append(v.double().cpu().numpy())
        if not sp:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(sp), np.concatenate(lv)


def load_run_decoder(run_dir: str | Path, device: str | torch.device = "cpu") -> RunDecoder:
    """The decoder of a run folder: ``codesign.run.load_run(run_dir, device).decoder``
    (the one loader; it validates every file of the run)."""
    from .run import load_run

    return load_run(run_dir, device).decoder
