"""Writing renders: signals NPZ, EXR images (views, kernels) and a PNG preview."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from common.io import save_figure_atomic, save_npz_atomic
from optics.geometry import DETECTOR_NAMES

DEFAULT_VOLTS_PER_W_M2 = 1.0
"""Placeholder responsivity x transimpedance: volts per W/m^2 of detector irradiance."""


def signals_dict(
    t_s: np.ndarray,
    irradiance: np.ndarray,
    stderr: np.ndarray,
    volts_per_w_m2: float = DEFAULT_VOLTS_PER_W_M2,
    **extra,
) -> dict:
    """docs/conventions.md's signals format plus ``irradiance`` / ``irradiance_stderr`` (W/m^2).

    ``detectors`` (N, 4) = volts_per_w_m2 * irradiance (noise-free, unclipped); ``s_cos``,
    ``s_sin`` are the differential pairs in volts.
    """
    irr = np.atleast_2d(np.asarray(irradiance, dtype=np.float64))
    se = np.atleast_2d(np.asarray(stderr, dtype=np.float64))
    v = volts_per_w_m2 * irr
    out = {
        "t": np.asarray(t_s, dtype=np.float64).reshape(-1),
        "detectors": v,
        "s_cos": v[:, 0] - v[:, 1],
        "s_sin": v[:, 2] - v[:, 3],
        "irradiance": irr,
        "irradiance_stderr": se,
        "volts_per_w_m2": np.float64(volts_per_w_m2),
        "detector_names": np.array(DETECTOR_NAMES),
    }
    out.update(extra)
    return out


def save_signals(path: str | Path, signals: dict) -> Path:
    return save_npz_atomic(path, **signals)


def write_exr(path: str | Path, image: np.ndarray) -> Path:
    """A single-channel float32 EXR (``Y``), written atomically with Mitsuba's Bitmap."""
    import mitsuba as mi

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = np.ascontiguousarray(np.asarray(image, dtype=np.float32))
    if arr.ndim != 2:
        raise ValueError(f"write_exr wants a 2-D image, got shape {arr.shape}")
    bmp = mi.Bitmap(arr[..., None], mi.Bitmap.PixelFormat.Y)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".exr", dir=path.parent)
    os.close(fd)
    try:
        bmp.write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_exr(path: str | Path) -> np.ndarray:
    import mitsuba as mi

    arr = np.array(mi.Bitmap(str(path)), dtype=np.float32)
    return arr[..., 0] if arr.ndim == 3 else arr


def write_views(out_dir: str | Path, views: np.ndarray, title: str = "") -> list[Path]:
    """``view_<name>.exr`` per detector and ``views.png`` (a 2x2 preview, shared scale)."""
    out_dir = Path(out_dir)
    names = [n.replace("+", "p").replace("-", "m") for n in DETECTOR_NAMES]
    paths = [write_exr(out_dir / f"view_{n}.exr", v) for n, v in zip(names, views)]
    paths.append(preview_png(out_dir / "views.png", views, title))
    return paths


def preview_png(path: str | Path, images: np.ndarray, title: str = "", unit: str = "W/m²/sr"):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the 2x2 layout as seen from above: + (y > 0) on top, cos (x < 0) on the left
    layout = {0: (0, 0), 1: (1, 0), 2: (0, 1), 3: (1, 1)}
    vmax = float(np.percentile(images, 99.5)) or 1.0
    fig, ax = plt.subplots(2, 2, figsize=(7, 7.4))
    for k, (r, c) in layout.items():
        im = ax[r, c].imshow(images[k], cmap="gray", vmin=0, vmax=vmax)
        ax[r, c].set_title(DETECTOR_NAMES[k])
        ax[r, c].set_xticks([])
        ax[r, c].set_yticks([])
    fig.colorbar(im, ax=ax, shrink=0.6, label=unit)
    if title:
        fig.suptitle(title)
    return save_figure_atomic(fig, path, dpi=100)
