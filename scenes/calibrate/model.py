"""Ground weight maps of the four detectors, built from optics' own primitives.

The analytic simulator's signal is linear in the ground albedo, so for one pose it is a weight
map over the ground: detector k's irradiance is E_k = (1/pi) sum_g E_ground(g) w_k(g) A(g),
w_k(g) = [b * M](m) D Omega(m - q_k) (f/(f+h))^2 dA_g, with m = q_k + (g - q_k) f/(f+h) the
mask-plane crossing of the ray from photodiode k's centre q_k to ground point g. Every factor
is optics' own code: the blurred mask is the fast path's box-blurred band profiles
(``BlurredProfiles``, ``band_weights_y``), D Omega is ``detector_weight``; nothing is derived
twice (``tests/scenes/test_calibration_fit.py`` checks sum(w A) against ``optics.simulate``).

What the simulator leaves out and this module adds (for calibration and the report):

* **crosstalk**: the same ray from q_k may cross a *neighbour's* film j; its weight is
  [b * M_j](m) D Omega(m - q_k) times the visibility of the ray below the mask plate (the
  light shield's walls cut it off; baffles block it entirely);
* **illumination** as the scene has it, in optics' own terms (:class:`Illumination`, the one
  LED field and sky shading of the project): the idealised ambient light, the tilted
  Lambertian LED square, and uniform daylight shadowed by the housing/shield box (its sky
  view factor by Lambert's polygon formula).

The render's ground albedo is bilinear between texel centres, so the rendered response kernel
is K_ij = int w(g) hat_ij(g) dg; :func:`tent` applies that (to second order) to weights
sampled at texel centres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from optics.geometry import SensorGeometry
from optics.illumination import Illumination, led_tilt_azimuth
from optics.masks import Mask
from optics.settings import OpticsSettings
from optics.weights import (
    BlurredProfiles,
    band_weights_y,
    detector_weight,
    shield_visibility,
    visibility_blur,
)

from ..config import Housing, Led

TENT = (1.0 / 12.0, 5.0 / 6.0, 1.0 / 12.0)  # K = w * hat on texel centres, to O(ps^4)


def tent(w: torch.Tensor) -> torch.Tensor:
    """Separable [1/12, 5/6, 1/12] filter over the last two axes (zero outside)."""
    a, b, _ = TENT
    for dim in (-1, -2):
        pad = torch.zeros_like(w.narrow(dim, 0, 1))
        lo = torch.cat([pad, w.narrow(dim, 0, w.shape[dim] - 1)], dim)
        hi = torch.cat([w.narrow(dim, 1, w.shape[dim] - 1), pad], dim)
        w = b * w + a * (lo + hi)
    return w


@dataclass(frozen=True)
class TexelWindow:
    """A square block of ground texels around a pose (world-aligned, unwrapped indices).

    Attributes:
        rows, cols: unwrapped texel indices (may be negative or beyond the texture: the
            texture repeats); ``rows % H``, ``cols % W`` index the texture.
        x, y: world coordinates of the column / row centres, m.
        gx, gy: (nr, nc) sensor-frame coordinates of every texel centre, m.
        pixel_size_m: texel pitch.
    """

    rows: np.ndarray
    cols: np.ndarray
    x: np.ndarray
    y: np.ndarray
    gx: np.ndarray
    gy: np.ndarray
    pixel_size_m: float

    def wrap(self, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        return self.rows % shape[0], self.cols % shape[1]

    def take(self, image: np.ndarray) -> np.ndarray:
        """The window's values of a (H, W) texel image (periodic)."""
        r, c = self.wrap(image.shape)
        return image[np.ix_(r, c)]


