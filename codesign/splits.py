"""A split's windows as the training loop reads them (this process's shard, cached for a
mask: prepared views if it is learned, optical signals if it is fixed), and a model's
predictions and errors over them (the validation and held-out errors of a run)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from common.io import derive_seed
from optics.masks import Mask
from optics.simulator import PreparedViews

from . import data as D
from .config import Config
from .distributed import Dist, all_reduce
from .model import CodesignModel, mask_is_learned

_CPU = torch.device("cpu")


@dataclass
class SplitData:
    """A split's windows as the training loop reads them (this process's shard)."""

    windows: D.Windows
    prepared: D.PreparedSet | None  # learned masks: mask-independent views
    optical: torch.Tensor | None  # fixed masks: (N, T, 4) optical signals

    def __len__(self) -> int:
        return len(self.windows)

    def source(self, idx) -> PreparedViews | torch.Tensor:
        """The simulator's input for windows idx (on the CPU, like the simulator)."""
        if self.prepared is not None:
            return self.prepared.views(idx)
        return self.optical[torch.as_tensor(idx, dtype=torch.long)]


def make_split_data(
    windows: D.Windows,
    mask: Mask,
    cfg: Config,
    prepared: D.PreparedSet | None = None,
    desc: str = "",
    progress: bool = True,
) -> SplitData:
    """Cache a split for a mask: prepared views if it is learned, optical signals if fixed."""
    if prepared is None:
        prepared = D.prepare_windows(windows, mask, cfg, desc=desc, progress=progress)
    if mask_is_learned(mask):
        return SplitData(windows, prepared, None)
    return SplitData(windows, None, D.optical_signals(prepared, mask, cfg))


def seeded_generator(seed: int, device: torch.device) -> torch.Generator:
    """A torch generator seeded ``seed`` (on a CUDA device, else the CPU)."""
    g = torch.Generator(device=device if device.type == "cuda" else "cpu")
    g.manual_seed(seed)
    return g


def predict_split(
    model: CodesignModel, sd: SplitData, device, *, seed: int, batch: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """(speed, logvar) for every window of a split, with seeded electronics noise."""
    was = model.training
    model.eval()
    g = seeded_generator(seed, _CPU)
    sp, lv = [], []
    with torch.no_grad():
        for i0 in range(0, len(sd), batch):
            idx = torch.arange(i0, min(len(sd), i0 + batch))
            s, v = model(sd.source(idx), None, g)
            sp.append(s.double().cpu())
            lv.append(v.double().cpu())
    model.train(was)
    return torch.cat(sp).numpy(), torch.cat(lv).numpy()


def error_stats(pred: np.ndarray, target: np.ndarray) -> dict:
    e = np.asarray(pred, np.float64) - np.asarray(target, np.float64)
    return {
        "rmse_m_s": float(np.sqrt(np.mean(e**2))),
        "mae_m_s": float(np.mean(np.abs(e))),
        "n": int(e.size),
    }


def evaluate(model: CodesignModel, sd: SplitData, device, d: Dist, seed: int) -> dict:
    """RMSE / MAE over a split, summed over all processes."""
    pred, _ = predict_split(model, sd, device, seed=derive_seed(seed, d.rank, "eval"))
    e = pred - sd.windows.target.numpy()
    acc = torch.tensor([float(np.sum(e**2)), float(np.sum(np.abs(e))), float(e.size)])
    acc = all_reduce(acc.double(), d)
    n = max(acc[2].item(), 1.0)
    return {
        "rmse_m_s": math.sqrt(acc[0].item() / n),
        "mae_m_s": acc[1].item() / n,
        "n": int(n),
    }
