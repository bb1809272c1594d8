"""Fabrication process profiles: what a printer can make, loaded from TOML.

A profile describes one way of making a mask film (see docs/mask_fab.md for the format):

* ``method = "grey"`` (inkjet): each region is printed with a grey level; a measured
  *transfer curve* maps the requested grey (0 = full ink, 1 = no ink) to the printed
  transmittance, and the artwork is pre-distorted with its inverse;
* ``method = "binary"`` (photoplotter film): every point is either clear (``t_clear``) or
  dark (``t_dark``); grey is made by pulse-width-modulated bars, with ``halftone = "pwm2d"``
  (default) broken into dashes along y where the fill is too low or too high for a bar of
  the minimum width, or ``"pwm"`` (1-D bars, error diffusion across cells).

Shipped profiles live in ``mask_fab/profiles/*.toml``; :func:`load_process` takes a shipped
name or a path to a user's own file. Every validation error names the key and the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.io import load_toml

PROFILE_DIR = Path(__file__).resolve().parent / "profiles"
METHODS = ("grey", "binary")
PRINT_SIDES = ("photodiodes", "ground")
LOW_FILL_RULES = ("diffuse", "drop")
HALFTONES = ("pwm2d", "pwm")


class ProcessError(ValueError):
    """An invalid or unknown process profile (names the key and value)."""


@dataclass(frozen=True)
class Tolerances:
    """Dimensional tolerances of a process (all relative values are dimensionless).

    Attributes:
        scale: relative print scale error bound (e.g. 2e-3 = 0.2 %).
        placement_m: position error bound of each mask on the sheet, m.
        thermal_expansion_per_K: film expansion per kelvin (polyester ~18e-6).
        humidity_expansion_per_pct_rh: film expansion per % relative humidity.
        temperature_range_K: +- temperature deviation in use from the print room.
        humidity_range_pct_rh: +- humidity deviation in use from the print room.
    """

    scale: float = 1e-4
    placement_m: float = 5e-6
    thermal_expansion_per_K: float = 18e-6
    humidity_expansion_per_pct_rh: float = 9e-6
    temperature_range_K: float = 10.0
    humidity_range_pct_rh: float = 20.0

    @property
    def expansion(self) -> float:
        """Worst-case relative film expansion over the temperature and humidity ranges."""
        return (
            self.thermal_expansion_per_K * self.temperature_range_K
            + self.humidity_expansion_per_pct_rh * self.humidity_range_pct_rh
        )


@dataclass(frozen=True)
class ProcessProfile:
    """One fabrication process (SI units). See the module docstring and docs/mask_fab.md."""

    name: str
    method: str
    description: str = ""
    addressable_dpi: float = 1200.0
    min_line_m: float = 85e-6
    min_space_m: float = 85e-6
    print_side_faces: str = "photodiodes"
    transmittance_tolerance: float = 0.02
    # binary
    t_clear: float = 1.0
    t_dark: float = 0.0
    halftone_pitch_m: float = 192e-6
    low_fill_rule: str = "diffuse"
    halftone: str = "pwm2d"
    halftone_row_m: float = 0.0  # pwm2d row height; 0: max(min_line_m, min_space_m)
    # grey
    grey_strip_m: float = 85e-6
    grey_levels: int = 256
    curve_grey: tuple[float, ...] = ()
    curve_transmittance: tuple[float, ...] = ()
    tolerance: Tolerances = field(default_factory=Tolerances)
    source: str = "<profile>"

    def __post_init__(self) -> None:
        def bad(key, value, why):
            raise ProcessError(f"{self.source}: process {key} {why}, got {value!r}")

        if self.method not in METHODS:
            bad("method", self.method, f"must be one of {METHODS}")
        if self.print_side_faces not in PRINT_SIDES:
            bad("print_side_faces", self.print_side_faces, f"must be one of {PRINT_SIDES}")
        for key in ("addressable_dpi", "min_line_m", "min_space_m", "transmittance_tolerance"):
            v = getattr(self, key)
            if not (math.isfinite(v) and v > 0):
                bad(key, v, "must be a positive finite number")
        if self.method == "binary":
            if not (0.0 <= self.t_dark < self.t_clear <= 1.0):
                bad(
                    "t_dark/t_clear", (self.t_dark, self.t_clear), "need 0 <= t_dark < t_clear <= 1"
                )
            if self.low_fill_rule not in LOW_FILL_RULES:
                bad("low_fill_rule", self.low_fill_rule, f"must be one of {LOW_FILL_RULES}")
            if self.halftone not in HALFTONES:
                bad("halftone", self.halftone, f"must be one of {HALFTONES}")
            r = self.halftone_row_m
            need = max(self.min_line_m, self.min_space_m)
            if not (math.isfinite(r) and (r == 0.0 or r >= need)):
                bad("halftone_row_m", r, f"must be 0 or >= max(min_line_m, min_space_m) = {need!r}")
            p = self.halftone_pitch_m
            if self.halftone == "pwm2d":
                g = self.grid_m
                need_g = 2 * math.ceil(self.min_line_m / g - 1e-9)
                need_g += math.ceil(self.min_space_m / g - 1e-9)
                if not (math.isfinite(p) and math.floor(p / g + 1e-9) >= need_g):
                    bad(
                        "halftone_pitch_m",
                        p,
                        f"must be >= 2 min_line_m + min_space_m on the grid = {need_g * g!r} "
                        "for halftone = 'pwm2d'",
                    )
            if not (math.isfinite(p) and p >= self.min_line_m + self.min_space_m):
                bad(
                    "halftone_pitch_m",
                    p,
                    f"must be >= min_line_m + min_space_m = {self.min_line_m + self.min_space_m!r}",
                )
        else:
            if not (math.isfinite(self.grey_strip_m) and self.grey_strip_m > 0):
                bad("grey_strip_m", self.grey_strip_m, "must be a positive finite number")
            if not (isinstance(self.grey_levels, int) and self.grey_levels >= 2):
                bad("grey_levels", self.grey_levels, "must be an integer >= 2")
            g = np.asarray(self.curve_grey, dtype=float)
            t = np.asarray(self.curve_transmittance, dtype=float)
            if g.size < 2 or g.shape != t.shape:
                bad(
                    "transfer_curve",
                    (len(self.curve_grey), len(self.curve_transmittance)),
                    "needs grey and transmittance lists of equal length >= 2",
                )
            if not (np.all(np.isfinite(g)) and np.all(np.isfinite(t))):
                bad("transfer_curve", "non-finite", "values must be finite")
            if g[0] != 0.0 or g[-1] != 1.0 or np.any(np.diff(g) <= 0):
                bad("transfer_curve.grey", list(g), "must increase strictly from 0 to 1")
            if np.any(np.diff(t) <= 0) or t[0] < 0 or t[-1] > 1:
                bad(
                    "transfer_curve.transmittance",
                    list(t),
                    "must increase strictly within [0, 1] (a monotone curve can be inverted)",
                )
        for key in (
            "scale",
            "placement_m",
            "thermal_expansion_per_K",
            "humidity_expansion_per_pct_rh",
            "temperature_range_K",
            "humidity_range_pct_rh",
        ):
            v = getattr(self.tolerance, key)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                bad(f"tolerance.{key}", v, "must be a non-negative finite number")

    # ---------------------------------------------------------------- derived
    @property
    def grid_m(self) -> float:
        """Addressable grid of the printer, m."""
        return 0.0254 / self.addressable_dpi

    @property
    def row_m(self) -> float:
        """Row height of the pwm2d halftone along y, m."""
        return self.halftone_row_m or max(self.min_line_m, self.min_space_m)

    @property
    def t_range(self) -> tuple[float, float]:
        """Printable transmittance range (lowest, highest)."""
        if self.method == "binary":
            return (self.t_dark, self.t_clear)
        return (self.curve_transmittance[0], self.curve_transmittance[-1])

    @property
    def mirror(self) -> bool:
        """Artwork mirrored in x: the printed side faces the ground (seen through the film)."""
        return self.print_side_faces == "ground"

    def printed_transmittance(self, grey) -> np.ndarray:
        """Transmittance the process prints for requested grey levels (0 ink, 1 none).

        Grey: the transfer curve (piecewise linear). Binary: the area coverage of clear,
        ``t_dark + (t_clear - t_dark) grey`` (a rasteriser's anti-aliased edge pixel).
        """
        g = np.clip(np.asarray(grey, dtype=float), 0.0, 1.0)
        if self.method == "binary":
            return self.t_dark + (self.t_clear - self.t_dark) * g
        return np.interp(g, self.curve_grey, self.curve_transmittance)

    def grey_for(self, transmittance) -> np.ndarray:
        """Requested grey that prints the given transmittance (the inverse transfer curve).

        Values outside the printable range are clipped to it (the range check reports them).
        """
        t = np.asarray(transmittance, dtype=float)
        if self.method == "binary":
            return np.clip((t - self.t_dark) / (self.t_clear - self.t_dark), 0.0, 1.0)
        return np.interp(t, self.curve_transmittance, self.curve_grey)

    def with_print_side(self, side: str) -> ProcessProfile:
        from dataclasses import replace

        return replace(self, print_side_faces=side)

    def to_toml_dict(self) -> dict:
        d = {
            "name": self.name,
            "description": self.description,
            "method": self.method,
            "addressable_dpi": self.addressable_dpi,
            "min_line_m": self.min_line_m,
            "min_space_m": self.min_space_m,
            "print_side_faces": self.print_side_faces,
            "transmittance_tolerance": self.transmittance_tolerance,
        }
        if self.method == "binary":
            d.update(
                t_clear=self.t_clear,
                t_dark=self.t_dark,
                halftone_pitch_m=self.halftone_pitch_m,
                low_fill_rule=self.low_fill_rule,
                halftone=self.halftone,
                halftone_row_m=self.halftone_row_m,
            )
        else:
            d.update(
                grey_strip_m=self.grey_strip_m,
                grey_levels=self.grey_levels,
                transfer_curve={
                    "grey": list(self.curve_grey),
                    "transmittance": list(self.curve_transmittance),
                },
            )
        tol = self.tolerance
        d["tolerance"] = {k: getattr(tol, k) for k in Tolerances.__dataclass_fields__}
        return {"process": d}


_TOP_KEYS = {
    "name": str,
    "description": str,
    "method": str,
    "addressable_dpi": float,
    "min_line_m": float,
    "min_space_m": float,
    "print_side_faces": str,
    "transmittance_tolerance": float,
    "t_clear": float,
    "t_dark": float,
    "halftone_pitch_m": float,
    "low_fill_rule": str,
    "halftone": str,
    "halftone_row_m": float,
    "grey_strip_m": float,
    "grey_levels": int,
    "transfer_curve": dict,
    "tolerance": dict,
}


def profile_from_dict(data: dict, *, source: str = "<dict>") -> ProcessProfile:
    """A validated :class:`ProcessProfile` from a parsed TOML document (``[process]`` table)."""
    if not isinstance(data.get("process"), dict):
        raise ProcessError(f"{source}: missing [process] table")
    p = dict(data["process"])
    unknown = sorted(set(p) - set(_TOP_KEYS))
    if unknown:
        raise ProcessError(
            f"{source}: unknown key(s) {unknown} in [process]; allowed: {sorted(_TOP_KEYS)}"
        )
    for key in ("name", "method"):
        if key not in p:
            raise ProcessError(f"{source}: [process] needs {key!r}")
    kw: dict = {"source": source}
    for key, typ in _TOP_KEYS.items():
        if key not in p:
            continue
        v = p[key]
        if typ is float:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ProcessError(f"{source}: process {key} must be a number, got {v!r}")
            v = float(v)
        elif typ is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise ProcessError(f"{source}: process {key} must be an integer, got {v!r}")
        elif not isinstance(v, typ):
            raise ProcessError(f"{source}: process {key} must be a {typ.__name__}, got {v!r}")
        kw[key] = v
    curve = kw.pop("transfer_curve", None)
    if curve is not None:
        extra = sorted(set(curve) - {"grey", "transmittance"})
        if extra:
            raise ProcessError(f"{source}: unknown key(s) {extra} in [process.transfer_curve]")
        for key in ("grey", "transmittance"):
            vals = curve.get(key)
            if not isinstance(vals, list) or not all(
                isinstance(x, int | float) and not isinstance(x, bool) for x in vals
            ):
                raise ProcessError(
                    f"{source}: process transfer_curve.{key} must be a list of numbers, "
                    f"got {vals!r}"
                )
        kw["curve_grey"] = tuple(float(x) for x in curve["grey"])
        kw["curve_transmittance"] = tuple(float(x) for x in curve["transmittance"])
    tol = kw.pop("tolerance", None)
    if tol is not None:
        allowed = set(Tolerances.__dataclass_fields__)
        extra = sorted(set(tol) - allowed)
        if extra:
            raise ProcessError(
                f"{source}: unknown key(s) {extra} in [process.tolerance]; "
                f"allowed: {sorted(allowed)}"
            )
        for k, v in tol.items():
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ProcessError(f"{source}: process tolerance.{k} must be a number, got {v!r}")
        kw["tolerance"] = Tolerances(**{k: float(v) for k, v in tol.items()})
    return ProcessProfile(**kw)


def shipped_processes() -> list[str]:
    """Names of the profiles shipped in ``mask_fab/profiles``."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def load_process(name_or_path: str | Path) -> ProcessProfile:
    """A shipped profile by name (``inkjet``, ``film-10k``, ...) or a user's TOML file."""
    s = str(name_or_path)
    path = Path(s)
    if not (s.endswith(".toml") or path.exists()):
        path = PROFILE_DIR / f"{s}.toml"
        if not path.exists():
            raise ProcessError(
                f"unknown process {s!r}: shipped profiles are {shipped_processes()}, "
                "or give the path of a profile TOML file"
            )
    data = load_toml(path, "process profile", ProcessError)
    return profile_from_dict(data, source=str(path))


def fit_transfer_curve(
    grey, transmittance, *, n_points: int = 17
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A monotone transfer curve from step-wedge measurements.

    Print a step wedge (patches of known requested grey, include 0 and 1), measure each
    patch's transmittance (a photodiode or densitometer; T = 10**-D), and pass both lists.
    Repeated greys are averaged; the measurements are made monotone by isotonic regression
    (pool adjacent violators) and resampled at ``n_points`` evenly spaced greys. A strictly
    increasing curve is returned (ties are separated by 1e-6) so it can be inverted. Paste
    the result into a profile's ``[process.transfer_curve]``.
    """
    g = np.asarray(grey, dtype=float).ravel()
    t = np.asarray(transmittance, dtype=float).ravel()
    if g.size != t.size or g.size < 2:
        raise ProcessError(
            f"step wedge needs matching grey/transmittance lists of >= 2, got {g.size}, {t.size}"
        )
    if g.min() > 0 or g.max() < 1:
        raise ProcessError(
            f"step wedge must include grey 0 and 1, got range [{g.min()}, {g.max()}]"
        )
    ug, inv = np.unique(g, return_inverse=True)
    ut = np.bincount(inv, weights=t) / np.bincount(inv)
    w = np.bincount(inv).astype(float)
    # pool adjacent violators (non-decreasing)
    vals, wts, cnt = [], [], []
    for v, wt in zip(ut, w):
        vals.append(v)
        wts.append(wt)
        cnt.append(1)
        while len(vals) > 1 and vals[-2] > vals[-1]:
            v2, w2, c2 = vals.pop(), wts.pop(), cnt.pop()
            vals[-1] = (vals[-1] * wts[-1] + v2 * w2) / (wts[-1] + w2)
            wts[-1] += w2
            cnt[-1] += c2
    iso = np.repeat(vals, cnt)
    gs = np.linspace(0.0, 1.0, n_points)
    ts = np.interp(gs, ug, iso)
    for i in range(1, ts.size):
        ts[i] = max(ts[i], ts[i - 1] + 1e-6)
    return tuple(float(x) for x in gs), tuple(float(x) for x in ts)
