"""The ground's shape and the chassis attitude: height fields, rotations, ray casting.

Conventions (docs/conventions.md's frames, and ``scenes.scene.world_from_sensor``, the rig):

* World frame: z up; the ground is the surface z = H(x, y) (the planar model: H = 0). The
  pose's h is the height of the mask plane's centre above the datum z = 0, *not* above the
  local ground, so a trajectory over terrain gives the chassis height it actually has.
* Chassis frame C: origin at the mask plane's centre, x forward, y left, z up; the
  photodiode k sits at (q_k, f), the mask point m at (m, 0). p_world = R p_C + o with
  o = (sensor centre x, y, h) and R = Rz(yaw) Ry(pitch) Rx(roll): pitch > 0 puts the nose
  (+x) down, roll > 0 lifts the left side (+y). Attitudes are (pitch_rad, roll_rad) per time
  step, (T, 2) or (B, T, 2).

:class:`HeightField` is the one definition of an undulating ground: ``scenes`` meshes its
rendered ground from :meth:`HeightField.height` (``scenes.config.Terrain.height_field``), the
simulator's two paths look it up on a raster of heights and slopes (:func:`rasterise_terrain`)
and cast rays onto it (:func:`intersect_rays`, exact for the bilinear surface through the
raster nodes) or onto its local tangent plane (:func:`intersect_plane`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .settings import SettingsError, check_range

GAUSSIAN_MODES = 256  # cosines of the spectral synthesis (the scene's mesh uses the same)
MAX_ATTITUDE_RAD = 0.5  # |pitch|, |roll| bound: every ray of the view still points down
TAIL_FRACTION = 0.02
"""The ray caster steps every ray at once (one ``grid_sample`` per step) until at most this
fraction is unconverged, then only those (flat gathers): 0 keeps every step dense
(``benchmarks/terrain_prepare.py`` compares the two)."""


@dataclass(frozen=True, eq=False)
class HeightField:
    """A ground height field z = H(x, y), world frame, m.

    Two kinds (build them with :meth:`gaussian` or :meth:`from_array`):

    * ``gaussian``: a stationary Gaussian-correlated random field by spectral synthesis,
      exactly the scene's undulating ground: 256 cosines with wave vectors drawn from a
      Gaussian of standard deviation 2 pi / wavelength_m per axis and uniform phases, from
      ``seed`` (numpy ``default_rng``), scaled to r.m.s. ``amplitude_m``. With ``extent_m``
      (x0, x1, y0, y1) it is tapered to 0 by a smoothstep over 2 wavelengths inside the
      border and is 0 outside (the rendered mesh's taper). Heights and slopes are analytic.
    * ``array``: samples ``heights_m[i, j]`` at (x0 + j spacing, y0 + i spacing), bilinear in
      between; beyond the array the edge value holds (slope 0 across the edge).

    Attributes:
        amplitude_m: r.m.s. height, m, >= 0 (gaussian). wavelength_m: > 0 (gaussian).
        seed: random field seed (gaussian). extent_m: taper region or None (gaussian).
        heights_m: (ny, nx) float64 samples (array). origin_m: world (x, y) of sample [0, 0].
        spacing_m: sample spacing of the array, m, > 0.
        raster_pitch_m: spacing of the raster of heights and slopes the simulator looks the
            ground up on, m, in (0, 0.01] (gaussian; an array is looked up on its own
            samples). Bilinear error ~ pitch^2 / 8 |H''|: at 0.25 mm and the calibration's
            8 mm r.m.s. / 5 cm field (|H''| ~ 300 / m r.m.s.) about 2 um.
    """

    kind: str
    amplitude_m: float = 0.0
    wavelength_m: float = 0.05
    seed: int = 0
    extent_m: tuple[float, float, float, float] | None = None
    heights_m: np.ndarray | None = None
    origin_m: tuple[float, float] = (0.0, 0.0)
    spacing_m: float = 1e-3
    raster_pitch_m: float = 0.25e-3

    @classmethod
    def gaussian(
        cls,
        amplitude_m: float,
        wavelength_m: float,
        seed: int = 0,
        extent_m: tuple[float, float, float, float] | None = None,
        raster_pitch_m: float = 0.25e-3,
    ) -> HeightField:
        n = cls.__name__
        check_range(n, "amplitude_m", amplitude_m, 0, None)
        check_range(n, "wavelength_m", wavelength_m, 0, None, lo_open=True)
        check_range(n, "raster_pitch_m", raster_pitch_m, 0, 0.01, lo_open=True)
        if extent_m is not None:
            x0, x1, y0, y1 = (float(v) for v in extent_m)
            if not (x1 > x0 and y1 > y0):
                raise SettingsError(
                    f"HeightField.extent_m must be (x0, x1, y0, y1), got {extent_m!r}"
                )
            extent_m = (x0, x1, y0, y1)
        return cls(
            "gaussian",
            float(amplitude_m),
            float(wavelength_m),
            int(seed),
            extent_m,
            raster_pitch_m=float(raster_pitch_m),
        )

    @classmethod
    def from_array(
        cls, heights_m, origin_m: tuple[float, float] = (0.0, 0.0), spacing_m: float = 1e-3
    ) -> HeightField:
        z = np.asarray(heights_m, dtype=np.float64)
        if z.ndim != 2 or min(z.shape) < 2:
            raise SettingsError(
                f"HeightField heights_m must be (ny, nx), ny, nx >= 2; got {z.shape}"
            )
        if not np.isfinite(z).all():
            raise SettingsError("HeightField heights_m contains non-finite values")
        check_range(cls.__name__, "spacing_m", spacing_m, 0, None, lo_open=True)
        if len(origin_m) != 2 or not all(math.isfinite(float(v)) for v in origin_m):
            raise SettingsError(f"HeightField origin_m must be finite (x, y), got {origin_m!r}")
        o = (float(origin_m[0]), float(origin_m[1]))
        return cls("array", heights_m=z, origin_m=o, spacing_m=float(spacing_m))

    @property
    def flat(self) -> bool:
        """True when H = 0 everywhere."""
        if self.kind == "gaussian":
            return self.amplitude_m == 0.0
        return not np.any(self.heights_m)

    def _modes(self):
        rng = np.random.default_rng(self.seed)
        k = rng.standard_normal((GAUSSIAN_MODES, 2)) * (2.0 * math.pi / self.wavelength_m)
        phase = rng.uniform(0, 2 * math.pi, GAUSSIAN_MODES)
        return k, phase

    def _taper(self, v, a, b):
        """Smoothstep s(d) = d^2 (3 - 2 d), d = clip(distance to the border / ramp), and s'."""
        ramp = 2.0 * self.wavelength_m
        d = np.minimum(v - a, b - v)
        c = np.clip(d / ramp, 0.0, 1.0)
        inside = (d > 0) & (d < ramp)
        sign = np.where(v - a < b - v, 1.0, -1.0)
        return c**2 * (3 - 2 * c), np.where(inside, 6 * c * (1 - c) / ramp * sign, 0.0)

    def height(self, x, y) -> np.ndarray:
        """H(x, y), m, float64, at world points (numpy arrays, broadcast)."""
        return self.height_slope(x, y)[0]

    def height_slope(self, x, y, slope: bool = True):
        """(H, dH/dx, dH/dy) at world points (numpy float64; slopes None if not ``slope``)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        shape = np.broadcast(x, y).shape
        if self.kind == "array":
            return self._array_height_slope(np.broadcast_to(x, shape), np.broadcast_to(y, shape))
        z = np.zeros(shape)
        if self.amplitude_m == 0.0:
            return z, (z.copy() if slope else None), (z.copy() if slope else None)
        k, phase = self._modes()
        zx = np.zeros(shape) if slope else None
        zy = np.zeros(shape) if slope else None
        for i in range(GAUSSIAN_MODES):  # the order of the scene's historical loop: same bits
            arg = k[i, 0] * x + k[i, 1] * y + phase[i]
            z += np.cos(arg)
            if slope:
                s = np.sin(arg)
                zx -= k[i, 0] * s
                zy -= k[i, 1] * s
        a = self.amplitude_m * math.sqrt(2.0 / GAUSSIAN_MODES)
        z = a * z
        if slope:
            zx, zy = a * zx, a * zy
        if self.extent_m is not None:
            x0, x1, y0, y1 = self.extent_m
            tx, dtx = self._taper(x, x0, x1)
            ty, dty = self._taper(y, y0, y1)
            if slope:
                zx = zx * tx * ty + z * dtx * ty
                zy = zy * tx * ty + z * tx * dty
            z = z * tx * ty
        return z, zx, zy

    def grid(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """(3, ny, nx) H, dH/dx, dH/dy on the grid x = xs[j], y = ys[i] (numpy float64).

        A gaussian field's sum over modes is one complex matrix product on a grid,
        Re(sum_m e^{i k_my y} e^{i (k_mx x + phi_m)}), some 100x faster than per point."""
        xs = np.asarray(xs, dtype=np.float64)
        ys = np.asarray(ys, dtype=np.float64)
        if self.kind == "array" or self.amplitude_m == 0.0:
            return np.stack(self.height_slope(xs[None, :], ys[:, None]))
        k, phase = self._modes()
        ex = np.exp(1j * (k[:, 0, None] * xs[None, :] + phase[:, None]))  # (M, nx)
        ey = np.exp(1j * k[:, 1, None] * ys[None, :])  # (M, ny)
        a = self.amplitude_m * math.sqrt(2.0 / GAUSSIAN_MODES)
        z = a * (ey.T @ ex).real
        zx = -a * (ey.T @ (k[:, 0, None] * ex)).imag  # d/dx Re e^{i arg} = -k_x sin(arg)
        zy = -a * ((k[:, 1, None] * ey).T @ ex).imag
        if self.extent_m is not None:
            x0, x1, y0, y1 = self.extent_m
            tx, dtx = self._taper(xs[None, :], x0, x1)
            ty, dty = self._taper(ys[:, None], y0, y1)
            zx = zx * tx * ty + z * dtx * ty
            zy = zy * tx * ty + z * tx * dty
            z = z * tx * ty
        return np.stack([z, zx, zy])

    def _array_height_slope(self, x, y):
        z = self.heights_m
        ny, nx = z.shape
        u = np.clip((x - self.origin_m[0]) / self.spacing_m, 0, nx - 1)
        v = np.clip((y - self.origin_m[1]) / self.spacing_m, 0, ny - 1)
        j = np.minimum(np.floor(u).astype(np.int64), nx - 2)
        i = np.minimum(np.floor(v).astype(np.int64), ny - 2)
        fu, fv = u - j, v - i
        z00, z01, z10, z11 = z[i, j], z[i, j + 1], z[i + 1, j], z[i + 1, j + 1]
        h = (1 - fv) * ((1 - fu) * z00 + fu * z01) + fv * ((1 - fu) * z10 + fu * z11)
        ex = ((x - self.origin_m[0]) / self.spacing_m > 0) & (u < nx - 1)
        ey = ((y - self.origin_m[1]) / self.spacing_m > 0) & (v < ny - 1)
        hx = ((1 - fv) * (z01 - z00) + fv * (z11 - z10)) / self.spacing_m * ex
        hy = ((1 - fu) * (z10 - z00) + fu * (z11 - z01)) / self.spacing_m * ey
        return h, hx, hy


@dataclass(frozen=True)
class TerrainRaster:
    """Heights and slopes of one height field per window on a regular world grid.

    image: (B, 3, ny, nx) float64 channels H, dH/dx, dH/dy at x = x0 + j pitch,
    y = y0 + i pitch; x0, y0, pitch: (B,) float64. h_max, h_min: (B,) the highest and
    lowest node of each window's raster (the ray caster's bracket; made once, here);
    slope_max: the steepest node's |grad H| over every window.
    """

    image: torch.Tensor
    x0: torch.Tensor
    y0: torch.Tensor
    pitch: torch.Tensor
    bounded: bool = True  # raise for points beyond it (an array field: its edge value holds)
    h_max: torch.Tensor | None = None
    h_min: torch.Tensor | None = None
    slope_max: float = 0.0

    def __post_init__(self) -> None:
        heights = self.image[:, 0].flatten(1)
        object.__setattr__(self, "h_max", heights.amax(1))
        object.__setattr__(self, "h_min", heights.amin(1))
        img = self.image[:1] if self.image.stride(0) == 0 else self.image  # one shared field
        slope = torch.hypot(img[:, 1], img[:, 2])
        object.__setattr__(self, "slope_max", float(slope.max()))

    def lookup_flat(
        self, b: torch.Tensor, x: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(H, H_x, H_y) bilinear at flat points x, y (N,) of windows b (N,) long, the edge
        value holding beyond the raster: :meth:`lookup` without its (B, ...) layout, so the
        ray caster can keep only its unconverged rays (``grid_sample``'s border bilinear)."""
        ny, nx = self.image.shape[-2:]
        shared = self.image.stride(0) == 0  # one array field expanded over the windows
        img = (self.image[0] if shared else self.image).reshape(-1)
        u = ((x - self.x0[b]) / self.pitch[b]).clamp(0, nx - 1)
        v = ((y - self.y0[b]) / self.pitch[b]).clamp(0, ny - 1)
        j = u.floor().clamp(max=nx - 2)
        i = v.floor().clamp(max=ny - 2)
        fu, fv = u - j, v - i
        first = (0 if shared else b * (3 * ny)) + i.long()
        base = first * nx + j.long()
        out = []
        for c in range(3):
            k = base + c * ny * nx
            top = torch.lerp(img.take(k), img.take(k + 1), fu)
            bottom = torch.lerp(img.take(k + nx), img.take(k + nx + 1), fu)
            out.append(torch.lerp(top, bottom, fv))
        return out[0], out[1], out[2]

    def _normalised(self, x: torch.Tensor, y: torch.Tensor):
        b = x.shape[0]
        ny, nx = self.image.shape[-2:]
        sh = [b] + [1] * (x.ndim - 1)
        gx = (x - self.x0.view(sh)) * (2.0 / (self.pitch * (nx - 1))).view(sh) - 1.0
        gy = (y - self.y0.view(sh)) * (2.0 / (self.pitch * (ny - 1))).view(sh) - 1.0
        return gx, gy

    def check(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """Refuse world points x, y (B, ...) beyond a bounded raster."""
        if not self.bounded:
            return
        gx, gy = self._normalised(x, y)
        if bool((gx.abs() > 1).any() or (gy.abs() > 1).any()):
            raise SettingsError(
                "a ray meets the ground outside the terrain raster (the footprint is larger "
                "than the raster's margin: a steeper tilt or terrain than it was made for)"
            )

    def lookup(self, x: torch.Tensor, y: torch.Tensor, check: bool = True) -> torch.Tensor:
        """(3, B, ...) bilinear H, H_x, H_y at world points x, y of shape (B, ...); with
        ``check``, points beyond a bounded raster are refused (else its edge holds)."""
        b = x.shape[0]
        if check:
            self.check(x, y)
        gx, gy = self._normalised(x, y)
        grid = torch.stack([gx, gy], -1).reshape(b, -1, 1, 2).to(self.image.dtype)
        out = F.grid_sample(
            self.image, grid, mode="bilinear", padding_mode="border", align_corners=True
        )
        return out[..., 0].permute(1, 0, 2).reshape(3, *x.shape)


def terrain_list(terrain, b: int) -> list[HeightField]:
    """One height field per window (the same one repeated, or a sequence of B)."""
    if isinstance(terrain, HeightField):
        return [terrain] * b
    if not isinstance(terrain, list | tuple):
        raise SettingsError(
            f"terrain must be a HeightField or a list of them, got {type(terrain).__name__}"
        )
    tl = list(terrain)
    if len(tl) != b:
        raise SettingsError(f"got {len(tl)} height fields for {b} windows")
    for t in tl:
        if not isinstance(t, HeightField):
            raise SettingsError(f"terrain must be a HeightField, got {type(t).__name__}")
    return tl


def rasterise_terrain(
    fields: Sequence[HeightField], centres: torch.Tensor, radius_m: torch.Tensor | float
) -> TerrainRaster:
    """Rasters of heights and slopes covering every sensor position +- radius, per window.

    A gaussian field is sampled at its ``raster_pitch_m`` (analytic heights and slopes at the
    nodes); an array field is its own raster (slopes: the bilinear surface's, central)."""
    b = centres.shape[0]
    dev = centres.device
    if all(f.kind == "array" for f in fields) and all(f is fields[0] for f in fields):
        f0 = fields[0]
        z = f0.heights_m
        gy, gx = np.gradient(z, f0.spacing_m)
        img = torch.from_numpy(np.stack([z, gx, gy])[None]).to(dev).expand(b, -1, -1, -1)
        full = torch.full((b,), 1.0, dtype=torch.float64, device=dev)
        x0, y0 = full * f0.origin_m[0], full * f0.origin_m[1]
        return TerrainRaster(img, x0, y0, full * f0.spacing_m, bounded=False)
    if any(f.kind == "array" for f in fields):
        raise SettingsError("per-window array height fields must be one shared HeightField")
    pitch = torch.tensor([f.raster_pitch_m for f in fields], dtype=torch.float64, device=dev)
    radius = torch.as_tensor(radius_m, dtype=torch.float64, device=dev).expand(b)
    margin = (radius + 2 * pitch)[:, None]
    lo = centres.amin(dim=1) - margin
    hi = centres.amax(dim=1) + margin
    n = torch.ceil((hi - lo) / pitch[:, None]).to(torch.int64) + 1
    nx, ny = int(n[:, 0].max()), int(n[:, 1].max())
    if nx * ny * b > 60_000_000:
        raise SettingsError(
            f"terrain raster of {b} x {ny} x {nx} nodes is too large: raise raster_pitch_m "
            "or simulate shorter windows"
        )
    img = np.empty((b, 3, ny, nx))
    for i, f in enumerate(fields):
        xs = float(lo[i, 0]) + float(pitch[i]) * np.arange(nx)
        ys = float(lo[i, 1]) + float(pitch[i]) * np.arange(ny)
        img[i] = f.grid(xs, ys)
    return TerrainRaster(torch.from_numpy(img).to(dev), lo[:, 0].clone(), lo[:, 1].clone(), pitch)


def as_attitude(attitude, shape: tuple[int, int], device) -> torch.Tensor:
    """(B, T, 2) float64 (pitch_rad, roll_rad), checked; ``None`` gives zeros."""
    if attitude is None:
        return torch.zeros(*shape, 2, dtype=torch.float64, device=device)
    a = torch.as_tensor(attitude, dtype=torch.float64).to(device)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[-1] != 2 or a.shape[1] != shape[1] or a.shape[0] not in (1, shape[0]):
        raise SettingsError(
            f"attitude must be (T, 2) or (B, T, 2) of pitch_rad, roll_rad for poses of shape "
            f"{shape}; got {tuple(a.shape)}"
        )
    if not torch.isfinite(a).all():
        raise SettingsError("attitude contains non-finite values")
    worst = float(a.abs().max())
    if worst > MAX_ATTITUDE_RAD:
        raise SettingsError(
            f"attitude: |pitch|, |roll| must be <= {MAX_ATTITUDE_RAD} rad, got {worst!r}"
        )
    return a.expand(shape[0], -1, -1)


def rotation(yaw: torch.Tensor, pitch: torch.Tensor, roll: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll) (the scene's world_from_sensor)."""
    cy, sy = torch.cos(yaw), torch.sin(yaw)
    cp, sp = torch.cos(pitch), torch.sin(pitch)
    cr, sr = torch.cos(roll), torch.sin(roll)
    return torch.stack(
        [
            torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            torch.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def apply(rot: torch.Tensor, v: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    """R v for rot (B, t, 3, 3) and components v_i (B, t, ...): three tensors."""
    extra = v[0].ndim - 2
    r = rot.view(*rot.shape[:2], *[1] * extra, 3, 3)
    return [r[..., i, 0] * v[0] + r[..., i, 1] * v[1] + r[..., i, 2] * v[2] for i in range(3)]


def apply_t(rot: torch.Tensor, v: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    """R^T v (world to chassis directions)."""
    extra = v[0].ndim - 2
    r = rot.view(*rot.shape[:2], *[1] * extra, 3, 3)
    return [r[..., 0, i] * v[0] + r[..., 1, i] * v[1] + r[..., 2, i] * v[2] for i in range(3)]


def intersect_rays(
    raster: TerrainRaster,
    origin: Sequence[torch.Tensor],
    direction: Sequence[torch.Tensor],
    tol_m: float = 1e-9,
    max_iterations: int = 100,
) -> tuple[torch.Tensor, ...]:
    """Where rays origin + tau direction (world, components (B, ...), d_z < 0) meet z = H.

    Safeguarded Newton on G(tau) = o_z + tau d_z - H(o_xy + tau d_xy): the root is
    bracketed between the heights where the ray passes the raster's highest and lowest
    node (G >= 0 and G <= 0); a Newton step that leaves the bracket is replaced by
    bisection, and after 12 steps every other step bisects, so steep terrain converges too.
    Every ray is stepped at once until at most ``TAIL_FRACTION`` of them is unconverged;
    the rest iterate alone (:meth:`TerrainRaster.lookup_flat`), the same iterates.
    Returns (x, y, z, tau, H_x, H_y) at the hit. Where a ray crosses the surface more than
    once (a crest hiding the ground behind it: slopes beyond the rays' |d_z| / |d_xy|,
    >= 1.2 on the own films) the root found need not be the first: such occlusion is not
    modelled. Raises
    :class:`SettingsError` when a ray has not converged to ``tol_m`` or meets the ground
    behind its origin.
    """
    ox, oy, oz = origin
    dx, dy, dz = direction
    sh = [ox.shape[0]] + [1] * (ox.ndim - 1)
    lo = (oz - raster.h_max.view(sh) - 1e-9) / -dz  # G(lo) >= 0: above every node
    hi = (oz - raster.h_min.view(sh) + 1e-9) / -dz  # G(hi) <= 0: below every node
    tau = torch.clamp(oz / -dz, lo, hi)  # from the datum z = 0 (the mean ground)

    def update(it, g, tau, lo, hi, hx, hy, dx, dy, dz):
        """One safeguarded Newton step (bisection where it leaves the bracket)."""
        above = g > 0
        lo = torch.where(above, tau, lo)
        hi = torch.where(above, hi, tau)
        dg = dz - hx * dx - hy * dy
        step = tau - g / torch.where(dg < 0, dg, torch.full_like(dg, -1.0))
        inside = (step > lo) & (step < hi) & (dg < 0)
        if it >= 12 and it % 2:  # Newton cycling inside the bracket: bisect every other step
            inside = torch.zeros_like(inside)
        return tau, lo, hi, torch.where(inside, step, 0.5 * (lo + hi))

    # dense steps over every ray while many are unconverged; then only the stragglers (some
    # 0.5 % after 4 steps at 1 mm r.m.s., a long tail at 8 mm), flat: rays are independent
    # and a converged ray keeps its tau, so this changes no ray's iterates
    tail = None
    for it in range(max_iterations):
        x, y = ox + tau * dx, oy + tau * dy
        h, hx, hy = raster.lookup(x, y, check=False)  # an iterate may leave the raster
        g = oz + tau * dz - h
        open_ = g.abs() >= tol_m
        n_open = int(open_.sum())
        if n_open == 0:
            break
        if n_open <= TAIL_FRACTION * g.numel():
            tail = it
            break
        _, lo, hi, new = update(it, g, tau, lo, hi, hx, hy, dx, dy, dz)
        tau = torch.where(open_, new, tau)  # converged rays stay where they are
    else:
        raise SettingsError(
            f"ray-terrain intersection did not converge: residual {float(g.abs().max())!r} m "
            f"after {max_iterations} iterations"
        )
    if tail is not None:
        full = tau.shape
        tau, hx, hy = tau.clone(), hx.clone(), hy.clone()
        idx = open_.reshape(-1).nonzero()[:, 0]
        bw = torch.arange(full[0], device=tau.device).view(sh).expand(full).reshape(-1)

        def pick(v):
            return v.expand(full).reshape(-1)[idx]

        b = bw[idx]
        t, lo_, hi_, g_ = pick(tau), pick(lo), pick(hi), pick(g)
        hx_, hy_ = pick(hx), pick(hy)
        o = [pick(c) for c in origin]
        d = [pick(c) for c in direction]
        it = tail
        while True:
            _, lo_, hi_, t = update(it, g_, t, lo_, hi_, hx_, hy_, *d)
            it += 1
            if it >= max_iterations:
                raise SettingsError(
                    f"ray-terrain intersection did not converge: residual "
                    f"{float(g_.abs().max())!r} m after {max_iterations} iterations "
                    f"({idx.numel()} rays)"
                )
            h_, hx_, hy_ = raster.lookup_flat(b, o[0] + t * d[0], o[1] + t * d[1])
            g_ = o[2] + t * d[2] - h_
            done = g_.abs() < tol_m
            if bool(done.any()):
                fin = idx[done]
                tau.view(-1)[fin], hx.view(-1)[fin], hy.view(-1)[fin] = (
                    t[done],
                    hx_[done],
                    hy_[done],
                )
                keep = ~done
                if not bool(keep.any()):
                    break
                idx, b, t, lo_, hi_, g_, hx_, hy_ = (
                    v[keep] for v in (idx, b, t, lo_, hi_, g_, hx_, hy_)
                )
                o = [c[keep] for c in o]
                d = [c[keep] for c in d]
    if bool((tau <= 0).any()):
        raise SettingsError("the ground is above the sensor (a ray meets it behind its origin)")
    x, y = ox + tau * dx, oy + tau * dy
    raster.check(x, y)  # the hits themselves must lie on the raster
    return x, y, oz + tau * dz, tau, hx, hy


def newton_rays(
    raster: TerrainRaster,
    origin: Sequence[torch.Tensor],
    direction: Sequence[torch.Tensor],
    tol_m: float = 1e-9,
    max_iterations: int = 12,
) -> tuple[torch.Tensor, ...] | None:
    """:func:`intersect_rays`' hits by plain Newton from the datum, every ray at once (one
    ``grid_sample`` and a dozen tensor passes per step, no bracket bookkeeping), or None
    when any ray does not settle: not converged to ``tol_m`` in ``max_iterations`` steps,
    an iterate outside the bracket of :func:`intersect_rays` or a step where the ray runs
    along the ground (dG/dtau >= 0). Where it returns, every ray sits on the one root of
    its bracket that Newton from the datum reaches without leaving it, as
    :func:`intersect_rays`' safeguarded steps do (they are the same steps there); callers
    fall back to :func:`intersect_rays` on None. Returns (x, y, z, tau, H_x, H_y)."""
    ox, oy, oz = origin
    dx, dy, dz = direction
    sh = [ox.shape[0]] + [1] * (ox.ndim - 1)
    lo = (oz - raster.h_max.view(sh) - 1e-9) / -dz
    hi = (oz - raster.h_min.view(sh) + 1e-9) / -dz
    tau = torch.clamp(oz / -dz, lo, hi)
    for _ in range(max_iterations):
        x, y = torch.addcmul(ox, tau, dx), torch.addcmul(oy, tau, dy)
        h, hx, hy = raster.lookup(x, y, check=False)
        g = torch.addcmul(oz, tau, dz) - h
        if float(g.abs().max()) < tol_m:
            break
        dg = dz - hx * dx - hy * dy
        tau = tau - g / dg
        if bool((dg >= 0).any() or (tau <= lo).any() or (tau >= hi).any()):
            return None
    else:
        return None
    if bool((tau <= 0).any()):
        raise SettingsError("the ground is above the sensor (a ray meets it behind its origin)")
    raster.check(x, y)
    return x, y, oz + tau * dz, tau, hx, hy


def intersect_plane(
    point: Sequence[torch.Tensor],
    slope: Sequence[torch.Tensor],
    origin: Sequence[torch.Tensor],
    direction: Sequence[torch.Tensor],
) -> tuple[torch.Tensor, ...]:
    """Rays (world, components (B, ...)) on the plane through ``point`` with slopes
    (H_x, H_y): n = (-H_x, -H_y, 1), tau = n . (point - origin) / n . d. All arguments
    broadcast; returns (x, y, z, tau). A plane that some ray meets at less than half its
    level incidence (n . d > d_z / 2) is refused: the tangent plane is no model there."""
    px, py, pz = point
    sx, sy = slope
    ox, oy, oz = origin
    dx, dy, dz = direction
    num = -sx * (px - ox) - sy * (py - oy) + (pz - oz)
    den = -sx * dx - sy * dy + dz
    if bool((den > 0.5 * dz).any()):
        slope = float(torch.sqrt(sx * sx + sy * sy).max())
        raise SettingsError(
            f"terrain_model 'plane': a tangent plane of slope {slope:.3g} is too steep for "
            "the footprint's rays (some would graze it); use terrain_model='rays'"
        )
    tau = num / den
    if bool((tau <= 0).any()):
        raise SettingsError("the ground is above the sensor (a ray meets it behind its origin)")
    return ox + tau * dx, oy + tau * dy, oz + tau * dz, tau


TERRAIN_MODELS = ("rays", "rays_exact", "plane")


@dataclass(frozen=True)
class GroundShape:
    """The ground's shape and the chassis attitude for one batch of windows (checked).

    terrain: the height-field raster, or None (the plane z = 0); attitude: (B, T, 2)
    (pitch_rad, roll_rad); model: ``rays`` (the rays meet the bilinear height field; the
    fast path casts every ``GRID_STRIDE``-th row and column of its grid exactly and the
    rest onto the hits' heights interpolated between them, :func:`cast_grid`),
    ``rays_exact`` (every ray cast exactly: the fast path's slow reference for ``rays``;
    the reference path always casts every ray) or ``plane`` (every ray of detector k
    meets the tangent plane of the ground where the ray from q_k straight down the
    chassis's -z meets it: one exact cast per detector and step).
    """

    terrain: TerrainRaster | None
    attitude: torch.Tensor
    model: str = "rays"

    def rotation(self, poses: torch.Tensor, sl: slice) -> torch.Tensor:
        return rotation(poses[:, sl, 3], self.attitude[:, sl, 0], self.attitude[:, sl, 1])


def ground_shape(
    terrain, attitude, poses: torch.Tensor, centres: torch.Tensor, radius_m, model: str = "rays"
) -> GroundShape | None:
    """The checked shape of the ground and chassis for poses (B, T, 5), or None where the
    planar model is exact: no terrain (or a flat one) and zero attitude."""
    if model not in TERRAIN_MODELS:
        raise SettingsError(f"terrain model must be one of {TERRAIN_MODELS}, got {model!r}")
    bsz, t_len = poses.shape[:2]
    att = as_attitude(attitude, (bsz, t_len), poses.device)
    fields = None if terrain is None else terrain_list(terrain, bsz)
    if fields is not None and all(f.flat for f in fields):
        fields = None
    if fields is None and not bool(att.any()):
        return None
    raster = None if fields is None else rasterise_terrain(fields, centres, radius_m)
    return GroundShape(raster, att, model)


def cast_view(
    shape: GroundShape,
    rot: torch.Tensor,
    origin: Sequence[torch.Tensor],
    q: Sequence[float],
    f: float,
    lx: torch.Tensor,
    ly: torch.Tensor,
    light: bool = True,
):
    """Rays from photodiode (q, f) along chassis directions (lx, ly, -f) onto the ground.

    rot (B, t, 3, 3); origin: world (x, y, h) of the mask plane's centre, each (B, t); lx,
    ly (B or 1, t or 1, ...) broadcast to (B, t, ...). Returns the world hit (x, y), the hit
    p = (x, y, z) and the ground's unit normal n in the chassis frame (for the light; None
    unless ``light``)."""
    b, t = rot.shape[:2]
    nd = max(lx.ndim, ly.ndim)
    shape_full = torch.broadcast_shapes(lx.shape, ly.shape, (b, t) + (1,) * (nd - 2))
    lx, ly = lx.expand(shape_full), ly.expand(shape_full)
    extra = lx.ndim - 2

    def widen(v):
        return v.view(b, t, *[1] * extra)

    def photodiode():  # its world position, each (B, t)
        one = torch.ones_like(origin[0])
        r = apply(rot, [one * float(q[0]), one * float(q[1]), one * f])
        return [c + r[i] for i, c in enumerate(origin)]

    o = [widen(c) for c in origin]
    src = [torch.broadcast_to(widen(c), shape_full) for c in photodiode()]
    d = apply(rot, [lx, ly, torch.full_like(lx, -f)])
    if shape.terrain is None:
        tau = -src[2] / d[2]
        x, y, z = src[0] + tau * d[0], src[1] + tau * d[1], torch.zeros_like(tau)
        hx = hy = torch.zeros_like(tau)
    elif shape.model in ("rays", "rays_exact"):
        x, y, z, tau, hx, hy = intersect_rays(shape.terrain, src, d)
    else:
        zero = torch.zeros_like(origin[0])
        dc = apply(rot, [zero, zero, zero - f])  # straight down the chassis's -z
        cx, cy, cz, _, sx, sy = intersect_rays(shape.terrain, photodiode(), dc)
        x, y, z, tau = intersect_plane(
            [widen(cx), widen(cy), widen(cz)], [widen(sx), widen(sy)], src, d
        )
        hx, hy = widen(sx).expand_as(x), widen(sy).expand_as(x)
    if not light:  # uniform light needs only where the rays land
        return x, y, None, None
    p = apply_t(rot, [x - o[0], y - o[1], z - o[2]])
    norm = torch.sqrt(1.0 + hx * hx + hy * hy)
    n = apply_t(rot, [-hx / norm, -hy / norm, 1.0 / norm])
    return x, y, p, n


GRID_STRIDE = 2
"""Terrain model ``rays`` on the fast path's grid: every 2nd row and column of rays (and
the last) is cast exactly, the rest meet the height their hits have by cubic-spline
interpolation across the grid (:func:`cast_grid`; 1: every ray exact)."""
GRID_MAX_SLOPE = 1.2
"""... on ground no steeper than this (``TerrainRaster.slope_max``); steeper ground (where
a crest can hide the ground behind it from the footprint's rays, and the hits' heights
change abruptly across the grid) has every ray cast exactly: at 8 mm r.m.s. on a 5 cm
wavelength (slopes to 4.5) the interpolated heights were 1.5e-3 off in the optical signal."""


@functools.lru_cache(maxsize=64)
def _spline_rows(n: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (every ``stride``-th of 0 .. n-1, and n-1) and the (n, nodes) matrix of
    not-a-knot cubic spline interpolation from values at the nodes to every index."""
    from scipy.interpolate import CubicSpline

    nodes = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    if nodes.size == n:
        return nodes, np.eye(n)
    return nodes, CubicSpline(nodes, np.eye(nodes.size), axis=0)(np.arange(n))


def spline_matrix(n: int, stride: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(node indices (m,) long, interpolation matrix (n, m)) on ``like``'s device, dtype."""
    nodes, mat = _spline_rows(int(n), max(1, int(stride)))
    return (
        torch.from_numpy(nodes).to(like.device),
        torch.from_numpy(mat).to(device=like.device, dtype=like.dtype),
    )


def cast_grid(
    shape: GroundShape,
    rot: torch.Tensor,
    origin: Sequence[torch.Tensor],
    q: Sequence[float],
    f: float,
    gx: torch.Tensor,
    gy: torch.Tensor,
    sc: torch.Tensor,
    light: bool = True,
    stride: int | None = None,
):
    """:func:`cast_view` for the fast path's grid: chassis directions (lx_j, ly_i) =
    (gx_j - q_x / s, gy_i - q_y / s), gx (nx,), gy (ny,), s = sc (B, t), onto a terrain.

    The rays of every ``stride``-th row and column (and the last; default ``GRID_STRIDE``,
    1 on ground steeper than ``GRID_MAX_SLOPE``) are cast exactly
    (:func:`newton_rays`, else :func:`intersect_rays`); the height of every other ray's hit
    is the not-a-knot cubic spline across the grid through those hits' heights, and the ray
    meets that height (a smooth ground: the hits' heights vary on the field's wavelength,
    many grid rows; ``tests/optics/test_optics_terrain.py`` and
    ``benchmarks/terrain_cast.py`` give the signals' distance from every ray cast exactly).
    With ``light`` the ground's slopes at the hits are looked up on the raster. Returns
    what :func:`cast_view` returns, each (B, t, ny, nx)."""
    raster = shape.terrain
    if stride is None:
        stride = GRID_STRIDE if raster.slope_max <= GRID_MAX_SLOPE else 1
    ix, ux = spline_matrix(gx.numel(), stride, gx)
    iy, uy = spline_matrix(gy.numel(), stride, gy)
    b, t = rot.shape[:2]

    def widen(v):
        return v.view(b, t, 1, 1)

    one = torch.ones_like(origin[0])
    r = apply(rot, [one * float(q[0]), one * float(q[1]), one * f])
    src = [widen(c + r[i]) for i, c in enumerate(origin)]  # photodiode, world
    qx, qy = widen(float(q[0]) / sc), widen(float(q[1]) / sc)

    def rays(xs, ys):  # world directions of the rays through columns xs, rows ys
        lx = xs[None, None, None, :] - qx  # (B, t, 1, nx)
        ly = ys[None, None, :, None] - qy  # (B, t, ny, 1)
        return apply(rot, [lx, ly, torch.full_like(lx, -f)])

    dc = rays(gx[ix], gy[iy])
    full = dc[0].shape
    srcc = [c.expand(full) for c in src]
    dc = [c.expand(full) for c in dc]
    hits = newton_rays(raster, srcc, dc)
    if hits is None:
        hits = intersect_rays(raster, srcc, dc)
    z = torch.matmul(torch.matmul(uy, hits[2]), ux.T)  # (B, t, ny, nx)
    d = rays(gx, gy)
    tau = (src[2] - z) / -d[2]
    x, y = src[0] + tau * d[0], src[1] + tau * d[1]
    raster.check(x, y)
    if not light:
        return x, y, None, None
    _, hx, hy = raster.lookup(x, y)
    o = [widen(c) for c in origin]
    p = apply_t(rot, [x - o[0], y - o[1], z - o[2]])
    norm = torch.sqrt(1.0 + hx * hx + hy * hy)
    n = apply_t(rot, [-hx / norm, -hy / norm, 1.0 / norm])
    return x, y, p, n


def clearance_m(shape: GroundShape, poses: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """(B, T) distance from the mask plane's centre to the ground along the chassis's -z.

    It replaces the pose's h wherever the model needs one height per step (the
    photodiode-area blur a h / (f + h), the shield's edge blur, and the fast path's
    parametrisation of its grid by s = (f + h) / f): on a level plane it is h itself, on a
    plane lowered by c it is h + c, under a chassis tilted by theta over flat ground h /
    cos(theta)."""
    out = []
    for t0 in range(0, poses.shape[1], 4096):
        sl = slice(t0, min(poses.shape[1], t0 + 4096))
        rot = shape.rotation(poses, sl)
        zero = torch.zeros_like(poses[:, sl, 4])
        o = [centres[:, sl, 0], centres[:, sl, 1], poses[:, sl, 4]]
        d = apply(rot, [zero, zero, zero - 1.0])
        if shape.terrain is None:
            out.append(-o[2] / d[2])
        else:
            out.append(intersect_rays(shape.terrain, o, d)[3])
    return torch.cat(out, 1)


def chassis_on_terrain(
    field: HeightField,
    x_m,
    y_m,
    yaw_rad,
    clearance_m: float,
    mount_offset_m: float,
    wheelbase_m: float = 0.2,
    track_m: float = 0.15,
) -> tuple[np.ndarray, np.ndarray]:
    """(h (T,), attitude (T, 2)) of a chassis resting on a height field, for a trajectory
    generator: the least-squares plane z = a + b u + c v through the four wheel contacts
    (u forward, v left, at +-wheelbase/2, +-track/2 about the rotation centre) gives
    pitch = -atan(b) (ground rising ahead lifts the nose), roll = asin(c / N),
    N = sqrt(1 + b^2 + c^2) (rising to the left lifts the left side), and the mask plane's
    centre sits ``clearance_m`` from that plane along the chassis's -z, above the sensor
    point (``mount_offset_m`` ahead): h = plane height there + clearance N. On a plane the
    simulator's :func:`clearance_m` then returns ``clearance_m``."""
    check_range("chassis_on_terrain", "clearance_m", clearance_m, 0, None, lo_open=True)
    check_range("chassis_on_terrain", "wheelbase_m", wheelbase_m, 0, None, lo_open=True)
    check_range("chassis_on_terrain", "track_m", track_m, 0, None, lo_open=True)
    x, y, yaw = (np.asarray(v, dtype=np.float64) for v in (x_m, y_m, yaw_rad))
    cy, sy = np.cos(yaw), np.sin(yaw)
    us = np.array([1.0, 1.0, -1.0, -1.0]) * wheelbase_m / 2
    vs = np.array([1.0, -1.0, 1.0, -1.0]) * track_m / 2
    wx = x[..., None] + cy[..., None] * us - sy[..., None] * vs
    wy = y[..., None] + sy[..., None] * us + cy[..., None] * vs
    z = field.height(wx, wy)
    # the four contacts are a symmetric rectangle: the least-squares plane is closed form
    a = z.mean(-1)
    b = (z * us).sum(-1) / (us * us).sum()
    c = (z * vs).sum(-1) / (vs * vs).sum()
    n = np.sqrt(1 + b * b + c * c)
    pitch, roll = -np.arctan(b), np.arcsin(c / n)
    h = a + b * mount_offset_m + clearance_m * n
    return h, np.stack([pitch, roll], -1)