def texel_window(
    shape: tuple[int, int],
    pixel_size_m: float,
    pose,
    geometry: SensorGeometry,
    radius_m: float,
    *,
    periodic_sums: bool = False,
) -> TexelWindow:
    """Texels within ``radius_m`` (square) of the sensor centre for ``pose`` (x, y, yaw, h).

    Texel [i, j] of an (H, W) texture lies at world x = (j + 1/2 - W/2) ps,
    y = (H/2 - 1/2 - i) ps (optics.textures placement, also the renderer's).

    A window wider than the texture's period repeats texels at different world positions.
    That is right for sums over the ground (signals: the ground is periodic in the render
    too), so ``periodic_sums=True`` allows it; per-texel kernels (a texel's dE/d albedo) would
    have to fold the repeats, so by default it is an error.
    """
    h_t, w_t = shape
    ps = float(pixel_size_m)
    x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
    m = geometry.mount_offset_m
    ox, oy = x + m * math.cos(yaw), y + m * math.sin(yaw)
    j0 = math.floor((ox - radius_m) / ps + w_t / 2 - 0.5)
    j1 = math.ceil((ox + radius_m) / ps + w_t / 2 - 0.5)
    i0 = math.floor(h_t / 2 - 0.5 - (oy + radius_m) / ps)
    i1 = math.ceil(h_t / 2 - 0.5 - (oy - radius_m) / ps)
    cols = np.arange(j0, j1 + 1)
    rows = np.arange(i0, i1 + 1)
    if not periodic_sums and (len(cols) >= w_t or len(rows) >= h_t):
        raise ValueError(
            f"texture period ({w_t} x {h_t} texels of {ps} m) is smaller than the sensor's "
            f"ground window ({2 * radius_m:.3f} m): use a larger texture or coarser texels"
        )
    xs = (cols + 0.5 - w_t / 2) * ps
    ys = (h_t / 2 - 0.5 - rows) * ps
    dx, dy = np.meshgrid(xs - ox, ys - oy, indexing="xy")
    c, s = math.cos(yaw), math.sin(yaw)
    return TexelWindow(rows, cols, xs, ys, c * dx + s * dy, -s * dx + c * dy, ps)


def window_radius(geometry: SensorGeometry, housing: Housing, h_max: float) -> float:
    """Half-side of a ground square that holds every visible weight up to height h_max, m."""
    f, w, d = geometry.mask_distance_m, geometry.mask_side_m, geometry.pitch_m
    mag = (f + h_max) / f
    blur = 2 * geometry.photodiode_side_m
    own = d / 2 + (w / 2 + blur) * mag
    if housing.baffles:
        return own + 0.005
    reach = d + w / 2 + blur  # mask-plane offset of the far edge of a neighbour's film
    depth = housing.shield_depth_m if housing.shield else f
    if housing.shield and depth > f:
        reach = min(reach, (housing.inner_side_m() / 2 + d / 2) * f / depth + blur)
    return max(own, d / 2 + reach * mag) + 0.005


