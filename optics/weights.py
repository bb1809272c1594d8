r"""Detector weight kernels: the pieces both paths (and ``scenes.calibrate``'s per-texel
weight maps) are made of.

* :func:`detector_weight`: D(theta) Omega of a mask cell seen from the photodiode,
  (A / f^2) cos^(3 + n)(theta) = A f^(n+1) / r^(n+3);
* :class:`BlurredProfiles`, :func:`band_weights_y`: the mask's band profiles along x and its
  band indicators along y, exactly box-blurred by the photodiode area;
* :func:`shield_visibility`, :func:`visibility_blur`: the light shield's cut of the rays
  (crosstalk runs);
* :class:`SeparableWeight`: D Omega as a short sum of separable terms (fast path);
* :func:`uniform_ground_signal`: the closed-form signal of a uniform ground.
"""

from __future__ import annotations

import numpy as np
import torch

from .geometry import SensorGeometry
from .masks import Mask
from .settings import OpticsSettings, film_count


def detector_weight(
    x: torch.Tensor, y: torch.Tensor, f: float, area: float, opt: OpticsSettings
) -> torch.Tensor:
    """D(theta) Omega for mask points (x, y) relative to the photodiode axis (metres)."""
    cos_t = f / torch.sqrt(f * f + x * x + y * y)
    w = torch.full_like(x, area / (f * f))
    if opt.solid_angle:
        w = w * cos_t**3  # Omega = A f / r^3 = (A / f^2) cos^3
    if opt.directional:
        w = w * cos_t**opt.directional_exponent
    return w


def visibility_blur(geometry: SensorGeometry, opt: OpticsSettings, pitch: float, h):
    """Width (own-local mask-plane units) over which the shield's edge fades, at height h.

    For the ray from photodiode point q + delta to ground point g = q + l s (s = (f + h) / f),
    the rim crossing is q + (depth / f)(l + delta (f / depth - 1 / s)): the edge moves by
    a |f / depth - 1 / s| over the photodiode (~0.1 a; the mask pattern moves by a (1 - 1/s)).
    At least one sample pitch: the weights are then cell means of the edge.
    """
    f, depth, a = geometry.mask_distance_m, opt.shield_depth_m, geometry.photodiode_side_m
    w = a * abs(f / depth - f / (f + h)) if (opt.blur and depth > f) else 0.0 * h
    if isinstance(w, torch.Tensor):
        return w.clamp_min(pitch)
    return max(float(w), pitch)


def shield_visibility(
    l_m: torch.Tensor, q_m: float, geometry: SensorGeometry, opt: OpticsSettings, width
) -> torch.Tensor:
    """One axis of the shield's visibility for rays from a photodiode at q (that axis),
    through mask points q + l: inside the tube at the rim iff |q + l depth / f| < half side;
    box-blurred by ``width`` (> 0, a number or a tensor broadcastable with l). Separable:
    the 2-D visibility is the product of both axes."""
    f, depth, half = geometry.mask_distance_m, opt.shield_depth_m, opt.shield_half_side_m
    if depth <= f:
        return torch.ones_like(l_m)
    lo, hi = (-half - q_m) * f / depth, (half - q_m) * f / depth
    up = torch.clamp(l_m + width / 2, max=hi) - torch.clamp(l_m - width / 2, min=lo)
    return (up / width).clamp(0, 1)


