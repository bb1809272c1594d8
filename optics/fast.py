r"""The fast path: the simulator's integral, reorganised (:func:`prepare`,
:func:`signals_from_prepared`).

Signals are linear in the view, the blur is a box that can move from the view onto the mask
(sum (I*b) w = sum I (b star w)), and the masks are horizontal *bands* with a profile along
x. So one shared ground grid per time step (sampled once for all four detectors, at a
band-limited pitch) is reduced to column profiles P_{k,r}(x) = sum_y I A_k beta_{k,r}(y) with
no gradient through the texture, and the signal is sum_x M~_{k,r}(x) P_{k,r}(x) with M~ the
box-blurred band profile, evaluated exactly from a cumulative integral. Gradients reach the
mask through M~ only. The one approximation besides the coarser (band-limited) grid: the
smooth D Omega term is not blurred (relative error ~ (a/f)^2 / 24 ~ 1e-4).

The two paths agree within the tolerance stated in tests/optics/test_simulator_paths.py.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .geometry import SensorGeometry
from .illumination import Illumination
from .masks import Mask
from .sampling import (
    as_poses,
    ground_list,
    rasterise,
    sample_grid,
    sample_points,
    sensor_origin_world,
    widened_radius,
)
from .settings import OpticsSettings, SettingsError, check_fast_sampling, film_count
from .terrain import cast_grid, cast_view, clearance_m, ground_shape
from .weights import (
    BlurredProfiles,
    band_weights_y,
    film_offsets,
    separable_weight,
    shield_visibility,
    shift_and_blur,
    visibility_blur,
)


def fast_grid(geometry: SensorGeometry, opt: OpticsSettings, s_min: float, device=None):
    """Cell-centred grid (mask-plane units) just covering every detector's weight support.

    A detector's weights are zero beyond own-local |m| = reach + (blur width) / 2, and its
    own-local frame sits at -p_k / s on the grid, so the support ends at
    |g| = reach + max|p_k| / s_min + a / 2 (the blur a h / (f + h) < a); points beyond it
    would only add zeros.
    """
    w_m, d, f = geometry.mask_side_m, geometry.pitch_m, geometry.mask_distance_m
    pitch = w_m / opt.fast_resolution
    blur_max = geometry.photodiode_side_m
    reach = w_m / 2  # own-local |m - q_k| with weight
    if film_count(opt) > 1:
        reach = d + w_m / 2  # the far edge of a neighbour's film
        if opt.shield_depth_m > f:
            vis = (opt.shield_half_side_m + d / 2) * f / opt.shield_depth_m
            reach = max(w_m / 2, min(reach, vis + pitch + 0.1 * blur_max))
    support = reach + float(np.abs(geometry.photodiode_xy_m).max()) / s_min + blur_max / 2
    nh = int(math.ceil(support / pitch - 0.5))  # the first point left out, (nh + 1/2) pitch
    g = (torch.arange(-nh, nh, dtype=torch.float64, device=device) + 0.5) * pitch
    return g, pitch


@dataclass(frozen=True)
class HeightGrid:
    """Heights at which the h-dependent factors are tabulated, and each sample's place.

    Within the fast path every mask-dependent quantity depends on time only through h, and
    only through u = 1/(f + h): the detector shift p_k f u and the blur width a (1 - f u) are
    both linear in u. The nodes sit on a fixed lattice in u (independent of the batch, so a
    window's signal never depends on its neighbours), spaced so that neither the shift nor
    the blur changes by more than ``tol_m`` between nodes; values are interpolated linearly
    (error ~1e-4 of the signal at 20 um).
    """

    h: torch.Tensor  # (K,)
    index: torch.Tensor  # (B, T) long, lower node
    weight: torch.Tensor  # (B, T) weight of the upper node

    @staticmethod
    def build(h: torch.Tensor, geometry: SensorGeometry, tol_m: float = 20e-6) -> HeightGrid:
        f, a = geometry.mask_distance_m, geometry.photodiode_side_m
        lever = f * max(float(np.abs(geometry.photodiode_xy_m).max()), a)
        du = tol_m / lever
        u = 1.0 / (f + h.to(torch.float64))
        pos = u / du
        j0 = int(math.floor(float(pos.min())))
        j1 = max(int(math.ceil(float(pos.max()))), j0 + 1)
        if j1 - j0 > 4096:
            raise SettingsError(
                f"height range too wide for one batch: {float(h.min())!r} to {float(h.max())!r} m"
            )
        nodes_u = torch.arange(j0, j1 + 1, dtype=torch.float64, device=h.device) * du
        idx = (pos.floor().long() - j0).clamp(0, j1 - j0 - 1)
        w = pos - (idx + j0)
        return HeightGrid(1.0 / nodes_u - f, idx, w)

    def lerp(self, table: torch.Tensor, sl: slice) -> torch.Tensor:
        """table (K, ...) -> (B, t, ...) interpolated at the samples of time slice sl."""
        idx, w = self.index[:, sl], self.weight[:, sl]
        w = w.view(*w.shape, *[1] * (table.ndim - 1)).to(table.dtype)
        if table.requires_grad:
            pairs = torch.stack([table[:-1], table[1:]], 1)[idx]  # one gather for both nodes
            return torch.lerp(pairs[:, :, 0], pairs[:, :, 1], w)
        j0, j1 = int(idx.min()), int(idx.max()) + 1
        if j1 - j0 + 1 > 64:  # heights far apart in one chunk: gather both nodes
            slope = table[1:] - table[:-1]
            return torch.addcmul(table[:-1][idx], slope[idx], w)
        # no gradient (prepare): a hat-function matrix (B t, K') over the chunk's nodes times
        # the node table, one dense GEMM (4x cheaper than two gathers and a multiply-add)
        n = j1 - j0 + 1
        wt = w.reshape(-1, 1)
        loc = (idx - j0).reshape(-1, 1)
        hat = torch.zeros(loc.shape[0], n, dtype=table.dtype, device=table.device)
        hat.scatter_(1, loc, 1 - wt).scatter_add_(1, loc + 1, wt)
        out = hat @ table[j0 : j1 + 1].reshape(n, -1)
        return out.reshape(*idx.shape, *table.shape[1:])


@dataclass(frozen=True)
class PreparedViews:
    """The mask-independent part of the fast path for a batch of windows.

    Attributes:
        profiles: (B, T, 4, F R, Nx) column profiles P_{k,(j,r)}(x) (no gradient): F = 1
            (own film only) or 4 films j per photodiode k (crosstalk).
        h_m: (B, T) heights the profiles were made at, m (with a terrain or an attitude:
            the clearance of :func:`optics.terrain.clearance_m`, which parametrises them).
        grid_x: (Nx,) normalised ground-grid columns (mask-plane units), m.
        t_s: (B, T) times. geometry, band_count, mask_kind, blur: what they were made for.
        crosstalk: (weight, shield half side, shield depth) they were made with ((0, 0, 0):
            none); the weight and the shield are in the profiles.

    Views of different batches of the same geometry, settings and mask kind can be
    concatenated (:meth:`concat`) and indexed (:meth:`select`), so a data set is prepared once.
    """

    profiles: torch.Tensor
    h_m: torch.Tensor
    grid_x: torch.Tensor
    t_s: torch.Tensor
    geometry: SensorGeometry
    band_count: int
    mask_kind: str
    blur: bool
    crosstalk: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def films(self) -> int:
        return 4 if self.crosstalk[0] > 0 else 1

    def __len__(self) -> int:
        return int(self.profiles.shape[0])

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in (self.profiles, self.h_m, self.t_s))

    def select(self, index, device: torch.device | str | None = None) -> PreparedViews:
        """The windows at ``index`` (int, slice, list or tensor), optionally moved to device."""
        if isinstance(index, int):
            index = [index]
        if not isinstance(index, slice):
            index = torch.as_tensor(index, dtype=torch.long)
        dev = device or self.profiles.device
        return PreparedViews(
            self.profiles[index].to(dev),
            self.h_m[index].to(dev),
            self.grid_x.to(dev),
            self.t_s[index].to(dev),
            self.geometry,
            self.band_count,
            self.mask_kind,
            self.blur,
            self.crosstalk,
        )

    @classmethod
    def concat(cls, views: Sequence[PreparedViews]) -> PreparedViews:
        """One set from several; ground grids differ only in extent (a batch's grid covers
        its lowest height) and are nested, so narrower profiles are padded with zero columns
        (no weight lies outside a batch's own grid)."""
        if not views:
            raise SettingsError("nothing to concatenate")
        v0 = views[0]
        widest = max((v.grid_x for v in views), key=lambda g: g.numel())
        for v in views:
            same = (
                v.geometry == v0.geometry
                and v.band_count == v0.band_count
                and v.mask_kind == v0.mask_kind
                and v.blur == v0.blur
                and v.crosstalk == v0.crosstalk
                and v.profiles.shape[2:-1] == v0.profiles.shape[2:-1]
            )
            off = (widest.numel() - v.grid_x.numel()) // 2
            nested = torch.allclose(widest[off : off + v.grid_x.numel()], v.grid_x)
            if not (same and nested):
                raise SettingsError(
                    "prepared views differ in geometry, settings or mask kind, or their ground "
                    "grids are not nested (another fast_resolution); prepare them alike"
                )
        nx = widest.numel()

        def pad(p):
            extra = nx - p.shape[-1]
            return p if extra == 0 else F.pad(p, (extra // 2, extra - extra // 2))

        return cls(
            torch.cat([pad(v.profiles) for v in views]),
            torch.cat([v.h_m for v in views]),
            widest,
            torch.cat([v.t_s for v in views]),
            v0.geometry,
            v0.band_count,
            v0.mask_kind,
            v0.blur,
            v0.crosstalk,
        )


def prepare(
    poses,
    ground,
    mask: Mask,
    geometry: SensorGeometry,
    optics: OpticsSettings = OpticsSettings(),
    illumination: Illumination = Illumination(),
    terrain=None,
    attitude=None,
    terrain_model: str = "rays",
) -> PreparedViews:
    """Sample the ground for a batch of windows once (fast path, no gradient).

    The result depends on the mask only through its band layout (``mask.band_edges``), so it
    can be reused for any parameter values of the same mask kind: cache it across epochs.

    ``terrain`` (a :class:`optics.terrain.HeightField` or one per window) and ``attitude``
    ((T, 2) or (B, T, 2) pitch_rad, roll_rad) shape the ground and tilt the chassis: each
    detector then samples its own grid (the rays from its photodiode through the grid's mask
    points, cast onto the ground: 4x the texture lookups, the same contraction), and the
    light is evaluated at the hits. ``terrain_model``: ``rays`` (default: every grid ray
    cast onto the height field, as the reference path) or ``plane`` (every ray of detector
    k meets the ground's tangent plane under q_k, one exact cast per detector and step:
    for fields much longer than the footprint; steep planes are refused).
    Without terrain (or with a flat one) and with zero attitude this is the planar model,
    bit for bit.
    """
    poses = as_poses(poses, mask.device)
    if mask.kind != "freeform":
        check_fast_sampling(float(mask.xi0.detach()), optics)
    bsz, t_len, _ = poses.shape
    grounds = ground_list(ground, bsz)
    f = geometry.mask_distance_m
    h = poses[..., 4]
    centres = sensor_origin_world(poses, geometry)
    shape = None
    if terrain is not None or attitude is not None:
        g0, _ = fast_grid(geometry, optics, float((f + h.min()) / f), poses.device)
        radius0 = 1.5 * math.sqrt(2) * float(g0.abs().max()) * (f + h.amax(dim=1)) / f
        shape = ground_shape(terrain, attitude, poses, centres, radius0, terrain_model)
        if shape is not None:
            h = clearance_m(shape, poses, centres)  # parametrises the grid (optics.terrain)
    geometry.check_height(h.cpu().numpy())
    s_min = float((f + h.min()) / f)
    # the grid covers the batch's lowest height (grids of other batches are nested: concat)
    g, pitch = fast_grid(geometry, optics, s_min, poses.device)
    ng = g.numel()
    ref_pitch = geometry.mask_side_m / optics.view_resolution
    sw_min = (f + h.amin(dim=1)) / f  # per window
    sw_max = (f + h.amax(dim=1)) / f
    radius = math.sqrt(2) * float(g.abs().max()) * sw_max
    if shape is not None:
        radius = widened_radius(radius, 0.5 * ref_pitch * sw_min, 1.5)
    raster = rasterise(
        grounds,
        centres,
        radius,
        0.5 * ref_pitch * sw_min,
        0.5 / (pitch * sw_max),
    )
    with torch.no_grad():
        edges = mask.band_edges(geometry).detach()
    r_count = edges.shape[1] - 1
    factors = separable_weight(geometry, optics, pitch)
    hg = HeightGrid.build(h, geometry)
    off, width = shift_and_blur(geometry, hg.h, optics.blur)
    films = film_count(optics)
    # Per height node: y-weights v_q(y) beta_{j,r}(y) (K, 4 F R Q, ny) and x-factors u_q(x)
    # (K, 4, Q, nx); y, x are own-local (m - q_k), film j's bands sit at offset q_j - q_k.
    yl = g[None, None, :] + off[:, :, 1, None]  # (K, 4, ny) own-local y of the grid rows
    xl = g[None, None, :] + off[:, :, 0, None]
    v = factors.v(yl)  # (K, 4, Q, ny)
    u = factors.u(xl)  # (K, 4, Q, nx)
    if films > 1:
        dq = film_offsets(geometry, g.device)  # (4, 4, 2): q_k - q_j
        yf = yl[:, :, None, :] + dq[None, :, :, 1, None]  # (K, 4, 4, ny) film-j-local y
        wk = None if width is None else width[:, None]
        beta = band_weights_y(yf, edges, wk)  # (K, 4, 4, R, ny)
        eye = torch.eye(4, dtype=beta.dtype, device=beta.device)
        beta = beta * (eye + optics.crosstalk * (1 - eye))[None, :, :, None, None]
        beta = beta.reshape(-1, 4, films * r_count, ng)
        vis_w = visibility_blur(geometry, optics, pitch, hg.h)[:, None]  # (K, 1)
        q = geometry.photodiode_xy_m
        vis_y = torch.stack(
            [
                shield_visibility(yl[:, k], float(q[k, 1]), geometry, optics, vis_w)
                for k in range(4)
            ],
            1,
        )
        vis_x = torch.stack(
            [
                shield_visibility(xl[:, k], float(q[k, 0]), geometry, optics, vis_w)
                for k in range(4)
            ],
            1,
        )
        v = v * vis_y[:, :, None]
        u = u * vis_x[:, :, None]
    else:
        beta = band_weights_y(yl, edges, width)  # (K, 4, R, ny)
    rf = films * r_count
    u = u.float()
    q_count = v.shape[2]
    cyq = (v[:, :, None] * beta[:, :, :, None]).reshape(-1, 4 * rf * q_count, ng).float()
    dtype = getattr(torch, optics.precision)
    profiles = torch.empty(bsz, t_len, 4, rf, ng, dtype=dtype, device=poses.device)
    gy_col, gx_row = g[:, None], g[None, :]  # grid: rows along y (ascending), cols along x
    sky = None
    if illumination.shadow_half_side_m > 0 and illumination.ambient > 0:
        # smooth in h: tabulated at the height nodes (the LED's near field is not, below)
        sn = ((f + hg.h) / f)[:, None, None]
        sky = illumination.sky_fraction(gx_row * sn, gy_col * sn, hg.h[:, None, None], f)
        sky = sky.float()
    grid_buf = torch.empty(bsz * min(t_len, optics.time_chunk) * ng * ng * 2, device=g.device)
    with torch.no_grad():
        for t0 in range(0, t_len, optics.time_chunk):
            sl = slice(t0, min(t_len, t0 + optics.time_chunk))
            p = poses[:, sl]
            sc = (f + h[:, sl]) / f  # (B, t)
            bt = sc.numel()
            lhs = hg.lerp(cyq, sl).reshape(bt, -1, ng)
            if shape is not None:
                samp = _shaped_samples(
                    shape, poses, h, sl, centres, raster, g, geometry, illumination
                )
                inner = torch.matmul(lhs.view(bt, 4, -1, ng), samp.view(bt, 4, ng, ng))
                inner = inner.reshape(*sc.shape, 4, rf, q_count, ng)
                torch.sum(inner * hg.lerp(u, sl)[:, :, :, None], dim=4, out=profiles[:, sl])
                continue
            samp = sample_grid(raster, g, g, sc, p[..., 3], centres[:, sl], grid_buf)
            if not illumination.uniform:
                e = illumination.ambient * (1.0 if sky is None else hg.lerp(sky, sl))
                if illumination.led_irradiance > 0:
                    gx = gx_row * sc[..., None, None]  # ground points in the sensor frame
                    gy = gy_col * sc[..., None, None]
                    hh = p[..., 4, None, None]
                    e = e + illumination.led_field(gx, gy, hh, geometry.h_nom_m).float()
                samp = samp * e
            elif illumination.ambient != 1.0:
                samp = samp * illumination.ambient
            # D Omega ~= sum_q u_q(x) v_q(y): P_{k,r}(x) = sum_q u_q(x) sum_y S(y, x) v_q(y) beta
            inner = torch.bmm(lhs, samp.reshape(bt, ng, ng))  # (bt, 4 F R Q, nx)
            inner = inner.reshape(*sc.shape, 4, rf, q_count, ng)
            torch.sum(inner * hg.lerp(u, sl)[:, :, :, None], dim=4, out=profiles[:, sl])
    xt = (
        (optics.crosstalk, optics.shield_half_side_m, optics.shield_depth_m)
        if films > 1
        else (0.0, 0.0, 0.0)
    )
    return PreparedViews(
        profiles, h.clone(), g, poses[..., 0].clone(), geometry, r_count, mask.kind, optics.blur, xt
    )


def _shaped_samples(shape, poses, h, sl, centres, raster, g, geometry, illumination):
    """(B, t, 4, ny, nx) each detector's ground samples on the grid: node (g_x, g_y) is its
    mask point m with m - q_k = g - q_k / s, s = (f + h) / f with h the clearance (on a
    level plane below an untilted chassis: the shared grid s g of the planar model)."""
    f = geometry.mask_distance_m
    p = poses[:, sl]
    sc = ((f + h[:, sl]) / f)[..., None, None]
    rot = shape.rotation(poses, sl)
    o3 = (centres[:, sl, 0], centres[:, sl, 1], p[..., 4])
    light = not illumination.uniform
    out = []
    for qx, qy in geometry.photodiode_xy_m.tolist():
        if shape.terrain is not None and shape.model == "rays":
            wx, wy, pc, nc = cast_grid(shape, rot, o3, (qx, qy), f, g, g, sc[..., 0, 0], light)
        else:
            lx = g[None, None, None, :] - qx / sc
            ly = g[None, None, :, None] - qy / sc
            wx, wy, pc, nc = cast_view(shape, rot, o3, (qx, qy), f, lx, ly, light)
        s = sample_points(raster, wx, wy)
        if not illumination.uniform:
            s = s * illumination.irradiance_at(pc, nc, geometry).float()
        elif illumination.ambient != 1.0:
            s = s * illumination.ambient
        out.append(s)
    return torch.stack(out, 2)


def signals_from_prepared(
    prepared: PreparedViews, mask: Mask, optics: OpticsSettings = OpticsSettings()
) -> torch.Tensor:
    """(B, T, 4) optical signals for prepared views and the mask's current parameters.

    s_k(t) = sum_{r,x} M~_{k,r}(x; h(t)) P_{k,r}(t, x): the blurred band profiles are made
    at the height nodes only, contracted with every time step's profiles in one batched
    matrix product, and interpolated in h.
    """
    geometry = prepared.geometry
    if prepared.profiles.device != mask.device:
        raise SettingsError(
            f"prepared views are on {prepared.profiles.device}, the mask on {mask.device}: "
            "move one of them (PreparedViews.select(..., device=) or mask.to(device))"
        )
    if mask.band_edges(geometry).shape[1] - 1 != prepared.band_count:
        raise SettingsError(
            f"prepared views have {prepared.band_count} bands, mask {mask.kind!r} has "
            f"{mask.band_edges(geometry).shape[1] - 1}; prepare again for this mask kind"
        )
    pad = geometry.photodiode_side_m + geometry.pitch_m
    table = BlurredProfiles(mask, geometry, optics.profile_samples, pad)
    hg = HeightGrid.build(prepared.h_m.to(torch.float64), geometry)
    off, width = shift_and_blur(geometry, hg.h, prepared.blur)
    xl = prepared.grid_x[None, None, :] + off[:, :, 0, None]  # (K, 4, Nx) own-local
    if prepared.films > 1:
        dq = film_offsets(geometry, xl.device)[..., 0]  # (4, 4)
        xf = xl[:, :, None, :] + dq[None, :, :, None]  # (K, 4, 4, Nx) film-j-local
        mt = table.blurred(xf, None if width is None else width[:, None])  # (K, 4, 4, R, Nx)
        mt = mt.reshape(mt.shape[0], 4, -1, mt.shape[-1])
    else:
        mt = table.blurred(xl, width)  # (K, 4, R, Nx), carries the gradient
    b, t_len, _, r_count, nx = prepared.profiles.shape
    k_nodes = mt.shape[0]
    # (B T, 4, R Nx) x (4, R Nx, K) -> (B T, 4, K), in the profiles' float32: the products
    # are accumulated over R Nx ~ 300 terms, a relative error ~1e-6 of each detector signal
    lhs = prepared.profiles.reshape(b * t_len, 4, r_count * nx)
    rhs = mt.permute(1, 2, 3, 0).reshape(4, r_count * nx, k_nodes).to(lhs.dtype)
    c = torch.einsum("bkn,knj->bkj", lhs, rhs).double().reshape(b, t_len, 4, k_nodes)
    idx = hg.index[..., None, None].expand(b, t_len, 4, 1)
    lo = torch.gather(c, 3, idx)[..., 0]
    hi = torch.gather(c, 3, (idx + 1).clamp(max=k_nodes - 1))[..., 0]
    return lo + (hi - lo) * hg.weight[..., None]
