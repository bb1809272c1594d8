"""Poses and ground sampling shared by both paths: checked poses, the sensor's world
position, band-limited rasters of the ground and bilinear views of them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .geometry import SensorGeometry
from .settings import SettingsError
from .textures import Ground
from .trajectory import Trajectory


def as_poses(poses, device: torch.device | None = None) -> torch.Tensor:
    """(B, T, 5) float64 poses, checked, on ``device`` (default: where they are)."""
    if isinstance(poses, Trajectory):
        poses = poses.poses
    p = torch.as_tensor(poses, device=device)
    if device is not None:
        p = p.to(device)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[-1] != 5:
        raise SettingsError(
            f"poses must be (T, 5) or (B, T, 5) of t,x,y,yaw,h; got {tuple(p.shape)}"
        )
    p = p.to(torch.float64)
    if not torch.isfinite(p).all():
        raise SettingsError("poses contain non-finite values")
    if (p[..., 4] <= 0).any():
        bad = p[..., 4][p[..., 4] <= 0][0].item()
        raise SettingsError(f"poses: height h must be positive, got {bad!r}")
    return p


def sensor_origin_world(poses: torch.Tensor, geometry: SensorGeometry) -> torch.Tensor:
    """(B, T, 2) world position of the sensor centre (mounted ahead of the rotation centre)."""
    yaw = poses[..., 3]
    off = geometry.mount_offset_m
    return torch.stack(
        [poses[..., 1] + off * torch.cos(yaw), poses[..., 2] + off * torch.sin(yaw)], dim=-1
    )


@dataclass(frozen=True)
class Raster:
    image: torch.Tensor  # (B, 1, H, W) float32
    x0: torch.Tensor  # (B,) float64, world x of column 0
    y0: torch.Tensor  # (B,) world y of row 0
    pitch: torch.Tensor  # (B,) m
    nx: int
    ny: int


def rasterise(
    grounds: Sequence[Ground],
    centres: torch.Tensor,
    radius_m: torch.Tensor,
    pitch_m: torch.Tensor,
    band_limit_cpm: torch.Tensor,
) -> Raster:
    """Band-limited rasters, one per window, covering every sensor position +- radius.

    Every argument is per window (B,), so a window's signals never depend on which other
    windows share its batch. The pitch is half the window's finest view sampling, so the
    bilinear lookup costs < 0.2 % of amplitude at the masks' frequencies; the band limit is
    the Nyquist frequency of the window's coarsest view sampling.
    """
    b = centres.shape[0]
    margin = (radius_m + 2 * pitch_m)[:, None]
    lo = centres.amin(dim=1) - margin
    hi = centres.amax(dim=1) + margin
    n = torch.ceil((hi - lo) / pitch_m[:, None]).to(torch.int64) + 1
    nx, ny = int(n[:, 0].max()), int(n[:, 1].max())
    imgs = np.empty((b, 1, ny, nx), dtype=np.float32)
    for i in range(b):
        imgs[i, 0] = grounds[i].raster(
            float(lo[i, 0]), float(lo[i, 1]), nx, ny, float(pitch_m[i]), float(band_limit_cpm[i])
        )
    image = torch.from_numpy(imgs).to(centres.device)
    return Raster(image, lo[:, 0].clone(), lo[:, 1].clone(), pitch_m, nx, ny)


def widened_radius(radius_m: torch.Tensor, pitch_m: torch.Tensor, factor: float) -> torch.Tensor:
    """radius x ~factor, grown by whole raster pitches: the raster's nodes stay where they
    were, so a wider raster gives the same samples (a tilted or undulating footprint reaches
    further than a level one; its model must not move the nodes under a level one)."""
    return radius_m + torch.ceil((factor - 1.0) * radius_m / pitch_m) * pitch_m


def sample_grid(
    raster: Raster,
    xs: torch.Tensor,
    ys: torch.Tensor,
    scale: torch.Tensor,
    yaw: torch.Tensor,
    origin: torch.Tensor,
    buffer: torch.Tensor | None = None,
) -> torch.Tensor:
    """Raster samples on a regular sensor-frame grid: world = origin + R(yaw) scale (x_j, y_i).

    xs (nx,), ys (ny,) in the sensor frame; scale, yaw: (B, t); origin: (B, t, 2) world.
    Returns (B, t, ny, nx). The map is affine in the grid indices, so the normalised
    grid_sample coordinates are one broadcast sum of a row term and a column term.
    """
    b, t = scale.shape
    kx = (2.0 / (raster.pitch * (raster.nx - 1)))[:, None]
    ky = (2.0 / (raster.pitch * (raster.ny - 1)))[:, None]
    c, s = torch.cos(yaw) * scale, torch.sin(yaw) * scale
    col = torch.stack([c * kx, s * ky], -1).float()  # d(normalised)/dx (B, t, 2)
    row = torch.stack([-s * kx, c * ky], -1).float()  # d(normalised)/dy
    off = torch.stack(
        [
            (origin[..., 0] - raster.x0[:, None]) * kx - 1.0,
            (origin[..., 1] - raster.y0[:, None]) * ky - 1.0,
        ],
        -1,
    ).float()
    cols = xs.float()[None, None, :, None] * col[:, :, None, :]  # (B, t, nx, 2)
    rows = ys.float()[None, None, :, None] * row[:, :, None, :] + off[:, :, None, :]
    shape = (b, t, ys.numel(), xs.numel(), 2)
    if buffer is not None and buffer.numel() >= math.prod(shape):
        # a reused buffer: a fresh ~100 MB grid per chunk costs more in page faults than the sum
        grid = torch.add(
            rows[:, :, :, None, :],
            cols[:, :, None, :, :],
            out=buffer[: math.prod(shape)].view(shape),
        )
    else:
        grid = rows[:, :, :, None, :] + cols[:, :, None, :, :]  # (B, t, ny, nx, 2)
    nx, ny = xs.numel(), ys.numel()
    out = F.grid_sample(
        raster.image,
        grid.reshape(b, t * ny * nx, 1, 2),
        mode="bilinear",
        padding_mode="border",
        align_corners=True,
    )
    return out.reshape(b, t, ny, nx)


def ground_list(ground, b: int) -> list[Ground]:
    if isinstance(ground, Ground):
        return [ground] * b
    gl = list(ground)
    if len(gl) != b:
        raise SettingsError(f"got {len(gl)} grounds for {b} windows")
    for g in gl:
        if not isinstance(g, Ground):
            raise SettingsError(f"ground must be a Texture/TileMosaic, got {type(g).__name__}")
    return gl


def sample_points(raster: Raster, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Bilinear raster samples at arbitrary world points x, y of shape (B, ...)."""
    b = x.shape[0]
    sh = [b] + [1] * (x.ndim - 1)
    gx = (x - raster.x0.view(sh)) * (2.0 / (raster.pitch * (raster.nx - 1))).view(sh) - 1.0
    gy = (y - raster.y0.view(sh)) * (2.0 / (raster.pitch * (raster.ny - 1))).view(sh) - 1.0
    if bool((gx.abs() > 1).any() or (gy.abs() > 1).any()):
        raise SettingsError("a view reaches beyond the ground raster (its margin is too small)")
    grid = torch.stack([gx, gy], -1).float().reshape(b, -1, 1, 2)
    out = F.grid_sample(
        raster.image, grid, mode="bilinear", padding_mode="border", align_corners=True
    )
    return out.reshape(x.shape)