class BlurredProfiles:
    """Box-blurred band profiles M~_{k,r}(x) = (1/a) int_{x-a/2}^{x+a/2} M_{k,r}, exactly.

    The profile is sampled on a fine grid and integrated cumulatively (trapezoid);
    M~ at any x and width a is a difference of two linear interpolations of that integral.
    """

    def __init__(self, mask: Mask, geometry: SensorGeometry, n: int, pad_m: float):
        half = geometry.mask_side_m / 2 + pad_m
        self.x0 = -half
        self.dx = 2 * half / (n - 1)
        x = torch.linspace(-half, half, n, dtype=torch.float64, device=mask.device)
        prof = mask.band_profiles(x, geometry)  # (4, R, n)
        self.prof = prof
        cum = torch.cumsum(0.5 * (prof[..., 1:] + prof[..., :-1]) * self.dx, dim=-1)
        self.cum = torch.cat([torch.zeros_like(prof[..., :1]), cum], dim=-1)
        self.n = n

    def _interp(self, table: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """table (4, R, n), x (..., 4, N) -> (..., 4, R, N) linear interpolation."""
        pos = ((x - self.x0) / self.dx).clamp(0, self.n - 1 - 1e-9)
        i0 = pos.floor().long()
        fr = pos - i0
        outs = []
        for k in range(4):
            ik = i0[..., k, :]
            a = table[k][:, ik]  # (R, ..., N)
            b = table[k][:, ik + 1]
            outs.append(a + (b - a) * fr[..., k, :])
        return torch.stack(outs, 0).movedim((0, 1), (-3, -2))

    def blurred(self, x: torch.Tensor, width: torch.Tensor | None) -> torch.Tensor:
        """M~ at mask-local x (..., 4, N) for box widths (...) (None: no blur)."""
        if width is None:
            return self._interp(self.prof, x)
        a = width[..., None, None]
        hi = self._interp(self.cum, x + a / 2)
        lo = self._interp(self.cum, x - a / 2)
        return (hi - lo) / a[..., None]


def band_weights_y(y: torch.Tensor, edges: torch.Tensor, width: torch.Tensor | None):
    """Box-blurred band indicators: y (..., 4, Ny), edges (4, R+1) -> (..., 4, R, Ny)."""
    e0 = edges[:, :-1, None]
    e1 = edges[:, 1:, None]
    yv = y.unsqueeze(-2)
    if width is None:
        return ((yv >= e0) & (yv < e1)).to(y.dtype)
    a = width[..., None, None, None]
    return ((torch.minimum(yv + a / 2, e1) - torch.maximum(yv - a / 2, e0)) / a).clamp(0, 1)


class SeparableWeight:
    """D(theta) Omega over the mask plane as a short sum of separable terms.

    cos^(n+3)(theta) is smooth over the mask square, so its SVD on a fine grid converges
    fast; terms are kept until the discarded singular values hold < 1e-7 of the energy
    (relative error of the weights ~3e-4 at worst, far below the path tolerance).
    """

    def __init__(self, x: np.ndarray, uq: np.ndarray, vq: np.ndarray):
        self.x0, self.dx, self.n = float(x[0]), float(x[1] - x[0]), len(x)
        self.uq = torch.as_tensor(uq)  # (Q, n)
        self.vq = torch.as_tensor(vq)

    def _interp(self, table: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        table = table.to(x.device)  # (Q, 801): the cache stays on the CPU
        pos = ((x - self.x0) / self.dx).clamp(0, self.n - 1 - 1e-9)
        i0 = pos.floor().long()
        fr = pos - i0
        a, b = table[:, i0], table[:, i0 + 1]  # (Q, ..., N)
        return (a + (b - a) * fr).movedim(0, -2)  # (..., Q, N)

    def u(self, x: torch.Tensor) -> torch.Tensor:
        return self._interp(self.uq, x)

    def v(self, y: torch.Tensor) -> torch.Tensor:
        return self._interp(self.vq, y)


def separable_weight(geometry: SensorGeometry, opt: OpticsSettings, pitch: float):
    key = (
        geometry.mask_side_m,
        geometry.mask_distance_m,
        geometry.photodiode_side_m,
        geometry.pitch_m,
        opt.directional_exponent,
        opt.directional,
        opt.solid_angle,
        pitch,
    )
    hit = _SEP_CACHE.get(key)
    if hit is not None:
        return hit
    half = geometry.mask_side_m / 2 + geometry.photodiode_side_m + geometry.pitch_m
    x = np.linspace(-half, half, 801)
    xx, yy = np.meshgrid(x, x, indexing="xy")  # rows: y, cols: x
    w = detector_weight(
        torch.as_tensor(xx, device="cpu"),
        torch.as_tensor(yy, device="cpu"),
        geometry.mask_distance_m,
        pitch * pitch,
        opt,
    ).numpy()
    uu, sv, vt = np.linalg.svd(w)
    energy = np.cumsum(sv[::-1] ** 2)[::-1] / np.sum(sv**2)  # energy of terms q..end
    q = int(np.argmax(np.append(energy[1:], 0.0) < 1e-7)) + 1
    # w[y, x] = sum_q uu[y, q] sv[q] vt[q, x]: x-factor from vt, y-factor from uu
    fac = SeparableWeight(x, vt[:q] * sv[:q, None], uu[:, :q].T)
    _SEP_CACHE[key] = fac
    return fac


_SEP_CACHE: dict = {}


def shift_and_blur(geometry: SensorGeometry, heights: torch.Tensor, blur: bool):
    """Per height node: mask-local offset -p_k / s (K, 4, 2) and blur width (K,) or None."""
    f = geometry.mask_distance_m
    inv = f / (f + heights)  # 1 / s
    pd = torch.as_tensor(geometry.photodiode_xy_m, device=heights.device)
    off = -pd[None] * inv[:, None, None]
    width = geometry.photodiode_side_m * heights / (f + heights) if blur else None
    return off, width


def film_offsets(geometry: SensorGeometry, device) -> torch.Tensor:
    """(4, 4, 2) q_k - q_j: film j's centre in photodiode k's own-local frame is -(q_k - q_j)."""
    q = torch.as_tensor(geometry.photodiode_xy_m, device=device)
    return q[:, None, :] - q[None, :, :]


def uniform_ground_signal(
    mask: Mask,
    geometry: SensorGeometry,
    albedo: float = 1.0,
    optics: OpticsSettings = OpticsSettings(),
    n: int = 512,
):
    """(4,) optical signal for a uniform ground under uniform light (blur-invariant):
    albedo * sum_j sum_u D Omega(q_j - q_k + u) V(.) M_j(u) (j = k only without crosstalk)."""
    w = geometry.mask_side_m
    px = w / n
    c = (torch.arange(n, dtype=torch.float64, device=mask.device) + 0.5) * px - w / 2
    yy, xx = torch.meshgrid(c.flip(0), c, indexing="ij")
    img = mask.image(geometry, n)
    if film_count(optics) == 1:
        dw = detector_weight(xx, yy, geometry.mask_distance_m, px * px, optics)
        return albedo * torch.einsum("kij,ij->k", img, dw)
    q = geometry.photodiode_xy_m
    vis_w = visibility_blur(geometry, optics, px, geometry.h_nom_m)
    out = []
    for k in range(4):
        tot = 0.0
        for j in range(4):
            lx, ly = q[j, 0] - q[k, 0] + xx, q[j, 1] - q[k, 1] + yy
            dw = detector_weight(lx, ly, geometry.mask_distance_m, px * px, optics)
            dw = dw * shield_visibility(lx, float(q[k, 0]), geometry, optics, vis_w)
            dw = dw * shield_visibility(ly, float(q[k, 1]), geometry, optics, vis_w)
            tot = tot + (1.0 if j == k else optics.crosstalk) * (img[j] * dw).sum()
        out.append(tot)
    return albedo * torch.stack(out)
