"""The reference path: exactly the formula of :mod:`optics.simulator`.

An N x N (default 128) bilinear view per detector, box blur of the view, times D Omega M,
summed. Obviously correct; slow and memory-hungry. The fast path (:mod:`optics.fast`) is
checked against it.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from .geometry import SensorGeometry
from .illumination import Illumination
from .masks import Mask
from .sampling import (
    rasterise,
    sample_grid,
    sample_points,
    sensor_origin_world,
    widened_radius,
)
from .settings import OpticsSettings, film_count
from .terrain import cast_view, clearance_m, ground_shape
from .textures import Ground
from .weights import detector_weight, shield_visibility, visibility_blur


def box_matrix(n_out: int, margin: int, width_px: torch.Tensor) -> torch.Tensor:
    """(T, n_out, n_out + 2 margin): rows are boxes of the given width (pixels), centred.

    Weight of input pixel j for output pixel i = overlap of [j - 1/2, j + 1/2] with
    [i - w/2, i + w/2] (in output pixel units, input shifted by margin), divided by w.
    """
    dev = width_px.device
    i = torch.arange(n_out, dtype=torch.float64, device=dev)[:, None] + margin
    j = torch.arange(n_out + 2 * margin, dtype=torch.float64, device=dev)[None, :]
    w = width_px.to(torch.float64).clamp_min(1e-9)[:, None, None]
    lo = torch.maximum(j - 0.5, i - w / 2)
    hi = torch.minimum(j + 0.5, i + w / 2)
    return (hi - lo).clamp_min(0.0) / w


def reference_signals(
    poses: torch.Tensor,
    grounds: list[Ground],
    mask: Mask,
    geometry: SensorGeometry,
    opt: OpticsSettings,
    illum: Illumination,
    terrain=None,
    attitude=None,
) -> torch.Tensor:
    """(B, T, 4) optical signals for checked poses (B, T, 5) and one ground per window.

    With a ``terrain`` (:class:`optics.terrain.HeightField`, or one per window) or an
    ``attitude`` ((T, 2) or (B, T, 2) pitch_rad, roll_rad; :mod:`optics.terrain` has the
    frames), every mask sample's ray from its photodiode is cast onto the height field
    (Newton to 1e-9 m on the bilinear surface through its raster) and the illumination is
    evaluated at the hit with the ground's normal; the mask-plane weights are unchanged.
    The photodiode-area blur takes one height per step, the clearance under the mask
    plane's centre (:func:`optics.terrain.clearance_m`): a ray whose own distance differs
    by dz would have a box wider by a relative f dz / (h (f + h)), 2 % of the 0.74 mm box at
    dz = 8 mm.

    The paper's recipe: per detector and time step an N x N view, box-blurred, times
    D Omega M, summed. With crosstalk, every (photodiode k, film j) pair is a view of film j's
    square from q_k; the shield's visibility V is then not to be blurred with the view (its
    edge moves by ~0.1 a over the photodiode, the pattern by a h / (f + h)), so for those runs
    the box blur is applied to the mask image instead (the same sum for V = 1):
    sum (b * I) M = sum I (b * M)."""
    bsz, t_len, _ = poses.shape
    n = opt.view_resolution
    w_m, f = geometry.mask_side_m, geometry.mask_distance_m
    px = w_m / n
    h = poses[..., 4]
    centres = sensor_origin_world(poses, geometry)
    shape = None
    if terrain is not None or attitude is not None:
        sw = (f + h.amax(dim=1)) / f
        reach0 = geometry.pitch_m * sw if film_count(opt) > 1 else 0.0
        corner0 = float(np.abs(geometry.photodiode_xy_m[0]).max())
        radius0 = 1.5 * math.sqrt(2) * (corner0 + reach0 + (w_m + 2 * px) / 2 * sw + px)
        shape = ground_shape(terrain, attitude, poses, centres, radius0)
        if shape is not None:
            h = clearance_m(shape, poses, centres)  # the blur's h (optics.terrain)
    blur_px = geometry.photodiode_side_m * (1 - 1 / ((f + h) / f)) / px  # (B, T)
    margin = int(math.ceil(float(blur_px.max()) / 2)) + 1 if opt.blur else 0
    nm = n + 2 * margin
    dev = poses.device
    c = torch.arange(nm, dtype=torch.float64, device=dev)
    c = (c - margin + 0.5) * px - w_m / 2  # mask-local
    yy, xx = torch.meshgrid(c.flip(0), c, indexing="ij")  # row 0 at +y
    pdxy = torch.as_tensor(geometry.photodiode_xy_m, device=dev)
    sw_min = (f + h.amin(dim=1)) / f  # per window
    sw_max = (f + h.amax(dim=1)) / f
    corner = float(np.abs(geometry.photodiode_xy_m[0]).max())
    films = film_count(opt)
    reach = geometry.pitch_m * sw_max if films > 1 else 0.0  # neighbours' films
    radius = math.sqrt(2) * (corner + reach + nm * px / 2 * sw_max)
    if shape is not None:
        radius = widened_radius(radius, 0.5 * px * sw_min, 1.5)
    raster = rasterise(grounds, centres, radius, 0.5 * px * sw_min, 0.5 / (px * sw_max))
    inner = slice(margin, margin + n)
    m_img = mask.image(geometry, n, supersample=4)  # (4, n, n) pixel means, with grad
    if films > 1:
        m_pad = F.pad(m_img, (margin,) * 4)  # (4, nm, nm): the plate is opaque around films
    # pairs (k, j): photodiode k through film j (j = k only without crosstalk); d = q_j - q_k
    pairs = [(k, j) for k in range(4) for j in (range(4) if films > 1 else (k,))]
    out = []
    for t0 in range(0, t_len, opt.time_chunk):
        sl = slice(t0, min(t_len, t0 + opt.time_chunk))
        p = poses[:, sl]
        sc = ((f + p[..., 4]) / f)[..., None, None]  # (B, t, 1, 1)
        cy, sy = torch.cos(p[..., 3]), torch.sin(p[..., 3])
        o = centres[:, sl]
        if opt.blur:
            bw = blur_px[:, sl].reshape(-1)
            kb = box_matrix(n, margin, bw).reshape(bsz, -1, n, nm)
            if films > 1:
                kb_full = box_matrix(nm, 0, bw).reshape(bsz, -1, nm, nm)
        if films > 1:
            vis_w = visibility_blur(geometry, opt, px, h[:, sl, None, None])  # (B, t, 1, 1)
        if shape is not None:
            rot = shape.rotation(poses, sl)
            o3 = (o[..., 0], o[..., 1], p[..., 4])
        per_det = [0.0] * 4
        for k, j in pairs:
            # ground g = q_k + s (m - q_k), m = q_j + l: world = o + R (q_k + s (d + l))
            d = pdxy[j] - pdxy[k]
            ax = pdxy[k, 0] + sc[..., 0, 0] * d[0]
            ay = pdxy[k, 1] + sc[..., 0, 0] * d[1]
            lx, ly = d[0] + xx, d[1] + yy  # own-local m - q_k
            if shape is not None:
                wx, wy, pc, nc = cast_view(
                    shape,
                    rot,
                    o3,
                    pdxy[k].tolist(),
                    f,
                    lx[None, None],
                    ly[None, None],
                    not illum.uniform,
                )
                view = sample_points(raster, wx, wy).to(torch.float64)
                if not illum.uniform:
                    view = view * illum.irradiance_at(pc, nc, geometry)
            else:
                ok = torch.stack([o[..., 0] + cy * ax - sy * ay, o[..., 1] + sy * ax + cy * ay], -1)
                view = sample_grid(raster, c, c.flip(0), sc[..., 0, 0], p[..., 3], ok)
                view = view.to(torch.float64)
                if not illum.uniform:
                    gx = pdxy[k, 0] + lx * sc  # ground, sensor frame (B, t, nm, nm)
                    gy = pdxy[k, 1] + ly * sc
                    hh = p[..., 4, None, None]
                    view = view * illum.relative_irradiance(gx, gy, hh, geometry)
            if illum.uniform and illum.ambient != 1.0:
                view = view * illum.ambient
            if films == 1:
                dw = detector_weight(lx[inner, inner], ly[inner, inner], f, px * px, opt)
                if opt.blur:
                    view = kb @ view @ kb.transpose(-1, -2)  # separable box blur, cropped
                else:
                    view = view[..., inner, inner] if margin else view
                per_det[k] = per_det[k] + torch.einsum("btij,ij->bt", view * dw, m_img[j])
                continue
            mb = m_pad[j]
            if opt.blur:
                mb = kb_full @ mb @ kb_full.transpose(-1, -2)  # (B, t, nm, nm)
            w = detector_weight(lx, ly, f, px * px, opt)
            w = w * shield_visibility(lx, float(pdxy[k, 0]), geometry, opt, vis_w)
            w = w * shield_visibility(ly, float(pdxy[k, 1]), geometry, opt, vis_w)
            w = w * (1.0 if j == k else opt.crosstalk)
            per_det[k] = per_det[k] + (view * mb * w).sum((-1, -2))
        out.append(torch.stack(per_det, dim=-1))
    return torch.cat(out, dim=1)
