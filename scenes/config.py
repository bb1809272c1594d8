"""Plain, validated descriptions of everything in a rendered scene except the sensor itself.

The sensor's geometry and masks come from ``optics`` (:class:`optics.SensorGeometry`,
:class:`optics.Mask`); these dataclasses add what only the renderer needs: the housing and
light shield, the LED, daylight, the terrain and the photodiodes' angular response. SI units
throughout; positions of rig parts are in the sensor frame (origin at the centre of the
photodiode array, x forward, y left, z up, the photodiodes in the plane z = 0 looking down).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

from optics.illumination import led_axis
from optics.terrain import HeightField


class SceneConfigError(ValueError):
    """An invalid scene option (names the field and value)."""


def _pos(name: str, v: float, *, zero_ok: bool = False) -> None:
    ok = isinstance(v, int | float) and math.isfinite(v) and (v >= 0 if zero_ok else v > 0)
    if not ok:
        what = "non-negative" if zero_ok else "positive"
        raise SceneConfigError(f"{name} must be a {what} finite number, got {v!r}")


@dataclass(frozen=True)
class Housing:
    """The black sensor housing, the mask holder, baffles and the light shield.

    Attributes:
        shield: whether the light shield is fitted (a black square tube, open at the bottom).
        shield_side_m: inner side of the shield (square, centred on the array), m.
        shield_depth_m: how far the shield reaches below the photodiode plane, m. At
            h_nom = 6 cm the photodiode plane is 7.14 cm above the ground, so the default
            0.045 leaves a 2.6 cm gap for the LED's and the daylight's light. The default
            9 cm side keeps the walls out of the four views (the outermost ray through a
            film leaves at slope 0.74 from 9.1 mm off-centre).
        mask_plate: the films sit in an opaque plate in the mask plane (light passes only
            through the four films); False leaves open space around and between the films.
            Without the shield, black side walls close the housing box from the photodiode
            board down to the mask plate (unless there is no plate either).
        plate_side_m: side of the mask plate (and of the housing's top plate) when there is
            no shield, m; with a shield both span the shield's inner side.
        baffles: black walls between the four detector cells, from the photodiode plane down
            to the mask plane (in the planes x = 0 and y = 0); they stop crosstalk.
        top_clearance_m: the housing's black top plate (the photodiode board) sits this far
            above the photodiode plane, m.
        chassis_size_m: (length along x, width along y) of an optional black robot chassis
            plate centred over the sensor, or None.
        chassis_height_m: height of that chassis plate above the photodiode plane, m.
    """

    shield: bool = True
    shield_side_m: float = 0.09
    shield_depth_m: float = 0.045
    mask_plate: bool = True
    plate_side_m: float = 0.045
    baffles: bool = False
    top_clearance_m: float = 0.5e-3
    chassis_size_m: tuple[float, float] | None = None
    chassis_height_m: float = 0.01

    def __post_init__(self) -> None:
        for n in ("shield_side_m", "shield_depth_m", "plate_side_m", "top_clearance_m"):
            _pos(f"Housing.{n}", getattr(self, n))
        _pos("Housing.chassis_height_m", self.chassis_height_m)
        if self.chassis_size_m is not None:
            if len(self.chassis_size_m) != 2:
                raise SceneConfigError("Housing.chassis_size_m must be (length, width) or None")
            for v in self.chassis_size_m:
                _pos("Housing.chassis_size_m", v)

    def inner_side_m(self) -> float:
        return self.shield_side_m if self.shield else self.plate_side_m


@dataclass(frozen=True)
class Led:
    """A small square Lambertian area emitter on the chassis.

    Attributes:
        on: whether it shines.
        position_m: centre in the sensor frame (x, y, z), m. Default: 6 cm ahead of the array
            centre, 5 cm below the photodiode plane (outside the default 9 cm shield, below
            its rim, so it lights the ground under the sensor through the gap).
        size_m: side of the square emitting area, m.
        tilt_rad: angle of its emitting normal from straight down (-z), rad.
        azimuth_rad: sensor-frame direction the normal leans towards, counter-clockwise from
            +x (optics' one convention, :func:`optics.illumination.led_axis`); the default pi
            tilts it towards -x, i.e. towards the sensor from its place ahead of it.
        power_w: radiant power into its hemisphere, W. A Lambertian emitter of area A and
            power P has radiance P / (pi A).
    """

    on: bool = False
    position_m: tuple[float, float, float] = (0.06, 0.0, -0.05)
    size_m: float = 3e-3
    tilt_rad: float = math.radians(60.0)
    azimuth_rad: float = math.pi
    power_w: float = 0.05

    def __post_init__(self) -> None:
        if len(self.position_m) != 3 or not all(math.isfinite(v) for v in self.position_m):
            raise SceneConfigError(
                f"Led.position_m must be 3 finite numbers, got {self.position_m!r}"
            )
        _pos("Led.size_m", self.size_m)
        _pos("Led.power_w", self.power_w, zero_ok=True)
        for n in ("tilt_rad", "azimuth_rad"):
            if not math.isfinite(getattr(self, n)):
                raise SceneConfigError(f"Led.{n} must be finite")

    @property
    def radiance(self) -> float:
        """Radiance of the emitting face, W m^-2 sr^-1."""
        return self.power_w / (math.pi * self.size_m**2)

    def normal(self) -> tuple[float, float, float]:
        """Unit emitting normal in the sensor frame (optics' :func:`led_axis`)."""
        return tuple(float(v) for v in led_axis(self.tilt_rad, self.azimuth_rad))


SKY_MODELS = ("uniform", "overcast")


@dataclass(frozen=True)
class Daylight:
    """An environment emitter (sky), seen by the ground above its horizon.

    Attributes:
        on: whether it shines.
        irradiance_w_m2: irradiance it gives an unobstructed horizontal surface, W/m^2.
        model: ``uniform`` (radiance irradiance/pi in every upward direction) or ``overcast``
            (CIE overcast sky, radiance proportional to (1 + 2 cos theta_z) / 3).
    """

    on: bool = True
    irradiance_w_m2: float = 100.0
    model: str = "uniform"

    def __post_init__(self) -> None:
        _pos("Daylight.irradiance_w_m2", self.irradiance_w_m2, zero_ok=True)
        if self.model not in SKY_MODELS:
            raise SceneConfigError(
                f"Daylight.model must be one of {SKY_MODELS}, got {self.model!r}"
            )

    @property
    def zenith_radiance(self) -> float:
        """Radiance straight up, W m^-2 sr^-1."""
        if self.model == "uniform":
            return self.irradiance_w_m2 / math.pi
        # integral of (1 + 2 cos)/3 cos over the hemisphere = 7 pi / 9
        return self.irradiance_w_m2 * 9.0 / (7.0 * math.pi)


TERRAINS = ("planar", "undulating")


@dataclass(frozen=True)
class Terrain:
    """The ground's shape (its albedo is the texture).

    Attributes:
        kind: ``planar`` (z = 0) or ``undulating`` (a height-field mesh z(x, y) with zero
            mean, from a seeded Gaussian random field).
        amplitude_m: r.m.s. height of the undulation, m.
        wavelength_m: correlation length of the undulation (Gaussian spectrum), m.
        seed: seed of the random field.
        cell_m: mesh spacing of the height field, m (None: wavelength / 16, at most 2 mm).
        extent_m: (x0, x1, y0, y1) world region covered by the height-field mesh; None lets
            the renderer choose one that covers the poses it renders. Outside it the ground
            is the plane z = 0.
    """

    kind: str = "planar"
    amplitude_m: float = 2e-3
    wavelength_m: float = 0.05
    seed: int = 0
    cell_m: float | None = None
    extent_m: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.kind not in TERRAINS:
            raise SceneConfigError(f"Terrain.kind must be one of {TERRAINS}, got {self.kind!r}")
        _pos("Terrain.amplitude_m", self.amplitude_m, zero_ok=True)
        _pos("Terrain.wavelength_m", self.wavelength_m)
        if self.cell_m is not None:
            _pos("Terrain.cell_m", self.cell_m)
        if self.extent_m is not None:
            x0, x1, y0, y1 = self.extent_m
            if not (x1 > x0 and y1 > y0):
                raise SceneConfigError(
                    f"Terrain.extent_m must be (x0, x1, y0, y1), got {self.extent_m!r}"
                )

    def height_field(
        self, extent_m: tuple[float, float, float, float] | None = None
    ) -> HeightField:
        """The ground's surface as ``optics.terrain.HeightField`` (what the simulator casts
        rays onto): the seeded Gaussian field, tapered to 0 over two wavelengths inside
        ``extent_m`` (default: this terrain's ``extent_m``; None: untapered), as the mesh.
        A planar terrain is the flat field."""
        amp = self.amplitude_m if self.kind == "undulating" else 0.0
        ext = self.extent_m if extent_m is None else extent_m
        return HeightField.gaussian(amp, self.wavelength_m, self.seed, ext)

    @property
    def mesh_cell_m(self) -> float:
        return self.cell_m if self.cell_m is not None else min(self.wavelength_m / 16.0, 2e-3)


@dataclass(frozen=True)
class SceneConfig:
    """Everything about a rendered scene that the sensor geometry and masks do not fix.

    Attributes:
        housing, led, daylight, terrain: see their classes.
        ambient_irradiance_w_m2: an idealised, unshadowed illumination: every ground point
            receives this irradiance whatever the rig or the terrain blocks (the analytic
            simulator's assumption). 0 switches it off. With it alone, a ground of albedo a
            has radiance a E / pi, and detector k's irradiance is exactly (E / pi) s_k with
            s_k the simulator's geometric sum (gain 1, cos^1 response).
        angular_exponent: the photodiodes' directional response is cos^n of the angle of
            incidence (n = 1: an ideal cosine detector, what irradiance means).
        mask_resolution: pixels per side of each film's transmittance image.
        mask_supersample: each film pixel's transmittance is the mean of s x s point samples
            of the mask over the pixel (its coverage, as a rasteriser or printer gives),
            integer in [1, 16]; 1: the mask at the pixel centre. Point samples snap the
            gate's edges to pixel centres, an O(pixel) error in what the films pass (2.9 %
            of s_sin under uniform light at 256 px, against 0.5 % with s = 4: docs/scenes.md).
        pitch_rad, roll_rad: chassis pitch (nose down positive, about the sensor's y axis)
            and roll (about its x axis), applied about the centre of the mask plane.
        importance_floor: floor of the film-sampling density, relative to its peak.
        film_sampling: fraction of samples aimed at the detector's own film (the rest are
            cos^n-distributed over the hemisphere; both are combined by multiple importance
            sampling, so every path is covered and crosstalk is counted).
    """

    housing: Housing = field(default_factory=Housing)
    led: Led = field(default_factory=Led)
    daylight: Daylight = field(default_factory=Daylight)
    terrain: Terrain = field(default_factory=Terrain)
    ambient_irradiance_w_m2: float = 0.0
    angular_exponent: float = 1.0
    mask_resolution: int = 256
    mask_supersample: int = 4
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    importance_floor: float = 0.02
    film_sampling: float = 0.8

    def __post_init__(self) -> None:
        _pos("SceneConfig.ambient_irradiance_w_m2", self.ambient_irradiance_w_m2, zero_ok=True)
        _pos("SceneConfig.angular_exponent", self.angular_exponent, zero_ok=True)
        if not (isinstance(self.mask_resolution, int) and 1 <= self.mask_resolution <= 4096):
            raise SceneConfigError(
                "SceneConfig.mask_resolution must be an int in [1, 4096], "
                f"got {self.mask_resolution!r}"
            )
        ms = self.mask_supersample
        if isinstance(ms, bool) or not isinstance(ms, int) or not 1 <= ms <= 16:
            raise SceneConfigError(
                f"SceneConfig.mask_supersample must be an int in [1, 16], got {ms!r}"
            )
        for n in ("pitch_rad", "roll_rad"):
            v = getattr(self, n)
            if not (math.isfinite(v) and abs(v) < math.pi / 4):
                raise SceneConfigError(
                    f"SceneConfig.{n} must be finite and below 45 deg, got {v!r}"
                )
        if not (0.0 < self.importance_floor <= 1.0):
            raise SceneConfigError("SceneConfig.importance_floor must lie in (0, 1]")
        if not (0.0 <= self.film_sampling < 1.0):
            raise SceneConfigError("SceneConfig.film_sampling must lie in [0, 1)")

    def replace(self, **kw) -> SceneConfig:
        return replace(self, **kw)

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: v for k, v in d.items() if v is not None}

    @classmethod
    def from_dict(cls, d: dict) -> SceneConfig:
        sub = {"housing": Housing, "led": Led, "daylight": Daylight, "terrain": Terrain}
        kw = {}
        names = {f.name for f in fields(cls)}
        for k, v in d.items():
            if k not in names:
                raise SceneConfigError(f"unknown scene option {k!r}; allowed: {sorted(names)}")
            if k in sub:
                v = dict(v)
                for t in ("position_m", "chassis_size_m", "extent_m"):
                    if t in v and v[t] is not None:
                        v[t] = tuple(v[t])
                kw[k] = sub[k](**v)
            else:
                kw[k] = v
        return cls(**kw)
