"""Sensor geometry: the 2x2 photodiode array, its film masks and their projection to the ground.

Frames and conventions (see docs/conventions.md):

* sensor frame: origin at the centre of the photodiode array, x forward (direction of
  motion, across the mask stripes), y left, z up; the sensor looks down (-z);
* the mask plane lies ``mask_distance_m`` (f) below the photodiodes; the ground lies h below
  the mask plane, so the photodiodes are ``h + f`` above the ground;
* detector order everywhere: ``cos+, cos-, sin+, sin-``; the cosine pair at x = -d/2, the sine
  pair at x = +d/2; ``+`` at y = +d/2, ``-`` at y = -d/2.

All lengths are metres. The geometry is the single source of truth: ``scenes`` builds its
Mitsuba rig from it and ``mask_fab`` prints from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DETECTOR_NAMES: tuple[str, str, str, str] = ("cos+", "cos-", "sin+", "sin-")
"""Detector order used by every array, file and plot in the project."""


class GeometryError(ValueError):
    """An invalid sensor geometry (names the field and value)."""


def _require_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise GeometryError(
            f"SensorGeometry.{name} must be a positive finite number, got {value!r}"
        )


@dataclass(frozen=True)
class SensorGeometry:
    """Geometry of the four-photodiode sensor (SI units).

    Attributes:
        pitch_m: centre-to-centre distance d of the photodiodes on the 2x2 grid, m (> 0;
            paper: 0.019).
        photodiode_side_m: side a of each square photodiode's active area, m (> 0;
            Hamamatsu S9119-01: 0.88e-3). Sets the blur of the mask seen from the ground.
        mask_side_m: side W of each square film mask, m (> 0; paper: 0.016).
        mask_distance_m: distance f from the photodiode plane down to the mask plane, m (> 0;
            paper: 0.0114).
        h_nom_m: nominal height of the mask plane above the ground, m (> 0; robot: 0.06,
            paper's simulation studies: 0.20). The masks are aligned for this height.
        mount_offset_m: position of the sensor centre ahead (+) or behind (-) the robot's
            rotation centre along the robot's longitudinal axis, m (any finite value).
        gate_to_shared: mask outside the ground region that all four detectors share at
            h_nom is set to the minimum transmittance (docs/conventions.md; on by default).
    """

    pitch_m: float = 0.019
    photodiode_side_m: float = 0.88e-3
    mask_side_m: float = 0.016
    mask_distance_m: float = 0.0114
    h_nom_m: float = 0.06
    mount_offset_m: float = 0.0
    gate_to_shared: bool = True

    def __post_init__(self) -> None:
        for name in ("pitch_m", "photodiode_side_m", "mask_side_m", "mask_distance_m", "h_nom_m"):
            _require_positive(name, getattr(self, name))
        if not math.isfinite(self.mount_offset_m):
            raise GeometryError(
                f"SensorGeometry.mount_offset_m must be finite, got {self.mount_offset_m!r}"
            )
        if self.photodiode_side_m >= self.pitch_m:
            raise GeometryError(
                "SensorGeometry.photodiode_side_m must be smaller than pitch_m "
                f"(photodiodes overlap): {self.photodiode_side_m!r} >= {self.pitch_m!r}"
            )
        # The four views share ground at h only if the footprint half-width exceeds d/2.
        # At h_nom the shared half-width is W/2 * (f+h)/f - d/2 (see shared_half_width_m).
        if self.shared_half_width_m(self.h_nom_m) <= 0:
            raise GeometryError(
                "the four detector views share no ground at h_nom: need "
                f"mask_side_m/2*(f+h_nom)/f > pitch_m/2, got mask_side_m={self.mask_side_m!r}, "
                f"mask_distance_m={self.mask_distance_m!r}, h_nom_m={self.h_nom_m!r}, "
                f"pitch_m={self.pitch_m!r}"
            )

    # ------------------------------------------------------------------ layout
    @property
    def photodiode_xy_m(self) -> np.ndarray:
        """(4, 2) photodiode centres in the sensor frame, in detector order."""
        h = self.pitch_m / 2
        return np.array([[-h, +h], [-h, -h], [+h, +h], [+h, -h]], dtype=np.float64)

    @property
    def mask_centre_xy_m(self) -> np.ndarray:
        """(4, 2) centres of the W x W mask squares (directly below each photodiode)."""
        return self.photodiode_xy_m

    @property
    def pattern_centre_xy_m(self) -> np.ndarray:
        """(4, 2) Gabor pattern centres c_k = p_k * h_nom / (f + h_nom) in the mask plane.

        The ray from each photodiode centre through its pattern centre hits the ground point
        below the array centre at h_nom, so the four projected patterns coincide there.
        """
        f, h = self.mask_distance_m, self.h_nom_m
        return self.photodiode_xy_m * (h / (f + h))

    @property
    def pattern_offset_m(self) -> np.ndarray:
        """(4, 2) pattern centre minus mask-square centre, -p_k * f / (f + h_nom)."""
        return self.pattern_centre_xy_m - self.mask_centre_xy_m

    @property
    def fov_rad(self) -> float:
        """Full field of view of one detector through its mask, 2 atan(W / 2f) (about 70 deg)."""
        return 2.0 * math.atan(self.mask_side_m / (2.0 * self.mask_distance_m))

    # -------------------------------------------------------------- projection
    def check_height(self, h_m) -> None:
        """Raise a GeometryError if any height is not a positive finite number."""
        arr = np.asarray(h_m, dtype=np.float64)
        bad = ~np.isfinite(arr) | (arr <= 0)
        if np.any(bad):
            raise GeometryError(
                f"height h must be positive and finite, got {arr[bad].ravel()[0]!r} "
                f"({int(bad.sum())} bad value(s))"
            )

    def magnification(self, h_m: float) -> float:
        """Mask-plane to ground magnification (f + h) / f."""
        self.check_height(h_m)
        return (self.mask_distance_m + h_m) / self.mask_distance_m

    def mask_to_ground(self, mask_xy_m, detector: int, h_m: float) -> np.ndarray:
        """Ground point hit by the ray from photodiode ``detector``'s centre through mask points.

        g = q + (m - q) (f + h) / f, in the sensor frame (x, y), for mask points m (..., 2).
        """
        q = self.photodiode_xy_m[detector]
        return q + (np.asarray(mask_xy_m, dtype=np.float64) - q) * self.magnification(h_m)

    def ground_to_mask(self, ground_xy_m, detector: int, h_m: float) -> np.ndarray:
        """Inverse of :meth:`mask_to_ground`: m = q + (g - q) f / (f + h)."""
        q = self.photodiode_xy_m[detector]
        return q + (np.asarray(ground_xy_m, dtype=np.float64) - q) / self.magnification(h_m)

    def footprint_half_width_m(self, h_m: float) -> float:
        """Half-width of one detector's ground footprint (its mask square projected), m."""
        return 0.5 * self.mask_side_m * self.magnification(h_m)

    def shared_half_width_m(self, h_m: float) -> float:
        """Half-width of the square ground region all four footprints share at height h, m.

        The footprints are squares of half-width W/2 (f+h)/f centred below each photodiode;
        their intersection is centred below the array centre. Non-positive means no overlap.
        """
        f = self.mask_distance_m
        return 0.5 * self.mask_side_m * (f + h_m) / f - 0.5 * self.pitch_m

    def pattern_centre_on_ground_m(self, h_m: float) -> np.ndarray:
        """(4, 2) ground points of the four pattern centres at height h (sensor frame).

        At h_nom they all coincide at (0, 0); elsewhere they separate by the parallax
        p_k (h_nom - h) / (f + h_nom) (arXiv 2605.19990, "Height Dependency").
        """
        self.check_height(h_m)
        f = self.mask_distance_m
        return self.photodiode_xy_m * ((self.h_nom_m - h_m) / (f + self.h_nom_m))

    def parallax_x_m(self, h_m: float) -> float:
        """Ground displacement along x of the sine pattern relative to the cosine pattern, m."""
        c = self.pattern_centre_on_ground_m(h_m)
        return float(c[2, 0] - c[0, 0])

    def ground_frequency_cpm(self, xi0_cycles_per_mask: float, h_m: float) -> float:
        """Spatial frequency on the ground (cycles/m) of a mask with xi0 cycles per width W."""
        return xi0_cycles_per_mask / (self.mask_side_m * self.magnification(h_m))

    def blur_width_mask_m(self, h_m):
        """Width of the box by which the photodiode area blurs the mask: a h / (f + h), m."""
        self.check_height(h_m)
        return self.photodiode_side_m * np.asarray(h_m) / (self.mask_distance_m + np.asarray(h_m))

    # ------------------------------------------------------------------ gating
    def gate_half_width_m(self) -> float:
        """Half-width of the gate window around each pattern centre in the mask plane, m.

        The shared ground square at h_nom, projected back into mask k's plane, is a square
        centred on c_k of half-width W/2 - (d/2) f / (f + h_nom). Without gating the whole
        mask square is open.
        """
        f, h = self.mask_distance_m, self.h_nom_m
        return 0.5 * self.mask_side_m - 0.5 * self.pitch_m * f / (f + h)

    def mask_local_to_u(self, x_local_m, detector: int):
        """Pattern coordinate u = 2 pi (x - c_k) / W for x measured from the mask-square centre."""
        off = self.pattern_offset_m[detector, 0]
        return 2.0 * math.pi * (np.asarray(x_local_m) - off) / self.mask_side_m

    # ----------------------------------------------------------------- helpers
    def replace(self, **changes) -> SensorGeometry:
        """A copy with some fields changed (validated)."""
        kw = {k: getattr(self, k) for k in self.field_names()}
        kw.update(changes)
        return SensorGeometry(**kw)

    @staticmethod
    def field_names() -> tuple[str, ...]:
        return (
            "pitch_m",
            "photodiode_side_m",
            "mask_side_m",
            "mask_distance_m",
            "h_nom_m",
            "mount_offset_m",
            "gate_to_shared",
        )

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.field_names()}

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "geometry") -> SensorGeometry:
        unknown = sorted(set(d) - set(cls.field_names()))
        if unknown:
            raise GeometryError(
                f"{source}: unknown geometry key(s) {unknown}; allowed: {list(cls.field_names())}"
            )
        return cls(**d)


def robot_geometry() -> SensorGeometry:
    """The paper's robot prototype: h_nom = 6 cm."""
    return SensorGeometry(h_nom_m=0.06)


def paper_sim_geometry() -> SensorGeometry:
    """The paper's simulation studies: h_nom = 20 cm."""
    return SensorGeometry(h_nom_m=0.20)
