"""A render folder from a pose or a trajectory: the library side of ``mvio render``.

Writes ``signals.npz`` (irradiance W/m^2 with Monte Carlo standard errors, and volts),
``views/`` (what each photodiode sees through its film), optionally ``kernels/*.exr``
(response kernels), and ``render.toml`` (settings, timings, crosstalk, the scene) last.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.io import atomic_write_text, dumps_toml, lock_output_dir
from optics.geometry import DETECTOR_NAMES, SensorGeometry
from optics.masks import FIXED_GABOR, Mask, MaskParams
from optics.textures import TileMosaic, resolve_texture
from optics.trajectory import Trajectory, load_trajectory

from .config import SceneConfig
from .outputs import DEFAULT_VOLTS_PER_W_M2, save_signals, signals_dict, write_exr, write_views
from .scene import Pose

MARGIN_M = 0.25  # ground meshed / rasterised around the poses
MIN_SPP = 32


@dataclass(frozen=True)
class RenderJob:
    """What to render and where.

    Attributes:
        out: output folder (locked while the render runs).
        pose: one pose to render, or None with ``trajectory``.
        trajectory: CSV (t,x,y,yaw,h) or NPZ to render step by step (None with ``pose``).
        scene: the housing, lights, terrain, tilt, directional exponent and film resolution.
        texture: built-in name, image file, or folder of images (random tiles).
        texture_scale_m_per_px: physical pixel size (> 0, m); None: the default.
        mask_params: mask TOML; None: Fixed Gabor (6, 1, 1).
        h_nom_m: nominal height (> 0, m).
        spp: samples per detector and pose (>= ``MIN_SPP``).
        seed: render seed.
        rate_hz: rate the trajectory is resampled to (> 0, Hz).
        view_resolution: pixels per side of the view images (0: none).
        kernels: also write the response kernels (EXR, at least 2^18 spp).
        volts_per_w_m2: gain from irradiance to volts (> 0).
        variant: Mitsuba variant (None: automatic).
    """

    out: Path
    pose: Pose | None = None
    trajectory: Path | None = None
    scene: SceneConfig = field(default_factory=SceneConfig)
    texture: str = "gravel"
    texture_scale_m_per_px: float | None = None
    mask_params: Path | None = None
    h_nom_m: float = 0.06
    spp: int = 16384
    seed: int = 0
    rate_hz: float = 1000.0
    view_resolution: int = 128
    kernels: bool = False
    volts_per_w_m2: float = DEFAULT_VOLTS_PER_W_M2
    variant: str | None = None


@dataclass(frozen=True)
class RenderFiles:
    """What :func:`render_to_folder` wrote and measured.

    Attributes:
        written: every file written. steps: poses rendered. spp: samples per detector used.
        seconds_per_step: render time per pose, s. mean_irradiance_w_m2: (4,) per detector.
    """

    written: tuple[Path, ...]
    steps: int
    spp: int
    seconds_per_step: float
    mean_irradiance_w_m2: np.ndarray


def _poses(job: RenderJob) -> tuple[Trajectory | None, Pose]:
    if (job.pose is None) == (job.trajectory is None):
        raise ValueError("render: give exactly one of a pose or a trajectory")
    if job.pose is not None:
        return None, job.pose
    traj = load_trajectory(job.trajectory)
    return traj, Pose(traj.x_m[0], traj.y_m[0], traj.yaw_rad[0], traj.h_m[0])


def _extent(traj: Trajectory | None, pose) -> tuple[float, float, float, float]:
    xs = np.array([pose.x_m]) if traj is None else traj.x_m
    ys = np.array([pose.y_m]) if traj is None else traj.y_m
    return (xs.min() - MARGIN_M, xs.max() + MARGIN_M, ys.min() - MARGIN_M, ys.max() + MARGIN_M)


def _ground_texture(tex, extent):
    """A single Texture; a folder becomes the mosaic rasterised around world (0, 0)."""
    from optics.textures import Texture

    if not isinstance(tex, list):
        return tex
    mosaic = TileMosaic(tex)
    ps = mosaic.finest_pixel_m
    half = max(abs(v) for v in extent)
    n = int(math.ceil(2 * half / ps / 2) * 2)
    if n > 8192:
        raise ValueError(
            f"a tiled ground of {n}x{n} px at {ps} m/px is too large to render; "
            "use a coarser --texture-scale-m-per-px or a shorter trajectory"
        )
    img = mosaic.raster(-n / 2 * ps + ps / 2, -n / 2 * ps + ps / 2, n, n, ps)[::-1]
    return Texture(np.ascontiguousarray(img), ps, name=mosaic.name)


def render_to_folder(
    job: RenderJob, progress: Callable[[int, int], None] | None = None
) -> RenderFiles:
    """Render ``job`` into ``job.out`` under its output-folder lock; ``progress(i, n)`` is
    called per trajectory step."""
    with lock_output_dir(job.out):
        return _render(job, progress)


def _render(job: RenderJob, progress) -> RenderFiles:
    from .render import measure, render_trajectory, render_views, response_kernel
    from .scene import SensorScene

    if job.spp < MIN_SPP:
        raise ValueError(f"--spp must be at least {MIN_SPP}, got {job.spp}")
    geometry = SensorGeometry(h_nom_m=job.h_nom_m)
    params = MaskParams.load(job.mask_params) if job.mask_params else FIXED_GABOR
    mask = Mask(params, learnable=False)
    traj, first = _poses(job)
    extent = _extent(traj, first)
    ground = _ground_texture(resolve_texture(job.texture, job.texture_scale_m_per_px), extent)
    scene = SensorScene(
        geometry, mask, ground, job.scene, variant=job.variant, terrain_extent_m=extent
    )
    out = Path(job.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if traj is None:
        m = measure(scene, first, job.spp, job.seed)
        sig = signals_dict([0.0], m.irradiance[None], m.stderr[None], job.volts_per_w_m2)
        crosstalk, per_step, spp = m.crosstalk, m.seconds, m.spp
    else:
        ts = render_trajectory(scene, traj, job.spp, job.seed, job.rate_hz, progress)
        sig = signals_dict(ts.t_s, ts.irradiance, ts.stderr, job.volts_per_w_m2)
        crosstalk, per_step, spp = ts.crosstalk, ts.seconds_per_step, ts.spp
    sig["crosstalk"] = crosstalk
    save_signals(out / "signals.npz", sig)
    written = [out / "signals.npz"]
    if job.view_resolution > 0:
        views = render_views(scene, first, job.view_resolution, spp=8, seed=job.seed)
        written += write_views(out / "views", views, title=f"{ground.name}, {params.kind}")
    if job.kernels:
        for k, name in enumerate(DETECTOR_NAMES):
            K, meta = response_kernel(scene, first, k, spp=max(job.spp, 1 << 18), seed=job.seed)
            tag = name.replace("+", "p").replace("-", "m")
            written.append(write_exr(out / "kernels" / f"kernel_{tag}.exr", K))
        grid = {
            k: v for k, v in meta.items() if k not in ("detector", "detector_name", "irradiance")
        }
    meta = {
        "render": {
            "spp": int(spp),
            "seed": job.seed,
            "seconds_total": time.perf_counter() - t0,
            "seconds_per_step": per_step,
            "steps": int(len(sig["t"])),
            "volts_per_w_m2": job.volts_per_w_m2,
            "crosstalk": {n: float(c) for n, c in zip(DETECTOR_NAMES, crosstalk)},
        },
        **scene.describe(),
    }
    if job.kernels:
        meta["kernels"] = grid
    atomic_write_text(out / "render.toml", dumps_toml(meta))
    written.append(out / "render.toml")
    return RenderFiles(
        tuple(written), int(len(sig["t"])), int(spp), float(per_step), sig["irradiance"].mean(0)
    )
