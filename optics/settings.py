"""Numerical and detector-model settings of the simulator, and their validation.

:class:`OpticsSettings` is shared by both paths (:mod:`optics.reference`, :mod:`optics.fast`);
every dataclass of the simulator validates its fields with :func:`check_range`, raising
:class:`SettingsError` that names the field and the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


class SettingsError(ValueError):
    """An invalid simulator setting (names the field and value)."""


def check_range(cls_name: str, name: str, value, lo=None, hi=None, *, lo_open=False, integer=False):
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
        check_range(n, "directional_exponent", self.directional_exponent, 0, 20)
        check_range(n, "view_resolution", self.view_resolution, 4, 1024, integer=True)
        check_range(n, "fast_resolution", self.fast_resolution, 8, 512, integer=True)
        check_range(n, "profile_samples", self.profile_samples, 256, 65536, integer=True)
        check_range(n, "time_chunk", self.time_chunk, 1, 100000, integer=True)
        check_range(n, "crosstalk", self.crosstalk, 0, 2)
        check_range(n, "shield_half_side_m", self.shield_half_side_m, 0, 1, lo_open=True)
        check_range(n, "shield_depth_m", self.shield_depth_m, 0, 1)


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


def film_count(opt: OpticsSettings) -> int:
    """Films each photodiode sees: 1, or all 4 with crosstalk."""
    return 4 if opt.crosstalk > 0 else 1
