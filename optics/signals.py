"""A signals file from a trajectory and a texture: the library side of ``mvio simulate``.

The NPZ holds ``t`` (N,) s, ``detectors`` (N, 4) V in the order of ``DETECTOR_NAMES``,
``s_cos``, ``s_sin`` (V) and ``detector_names`` (the signals format of docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from common.io import save_figure_atomic, save_npz_atomic

from .geometry import DETECTOR_NAMES, SensorGeometry
from .masks import FIXED_GABOR, Mask, MaskParams
from .simulator import PATHS, Electronics, OpticsSettings, simulate
from .textures import TileMosaic, resolve_texture
from .trajectory import load_trajectory, straight_run


@dataclass(frozen=True)
class SignalsJob:
    """What to simulate and where to write it.

    Attributes:
        out: the signals NPZ to write.
        texture: built-in name (``name-SEED`` for a seed), an image file, or a folder of
            images (a random tile mosaic); centred on world (0, 0), tiled beyond its edges.
        texture_scale_m_per_px: physical pixel size (> 0, m); None: the default.
        trajectory: CSV (t,x,y,yaw,h) or NPZ; None: a straight run at ``speed_m_s`` for
            ``duration_s`` at h_nom, 1 kHz.
        speed_m_s: straight-run speed (finite, m/s).
        duration_s: straight-run duration (> 0, s).
        mask_params: mask TOML; None: the paper's Fixed Gabor (6, 1, 1).
        h_nom_m: nominal height (> 0, m), replaced by the calibration's geometry if it has one.
        calibration: ``calibration.toml`` from ``mvio calibrate``; None: documented defaults.
        light: the calibrated light (ambient, led, daylight; with ``calibration``).
        path: simulator path (``PATHS``).
        noise: read and quantisation noise on.
        seed: noise seed (the same noise on every device).
        device: torch device name (cpu, cuda, cuda:1, ...).
        plot: a PNG of the detectors and s_cos, s_sin to write as well (None: none).
    """

    out: Path
    texture: str = "gravel"
    texture_scale_m_per_px: float | None = None
    trajectory: Path | None = None
    speed_m_s: float = 0.2
    duration_s: float = 2.0
    mask_params: Path | None = None
    h_nom_m: float = 0.06
    calibration: Path | None = None
    light: str = "ambient"
    path: str = "fast"
    noise: bool = True
    seed: int = 0
    device: str = "cpu"
    plot: Path | None = None


@dataclass(frozen=True)
class SignalsFiles:
    """What :func:`simulate_to_file` wrote: the NPZ, the plot (or None), the sample count."""

    signals: Path
    plot: Path | None
    n_samples: int


def torch_device(name: str) -> torch.device:
    """``name`` as a torch device; ValueError naming it if it is none or CUDA is missing."""
    try:
        dev = torch.device(name)
    except RuntimeError as e:
        raise ValueError(f"--device {name!r} is not a torch device ({e})") from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {name!r} asked for, but CUDA is not available")
    return dev


def simulate_to_file(job: SignalsJob) -> SignalsFiles:
    """Simulate the four detector signals of ``job`` and write them (and the plot)."""
    from .calibration import apply_calibration, calibrated_geometry

    if job.path not in PATHS:
        raise ValueError(f"simulator path must be one of {PATHS}, got {job.path!r}")
    geometry = calibrated_geometry(job.calibration, SensorGeometry(h_nom_m=job.h_nom_m))
    params = MaskParams.load(job.mask_params) if job.mask_params else FIXED_GABOR
    device = torch_device(job.device)
    mask = Mask(params, learnable=False).to(device)
    tex = resolve_texture(job.texture, job.texture_scale_m_per_px)
    ground = TileMosaic(tex) if isinstance(tex, list) else tex
    if job.trajectory:
        traj = load_trajectory(job.trajectory)
    else:
        traj = straight_run(job.speed_m_s, job.duration_s, 1000.0, geometry.h_nom_m)
    el = Electronics(read_noise=job.noise, quantisation=job.noise)
    opt, el, illum = apply_calibration(
        job.calibration, job.light, optics=OpticsSettings(), electronics=el
    )
    gen = torch.Generator().manual_seed(job.seed)
    with torch.no_grad():
        res = simulate(
            torch.as_tensor(traj.poses, device=device),
            ground,
            mask,
            geometry,
            optics=opt,
            electronics=el,
            illumination=illum,
            path=job.path,
            generator=gen,
        )
    sig = res.numpy(0)
    save_npz_atomic(job.out, **sig, detector_names=np.array(DETECTOR_NAMES))
    plot = None
    if job.plot:
        title = f"{ground.name}, {params.kind} xi0={params.xi0:g}"
        plot = plot_signals(sig, job.plot, title=title)
    return SignalsFiles(Path(job.out), plot, len(sig["t"]))


def plot_signals(sig: dict, path: Path, title: str = "") -> Path:
    """The four detectors and s_cos, s_sin against time, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for k, name in enumerate(DETECTOR_NAMES):
        ax[0].plot(sig["t"], sig["detectors"][:, k], lw=0.8, label=name)
    ax[0].set_ylabel("detector (V)")
    ax[0].legend(ncol=4, fontsize=8)
    ax[1].plot(sig["t"], 1e3 * sig["s_cos"], lw=0.8, label="s_cos")
    ax[1].plot(sig["t"], 1e3 * sig["s_sin"], lw=0.8, label="s_sin")
    ax[1].set_ylabel("differential (mV)")
    ax[1].set_xlabel("t (s)")
    ax[1].legend(fontsize=8)
    if title:
        ax[0].set_title(title)
    fig.tight_layout()
    return save_figure_atomic(fig, path, dpi=110)
