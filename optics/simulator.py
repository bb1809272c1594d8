r"""The analytic, differentiable simulator of the four detector signals.

For detector k at time t (DESIGN.md, the paper's Sec. IV-A):

.. math::

    s_k(t) = \sum_u [I_k(u, t) * b(u)]\; D(u)\, \Omega(u)\, M_k(u),
    \qquad v_k(t) = \mathrm{sat}(G\, s_k(t) + n_r + n_q)

* u runs over the mask square of detector k (mask-plane coordinates, metres from the square's
  centre); the ray from the photodiode centre q_k through mask point m hits the ground at
  g = q_k + (m - q_k)(f + h)/f (sensor frame), which the pose maps to the world;
* I_k(u, t) is the ground albedo there times the relative ground irradiance (illumination);
* b is the photodiode-area blur: a box of side a h / (f + h) in the mask plane;
* D = cos^n(theta) the directional response (n = 1: ideal cosine detector) and
  Omega = A_px f / r^3 the solid angle of a mask pixel seen from q_k (r its distance), so
  for n = 1 the sum is the irradiance at the photodiode per unit ground radiance / albedo
  ("optical signal", units of sr);
* M_k the film transmittance; G the gain (V per unit optical signal); n_r Gaussian read
  noise; n_q uniform quantisation noise of one LSB; sat a leaky clip at full scale.

Two paths, one interface (:func:`simulate`):

``reference``
    Exactly the formula: an N x N (default 128) bilinear view per detector, box blur of
    the view, times D Omega M, summed. Obviously correct; slow and memory-hungry.

``fast``
    The same integral, reorganised. Signals are linear in the view, the blur is a box that
    can move from the view onto the mask (sum (I*b) w = sum I (b star w)), and the masks are
    horizontal *bands* with a profile along x. So one shared ground grid per time step
    (sampled once for all four detectors, at a band-limited pitch) is reduced to column
    profiles P_{k,r}(x) = sum_y I A_k beta_{k,r}(y) with no gradient through the texture, and
    the signal is sum_x M~_{k,r}(x) P_{k,r}(x) with M~ the box-blurred band profile,
    evaluated exactly from a cumulative integral. Gradients reach the mask through M~ only.
    The one approximation besides the coarser (band-limited) grid: the smooth D Omega term is
    not blurred (relative error ~ (a/f)^2 / 24 ~ 1e-4).

The two agree within the tolerance stated in tests/test_simulator_paths.py.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .geometry import SensorGeometry
from .masks import Mask
from .textures import Ground
from .trajectory import Trajectory

# --------------------------------------------------------------------------- settings


class SettingsError(ValueError):
    """An invalid simulator setting (names the field and value)."""


def _check(cls_name: str, name: str, value, lo=None, hi=None, *, lo_open=False, integer=False):
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if ok and integer:
        ok = float(value).is_integer()
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value <= hi
    if not ok:
        rng = f"{'(' if lo_open else '['}{lo}, {hi}]"
        raise SettingsError(f"{cls_name}.{name} must be in {rng}, got {value!r}")


class SamplingWarning(UserWarning):
    """The fast path's grid is coarse for the mask's frequency (the message gives the bound)."""


# Fast-path grid samples per cycle of xi0 across the mask width (fast_resolution / xi0), from
# benchmarks/fast_resolution.py (rel. RMS of zero-mean s_cos, s_sin vs the 128-px grid, 3
# textures): >= 4 stays within 9 % on grids of >= 24 px (16 px: 28 % even at xi0 3, the
# envelope and blur are under-resolved), [3, 4) reaches 57 %, [2, 3) 100 %, < 2 (below
# Nyquist) 90 % to 30000 %: refused. (configs/tiny.toml's 16 px at xi0 6, 2.7, is warned.)
MIN_SAMPLES_PER_CYCLE = 4.0
REFUSED_SAMPLES_PER_CYCLE = 2.0
MIN_FAST_RESOLUTION = 24


def check_fast_sampling(xi0: float, opt: OpticsSettings) -> float:
    """Samples per cycle ``opt.fast_resolution / xi0``: refused below 2, warned below 4 (and
    on grids under ``MIN_FAST_RESOLUTION``); see docs/optics.md."""
    import warnings

    spc = opt.fast_resolution / xi0
    what = f"OpticsSettings.fast_resolution {opt.fast_resolution} for xi0 {xi0:.4g}"
    need = math.ceil(MIN_SAMPLES_PER_CYCLE * xi0)
    if spc < REFUSED_SAMPLES_PER_CYCLE:
        raise SettingsError(
            f"{what} is {spc:.2f} samples per cycle (< {REFUSED_SAMPLES_PER_CYCLE:g}): the "
            f"fast path's signals would be off by 90 % or more (aliased); use "
            f"fast_resolution >= {max(need, MIN_FAST_RESOLUTION)}"
        )
    if opt.fast_resolution < MIN_FAST_RESOLUTION and spc >= MIN_SAMPLES_PER_CYCLE:
        warnings.warn(
            f"{what}: a grid under {MIN_FAST_RESOLUTION} px is off by up to ~30 % whatever "
            f"xi0; use fast_resolution >= {max(need, MIN_FAST_RESOLUTION)}",
            SamplingWarning,
            stacklevel=3,
        )
    elif spc < MIN_SAMPLES_PER_CYCLE:
        warnings.warn(
            f"{what} is {spc:.2f} samples per cycle (< {MIN_SAMPLES_PER_CYCLE:g}): signals up "
            f"to {57 if spc >= 3 else 100} % off the converged result; use fast_resolution >= "
            f"{max(need, MIN_FAST_RESOLUTION)}",
            SamplingWarning,
            stacklevel=3,
        )
    return spc


@dataclass(frozen=True)
class OpticsSettings:
    """Detector model and numerical resolution.

    Attributes:
        directional_exponent: n in D = cos^n(theta), in [0, 20] (1: ideal cosine detector; the
            S9119-01's fall-off is fitted by calibration).
        blur: apply the photodiode-area blur (box of side a h/(f+h) in the mask plane).
        directional: apply D. solid_angle: apply Omega (else each mask pixel counts A_px/f^2).
        view_resolution: reference path, samples per mask width, in [4, 1024] (paper: 128).
        fast_resolution: fast path, ground-grid samples per mask width (normalised to the
            mask plane), in [8, 512].
        profile_samples: fast path, samples of the 1-D mask profiles, in [256, 65536].
        time_chunk: time steps processed at once (memory bound), in [1, 100000].
        precision: ``float32`` (default: half the memory of cached views, ~1e-6 relative
            error of each detector signal) or ``float64`` (for finite-difference checks) for
            the fast path's column profiles and their contraction with the mask.
        crosstalk: weight of the light that reaches photodiode k through a *neighbour's*
            film j (the plate has no baffles), in [0, 2]: 0 leaves it out (the idealised
            sensor, default), 1 is the geometric value, a calibration fits it. The ray from
            q_k through mask point m carries [b * M_j](m - q_j) D Omega(m - q_k) times the
            shield visibility below; about 17 % of a detector's light under daylight.
        shield_half_side_m: inner half side of the light shield (a square tube around the
            array from the photodiode plane down), m, > 0 (scenes' default housing: 0.045).
        shield_depth_m: depth of the shield's rim below the photodiode plane, m, >= 0. A ray
            from a photodiode arrives only if it is still inside the tube at the rim (the
            edge blurred by the photodiode area); a depth <= f cuts nothing. Used with
            ``crosstalk`` > 0, for the own film's rays too.
    """

    directional_exponent: float = 1.0
    blur: bool = True
    directional: bool = True
    solid_angle: bool = True
    view_resolution: int = 128
    fast_resolution: int = 64
    profile_samples: int = 2048
    time_chunk: int = 25
    precision: str = "float32"
    crosstalk: float = 0.0
    shield_half_side_m: float = 0.045
    shield_depth_m: float = 0.045

    def __post_init__(self):
        n = type(self).__name__
        if self.precision not in ("float32", "float64"):
            raise SettingsError(
                f"{n}.precision must be 'float32' or 'float64', got {self.precision!r}"
            )
        _check(n, "directional_exponent", self.directional_exponent, 0, 20)
        _check(n, "view_resolution", self.view_resolution, 4, 1024, integer=True)
        _check(n, "fast_resolution", self.fast_resolution, 8, 512, integer=True)
        _check(n, "profile_samples", self.profile_samples, 256, 65536, integer=True)
        _check(n, "time_chunk", self.time_chunk, 1, 100000, integer=True)
        _check(n, "crosstalk", self.crosstalk, 0, 2)
        _check(n, "shield_half_side_m", self.shield_half_side_m, 0, 1, lo_open=True)
        _check(n, "shield_depth_m", self.shield_depth_m, 0, 1)


def centre_pixel_solid_angle_sr(pixels: int, fov_deg: float) -> float:
    """Exact solid angle (sr) of the centre pixel of a square pinhole view.

    The view spans ``fov_deg`` over ``pixels`` pixels at unit focal distance, so the pitch is
    p = 2 tan(fov / 2) / pixels; a p x p square centred on the axis at distance 1 subtends
    4 asin(p^2 / (p^2 + 4)) (the rectangle formula 4 asin(ab / sqrt((a^2 + 4)(b^2 + 4)))).
    """
    if pixels < 1 or not 0 < fov_deg < 180:
        raise SettingsError(f"need pixels >= 1 and fov_deg in (0, 180), got {pixels}, {fov_deg}")
    p = 2 * math.tan(math.radians(fov_deg) / 2) / pixels
    return 4 * math.asin(p * p / (p * p + 4))


# The authors' published simulator: 1.2243e-3 V per unit of its pixel sum, a unit that is the
# solid angle of the centre pixel of its 128-pixel, 70 deg pinhole view (1.1970e-4 sr), i.e.
# 10.23 V per (albedo x sr) here (docs/optics.md). The paper's text prints 1.22e-4.
PUBLISHED_GAIN_V_PER_UNIT = 1.2243e-3
PUBLISHED_VIEW_PIXELS = 128
PUBLISHED_VIEW_FOV_DEG = 70.0
PUBLISHED_GAIN_V = PUBLISHED_GAIN_V_PER_UNIT / centre_pixel_solid_angle_sr(
    PUBLISHED_VIEW_PIXELS, PUBLISHED_VIEW_FOV_DEG
)


@dataclass(frozen=True)
class Electronics:
    """Gain, noise, quantisation and saturation of the detector channels.

    Attributes:
        gain_v: volts per unit optical signal (albedo x sr), > 0. Default: the authors'
            published gain converted to these units, :data:`PUBLISHED_GAIN_V` = 10.23 V
            (docs/optics.md); a calibration against rendered irradiance replaces it.
        read_noise_v: standard deviation of Gaussian read noise, V, >= 0 (paper: 175 uV).
        adc_bits: ADC resolution over [0, full_scale_v], in [1, 32] (16).
        full_scale_v: clipping level, V, > 0 (3.2).
        leaky_slope: slope above full scale (0.01: gradients survive saturation), in [0, 1].
        read_noise, quantisation, saturation: switch each effect; ``enabled=False`` returns
            gain x optical signal only.
    """

    gain_v: float = PUBLISHED_GAIN_V
    read_noise_v: float = 175e-6
    adc_bits: int = 16
    full_scale_v: float = 3.2
    leaky_slope: float = 0.01
    read_noise: bool = True
    quantisation: bool = True
    saturation: bool = True
    enabled: bool = True

    def __post_init__(self):
        n = type(self).__name__
        _check(n, "gain_v", self.gain_v, 0, None, lo_open=True)
        _check(n, "read_noise_v", self.read_noise_v, 0, None)
        _check(n, "adc_bits", self.adc_bits, 1, 32, integer=True)
        _check(n, "full_scale_v", self.full_scale_v, 0, None, lo_open=True)
        _check(n, "leaky_slope", self.leaky_slope, 0, 1)

    @property
    def lsb_v(self) -> float:
        return self.full_scale_v / 2**self.adc_bits


@dataclass(frozen=True)
class Illumination:
    """Relative irradiance of the ground (1 = the reference light level).

    E(g) = ambient * V(g) + E_LED(g), at ground points g in the sensor frame with the mask
    plane h above the ground:

    * V is 1, or with ``shadow_half_side_m`` > 0 the fraction of a uniform sky that the
      housing leaves visible: the box from ``shadow_top_m`` above the photodiode plane down
      to the shield rim ``shadow_depth_m`` below it, of half side ``shadow_half_side_m``
      (Lambert's contour formula over the faces that face the point; under the array the
      sky is about a fifth of the open sky);
    * the LED is a square emitter of side ``led_size_m`` (0: a point) centred at
      (``led_xy_m``, ``led_height_above_mask_m``), its axis tilted ``led_tilt_rad`` from
      straight down towards azimuth ``led_azimuth_rad``, radiant intensity
      I0 cos^m(angle to the axis): E = I0 cos^m(beta) cos(theta_g) / r^2 (theta_g the
      incidence at the ground), averaged over 3 x 3 sub-squares of the face. I0 is fixed by
      ``led_irradiance`` = I0 / z0^2, z0 the LED's height above the ground at h_nom (for an
      untilted LED: the irradiance directly below it at h_nom).

    Attributes:
        ambient: uniform (daylight) irradiance, >= 0.
        led_irradiance: I0 / z0^2, >= 0 (0: LED off).
        led_xy_m: LED centre in the sensor frame, m.
        led_height_above_mask_m: LED centre above the mask plane, m, in [-1, 10] (negative:
            below it, as on the robot).
        led_exponent: m of the cos^m emission lobe, in [0, 50] (1: Lambertian).
        led_tilt_rad: axis angle from straight down, in [0, pi/2].
        led_azimuth_rad: sensor-frame direction the axis leans towards (0: +x), finite.
        led_size_m: side of the emitting square, m, in [0, 0.05].
        shadow_half_side_m: half side of the housing box shading the ambient light, m, in
            [0, 1] (0: no shadow).
        shadow_depth_m: its bottom (the shield rim) below the photodiode plane, m, >= 0.
        shadow_top_m: its top above the photodiode plane, m, >= 0.
    """

    ambient: float = 1.0
    led_irradiance: float = 0.0
    led_xy_m: tuple[float, float] = (0.0, 0.0)
    led_height_above_mask_m: float = 0.02
    led_exponent: float = 1.0
    led_tilt_rad: float = 0.0
    led_azimuth_rad: float = 0.0
    led_size_m: float = 0.0
    shadow_half_side_m: float = 0.0
    shadow_depth_m: float = 0.045
    shadow_top_m: float = 0.5e-3

    def __post_init__(self):
        n = type(self).__name__
        _check(n, "ambient", self.ambient, 0, None)
        _check(n, "led_irradiance", self.led_irradiance, 0, None)
        _check(n, "led_exponent", self.led_exponent, 0, 50)
        _check(n, "led_height_above_mask_m", self.led_height_above_mask_m, -1, 10)
        _check(n, "led_tilt_rad", self.led_tilt_rad, 0, math.pi / 2)
        _check(n, "led_azimuth_rad", self.led_azimuth_rad, -100, 100)
        _check(n, "led_size_m", self.led_size_m, 0, 0.05)
        _check(n, "shadow_half_side_m", self.shadow_half_side_m, 0, 1)
        _check(n, "shadow_depth_m", self.shadow_depth_m, 0, 1)
        _check(n, "shadow_top_m", self.shadow_top_m, 0, 1)
        if len(self.led_xy_m) != 2:
            raise SettingsError(f"Illumination.led_xy_m must be (x, y), got {self.led_xy_m!r}")
        if self.ambient == 0 and self.led_irradiance == 0:
            raise SettingsError("Illumination: ambient and led_irradiance are both 0 (no light)")

    @property
    def uniform(self) -> bool:
        return self.led_irradiance == 0.0 and self.shadow_half_side_m == 0.0

    def led_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, 3) emitting points relative to (led_xy, mask plane), m, and the (3,) axis.

        The face's in-plane axes are axis x z and axis x (axis x z) (the scenes' LED frame).
        """
        st, ct = math.sin(self.led_tilt_rad), math.cos(self.led_tilt_rad)
        axis = np.array(
            [st * math.cos(self.led_azimuth_rad), st * math.sin(self.led_azimuth_rad), -ct]
        )
        c = np.array([self.led_xy_m[0], self.led_xy_m[1], self.led_height_above_mask_m])
        if self.led_size_m == 0:
            return c[None], axis
        ref = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(axis, ref)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        half = 0.5 * self.led_size_m
        # midpoints of 3 x 3 sub-squares
        pts = [c + half * (a * e1 + b * e2) for a in (-2 / 3, 0, 2 / 3) for b in (-2 / 3, 0, 2 / 3)]
        return np.array(pts), axis

    def led_field(self, gx, gy, h, h_nom: float) -> torch.Tensor:
        """The LED's relative irradiance at sensor-frame ground points (mask plane h up)."""
        pts, axis = self.led_points()
        m = self.led_exponent
        z0 = h_nom + self.led_height_above_mask_m
        out = torch.zeros_like(gx)
        for px, py, pz in pts:
            vx, vy, vz = px - gx, py - gy, h + pz  # ground point -> emitter
            r2 = vx * vx + vy * vy + vz * vz
            r = torch.sqrt(r2)
            cos_g = (vz / r).clamp_min(0.0)
            cos_l = (-(axis[0] * vx + axis[1] * vy + axis[2] * vz) / r).clamp_min(0.0)
            lobe = cos_l**m if m != 1 else cos_l
            out = out + lobe * cos_g / r2
        return self.led_irradiance * z0 * z0 * out / len(pts)

    def sky_fraction(self, gx, gy, h, mask_distance_m: float) -> torch.Tensor:
        """V: fraction of a uniform sky reaching ground points past the housing box."""
        if self.shadow_half_side_m == 0:
            return torch.ones_like(gx)
        return sky_view_fraction(
            gx,
            gy,
            h + mask_distance_m - self.shadow_depth_m,
            h + mask_distance_m + self.shadow_top_m,
            self.shadow_half_side_m,
        )

    def relative_irradiance(
        self, gx: torch.Tensor, gy: torch.Tensor, h: torch.Tensor, geometry: SensorGeometry
    ) -> torch.Tensor:
        """Ground irradiance at sensor-frame ground points (gx, gy) with the mask plane at h."""
        e = torch.full_like(gx, self.ambient)
        if self.shadow_half_side_m > 0 and self.ambient > 0:
            e = e * self.sky_fraction(gx, gy, h, geometry.mask_distance_m)
        if self.led_irradiance > 0:
            e = e + self.led_field(gx, gy, h, geometry.h_nom_m)
        return e


def _polygon_form_factor(px, py, verts) -> torch.Tensor:
    """Form factor from upward ground elements at (px, py, 0) to polygons.

    verts: list of (x, y, z) vertices, each coordinate a number or a tensor broadcastable
    with px. Lambert: F = |sum_i gamma_i n . (r_i x r_{i+1}) / |r_i x r_{i+1}|| / (2 pi).
    """
    rs = []
    for vx, vy, vz in verts:
        rx, ry, rz = vx - px, vy - py, vz + torch.zeros_like(px)
        nr = torch.sqrt(rx * rx + ry * ry + rz * rz)
        rs.append((rx / nr, ry / nr, rz / nr))
    tot = torch.zeros_like(px)
    for i in range(len(rs)):
        (ax, ay, az), (bx, by, bz) = rs[i], rs[(i + 1) % len(rs)]
        cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        cn = torch.sqrt(cx * cx + cy * cy + cz * cz)
        ang = torch.atan2(cn, ax * bx + ay * by + az * bz)
        tot = tot + torch.where(cn > 0, ang * cz / cn.clamp_min(1e-30), torch.zeros_like(cn))
    return tot.abs() / (2 * math.pi)


def sky_view_fraction(gx, gy, z_bottom, z_top, half_side: float) -> torch.Tensor:
    """Fraction of a uniform sky's irradiance reaching ground points (gx, gy, 0) past an
    opaque box |x|, |y| <= half_side, z_bottom <= z <= z_top (heights above the ground).

    The box is convex, so the sky it hides is the form factor of its faces that face the
    point: the bottom always, a side when the point is beyond that side's plane.
    """
    a = half_side
    zb = z_bottom + torch.zeros_like(gx)
    zt = z_top + torch.zeros_like(gx)
    blocked = _polygon_form_factor(gx, gy, [(-a, -a, zb), (a, -a, zb), (a, a, zb), (-a, a, zb)])
    sides = (
        (gx > a, [(a, -a, zb), (a, a, zb), (a, a, zt), (a, -a, zt)]),
        (gx < -a, [(-a, -a, zb), (-a, a, zb), (-a, a, zt), (-a, -a, zt)]),
        (gy > a, [(-a, a, zb), (a, a, zb), (a, a, zt), (-a, a, zt)]),
        (gy < -a, [(-a, -a, zb), (a, -a, zb), (a, -a, zt), (-a, -a, zt)]),
    )
    for sel, verts in sides:
        if bool(sel.any()):
            blocked = blocked + torch.where(
                sel, _polygon_form_factor(gx, gy, verts), torch.zeros_like(gx)
            )
    return (1.0 - blocked).clamp(0.0, 1.0)


# ------------------------------------------------------------------------------ results


@dataclass(frozen=True)
class SimulationResult:
    """Simulated signals.

    Attributes:
        t_s: (B, T) times, s.
        optical: (B, T, 4) optical signal per detector (albedo x sr), before electronics.
        detectors_v: (B, T, 4) detector voltages, V, order cos+, cos-, sin+, sin-.
        s_cos, s_sin: (B, T) differential signals v(cos+) - v(cos-), v(sin+) - v(sin-), V.
    """

    t_s: torch.Tensor
    optical: torch.Tensor
    detectors_v: torch.Tensor
    s_cos: torch.Tensor
    s_sin: torch.Tensor

    def numpy(self, index: int = 0) -> dict[str, np.ndarray]:
        """One window as the signals-NPZ dict of DESIGN.md."""
        return {
            "t": self.t_s[index].detach().cpu().numpy().astype(np.float64),
            "detectors": self.detectors_v[index].detach().cpu().numpy().astype(np.float64),
            "s_cos": self.s_cos[index].detach().cpu().numpy().astype(np.float64),
            "s_sin": self.s_sin[index].detach().cpu().numpy().astype(np.float64),
            "optical": self.optical[index].detach().cpu().numpy().astype(np.float64),
        }


# -------------------------------------------------------------------------- geometry


def _as_poses(poses, device: torch.device | None = None) -> torch.Tensor:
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
class _Raster:
    image: torch.Tensor  # (B, 1, H, W) float32
    x0: torch.Tensor  # (B,) float64, world x of column 0
    y0: torch.Tensor  # (B,) world y of row 0
    pitch: torch.Tensor  # (B,) m
    nx: int
    ny: int


def _rasterise(
    grounds: Sequence[Ground],
    centres: torch.Tensor,
    radius_m: torch.Tensor,
    pitch_m: torch.Tensor,
    band_limit_cpm: torch.Tensor,
) -> _Raster:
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
    return _Raster(image, lo[:, 0].clone(), lo[:, 1].clone(), pitch_m, nx, ny)


def _sample_grid(
    raster: _Raster,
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


def _grounds(ground, b: int) -> list[Ground]:
    if isinstance(ground, Ground):
        return [ground] * b
    gl = list(ground)
    if len(gl) != b:
        raise SettingsError(f"got {len(gl)} grounds for {b} windows")
    for g in gl:
        if not isinstance(g, Ground):
            raise SettingsError(f"ground must be a Texture/TileMosaic, got {type(g).__name__}")
    return gl


def _detector_weight(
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


# ---------------------------------------------------------------------------- paths


def _box_matrix(n_out: int, margin: int, width_px: torch.Tensor) -> torch.Tensor:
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


def _reference(poses, grounds, mask, geometry, opt, illum) -> torch.Tensor:
    """The paper's recipe: per detector and time step an N x N view, box-blurred, times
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
    blur_px = geometry.photodiode_side_m * (1 - 1 / ((f + h) / f)) / px  # (B, T)
    margin = int(math.ceil(float(blur_px.max()) / 2)) + 1 if opt.blur else 0
    nm = n + 2 * margin
    dev = poses.device
    c = torch.arange(nm, dtype=torch.float64, device=dev)
    c = (c - margin + 0.5) * px - w_m / 2  # mask-local
    yy, xx = torch.meshgrid(c.flip(0), c, indexing="ij")  # row 0 at +y
    centres = sensor_origin_world(poses, geometry)
    pdxy = torch.as_tensor(geometry.photodiode_xy_m, device=dev)
    sw_min = (f + h.amin(dim=1)) / f  # per window
    sw_max = (f + h.amax(dim=1)) / f
    corner = float(np.abs(geometry.photodiode_xy_m[0]).max())
    films = _films(opt)
    reach = geometry.pitch_m * sw_max if films > 1 else 0.0  # neighbours' films
    radius = math.sqrt(2) * (corner + reach + nm * px / 2 * sw_max)
    raster = _rasterise(grounds, centres, radius, 0.5 * px * sw_min, 0.5 / (px * sw_max))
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
            kb = _box_matrix(n, margin, bw).reshape(bsz, -1, n, nm)
            if films > 1:
                kb_full = _box_matrix(nm, 0, bw).reshape(bsz, -1, nm, nm)
        if films > 1:
            vis_w = _visibility_blur(geometry, opt, px, p[..., 4, None, None])  # (B, t, 1, 1)
        per_det = [0.0] * 4
        for k, j in pairs:
            # ground g = q_k + s (m - q_k), m = q_j + l: world = o + R (q_k + s (d + l))
            d = pdxy[j] - pdxy[k]
            ax = pdxy[k, 0] + sc[..., 0, 0] * d[0]
            ay = pdxy[k, 1] + sc[..., 0, 0] * d[1]
            ok = torch.stack([o[..., 0] + cy * ax - sy * ay, o[..., 1] + sy * ax + cy * ay], -1)
            view = _sample_grid(raster, c, c.flip(0), sc[..., 0, 0], p[..., 3], ok)
            view = view.to(torch.float64)
            lx, ly = d[0] + xx, d[1] + yy  # own-local m - q_k
            if not illum.uniform:
                gx = pdxy[k, 0] + lx * sc  # ground, sensor frame (B, t, nm, nm)
                gy = pdxy[k, 1] + ly * sc
                view = view * illum.relative_irradiance(gx, gy, p[..., 4, None, None], geometry)
            elif illum.ambient != 1.0:
                view = view * illum.ambient
            if films == 1:
                dw = _detector_weight(lx[inner, inner], ly[inner, inner], f, px * px, opt)
                if opt.blur:
                    view = kb @ view @ kb.transpose(-1, -2)  # separable box blur, cropped
                else:
                    view = view[..., inner, inner] if margin else view
                per_det[k] = per_det[k] + torch.einsum("btij,ij->bt", view * dw, m_img[j])
                continue
            mb = m_pad[j]
            if opt.blur:
                mb = kb_full @ mb @ kb_full.transpose(-1, -2)  # (B, t, nm, nm)
            w = _detector_weight(lx, ly, f, px * px, opt)
            w = w * _shield_visibility(lx, float(pdxy[k, 0]), geometry, opt, vis_w)
            w = w * _shield_visibility(ly, float(pdxy[k, 1]), geometry, opt, vis_w)
            w = w * (1.0 if j == k else opt.crosstalk)
            per_det[k] = per_det[k] + (view * mb * w).sum((-1, -2))
        out.append(torch.stack(per_det, dim=-1))
    return torch.cat(out, dim=1)


def _films(opt: OpticsSettings) -> int:
    """Films each photodiode sees: 1, or all 4 with crosstalk."""
    return 4 if opt.crosstalk > 0 else 1


def _visibility_blur(geometry: SensorGeometry, opt: OpticsSettings, pitch: float, h):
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


def _shield_visibility(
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


class _ProfileTable:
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


def _band_weights_y(y: torch.Tensor, edges: torch.Tensor, width: torch.Tensor | None):
    """Box-blurred band indicators: y (..., 4, Ny), edges (4, R+1) -> (..., 4, R, Ny)."""
    e0 = edges[:, :-1, None]
    e1 = edges[:, 1:, None]
    yv = y.unsqueeze(-2)
    if width is None:
        return ((yv >= e0) & (yv < e1)).to(y.dtype)
    a = width[..., None, None, None]
    return ((torch.minimum(yv + a / 2, e1) - torch.maximum(yv - a / 2, e0)) / a).clamp(0, 1)


def _fast_grid(geometry: SensorGeometry, opt: OpticsSettings, s_min: float, device=None):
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
    if _films(opt) > 1:
        reach = d + w_m / 2  # the far edge of a neighbour's film
        if opt.shield_depth_m > f:
            vis = (opt.shield_half_side_m + d / 2) * f / opt.shield_depth_m
            reach = max(w_m / 2, min(reach, vis + pitch + 0.1 * blur_max))
    support = reach + float(np.abs(geometry.photodiode_xy_m).max()) / s_min + blur_max / 2
    nh = int(math.ceil(support / pitch - 0.5))  # the first point left out, (nh + 1/2) pitch
    g = (torch.arange(-nh, nh, dtype=torch.float64, device=device) + 0.5) * pitch
    return g, pitch


class _SeparableWeight:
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


def _separable_weight(geometry: SensorGeometry, opt: OpticsSettings, pitch: float):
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
    w = _detector_weight(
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
    fac = _SeparableWeight(x, vt[:q] * sv[:q, None], uu[:, :q].T)
    _SEP_CACHE[key] = fac
    return fac


_SEP_CACHE: dict = {}


@dataclass(frozen=True)
class _HeightGrid:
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
    def build(h: torch.Tensor, geometry: SensorGeometry, tol_m: float = 20e-6) -> _HeightGrid:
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
        return _HeightGrid(1.0 / nodes_u - f, idx, w)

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
        h_m: (B, T) heights the profiles were made at, m.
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


def _shift_and_blur(geometry: SensorGeometry, heights: torch.Tensor, blur: bool):
    """Per height node: mask-local offset -p_k / s (K, 4, 2) and blur width (K,) or None."""
    f = geometry.mask_distance_m
    inv = f / (f + heights)  # 1 / s
    pd = torch.as_tensor(geometry.photodiode_xy_m, device=heights.device)
    off = -pd[None] * inv[:, None, None]
    width = geometry.photodiode_side_m * heights / (f + heights) if blur else None
    return off, width


def prepare(
    poses,
    ground,
    mask: Mask,
    geometry: SensorGeometry,
    optics: OpticsSettings = OpticsSettings(),
    illumination: Illumination = Illumination(),
) -> PreparedViews:
    """Sample the ground for a batch of windows once (fast path, no gradient).

    The result depends on the mask only through its band layout (``mask.band_edges``), so it
    can be reused for any parameter values of the same mask kind: cache it across epochs.
    """
    poses = _as_poses(poses, mask.device)
    geometry.check_height(poses[..., 4].cpu().numpy())
    if mask.kind != "freeform":
        check_fast_sampling(float(mask.xi0.detach()), optics)
    bsz, t_len, _ = poses.shape
    grounds = _grounds(ground, bsz)
    f = geometry.mask_distance_m
    h = poses[..., 4]
    s_min = float((f + h.min()) / f)
    # the grid covers the batch's lowest height (grids of other batches are nested: concat)
    g, pitch = _fast_grid(geometry, optics, s_min, poses.device)
    ng = g.numel()
    centres = sensor_origin_world(poses, geometry)
    ref_pitch = geometry.mask_side_m / optics.view_resolution
    sw_min = (f + h.amin(dim=1)) / f  # per window
    sw_max = (f + h.amax(dim=1)) / f
    raster = _rasterise(
        grounds,
        centres,
        math.sqrt(2) * float(g.abs().max()) * sw_max,
        0.5 * ref_pitch * sw_min,
        0.5 / (pitch * sw_max),
    )
    with torch.no_grad():
        edges = mask.band_edges(geometry).detach()
    r_count = edges.shape[1] - 1
    factors = _separable_weight(geometry, optics, pitch)
    hg = _HeightGrid.build(h, geometry)
    off, width = _shift_and_blur(geometry, hg.h, optics.blur)
    films = _films(optics)
    # Per height node: y-weights v_q(y) beta_{j,r}(y) (K, 4 F R Q, ny) and x-factors u_q(x)
    # (K, 4, Q, nx); y, x are own-local (m - q_k), film j's bands sit at offset q_j - q_k.
    yl = g[None, None, :] + off[:, :, 1, None]  # (K, 4, ny) own-local y of the grid rows
    xl = g[None, None, :] + off[:, :, 0, None]
    v = factors.v(yl)  # (K, 4, Q, ny)
    u = factors.u(xl)  # (K, 4, Q, nx)
    if films > 1:
        dq = _film_offsets(geometry, g.device)  # (4, 4, 2): q_k - q_j
        yf = yl[:, :, None, :] + dq[None, :, :, 1, None]  # (K, 4, 4, ny) film-j-local y
        wk = None if width is None else width[:, None]
        beta = _band_weights_y(yf, edges, wk)  # (K, 4, 4, R, ny)
        eye = torch.eye(4, dtype=beta.dtype, device=beta.device)
        beta = beta * (eye + optics.crosstalk * (1 - eye))[None, :, :, None, None]
        beta = beta.reshape(-1, 4, films * r_count, ng)
        vis_w = _visibility_blur(geometry, optics, pitch, hg.h)[:, None]  # (K, 1)
        q = geometry.photodiode_xy_m
        vis_y = torch.stack(
            [
                _shield_visibility(yl[:, k], float(q[k, 1]), geometry, optics, vis_w)
                for k in range(4)
            ],
            1,
        )
        vis_x = torch.stack(
            [
                _shield_visibility(xl[:, k], float(q[k, 0]), geometry, optics, vis_w)
                for k in range(4)
            ],
            1,
        )
        v = v * vis_y[:, :, None]
        u = u * vis_x[:, :, None]
    else:
        beta = _band_weights_y(yl, edges, width)  # (K, 4, R, ny)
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
            sc = (f + p[..., 4]) / f  # (B, t)
            samp = _sample_grid(raster, g, g, sc, p[..., 3], centres[:, sl], grid_buf)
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
            bt = sc.numel()
            lhs = hg.lerp(cyq, sl).reshape(bt, -1, ng)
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


def _film_offsets(geometry: SensorGeometry, device) -> torch.Tensor:
    """(4, 4, 2) q_k - q_j: film j's centre in photodiode k's own-local frame is -(q_k - q_j)."""
    q = torch.as_tensor(geometry.photodiode_xy_m, device=device)
    return q[:, None, :] - q[None, :, :]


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
    table = _ProfileTable(mask, geometry, optics.profile_samples, pad)
    hg = _HeightGrid.build(prepared.h_m.to(torch.float64), geometry)
    off, width = _shift_and_blur(geometry, hg.h, prepared.blur)
    xl = prepared.grid_x[None, None, :] + off[:, :, 0, None]  # (K, 4, Nx) own-local
    if prepared.films > 1:
        dq = _film_offsets(geometry, xl.device)[..., 0]  # (4, 4)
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


# ---------------------------------------------------------------------- electronics


def _noise(draw, like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Noise shaped like ``like``, drawn where the generator lives (a CPU generator gives the
    same noise whatever device the signals are on), then moved to the signals."""
    dev = generator.device if generator is not None else like.device
    return draw(like.shape, generator=generator, dtype=like.dtype, device=dev).to(like.device)


def apply_electronics(
    optical: torch.Tensor, el: Electronics, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Volts from optical signals: gain, read noise, quantisation noise, leaky saturation."""
    v = optical * el.gain_v
    if not el.enabled:
        return v
    if el.read_noise and el.read_noise_v > 0:
        v = v + el.read_noise_v * _noise(torch.randn, v, generator)
    if el.quantisation:
        # uniform quantisation noise of one LSB (differentiable stand-in for rounding)
        v = v + el.lsb_v * (_noise(torch.rand, v, generator) - 0.5)
    if el.saturation:
        fs = el.full_scale_v
        v = torch.where(v > fs, fs + el.leaky_slope * (v - fs), v)
    return v


# --------------------------------------------------------------------------- public API


PATHS = ("fast", "reference")


def simulate(
    poses,
    ground,
    mask: Mask,
    geometry: SensorGeometry | None = None,
    *,
    optics: OpticsSettings = OpticsSettings(),
    electronics: Electronics = Electronics(),
    illumination: Illumination = Illumination(),
    path: str = "fast",
    generator: torch.Generator | None = None,
) -> SimulationResult:
    """Detector signals for poses (t, x, y, yaw, h) over a ground, through a mask.

    Args:
        poses: (T, 5) or (B, T, 5) tensor/array, or a :class:`Trajectory`.
        ground: a Texture/TileMosaic, or one per window.
        mask: the film masks; gradients flow to its parameters.
        geometry: sensor geometry (default: :class:`SensorGeometry`).
        path: ``"fast"`` or ``"reference"``.
        generator: RNG for the electronics noise.
    """
    geometry = geometry or SensorGeometry()
    if path not in PATHS:
        raise SettingsError(f"path must be one of {PATHS}, got {path!r}")
    p = _as_poses(poses, mask.device)
    if path == "reference":
        grounds = _grounds(ground, p.shape[0])
        optical = _reference(p, grounds, mask, geometry, optics, illumination)
    else:
        prep = prepare(p, ground, mask, geometry, optics, illumination)
        optical = signals_from_prepared(prep, mask, optics)
    return finish(optical, p[..., 0], electronics, generator)


def finish(
    optical: torch.Tensor,
    t_s: torch.Tensor,
    electronics: Electronics = Electronics(),
    generator: torch.Generator | None = None,
) -> SimulationResult:
    """Electronics and differential signals for optical signals (B, T, 4)."""
    v = apply_electronics(optical, electronics, generator)
    return SimulationResult(t_s, optical, v, v[..., 0] - v[..., 1], v[..., 2] - v[..., 3])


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
    if _films(optics) == 1:
        dw = _detector_weight(xx, yy, geometry.mask_distance_m, px * px, optics)
        return albedo * torch.einsum("kij,ij->k", img, dw)
    q = geometry.photodiode_xy_m
    vis_w = _visibility_blur(geometry, optics, px, geometry.h_nom_m)
    out = []
    for k in range(4):
        tot = 0.0
        for j in range(4):
            lx, ly = q[j, 0] - q[k, 0] + xx, q[j, 1] - q[k, 1] + yy
            dw = _detector_weight(lx, ly, geometry.mask_distance_m, px * px, optics)
            dw = dw * _shield_visibility(lx, float(q[k, 0]), geometry, optics, vis_w)
            dw = dw * _shield_visibility(ly, float(q[k, 1]), geometry, optics, vis_w)
            tot = tot + (1.0 if j == k else optics.crosstalk) * (img[j] * dw).sum()
        out.append(tot)
    return albedo * torch.stack(out)


# ------------------------------------------------------------ weight-map primitives
# The pieces both paths are made of, for code that builds a detector's weight map over the
# ground itself (scenes.calibrate's per-texel model): the same functions, public names.
detector_weight = _detector_weight  # D(theta) Omega at mask points relative to a photodiode
band_weights_y = _band_weights_y  # box-blurred band indicators along y
BlurredProfiles = _ProfileTable  # exactly box-blurred band profiles along x
shield_visibility = _shield_visibility  # one axis of the shield's visibility
visibility_blur = _visibility_blur  # the width over which the shield's edge fades