# ------------------------------------------------------------------- weights
class WeightModel:
    """Per-detector ground weights (own film and crosstalk) for one mask and housing.

    Args:
        geometry: the sensor geometry (nominal; ``blur_scale`` scales its photodiode side).
        mask: the optics mask (gradients flow to its parameters).
        housing: the rendered housing (for the crosstalk visibility).
        profile_samples: samples of the mask's band profiles.
    """

    def __init__(
        self, geometry: SensorGeometry, mask: Mask, housing: Housing, profile_samples: int = 4096
    ):
        if not housing.mask_plate:
            raise ValueError("the weight model needs the mask plate (Housing.mask_plate=True)")
        self.geometry = geometry
        self.mask = mask
        self.housing = housing
        self.profile_samples = profile_samples
        self._pad = 4 * geometry.photodiode_side_m + geometry.pitch_m

    def _table(self):
        return BlurredProfiles(self.mask, self.geometry, self.profile_samples, self._pad)

    def film_images(self, width: torch.Tensor, step: float | None = None):
        """(4, n, n) box-blurred film transmittance on a fine mask-plane grid (rows along +y),
        its first coordinate and pitch (m); the film is 0 outside its square (the plate)."""
        g = self.geometry
        step = step or g.mask_side_m / 800
        half = g.mask_side_m / 2 + float(width) + 3 * step
        n = int(math.ceil(2 * half / step)) + 1
        c = -half + step * torch.arange(n, dtype=torch.float64)
        table = self._table()
        prof = table.blurred(c.expand(4, n), width)  # (4, R, n) along x
        beta = band_weights_y(c.expand(4, n), self.mask.band_edges(g), width)  # (4, R, n)
        return torch.einsum("krx,kry->kyx", prof, beta), -half, step

    def shield_settings(self) -> OpticsSettings:
        """The housing's shield as optics' crosstalk settings (weight 1: geometric)."""
        return shield_optics(self.geometry, self.housing)

    def visibility(
        self, k: int, mx: torch.Tensor, my: torch.Tensor, h: float, cell_m: float = 0.0
    ) -> torch.Tensor:
        """Where the ray from q_k through mask point m clears the shield's walls at height h
        (optics' own visibility; ``cell_m``: the sample pitch in the mask plane, over which
        the edge is averaged)."""
        g = self.geometry
        opt = self.shield_settings()
        w = visibility_blur(g, opt, cell_m, h)
        q = g.photodiode_xy_m
        vx = shield_visibility(mx - q[k, 0], float(q[k, 0]), g, opt, w)
        return vx * shield_visibility(my - q[k, 1], float(q[k, 1]), g, opt, w)

    def weights(
        self,
        gx,
        gy,
        h: float,
        *,
        exponent: float = 1.0,
        blur_scale: float = 1.0,
        texel_area_m2: float,
        crosstalk: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(own, crosstalk) weights, each (4, *gx.shape), sr per texel, for ground points
        (gx, gy) in the sensor frame (m) with the mask plane h above the ground."""
        g = self.geometry
        f = g.mask_distance_m
        gx = torch.as_tensor(gx, dtype=torch.float64)
        gy = torch.as_tensor(gy, dtype=torch.float64)
        shape = gx.shape
        gx, gy = gx.reshape(-1), gy.reshape(-1)
        s = f / (f + h)
        area = texel_area_m2 * s * s
        width = torch.tensor(blur_scale * g.photodiode_side_m * h / (f + h), dtype=torch.float64)
        imgs, x0, step = self.film_images(width)
        pd = torch.as_tensor(g.photodiode_xy_m)
        opt = OpticsSettings(directional_exponent=float(exponent))
        with_xt = crosstalk and not self.housing.baffles
        own, xt = [], []
        for k in range(4):
            mx = pd[k, 0] + (gx - pd[k, 0]) * s
            my = pd[k, 1] + (gy - pd[k, 1]) * s
            films = range(4) if with_xt else (k,)
            # film-local coordinates of the crossing, normalised for grid_sample (x right, y up)
            grid = torch.stack(
                [
                    torch.stack(
                        [
                            (mx - pd[j, 0] - x0) / (step * (imgs.shape[-1] - 1)) * 2 - 1,
                            (my - pd[j, 1] - x0) / (step * (imgs.shape[-2] - 1)) * 2 - 1,
                        ],
                        -1,
                    )
                    for j in films
                ]
            )[:, None]  # (F, 1, N, 2)
            tr = F.grid_sample(
                imgs[list(films), None],
                grid,
                mode="bilinear",
                padding_mode="zeros",
                align_corners=True,
            )[:, 0, 0]  # (F, N)
            dw = detector_weight(mx - pd[k, 0], my - pd[k, 1], f, area, opt)
            if with_xt:
                own.append(tr[k] * dw)
                vis = self.visibility(k, mx, my, h, math.sqrt(texel_area_m2) * s)
                own[-1] = own[-1] * vis
                xt.append((tr.sum(0) - tr[k]) * dw * vis)
            else:
                own.append(tr[0] * dw)
                xt.append(torch.zeros_like(dw))
        return torch.stack(own).reshape(4, *shape), torch.stack(xt).reshape(4, *shape)


# -------------------------------------------------------------- illumination
def shield_optics(geometry: SensorGeometry, housing: Housing) -> OpticsSettings:
    """optics' crosstalk settings (weight 1) for the housing's shield (no shield: the
    plate's edge, i.e. no cut below the mask plane)."""
    depth = housing.shield_depth_m if housing.shield else 0.0
    return OpticsSettings(
        crosstalk=0.0 if housing.baffles else 1.0,
        shield_half_side_m=housing.inner_side_m() / 2,
        shield_depth_m=depth,
    )


def daylight_optics(geometry: SensorGeometry, housing: Housing) -> Illumination:
    """optics' Illumination for uniform daylight shaded by the housing/shield box."""
    depth = housing.shield_depth_m if housing.shield else geometry.mask_distance_m
    return Illumination(
        ambient=1.0,
        shadow_half_side_m=housing.inner_side_m() / 2,
        shadow_depth_m=depth,
        shadow_top_m=housing.top_clearance_m,
    )


def housing_sky_fraction(
    geometry: SensorGeometry, housing: Housing, gx, gy, h: float
) -> np.ndarray:
    """Fraction of a uniform sky's irradiance reaching ground points (gx, gy) (sensor frame)
    past this scene's housing / shield box, with the mask plane at height ``h``: optics'
    :func:`~optics.illumination.sky_view_fraction` (which takes any box by its half side and
    the heights of its bottom and top) for the box that ``housing`` and ``geometry`` place,
    on NumPy arrays."""
    ill = daylight_optics(geometry, housing)
    t = torch.as_tensor(np.asarray(gx, dtype=np.float64))
    u = torch.as_tensor(np.asarray(gy, dtype=np.float64))
    return ill.sky_fraction(t, u, float(h), geometry.mask_distance_m).numpy()


def led_ground_irradiance(geometry: SensorGeometry, led: Led, gx, gy, h: float) -> np.ndarray:
    """Irradiance (W/m^2) of the scene's tilted Lambertian LED square on the ground: optics'
    own LED field (:meth:`optics.illumination.Illumination.led_field`, a 3 x 3 grid of points
    over its face: it sits a few mm above the ground at low heights) times its E_ref."""
    ill, e_ref = optics_led_nominal(geometry, led)
    return e_ref * optics_field(ill, geometry, gx, gy, h)


def optics_led_nominal(
    geometry: SensorGeometry, led: Led, *, idealised: bool = False
) -> tuple[Illumination, float]:
    """The optics Illumination of the scene's LED without fitting, and its E_ref (W/m^2):
    a Lambertian (m = 1) square of the LED's size, position and axis, I0 = P / pi, so
    E = (P / pi) cos(beta) cos(theta_g) / r^2 per unit of face. Scene and optics share
    one axis convention (:func:`optics.illumination.led_axis`); the axis is only rewritten
    with a tilt in [0, pi] (a negative scene tilt leans the other way).
    ``idealised``: the simulator's old approximation, a downward point at the same place."""
    f = geometry.mask_distance_m
    z_above_mask = led.position_m[2] + f
    tilt_rad, azimuth_rad = led_tilt_azimuth(led.normal())
    tilt = dict(led_tilt_rad=tilt_rad, led_azimuth_rad=azimuth_rad, led_size_m=led.size_m)
    ill = Illumination(
        ambient=0.0,
        led_irradiance=1.0,
        led_xy_m=(led.position_m[0], led.position_m[1]),
        led_height_above_mask_m=z_above_mask,
        led_exponent=1.0,
        **({} if idealised else tilt),
    )
    z0 = geometry.h_nom_m + z_above_mask
    return ill, led.power_w / math.pi / z0**2


def texel_mean(fn, gx, gy) -> np.ndarray:
    """fn(gx, gy) averaged over each texel's bilinear (tent) footprint, 4 x 4 points per
    texel: near the LED the field changes within a texel. (gx, gy): (nr, nc) texel centres
    of a regular grid; other shapes are point-sampled."""
    if np.ndim(gx) != 2 or min(np.shape(gx)) < 2:
        return fn(gx, gy)
    col = (gx[0, 1] - gx[0, 0], gy[0, 1] - gy[0, 0])  # one texel along the columns
    row = (gx[1, 0] - gx[0, 0], gy[1, 0] - gy[0, 0])
    offs = np.array([-0.75, -0.25, 0.25, 0.75])
    wts = (1 - np.abs(offs)) / np.sum(1 - np.abs(offs))
    out = np.zeros(np.shape(gx))
    for a, wa in zip(offs, wts):
        for b, wb in zip(offs, wts):
            dx, dy = a * col[0] + b * row[0], a * col[1] + b * row[1]
            out += wa * wb * fn(gx + dx, gy + dy)
    return out


def optics_field(illum: Illumination, geometry: SensorGeometry, gx, gy, h: float) -> np.ndarray:
    """optics' relative ground irradiance (its own formula) at sensor-frame points."""
    t = torch.as_tensor(np.asarray(gx, dtype=np.float64))
    u = torch.as_tensor(np.asarray(gy, dtype=np.float64))
    hh = torch.tensor(float(h), dtype=torch.float64)
    return illum.relative_irradiance(t, u, hh, geometry).numpy()
