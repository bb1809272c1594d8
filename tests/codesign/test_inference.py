"""A run's decoder on windows: onnxruntime for large CPU calls equals torch's forward."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import codesign.inference as inf
from codesign.config import load_config
from codesign.tcn import TCN, TCNSettings


@pytest.mark.parametrize("arch", ["paper", "tiny"])
def test_onnxruntime_decoding_equals_torch(monkeypatch, arch):
    """The same windows through the TCN in torch and in onnxruntime (the calls of at least
    ``ONNX_MIN_WINDOWS`` windows, 16 here): speed and log-variance equal to 1e-5 relative,
    1e-6 absolute (measured 4e-8), for the paper's 184K-parameter TCN and the tiny
    config's; a later small call stays in onnxruntime."""
    cfg = load_config("tiny")
    torch.manual_seed(3)
    settings = TCNSettings() if arch == "paper" else cfg.tcn
    dec = inf.RunDecoder(
        TCN(settings, input_scale=40.0, speed_scale=0.3), cfg, None, Path("unused")
    )
    rng = np.random.default_rng(0)
    t = np.arange(1000) / 1000.0
    ph = 2 * np.pi * rng.uniform(5, 40, (24, 1)) * t
    w = 0.02 * np.stack([np.cos(ph), np.sin(ph)], 1) + rng.normal(0, 1e-3, (24, 2, 1000)) + 0.3
    monkeypatch.setattr(inf, "ONNX_MIN_WINDOWS", 0)
    ref = dec.predict(w, batch_size=8)
    ref_small = dec.predict(w[:5])
    monkeypatch.setattr(inf, "ONNX_MIN_WINDOWS", 16)
    got = dec.predict(w, batch_size=8)
    assert dec._onnx(5)  # exported once: later calls of any size use it
    got_small = dec.predict(w[:5])
    for a, b in zip(got + got_small, ref + ref_small):
        assert a.dtype == np.float64
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert float(np.std(ref[0])) > 1e-4  # the windows give different outputs
