"""The calibration file: fitted detector and illumination parameters of the analytic simulator.

``mvio calibrate`` (``scenes.calibration``) fits the simulator against rendered irradiance and
writes ``calibration.toml``; this module only reads, validates and applies it (optics never
imports scenes). Without a file the simulator runs on its documented defaults
(:class:`~optics.settings.OpticsSettings`, :class:`~optics.electronics.Electronics`,
:class:`~optics.illumination.Illumination`, :class:`~optics.geometry.SensorGeometry`).

Layout (SI units everywhere; see docs/calibration.md)::

    [calibration]
    format = 1
    source = "mvio calibrate --scale small"
    h_nom_m = 0.06                       # geometry the fit was made for

    [optics]
    directional_exponent = 1.01          # n in D = cos^n(theta)
    directional_exponent_stderr = 0.01
    photodiode_side_m = 0.00089          # effective side a: blur box a h / (f + h)
    photodiode_side_m_stderr = 1e-5
    fast_resolution = 128                # optional: the fast path's grid it was validated at

    [lights.led]                         # one table per light the fit saw
    reference_irradiance_w_m2 = 31.0     # E_ref: relative illumination 1 means E_ref W/m^2
    reference_irradiance_w_m2_stderr = 0.1
    volts_per_w_m2 = 1.0                 # front-end gain: volts per W/m^2 of irradiance
    ambient = 0.0                        # optics.Illumination fields (relative)
    led_irradiance = 1.0
    led_xy_m = [0.06, 0.0]
    led_height_above_mask_m = -0.0386
    led_exponent = 1.0
    led_tilt_rad = 1.047                 # axis from straight down, towards led_azimuth_rad
    led_azimuth_rad = 3.1416
    led_size_m = 0.003                   # emitting square (0: a point)
    shadow_half_side_m = 0.0             # daylight: the housing box that shades the sky
    crosstalk = 1.0                      # OpticsSettings.crosstalk under this light's housing

    [crosstalk]                          # optional
    scale = 1.0                          # fitted weight of the geometric term, all lights
    scale_stderr = 0.01
    fraction = [0.17, 0.15, 0.16, 0.17]  # rendered share of each detector's light, neighbours
    shield_half_side_m = 0.045           # the shield the term was fitted with
    shield_depth_m = 0.045

    [metrics]                            # optional, informational numbers (any names)
    rel_rms_after_led = 0.012

Rendered irradiance is E_k = (E_ref / pi) s_k with s_k the simulator's optical signal under
the relative illumination, so the simulator's gain is
``gain_v = volts_per_w_m2 * reference_irradiance_w_m2 / pi`` (volts per unit optical signal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from .electronics import Electronics
from .geometry import SensorGeometry
from .illumination import Illumination
from .settings import OpticsSettings

CALIBRATION_FORMAT = 1
LIGHT_NAMES = ("ambient", "led", "daylight")
_UNIT_SUFFIXES = ("_mm", "_cm", "_um", "_mv", "_deg", "_kw_m2", "_mw")


class CalibrationError(ValueError):
    """An invalid calibration file or value (names the table, key and value)."""


def _num(where: str, key: str, v, lo=None, hi=None, *, lo_open=False, unit_hint: str = ""):
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise CalibrationError(f"{where}: {key} must be a finite number, got {v!r}")
    bad = (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi)
    if bad:
        rng = f"{'(' if lo_open else '['}{lo}, {hi}]"
        hint = f" ({unit_hint})" if unit_hint else ""
        raise CalibrationError(f"{where}: {key} = {v!r} is out of range {rng}{hint}")
    return float(v)


def _check_keys(where: str, table: dict, allowed: set[str]) -> None:
    if not isinstance(table, dict):
        raise CalibrationError(f"{where} must be a table, got {type(table).__name__}")
    for k in table:
        low = k.lower()
        for suf in _UNIT_SUFFIXES:
            if low.endswith(suf):
                raise CalibrationError(
                    f"{where}: key {k!r} has a non-SI unit suffix {suf!r}; calibration files "
                    "are SI (metres, volts, W/m^2, radians): rename it and convert the value"
                )
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise CalibrationError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


@dataclass(frozen=True)
class LightCalibration:
    """Fitted illumination and gain for one light (``ambient``, ``led`` or ``daylight``).

    Attributes:
        reference_irradiance_w_m2: ground irradiance that relative illumination 1 means, W/m^2,
            in (0, 1e6].
        volts_per_w_m2: front-end gain, volts per W/m^2 of photodiode irradiance, in (0, 1e6].
        illumination: the fitted :class:`~optics.illumination.Illumination` (relative units,
            metres, radians); in the file its fields sit flat in the light's table.
        crosstalk: :attr:`~optics.settings.OpticsSettings.crosstalk` under this light's
            housing (0: baffles, or not modelled), in [0, 2].
        stderr: standard errors of fitted fields (field name -> value), may be empty.
    """

    reference_irradiance_w_m2: float
    volts_per_w_m2: float = 1.0
    illumination: Illumination = Illumination()
    crosstalk: float = 0.0
    stderr: dict = field(default_factory=dict)

    def __post_init__(self):
        w = "LightCalibration"
        _num(w, "reference_irradiance_w_m2", self.reference_irradiance_w_m2, 0, 1e6, lo_open=True)
        _num(w, "volts_per_w_m2", self.volts_per_w_m2, 0, 1e6, lo_open=True)
        _num(w, "crosstalk", self.crosstalk, 0, 2)
        if not isinstance(self.illumination, Illumination):
            raise CalibrationError(
                f"{w}.illumination must be an Illumination, got {type(self.illumination).__name__}"
            )

    @property
    def gain_v(self) -> float:
        """Simulator gain: volts per unit optical signal (albedo x sr)."""
        return self.volts_per_w_m2 * self.reference_irradiance_w_m2 / math.pi


ILLUMINATION_KEYS = tuple(f.name for f in fields(Illumination))
_LIGHT_KEYS = {"reference_irradiance_w_m2", "volts_per_w_m2", "crosstalk", *ILLUMINATION_KEYS}
_STDERR_OK = {
    "reference_irradiance_w_m2",
    "led_xy_m",
    "led_height_above_mask_m",
    "led_exponent",
    "ambient",
}


@dataclass(frozen=True)
class Calibration:
    """A validated calibration (what ``calibration.toml`` holds).

    Attributes:
        directional_exponent: n of D = cos^n(theta), in [0, 20].
        photodiode_side_m: effective photodiode side (sets the blur), m, in (1e-6, 5e-3].
        lights: light name -> :class:`LightCalibration`.
        h_nom_m: nominal height of the geometry the fit was made for, m.
        crosstalk_scale, crosstalk_fraction: the fitted crosstalk weight (all lights
            together) and the rendered share of each detector's light through neighbours'
            films (findings; each light's own ``crosstalk`` is what is applied).
        shield_half_side_m, shield_depth_m: the light shield the crosstalk was fitted with
            (:class:`~optics.settings.OpticsSettings` fields), or None (its defaults).
        stderr: standard errors of the [optics] fields. metrics: informational numbers.
        source: free text (how it was made).
        fast_resolution: the fast path's ground-grid samples per mask width
            (``OpticsSettings.fast_resolution``) the calibration was validated at, integer
            in [8, 512], or None (files written before it was recorded: the settings' own).
    """

    directional_exponent: float = 1.0
    photodiode_side_m: float = 0.88e-3
    lights: dict = field(default_factory=dict)
    h_nom_m: float = 0.06
    crosstalk_scale: float | None = None
    crosstalk_fraction: tuple[float, ...] | None = None
    shield_half_side_m: float | None = None
    shield_depth_m: float | None = None
    stderr: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    source: str = ""
    fast_resolution: int | None = None

    def __post_init__(self):
        w = "Calibration"
        fr = self.fast_resolution
        if fr is not None and (
            isinstance(fr, bool) or not isinstance(fr, int) or not 8 <= fr <= 512
        ):
            raise CalibrationError(
                f"{w}.fast_resolution must be an integer in [8, 512] or absent, got {fr!r}"
            )
        _num(w, "directional_exponent", self.directional_exponent, 0, 20)
        mm = "metres expected: a value this large looks like millimetres"
        _num(w, "photodiode_side_m", self.photodiode_side_m, 1e-6, 5e-3, lo_open=True, unit_hint=mm)
        _num(w, "h_nom_m", self.h_nom_m, 0, 10, lo_open=True, unit_hint="metres")
        for name, lc in self.lights.items():
            if name not in LIGHT_NAMES:
                raise CalibrationError(f"unknown light {name!r}; lights are {LIGHT_NAMES}")
            if not isinstance(lc, LightCalibration):
                raise CalibrationError(f"light {name!r} must be a LightCalibration")
        if self.crosstalk_scale is not None:
            _num(w, "crosstalk.scale", self.crosstalk_scale, 0, 5)
        if self.shield_half_side_m is not None:
            _num(w, "crosstalk.shield_half_side_m", self.shield_half_side_m, 0, 1, lo_open=True)
        if self.shield_depth_m is not None:
            _num(w, "crosstalk.shield_depth_m", self.shield_depth_m, 0, 1)
        if self.crosstalk_fraction is not None:
            fr = tuple(self.crosstalk_fraction)
            if len(fr) != 4:
                raise CalibrationError(
                    f"crosstalk.fraction must have 4 values (detector order), got {len(fr)}"
                )
            for v in fr:
                _num(w, "crosstalk.fraction", v, 0, 1)
            object.__setattr__(self, "crosstalk_fraction", tuple(float(v) for v in fr))

    # ------------------------------------------------------------------ TOML
    def to_toml_dict(self) -> dict:
        opt = {
            "directional_exponent": float(self.directional_exponent),
            "photodiode_side_m": float(self.photodiode_side_m),
        }
        for k in ("directional_exponent", "photodiode_side_m"):
            if k in self.stderr:
                opt[f"{k}_stderr"] = float(self.stderr[k])
        if self.fast_resolution is not None:
            opt["fast_resolution"] = int(self.fast_resolution)
        d = {
            "calibration": {
                "format": CALIBRATION_FORMAT,
                "source": self.source,
                "h_nom_m": float(self.h_nom_m),
            },
            "optics": opt,
            "lights": {},
        }
        for name, lc in self.lights.items():
            t = {
                "reference_irradiance_w_m2": lc.reference_irradiance_w_m2,
                "volts_per_w_m2": lc.volts_per_w_m2,
                "crosstalk": lc.crosstalk,
            }
            for k in ILLUMINATION_KEYS:
                v = getattr(lc.illumination, k)
                t[k] = [float(x) for x in v] if k == "led_xy_m" else float(v)
            for k, v in lc.stderr.items():
                t[f"{k}_stderr"] = list(v) if isinstance(v, tuple | list) else v
            d["lights"][name] = t
        if any(
            v is not None
            for v in (
                self.crosstalk_scale,
                self.crosstalk_fraction,
                self.shield_half_side_m,
                self.shield_depth_m,
            )
        ):
            ct = {}
            for k in ("shield_half_side_m", "shield_depth_m"):
                if getattr(self, k) is not None:
                    ct[k] = float(getattr(self, k))
            if self.crosstalk_scale is not None:
                ct["scale"] = self.crosstalk_scale
                if "crosstalk_scale" in self.stderr:
                    ct["scale_stderr"] = float(self.stderr["crosstalk_scale"])
            if self.crosstalk_fraction is not None:
                ct["fraction"] = list(self.crosstalk_fraction)
            d["crosstalk"] = ct
        if self.metrics:
            d["metrics"] = dict(self.metrics)
        return d

    @classmethod
    def from_toml_dict(cls, data: dict, *, source: str = "<dict>") -> Calibration:
        _check_keys(source, data, {"calibration", "optics", "lights", "crosstalk", "metrics"})
        for req in ("calibration", "optics"):
            if req not in data:
                raise CalibrationError(f"{source}: missing [{req}] table")
        head = data["calibration"]
        _check_keys(f"{source} [calibration]", head, {"format", "source", "h_nom_m"})
        if head.get("format") != CALIBRATION_FORMAT:
            raise CalibrationError(
                f"{source} [calibration]: format must be {CALIBRATION_FORMAT}, "
                f"got {head.get('format')!r}"
            )
        opt = data["optics"]
        okeys = {"directional_exponent", "photodiode_side_m"}
        _check_keys(
            f"{source} [optics]", opt, okeys | {f"{k}_stderr" for k in okeys} | {"fast_resolution"}
        )
        for k in okeys:
            if k not in opt:
                raise CalibrationError(f"{source} [optics]: missing {k}")
        stderr = {}
        for k in okeys:
            if f"{k}_stderr" in opt:
                stderr[k] = _num(f"{source} [optics]", f"{k}_stderr", opt[f"{k}_stderr"], 0)
        lights = {}
        lt = data.get("lights", {})
        if not isinstance(lt, dict):
            raise CalibrationError(f"{source}: [lights] must be a table")
        for name, t in lt.items():
            where = f"{source} [lights.{name}]"
            if name not in LIGHT_NAMES:
                raise CalibrationError(f"{where}: unknown light {name!r}; lights: {LIGHT_NAMES}")
            _check_keys(where, t, _LIGHT_KEYS | {f"{k}_stderr" for k in _STDERR_OK})
            if "reference_irradiance_w_m2" not in t:
                raise CalibrationError(f"{where}: missing reference_irradiance_w_m2")
            kw = {}
            for k in _LIGHT_KEYS:
                if k not in t:
                    continue
                v = t[k]
                if k == "led_xy_m":
                    if not isinstance(v, list | tuple) or len(v) != 2:
                        raise CalibrationError(f"{where}: led_xy_m must be [x, y] in m, got {v!r}")
                    hint = "metres expected: a value this large looks like millimetres"
                    v = tuple(_num(where, "led_xy_m", x, -1, 1, unit_hint=hint) for x in v)
                elif k == "led_height_above_mask_m":
                    v = _num(where, k, v, -1, 10, unit_hint="metres")
                elif k == "led_exponent":
                    v = _num(where, k, v, 0, 50)
                elif k in ("ambient", "led_irradiance"):
                    v = _num(where, k, v, 0, 1e6)
                elif k == "led_tilt_rad":
                    v = _num(where, k, v, 0, math.pi / 2, unit_hint="radians")
                elif k == "led_azimuth_rad":
                    v = _num(where, k, v, -2 * math.pi, 2 * math.pi, unit_hint="radians")
                elif k in ("led_size_m", "shadow_half_side_m", "shadow_depth_m", "shadow_top_m"):
                    hint = "metres expected: a value this large looks like millimetres"
                    v = _num(where, k, v, 0, 0.05 if k == "led_size_m" else 1, unit_hint=hint)
                elif k == "crosstalk":
                    v = _num(where, k, v, 0, 2)
                else:
                    v = _num(where, k, v, 0, 1e6, lo_open=True)
                kw[k] = v
            se = {}
            for k in _STDERR_OK:
                if f"{k}_stderr" in t:
                    v = t[f"{k}_stderr"]
                    if isinstance(v, list):
                        se[k] = tuple(_num(where, f"{k}_stderr", x, 0) for x in v)
                    else:
                        se[k] = _num(where, f"{k}_stderr", v, 0)
            own = {k: kw.pop(k) for k in list(kw) if k not in ILLUMINATION_KEYS}
            try:
                lights[name] = LightCalibration(**own, illumination=Illumination(**kw), stderr=se)
            except ValueError as e:  # SettingsError of Illumination, or CalibrationError
                raise CalibrationError(f"{where}: {e}") from e
        ct = data.get("crosstalk", {})
        _check_keys(
            f"{source} [crosstalk]",
            ct,
            {"scale", "scale_stderr", "fraction", "shield_half_side_m", "shield_depth_m"},
        )
        met = data.get("metrics", {})
        if not isinstance(met, dict):
            raise CalibrationError(f"{source}: [metrics] must be a table")
        for k, v in met.items():
            _num(f"{source} [metrics]", k, v)
        if "scale_stderr" in ct:
            stderr["crosstalk_scale"] = _num(
                f"{source} [crosstalk]", "scale_stderr", ct["scale_stderr"], 0
            )
        try:
            return cls(
                directional_exponent=opt["directional_exponent"],
                photodiode_side_m=opt["photodiode_side_m"],
                lights=lights,
                h_nom_m=head.get("h_nom_m", 0.06),
                crosstalk_scale=ct.get("scale"),
                crosstalk_fraction=ct.get("fraction"),
                shield_half_side_m=ct.get("shield_half_side_m"),
                shield_depth_m=ct.get("shield_depth_m"),
                stderr=stderr,
                metrics={k: float(v) for k, v in met.items()},
                source=str(head.get("source", "")),
                fast_resolution=opt.get("fast_resolution"),
            )
        except CalibrationError as e:
            raise CalibrationError(f"{source}: {e}") from e

    def save(self, path: str | Path) -> Path:
        from common.io import atomic_write_text, dumps_toml

        return atomic_write_text(path, dumps_toml(self.to_toml_dict()))

    def replace(self, **kw) -> Calibration:
        return replace(self, **kw)


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate ``calibration.toml`` (errors name the file, table, key and value)."""
    from common.io import load_toml

    path = Path(path)
    data = load_toml(path, "calibration file", CalibrationError)
    return Calibration.from_toml_dict(data, source=str(path))


def apply_calibration(
    calibration: Calibration | str | Path | None,
    light: str,
    *,
    optics: OpticsSettings | None = None,
    electronics: Electronics | None = None,
) -> tuple[OpticsSettings, Electronics, Illumination]:
    """(OpticsSettings, Electronics, Illumination) for ``light`` from a calibration.

    The directional exponent replaces ``optics.directional_exponent``, the light's
    crosstalk weight (with the calibration's shield) ``optics.crosstalk``, and the fast
    path's grid the calibration was validated at (when recorded)
    ``optics.fast_resolution``; the light's gain
    (``volts_per_w_m2 * E_ref / pi``) replaces ``electronics.gain_v``; the illumination is the
    light's fitted one. Everything else is kept. ``None`` returns the inputs and the default
    :class:`Illumination` (the documented defaults). The effective photodiode side (blur) is a
    geometry field: use :func:`calibrated_geometry`.
    """
    optics = optics or OpticsSettings()
    electronics = electronics or Electronics()
    if calibration is None:
        return optics, electronics, Illumination()
    if not isinstance(calibration, Calibration):
        calibration = load_calibration(calibration)
    if light not in calibration.lights:
        raise CalibrationError(
            f"calibration has no light {light!r}; it has {sorted(calibration.lights)}"
        )
    lc = calibration.lights[light]
    shield = {
        k: getattr(calibration, k)
        for k in ("shield_half_side_m", "shield_depth_m", "fast_resolution")
        if getattr(calibration, k) is not None
    }
    opt = replace(
        optics,
        directional_exponent=calibration.directional_exponent,
        crosstalk=lc.crosstalk,
        **shield,
    )
    el = replace(electronics, gain_v=lc.gain_v)
    return opt, el, lc.illumination


def calibrated_geometry(
    calibration: Calibration | str | Path | None, geometry: SensorGeometry | None = None
) -> SensorGeometry:
    """``geometry`` with the calibrated effective photodiode side (the blur width)."""
    geometry = geometry or SensorGeometry()
    if calibration is None:
        return geometry
    if not isinstance(calibration, Calibration):
        calibration = load_calibration(calibration)
    return geometry.replace(photodiode_side_m=calibration.photodiode_side_m)
