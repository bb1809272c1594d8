"""Ground illumination: ambient daylight shaded by the housing, and the LED's field.

This is the one model of the light on the ground that every package uses (the simulator's
two paths, ``scenes.calibrate``'s weight maps). Conventions (sensor frame, docs/conventions.md: x
forward, y left, z up, ground at z = -(h + f) below the photodiode plane, mask plane h above
the ground): the LED's axis is :func:`led_axis` of its tilt and azimuth, the azimuth
counter-clockwise from +x of the direction the axis *leans towards* (its emission lobe's
centre hits the ground on that side of the LED). ``scenes.config.Led`` uses the same
function, so the rendered LED and this model's LED are one object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .geometry import SensorGeometry
from .settings import SettingsError, check_range


def led_axis(tilt_rad: float, azimuth_rad: float) -> np.ndarray:
    """(3,) unit emission axis, sensor frame: tilted ``tilt_rad`` from straight down (-z)
    towards the azimuth ``azimuth_rad`` (counter-clockwise from +x):
    (sin t cos az, sin t sin az, -cos t)."""
    st, ct = math.sin(tilt_rad), math.cos(tilt_rad)
    return np.array([st * math.cos(azimuth_rad), st * math.sin(azimuth_rad), -ct])


def led_tilt_azimuth(axis) -> tuple[float, float]:
    """The inverse of :func:`led_axis`: (tilt in [0, pi], azimuth in (-pi, pi]) of an axis
    (azimuth 0 for a vertical axis)."""
    ax, ay, az = (float(v) for v in axis)
    rho = math.hypot(ax, ay)
    return math.atan2(rho, -az), (math.atan2(ay, ax) if rho > 0 else 0.0)


def led_face_axes(axis) -> tuple[np.ndarray, np.ndarray]:
    """Unit in-plane axes (e1, e2) of a square emitter facing ``axis``: e1 = axis x z (or
    axis x x for a near-vertical axis), e2 = axis x e1."""
    axis = np.asarray(axis, dtype=np.float64)
    ref = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(axis, ref)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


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
      (``led_xy_m``, ``led_height_above_mask_m``), its axis :func:`led_axis` tilted
      ``led_tilt_rad`` from straight down towards azimuth ``led_azimuth_rad``, radiant intensity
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
        led_azimuth_rad: sensor-frame direction the axis leans towards, counter-clockwise
            from +x (0: towards +x, pi: towards -x), in [-100, 100].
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
        check_range(n, "ambient", self.ambient, 0, None)
        check_range(n, "led_irradiance", self.led_irradiance, 0, None)
        check_range(n, "led_exponent", self.led_exponent, 0, 50)
        check_range(n, "led_height_above_mask_m", self.led_height_above_mask_m, -1, 10)
        check_range(n, "led_tilt_rad", self.led_tilt_rad, 0, math.pi / 2)
        check_range(n, "led_azimuth_rad", self.led_azimuth_rad, -100, 100)
        check_range(n, "led_size_m", self.led_size_m, 0, 0.05)
        check_range(n, "shadow_half_side_m", self.shadow_half_side_m, 0, 1)
        check_range(n, "shadow_depth_m", self.shadow_depth_m, 0, 1)
        check_range(n, "shadow_top_m", self.shadow_top_m, 0, 1)
        if len(self.led_xy_m) != 2:
            raise SettingsError(f"Illumination.led_xy_m must be (x, y), got {self.led_xy_m!r}")
        if self.ambient == 0 and self.led_irradiance == 0:
            raise SettingsError("Illumination: ambient and led_irradiance are both 0 (no light)")

    @property
    def uniform(self) -> bool:
        return self.led_irradiance == 0.0 and self.shadow_half_side_m == 0.0

    def led_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, 3) emitting points relative to (led_xy, mask plane), m, and the (3,) axis.

        The face's in-plane axes are :func:`led_face_axes` (the scenes' LED frame too).
        """
        axis = led_axis(self.led_tilt_rad, self.led_azimuth_rad)
        c = np.array([self.led_xy_m[0], self.led_xy_m[1], self.led_height_above_mask_m])
        if self.led_size_m == 0:
            return c[None], axis
        e1, e2 = led_face_axes(axis)
        half = 0.5 * self.led_size_m
        # midpoints of 3 x 3 sub-squares
        pts = [c + half * (a * e1 + b * e2) for a in (-2 / 3, 0, 2 / 3) for b in (-2 / 3, 0, 2 / 3)]
        return np.array(pts), axis

    def led_field(self, gx, gy, h, h_nom: float) -> torch.Tensor:
        """The LED's relative irradiance at sensor-frame ground points (mask plane h up).

        Per emitting point: E = I0 cos^m(beta) cos(theta_g) / r^2, beta the angle between the
        axis and the ray to the ground point, theta_g its incidence at the ground, r its
        length; I0 = led_irradiance z0^2 (z0 = h_nom + led_height_above_mask_m).
        """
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

    def led_field_at(self, p, n, h_nom: float) -> torch.Tensor:
        """The LED's relative irradiance at chassis-frame points p = (x, y, z) (z relative to
        the mask plane, negative below it) of a ground whose unit normal is n = (x, y, z)
        (the terrain's slope and the chassis attitude): the formula of :meth:`led_field`
        with cos(theta_g) = n . v / r. For p = (gx, gy, -h), n = (0, 0, 1) it is
        :meth:`led_field`."""
        pts, axis = self.led_points()
        m = self.led_exponent
        z0 = h_nom + self.led_height_above_mask_m
        out = torch.zeros_like(p[0])
        for ex, ey, ez in pts:
            vx, vy, vz = ex - p[0], ey - p[1], ez - p[2]  # ground point -> emitter
            r2 = vx * vx + vy * vy + vz * vz
            r = torch.sqrt(r2)
            cos_g = ((n[0] * vx + n[1] * vy + n[2] * vz) / r).clamp_min(0.0)
            cos_l = (-(axis[0] * vx + axis[1] * vy + axis[2] * vz) / r).clamp_min(0.0)
            lobe = cos_l**m if m != 1 else cos_l
            out = out + lobe * cos_g / r2
        return self.led_irradiance * z0 * z0 * out / len(pts)

    def irradiance_at(self, p, n, geometry: SensorGeometry) -> torch.Tensor:
        """Ground irradiance at chassis-frame points p with unit normals n (see
        :meth:`led_field_at`). The sky fraction is the housing box's (exact in the chassis
        frame) from a ground element facing the chassis's +z: the normal's tilt changes it
        at first order only through the box's small solid angle, and a tilt changes an
        azimuthally symmetric open sky's irradiance at second order (1 - O(slope^2))."""
        e = torch.full_like(p[0], self.ambient)
        if self.shadow_half_side_m > 0 and self.ambient > 0:
            e = e * self.sky_fraction(p[0], p[1], -p[2], geometry.mask_distance_m)
        if self.led_irradiance > 0:
            e = e + self.led_field_at(p, n, geometry.h_nom_m)
        return e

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


def polygon_form_factor(px, py, verts) -> torch.Tensor:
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
    blocked = polygon_form_factor(gx, gy, [(-a, -a, zb), (a, -a, zb), (a, a, zb), (-a, a, zb)])
    sides = (
        (gx > a, [(a, -a, zb), (a, a, zb), (a, a, zt), (a, -a, zt)]),
        (gx < -a, [(-a, -a, zb), (-a, a, zb), (-a, a, zt), (-a, -a, zt)]),
        (gy > a, [(-a, a, zb), (a, a, zb), (a, a, zt), (-a, a, zt)]),
        (gy < -a, [(-a, -a, zb), (a, -a, zb), (a, -a, zt), (-a, -a, zt)]),
    )
    for sel, verts in sides:
        if bool(sel.any()):
            blocked = blocked + torch.where(
                sel, polygon_form_factor(gx, gy, verts), torch.zeros_like(gx)
            )
    return (1.0 - blocked).clamp(0.0, 1.0)
