r"""The analytic, differentiable simulator of the four detector signals.

For detector k at time t (docs/conventions.md; arXiv 2605.19990, Sec. IV-A):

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

Two paths, one interface (:func:`simulate`): ``reference`` (:mod:`optics.reference`, exactly
the formula: an N x N bilinear view per detector, box-blurred, times D Omega M, summed) and
``fast`` (:mod:`optics.fast`, the same integral reorganised into mask-independent column
profiles, :func:`prepare`, and a contraction with the blurred mask profiles,
:func:`signals_from_prepared`). They agree within the tolerance stated in
tests/optics/test_simulator_paths.py.

The stages live in their own modules, each with a public kernel API; this module composes
them and re-exports their public names (``from optics.simulator import ...`` keeps working):

* :mod:`optics.settings`: :class:`OpticsSettings`, :class:`SettingsError`;
* :mod:`optics.illumination`: :class:`Illumination` (the one LED field and sky shading);
* :mod:`optics.sampling`: poses, ground rasters, bilinear views;
* :mod:`optics.weights`: detector weight kernels (D Omega, blurred band profiles and
  indicators, shield visibility), :func:`uniform_ground_signal`;
* :mod:`optics.reference`, :mod:`optics.fast`: the two paths;
* :mod:`optics.electronics`: :class:`Electronics`, :func:`apply_electronics`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .electronics import (
    PUBLISHED_GAIN_V,
    Electronics,
    apply_electronics,
    centre_pixel_solid_angle_sr,
)
from .fast import HeightGrid, PreparedViews, prepare, signals_from_prepared
from .geometry import SensorGeometry
from .illumination import Illumination, polygon_form_factor, sky_view_fraction
from .masks import Mask
from .reference import reference_signals
from .sampling import as_poses, ground_list, sensor_origin_world
from .settings import (
    MIN_FAST_RESOLUTION,
    MIN_SAMPLES_PER_CYCLE,
    REFUSED_SAMPLES_PER_CYCLE,
    OpticsSettings,
    SamplingWarning,
    SettingsError,
    check_fast_sampling,
    film_count,
)
from .terrain import as_attitude
from .weights import (
    BlurredProfiles,
    band_weights_y,
    detector_weight,
    shield_visibility,
    uniform_ground_signal,
    visibility_blur,
)

__all__ = [
    "MIN_FAST_RESOLUTION",
    "MIN_SAMPLES_PER_CYCLE",
    "PATHS",
    "PUBLISHED_GAIN_V",
    "REFUSED_SAMPLES_PER_CYCLE",
    "SamplingWarning",
    "centre_pixel_solid_angle_sr",
    "check_fast_sampling",
    "BlurredProfiles",
    "Electronics",
    "HeightGrid",
    "Illumination",
    "OpticsSettings",
    "PreparedViews",
    "SettingsError",
    "SimulationResult",
    "apply_electronics",
    "band_weights_y",
    "detector_weight",
    "film_count",
    "finish",
    "polygon_form_factor",
    "prepare",
    "sensor_origin_world",
    "shield_visibility",
    "signals_from_prepared",
    "simulate",
    "sky_view_fraction",
    "uniform_ground_signal",
    "visibility_blur",
]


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
        """One window as the signals-NPZ dict of docs/conventions.md."""
        return {
            "t": self.t_s[index].detach().cpu().numpy().astype(np.float64),
            "detectors": self.detectors_v[index].detach().cpu().numpy().astype(np.float64),
            "s_cos": self.s_cos[index].detach().cpu().numpy().astype(np.float64),
            "s_sin": self.s_sin[index].detach().cpu().numpy().astype(np.float64),
            "optical": self.optical[index].detach().cpu().numpy().astype(np.float64),
        }


PATHS = ("fast", "reference")


#: time steps per terrain chunk of :func:`simulate` (1 s at 1 kHz: a raster of ~0.5 x 0.5 m)
TERRAIN_CHUNK_STEPS = 1000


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
    terrain=None,
    attitude=None,
    terrain_model: str = "rays",
) -> SimulationResult:
    """Detector signals for poses (t, x, y, yaw, h) over a ground, through a mask.

    Args:
        poses: (T, 5) or (B, T, 5) tensor/array, or a :class:`Trajectory`.
        ground: a Texture/TileMosaic, or one per window.
        mask: the film masks; gradients flow to its parameters.
        geometry: sensor geometry (default: :class:`SensorGeometry`).
        path: ``"fast"`` or ``"reference"``.
        generator: RNG for the electronics noise.
        terrain: the ground's shape, a :class:`optics.terrain.HeightField` (or one per
            window); None: the plane z = 0. Poses' h is then above the datum z = 0.
        attitude: (T, 2) or (B, T, 2) chassis (pitch_rad, roll_rad), R = Rz(yaw) Ry(pitch)
            Rx(roll) about the mask plane's centre (pitch > 0: nose down; roll > 0: left side
            up); None: level.
        terrain_model: fast path only: ``rays`` (every ray cast onto the height field,
            as the reference path always does) or ``plane`` (each detector's rays meet the
            tangent plane of the ground below it: long-wavelength fields only).
    """
    geometry = geometry or SensorGeometry()
    if path not in PATHS:
        raise SettingsError(f"path must be one of {PATHS}, got {path!r}")
    p = as_poses(poses, mask.device)

    def optical_of(p, attitude):
        if path == "reference":
            grounds = ground_list(ground, p.shape[0])
            return reference_signals(
                p, grounds, mask, geometry, optics, illumination, terrain, attitude
            )
        prep = prepare(
            p, ground, mask, geometry, optics, illumination, terrain, attitude, terrain_model
        )
        return signals_from_prepared(prep, mask, optics)

    if terrain is None or p.shape[1] <= TERRAIN_CHUNK_STEPS:
        optical = optical_of(p, attitude)
    else:
        # every time step's optics is independent of the others, so a long run is cut into
        # chunks whose terrain rasters (the bounding box of their path) stay small
        att = as_attitude(attitude, tuple(p.shape[:2]), p.device)
        optical = torch.cat(
            [
                optical_of(p[:, i : i + TERRAIN_CHUNK_STEPS], att[:, i : i + TERRAIN_CHUNK_STEPS])
                for i in range(0, p.shape[1], TERRAIN_CHUNK_STEPS)
            ],
            dim=1,
        )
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
