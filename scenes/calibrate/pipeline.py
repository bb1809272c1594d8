"""The calibration's studies: render, fit, validate (settings, the rig, predictions).

The calibration is a chain of study functions, each taking explicit inputs and returning a
frozen result (:class:`DetectorFit`, optics' :class:`~scenes.calibrate.fit.OpticsLightFit`
per light, :class:`Validation`, the extra studies), composed by
:func:`scenes.calibrate.run.run_calibration` into one
:class:`~scenes.calibrate.result.CalibrationResult`, which is all the report reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from optics.calibration import Calibration, LightCalibration
from optics.geometry import SensorGeometry
from optics.masks import FIXED_GABOR, Mask, MaskParams
from optics.simulator import Electronics, Illumination, OpticsSettings, simulate
from optics.textures import builtin_texture
from optics.trajectory import straight_run

from ..config import Led, Terrain
from .fit import FitResult, KernelFitter, KernelObs, OpticsLightFit, fit_optics_light
from .model import (
    WeightModel,
    daylight_optics,
    housing_sky_fraction,
    led_ground_irradiance,
    optics_led_nominal,
    shield_optics,
    tent,
    texel_mean,
    texel_window,
    window_radius,
)
from .renders import AMBIENT_W_M2, LIGHTS, SKY_W_M2, RenderCache, Renderer, light_config

SCALES = ("tiny", "small", "full")


@dataclass(frozen=True)
class ScaleSpec:
    fit_heights: tuple  # relative to h_nom
    kernel_spp: int
    val_textures: tuple
    val_poses_per_texture: int
    signal_spp: int
    traj_steps: int
    traj_spp: int
    grad_poses: int
    grad_spp: int
    grad_passes: int
    terrain_amplitudes_m: tuple
    tilts_rad: tuple
    terrain_poses: int
    recovery_poses: int
    recover_side_scale: float | None
    diff_spp: int  # differential validation: paths per detector at a pose (x 4 in daylight)
    diff_traj_steps: int  # steps of its straight run at 250 Hz
    diff_traj_spp: int  # paths per detector and step along it (x 4 in daylight)


SCALE_SPECS = {
    "tiny": ScaleSpec(
        fit_heights=(0.8, 1.2),
        kernel_spp=1 << 17,
        val_textures=("gravel", "tiles-2"),
        val_poses_per_texture=2,
        signal_spp=1 << 16,
        traj_steps=250,
        traj_spp=1 << 14,
        grad_poses=1,
        grad_spp=1 << 15,
        grad_passes=2,
        terrain_amplitudes_m=(0.002, 0.005),
        tilts_rad=(0.05,),
        terrain_poses=2,
        recovery_poses=1,
        recover_side_scale=None,
        diff_spp=1 << 13,
        diff_traj_steps=200,
        diff_traj_spp=1 << 12,
    ),
    "small": ScaleSpec(
        fit_heights=(0.75, 0.875, 1.0, 1.125, 1.25),
        kernel_spp=1 << 20,
        val_textures=("gravel", "tiles-2", "wood-3", "carpet-1"),
        val_poses_per_texture=3,
        signal_spp=1 << 18,
        traj_steps=500,
        traj_spp=1 << 17,
        grad_poses=3,
        grad_spp=1 << 16,
        grad_passes=3,
        terrain_amplitudes_m=(0.001, 0.002, 0.004, 0.008),
        tilts_rad=(0.03, 0.07, 0.12),
        terrain_poses=3,
        recovery_poses=2,
        recover_side_scale=1.6,
        diff_spp=1 << 20,
        diff_traj_steps=500,
        diff_traj_spp=1 << 17,
    ),
    "full": ScaleSpec(
        fit_heights=(0.75, 0.8, 0.875, 0.95, 1.0, 1.05, 1.125, 1.2, 1.25),
        kernel_spp=1 << 20,
        val_textures=("gravel", "tiles-2", "wood-3", "carpet-1", "brick", "grass", "pebbles-5"),
        val_poses_per_texture=4,
        signal_spp=1 << 20,
        traj_steps=500,
        traj_spp=1 << 17,
        grad_poses=6,
        grad_spp=1 << 17,
        grad_passes=4,
        terrain_amplitudes_m=(0.001, 0.002, 0.004, 0.008),
        tilts_rad=(0.03, 0.07, 0.12),
        terrain_poses=6,
        recovery_poses=4,
        recover_side_scale=1.6,
        diff_spp=1 << 20,
        diff_traj_steps=500,
        diff_traj_spp=1 << 17,
    ),
}
DAYLIGHT_SPP_FACTOR = 4  # daylight under the shield is the noisy case
FIT_TEXTURE = ("fractal", 0, 2e-3)  # kernels do not depend on albedo values: only the grid
VAL_PIXEL_M = 0.5e-3
TRAJ_PIXEL_M = 1e-3


# ------------------------------------------------------------------ helpers
def _field_full(light: str, cfg, geometry, gx, gy, h) -> np.ndarray:
    if light == "ambient":
        return np.full(np.shape(gx), cfg.ambient_irradiance_w_m2)
    if light == "led":
        return texel_mean(lambda x, y: led_ground_irradiance(geometry, cfg.led, x, y, h), gx, gy)
    return cfg.daylight.irradiance_w_m2 * housing_sky_fraction(geometry, cfg.housing, gx, gy, h)


def _nominal_optics(light: str, geometry, *, idealised: bool) -> tuple[Illumination, float]:
    """optics' Illumination for a light and its E_ref without fitting. ``idealised``: the
    simulator's defaults (a downward point LED, unshadowed daylight), the *before* model;
    otherwise the scene's light in optics' terms (tilted square LED, shadowed daylight), the
    starting point of the fit."""
    if light == "led":
        return optics_led_nominal(geometry, Led(on=True), idealised=idealised)
    if light == "daylight":
        ill = (
            Illumination() if idealised else daylight_optics(geometry, light_config(light).housing)
        )
        return ill, SKY_W_M2
    return Illumination(ambient=1.0), AMBIENT_W_M2


def draw_poses(rng, heights, h_nom, yaw0=True):
    """(x, y, yaw, h) poses, one per height ratio in ``heights`` (h = ratio x ``h_nom``): x, y
    uniform in +-5 cm, yaw uniform in +-pi (0 for the first pose when ``yaw0``)."""
    out = []
    for i, hr in enumerate(heights):
        yaw = 0.0 if (i == 0 and yaw0) else float(rng.uniform(-math.pi, math.pi))
        out.append(
            (
                float(rng.uniform(-0.05, 0.05)),
                float(rng.uniform(-0.05, 0.05)),
                yaw,
                float(hr * h_nom),
            )
        )
    return out


def signal_metrics(ren: np.ndarray, sim: np.ndarray, stderr: np.ndarray | None = None) -> dict:
    """Relative RMS error and correlation of the detectors (N, 4) and of s_cos, s_sin."""
    ren, sim = np.asarray(ren, float), np.asarray(sim, float)
    dr = np.stack([ren[:, 0] - ren[:, 1], ren[:, 2] - ren[:, 3]], 1)
    ds = np.stack([sim[:, 0] - sim[:, 1], sim[:, 2] - sim[:, 3]], 1)

    def rr(a, b):
        return float(np.sqrt(np.mean((b - a) ** 2) / np.mean(a**2)))

    def cc(a, b):
        a, b = a.ravel(), b.ravel()
        return float(np.corrcoef(a, b)[0, 1]) if a.size > 2 and a.std() > 0 else float("nan")

    out = {
        "rel_rms_detectors": rr(ren, sim),
        "corr_detectors": cc(ren, sim),
        "rel_rms_diff": rr(dr, ds),
        "corr_diff": cc(dr, ds),
        "n": int(len(ren)),
    }
    if stderr is not None:
        se = np.asarray(stderr, float)
        sd = np.stack([np.hypot(se[:, 0], se[:, 1]), np.hypot(se[:, 2], se[:, 3])], 1)
        nd = np.mean(se**2) / np.mean(ren**2)
        nf = np.mean(sd**2) / np.mean(dr**2)
        out["noise_rel_detectors"] = float(np.sqrt(nd))
        out["noise_rel_diff"] = float(np.sqrt(nf))
        # model error beyond the renders' Monte Carlo noise (E[err^2] = model^2 + noise^2)
        out["excess_rel_rms_detectors"] = float(np.sqrt(max(out["rel_rms_detectors"] ** 2 - nd, 0)))
        out["excess_rel_rms_diff"] = float(np.sqrt(max(out["rel_rms_diff"] ** 2 - nf, 0)))
    return out


def dominant_frequency(
    t: np.ndarray, s_cos: np.ndarray, s_sin: np.ndarray, min_abs_hz: float = 0.0
) -> dict:
    """Frequency (Hz, signed: the rotation sense of s_cos + i s_sin) maximising the
    periodogram, and the cos-to-sin phase (deg) at it.

    Each signal is detrended (least-squares line) and Hann-windowed first: a texture's coarse
    structure and the light's drift put their power near 0 Hz, and on a run of a second the
    leakage of that power can outweigh the mask's passband. ``min_abs_hz`` excludes
    |f| < min_abs_hz from the search (the caller's guard against such drift).
    """
    from scipy.optimize import minimize_scalar

    t = np.asarray(t, float)

    def prep(x):
        x = np.asarray(x, float)
        a = np.polyfit(t - t.mean(), x, 1)
        return x - np.polyval(a, t - t.mean())

    win = np.hanning(len(t)) if len(t) > 2 else np.ones(len(t))
    xc, xs = prep(s_cos) * win, prep(s_sin) * win
    z = xc + 1j * xs
    dt = float(np.median(np.diff(t)))
    fs = np.linspace(-0.5 / dt, 0.5 / dt, 4096)
    p = np.abs(np.exp(-2j * np.pi * fs[:, None] * t[None, :]) @ z)
    p[np.abs(fs) < min_abs_hz] = -1.0
    f0 = fs[int(np.argmax(p))]
    df = fs[1] - fs[0]
    r = minimize_scalar(
        lambda f: -abs(np.sum(z * np.exp(-2j * np.pi * f * t))),
        bounds=(f0 - 2 * df, f0 + 2 * df),
        method="bounded",
    )
    f = float(r.x)
    e = np.exp(-2j * np.pi * f * t)
    a_c = np.sum(xc * e)
    a_s = np.sum(xs * e)
    return {"frequency_hz": f, "phase_deg": float(np.degrees(np.angle(a_c * np.conj(a_s))))}


def _mask_grads(mask: Mask, e: torch.Tensor) -> np.ndarray:
    """(3, 4) d e_k / d(xi0, sigma, alpha) through the raw parameters."""
    raws = [mask.raw_xi0, mask.raw_sigma, mask.raw_alpha]
    dp = [
        float(torch.autograd.grad(getattr(mask, n), r)[0])
        for n, r in zip(("xi0", "sigma", "alpha"), raws)
    ]
    out = np.zeros((3, 4))
    for k in range(4):
        gr = torch.autograd.grad(e[k], raws, retain_graph=True, allow_unused=True)
        out[:, k] = [0.0 if v is None else float(v) / d for v, d in zip(gr, dp)]
    return out


def _cos(a, b) -> float:
    a, b = np.ravel(a), np.ravel(b)
    return float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300))


# ----------------------------------------------------------- settings and context
@dataclass(frozen=True)
class CalibrationSettings:
    """What one calibration run does.

    Attributes:
        out_dir: everything is written under it: ``calibration.toml``, ``report.md``,
            ``figures/*.png``, ``render_cache/`` (unless ``cache_dir``).
        scale: one of :data:`SCALES`: ``tiny`` (tests, demo: about a minute or two on 2
            cores), ``small``, ``full``.
        cache_dir: content-addressed render cache (None: ``out_dir/render_cache``); a rerun
            with other fit settings renders nothing.
        lights: which of ``ambient`` (idealised), ``led``, ``daylight`` to fit and validate
            (non-empty, no repeats).
        seed: seed of every pose draw and render, integer >= 0.
        variant: Mitsuba variant (None: the default of :mod:`scenes.variant`).
        mask_params, geometry: the sensor rendered and fitted.
        crosstalk_term, fit_exponent, fit_blur: fit settings (no effect on the renders).
            ``fit_exponent`` / ``fit_blur`` free the photodiodes' directional exponent n and
            effective side (off by default: the design's n = 1 and nominal side are kept).
            On renders of the nominal photodiodes the kernel fit finds n = 1.022 +- 0.003
            and a blur scale of 1.019 +- 0.0006 (the weight-map model's 2 mm texels; 1.004
            at 1 mm), and those biases cost the differential signals (daylight s_cos 2.1 %
            beyond noise fitted, 1.0 % held: docs/calibration.md). Free them for
            photodiodes whose response is not the design's (the recovery study measures
            what the fit then finds).
        extras: also the trajectory, gradients, recovery and terrain/tilt studies.
        fast_resolution: the calibrated optics simulator's fast-path grid (samples per mask
            width, ``OpticsSettings.fast_resolution``, in [8, 512]) in every validation;
            written into ``calibration.toml``, so training on the calibration uses the
            resolution that was validated. The default 128: at the simulator's default 64
            the crosstalk's differential signal under the LED is 2.5 % off (docs/calibration.md).
    """

    out_dir: Path
    scale: str = "small"
    cache_dir: Path | None = None
    lights: tuple = LIGHTS
    seed: int = 0
    variant: str | None = None
    mask_params: MaskParams = FIXED_GABOR
    geometry: SensorGeometry = field(default_factory=SensorGeometry)
    crosstalk_term: bool = True
    fit_exponent: bool = False
    fit_blur: bool = False
    extras: bool = True
    fast_resolution: int = 128

    def __post_init__(self):
        fr = self.fast_resolution
        if isinstance(fr, bool) or not isinstance(fr, int) or not 8 <= fr <= 512:
            raise ValueError(f"fast_resolution must be an integer in [8, 512], got {fr!r}")
        if self.scale not in SCALES:
            raise ValueError(f"scale must be one of {SCALES}, got {self.scale!r}")
        lights = tuple(self.lights)
        for lt in lights:
            if lt not in LIGHTS:
                raise ValueError(f"unknown light {lt!r}; choose from {LIGHTS}")
        if not lights or len(set(lights)) != len(lights):
            raise ValueError(f"lights must be distinct names from {LIGHTS}, got {lights!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "lights", lights)
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        if self.cache_dir is not None:
            object.__setattr__(self, "cache_dir", Path(self.cache_dir))

    @property
    def spec(self) -> ScaleSpec:
        return SCALE_SPECS[self.scale]

    @property
    def study_light(self) -> str:
        """The light of the trajectory, gradient and terrain studies: the LED if fitted."""
        return "led" if "led" in self.lights else self.lights[0]


@dataclass(frozen=True)
class Rig:
    """What every study renders and simulates: the settings, the mask and the renderer.

    The renderer's cache counts what was rendered; nothing else in it changes.
    """

    settings: CalibrationSettings
    mask: Mask
    cache: RenderCache
    renderer: Renderer

    @classmethod
    def build(cls, settings: CalibrationSettings) -> Rig:
        s = settings
        cache = RenderCache(s.cache_dir or s.out_dir / "render_cache")
        renderer = Renderer(s.geometry, s.mask_params, cache, s.variant)
        return cls(s, Mask(s.mask_params, learnable=False), cache, renderer)

    @property
    def geometry(self) -> SensorGeometry:
        return self.settings.geometry

    def weight_model(self, cfg, mask: Mask | None = None) -> WeightModel:
        return WeightModel(self.geometry, mask or self.mask, cfg.housing)

    @property
    def shield(self) -> OpticsSettings:
        """The shield of the lights with crosstalk (the default housing) as optics settings."""
        return shield_optics(self.geometry, light_config("led").housing)


def progress_fn(progress):
    """``progress`` (a callable taking a status line), or one that prints nothing."""
    return progress or (lambda s: None)


def kernel_observations(
    rig: Rig, light: str, poses, spp: int, cfg=None, renderer: Renderer | None = None
) -> list[KernelObs]:
    """Rendered kernels dE_k/d albedo of the four detectors at ``poses`` (the fit texture)."""
    cfg = cfg or light_config(light)
    renderer = renderer or rig.renderer
    name, s, ps = FIT_TEXTURE
    tex = builtin_texture(name, s, ps)
    seed = rig.settings.seed
    obs = []
    for i, pose in enumerate(poses):
        radius = window_radius(rig.geometry, cfg.housing, pose[3])
        win = texel_window(tex.shape, ps, pose, rig.geometry, radius)
        ks = [
            renderer.kernel(cfg, tex, pose, k, spp, seed + 1000 * i + k, win)["K"] for k in range(4)
        ]
        fld = _field_full(light, cfg, rig.geometry, win.gx, win.gy, pose[3])
        obs.append(KernelObs(light, pose, win, np.stack(ks).astype(np.float64), fld))
    return obs


# ------------------------------------------------------------------ studies
@dataclass(frozen=True)
class DetectorFit:
    """The full (weight-map) model fitted on rendered kernels.

    Attributes:
        fitter: the kernel observations and their models (all lights).
        fit: fitted detector exponent n, blur scale, light levels, crosstalk factors.
        kernel_before: light -> relative RMS of the kernels with nominal parameters.
        poses: light -> the fit poses (x, y, yaw, h).
        crosstalk_term: whether the crosstalk term was fitted (and is predicted).
    """

    fitter: KernelFitter
    fit: FitResult
    kernel_before: dict
    poses: dict
    crosstalk_term: bool


def fit_detector(rig: Rig, progress=None) -> DetectorFit:
    """Render the fit kernels of every light and fit the full model: the detector's (n, b)
    on the ambient kernels where the light is known exactly (when ambient is fitted), then
    each light's level and crosstalk with them fixed; else everything together."""
    s, spec, say = rig.settings, rig.settings.spec, progress_fn(progress)
    fit_poses, obs = {}, []
    for li, lt in enumerate(s.lights):
        rng = np.random.default_rng(s.seed + 17 * li)
        poses = draw_poses(rng, spec.fit_heights, s.geometry.h_nom_m)
        fit_poses[lt] = poses
        spp = spec.kernel_spp * (DAYLIGHT_SPP_FACTOR if lt == "daylight" else 1)
        say(f"kernels: {lt}, {len(poses)} poses x 4 detectors at {spp} spp")
        obs += kernel_observations(rig, lt, poses, spp)
    models = {lt: rig.weight_model(light_config(lt)) for lt in s.lights}
    fitter = KernelFitter(rig.geometry, models, obs)
    if "ambient" in s.lights and (s.fit_exponent or s.fit_blur):
        say("fitting the detector (n, blur) on the ambient kernels")
        amb = [o for o in obs if o.light == "ambient"]
        det = KernelFitter(rig.geometry, {"ambient": models["ambient"]}, amb).fit(
            fit_exponent=s.fit_exponent, fit_blur=s.fit_blur, crosstalk=False
        )
        say("fitting each light's level and crosstalk on its kernels")
        full = fitter.fit(
            fit_exponent=False,
            fit_blur=False,
            crosstalk=s.crosstalk_term,
            x0=(det.exponent[0], det.blur_scale[0]),
        )
        full = replace(full, exponent=det.exponent, blur_scale=det.blur_scale, fixed=det.fixed)
    else:
        say("fitting the full model (detector + crosstalk + illumination) on kernels")
        full = fitter.fit(
            fit_exponent=s.fit_exponent, fit_blur=s.fit_blur, crosstalk=s.crosstalk_term
        )
    lin0 = {lt: (1.0, 0.0) for lt in fitter.lights}
    before = fitter.kernel_metrics(fitter.bases(1.0, 1.0), lin0)[0]
    return DetectorFit(fitter, full, before, fit_poses, s.crosstalk_term)


def fit_light(rig: Rig, detector: DetectorFit, light: str, progress=None) -> OpticsLightFit:
    """optics' Illumination and E_ref for one light, fitted on its kernels with the detector
    (n, b) and the light's crosstalk weight from the full model fixed."""
    f = detector.fit
    ill0, e0 = _nominal_optics(light, rig.geometry, idealised=False)
    xt = f.crosstalk.get(light, (0.0, 0.0))[0]
    progress_fn(progress)(f"fitting optics' illumination for {light}")
    return fit_optics_light(detector.fitter, light, f.exponent[0], f.blur_scale[0], ill0, e0, xt)


def predict_optics(
    rig: Rig,
    poses,
    tex,
    light: str,
    calibrated: tuple[DetectorFit, OpticsLightFit] | None,
    mask: Mask | None = None,
) -> torch.Tensor:
    """(N, 4) irradiance, W/m^2, from optics.simulate: ``calibrated`` None gives the
    idealised simulator (before), else the fitted detector and light (after)."""
    mask = mask or rig.mask
    if calibrated is not None:
        detector, of = calibrated
        n, b = detector.fit.exponent[0], detector.fit.blur_scale[0]
        geom = rig.geometry.replace(photodiode_side_m=b * rig.geometry.photodiode_side_m)
        ill, e_ref = of.illumination, of.e_ref
        opt = replace(
            rig.shield,
            directional_exponent=n,
            crosstalk=of.crosstalk,
            fast_resolution=rig.settings.fast_resolution,
        )
    else:
        geom = rig.geometry
        ill, e_ref = _nominal_optics(light, rig.geometry, idealised=True)
        opt = OpticsSettings()
    el = Electronics(gain_v=e_ref / math.pi, enabled=False)
    p = np.array([[0.0, *q] for q in poses])
    r = simulate(p, tex, mask, geom, optics=opt, electronics=el, illumination=ill)
    return r.detectors_v[0]


def predict_full(
    rig: Rig, detector: DetectorFit, pose, tex, light: str, cfg=None, mask=None, grad=False
) -> torch.Tensor:
    """(4,) irradiance, W/m^2, of the fitted full model (weight maps on the texel grid)."""
    cfg = cfg or light_config(light)
    f = detector.fit
    wm = rig.weight_model(cfg, mask)
    radius = window_radius(rig.geometry, cfg.housing, pose[3])
    win = texel_window(tex.shape, tex.pixel_size_m, pose, rig.geometry, radius, periodic_sums=True)
    ctx = torch.enable_grad() if grad else torch.no_grad()
    with ctx:
        own, xt = wm.weights(
            win.gx,
            win.gy,
            pose[3],
            exponent=f.exponent[0],
            blur_scale=f.blur_scale[0],
            texel_area_m2=tex.pixel_size_m**2,
            crosstalk=detector.crosstalk_term,
        )
        fld = torch.as_tensor(_field_full(light, cfg, rig.geometry, win.gx, win.gy, pose[3]))
        g = f.gamma[light][0]
        d = g * f.crosstalk.get(light, (0.0, 0.0))[0]
        alb = torch.as_tensor(win.take(tex.image.astype(np.float64)))
        return (tent(fld * (g * own + d * xt)) * alb).sum((-1, -2)) / math.pi


@dataclass(frozen=True)
class Validation:
    """Rendered against simulated signals on textures and poses not in the fit.

    Attributes:
        metrics: light -> {"before" | "after_optics" | "after_full": signal metrics,
            "crosstalk_fraction": rendered share of each detector's light via neighbours}.
        records: light -> arrays ``ren``, ``se`` (rendered irradiance and its stderr),
            ``before``, ``optics``, ``full`` (N, 4) W/m^2; ``h``, ``yaw``, ``xt`` per pose.
        crosstalk_fraction: mean rendered crosstalk share of the shielded, unbaffled lights
            (4,), or None.
    """

    metrics: dict
    records: dict
    crosstalk_fraction: tuple | None


def validate(rig: Rig, detector: DetectorFit, light_fits: dict, progress=None) -> Validation:
    """Render validation signals per light and compare the idealised simulator, the
    calibrated simulator and the full model with them."""
    s, spec, say = rig.settings, rig.settings.spec, progress_fn(progress)
    metrics, records, fr = {}, {}, []
    for li, lt in enumerate(s.lights):
        cfg = light_config(lt)
        rng = np.random.default_rng(s.seed + 1000 + li)
        spp = spec.signal_spp * (DAYLIGHT_SPP_FACTOR if lt == "daylight" else 1)
        rec = {k: [] for k in ("ren", "se", "before", "optics", "full", "h", "yaw", "xt")}
        say(f"validation signals: {lt}, {len(spec.val_textures)} textures at {spp} spp")
        for ti, tname in enumerate(spec.val_textures):
            tex = builtin_texture(tname, pixel_size_m=VAL_PIXEL_M)
            hs = rng.uniform(0.75, 1.25, spec.val_poses_per_texture)
            poses = draw_poses(rng, hs, s.geometry.h_nom_m, yaw0=False)
            for i, pose in enumerate(poses):
                m = rig.renderer.measure(cfg, tex, pose, spp, s.seed + 7 + 100 * ti + i)
                rec["ren"].append(m["irradiance"])
                rec["se"].append(m["stderr"])
                bf = m["by_film"]
                rec["xt"].append(1 - np.diag(bf[:, :4]) / np.maximum(bf.sum(1), 1e-30))
                rec["full"].append(predict_full(rig, detector, pose, tex, lt).numpy())
                rec["h"].append(pose[3])
                rec["yaw"].append(pose[2])
            with torch.no_grad():
                rec["before"] += list(predict_optics(rig, poses, tex, lt, None).numpy())
                after = predict_optics(rig, poses, tex, lt, (detector, light_fits[lt]))
                rec["optics"] += list(after.numpy())
        rec = {k: np.array(v) for k, v in rec.items()}
        records[lt] = rec
        if cfg.housing.baffles is False and cfg.housing.shield:
            fr.append(rec["xt"].mean(0))
        metrics[lt] = {
            "before": signal_metrics(rec["ren"], rec["before"], rec["se"]),
            "after_optics": signal_metrics(rec["ren"], rec["optics"], rec["se"]),
            "after_full": signal_metrics(rec["ren"], rec["full"], rec["se"]),
            "crosstalk_fraction": rec["xt"].mean(0).tolist(),
        }
    return Validation(metrics, records, tuple(np.mean(fr, 0).tolist()) if fr else None)


@dataclass(frozen=True)
class TrajectoryStudy:
    """A rendered straight run against the models.

    Attributes:
        series: ``t`` (s), ``ren``, ``before``, ``optics``, ``full`` (T, 4) W/m^2, ``light``.
        metrics: frequencies, phase errors and signal metrics per model (plain numbers).
    """

    series: dict
    metrics: dict


def study_trajectory(
    rig: Rig, detector: DetectorFit, light_fits: dict, progress=None
) -> TrajectoryStudy:
    """A straight run at 0.3 m/s rendered over pebbles: dominant frequency and cos-sin phase
    of the rendered and simulated signals, and what the renders' noise alone does to them."""
    s, spec = rig.settings, rig.settings.spec
    lt, h_nom = s.study_light, s.geometry.h_nom_m
    cfg = light_config(lt)
    tex = builtin_texture("pebbles-1", pixel_size_m=TRAJ_PIXEL_M)
    rate = 250.0
    traj = straight_run(0.3, spec.traj_steps / rate, rate, h_nom, 0.4, 0.01, -0.02)
    progress_fn(progress)(f"trajectory: {lt}, {len(traj)} steps at {spec.traj_spp} spp")
    ts = rig.renderer.trajectory(cfg, tex, traj, spec.traj_spp, s.seed + 5)
    poses = [tuple(p[1:]) for p in traj.poses]
    with torch.no_grad():
        before = predict_optics(rig, poses, tex, lt, None).numpy()
        optics = predict_optics(rig, poses, tex, lt, (detector, light_fits[lt])).numpy()
        full = np.stack([predict_full(rig, detector, p, tex, lt).numpy() for p in poses])
    series = {
        "t": ts["t"],
        "ren": ts["irradiance"],
        "before": before,
        "optics": optics,
        "full": full,
        "light": lt,
    }
    out = {"light": lt, "steps": len(traj), "speed_m_s": 0.3, "h_m": h_nom}
    geo_f = 0.3 * s.mask_params.xi0 / s.geometry.mask_side_m / s.geometry.magnification(h_nom)
    out["expected_frequency_hz"] = geo_f
    for k in ("ren", "before", "optics", "full"):
        x = series[k]
        # the mask's passband lies near geo_f: drift below geo_f / 3 is not searched
        out[k] = dominant_frequency(
            ts["t"], x[:, 0] - x[:, 1], x[:, 2] - x[:, 3], min_abs_hz=geo_f / 3
        )
    fr = out["ren"]["frequency_hz"]
    # what the renders' Monte Carlo noise alone does to the estimate: the full model's
    # noise-free series plus Gaussian noise of the renders' standard errors, 64 draws
    rng = np.random.default_rng(s.seed + 9)
    x = series["full"]
    draws = []
    for _ in range(64):
        xn = x + rng.standard_normal(x.shape) * ts["stderr"]
        draws.append(
            dominant_frequency(
                ts["t"], xn[:, 0] - xn[:, 1], xn[:, 2] - xn[:, 3], min_abs_hz=geo_f / 3
            )["frequency_hz"]
        )
    out["ren"]["frequency_mc_rel_std"] = float(np.std(draws) / abs(np.mean(draws)))
    for k in ("before", "optics", "full"):
        out[k]["frequency_rel_error"] = abs(out[k]["frequency_hz"] / fr - 1)
        dp = (out[k]["phase_deg"] - out["ren"]["phase_deg"] + 180) % 360 - 180
        out[k]["phase_error_deg"] = float(dp)
        out[k].update(signal_metrics(series["ren"], series[k], ts["stderr"]))
    return TrajectoryStudy(series, out)


@dataclass(frozen=True)
class GradientStudy:
    """Rendered (Dr.Jit) against simulated (autograd) mask-parameter gradients.

    Attributes:
        metrics: ``light``, ``poses``, ``noise_rel`` and per model (``after_optics``,
            ``after_full``) cosine similarities and relative RMS (plain numbers).
    """

    metrics: dict


def study_gradients(
    rig: Rig, detector: DetectorFit, light_fits: dict, progress=None
) -> GradientStudy:
    """d(irradiance)/d(xi0, sigma, alpha): renders against both calibrated models."""
    s, spec = rig.settings, rig.settings.spec
    lt = s.study_light
    cfg = light_config(lt)
    tex = builtin_texture("tiles-2", pixel_size_m=VAL_PIXEL_M)
    rng = np.random.default_rng(s.seed + 77)
    poses = draw_poses(rng, rng.uniform(0.8, 1.2, spec.grad_poses), s.geometry.h_nom_m, yaw0=False)
    progress_fn(progress)(
        f"gradients: {lt}, {len(poses)} poses at {spec.grad_spp} x {spec.grad_passes}"
    )
    ren, se, opt, full = [], [], [], []
    for i, pose in enumerate(poses):
        r = rig.renderer.gradients(cfg, tex, pose, spec.grad_spp, s.seed + 3 + i, spec.grad_passes)
        ren.append(np.stack([r[f"grad_{n}"] for n in ("xi0", "sigma", "alpha")]))
        se.append(np.stack([r[f"grad_stderr_{n}"] for n in ("xi0", "sigma", "alpha")]))
        mk = Mask(s.mask_params, learnable=True)
        e = predict_optics(rig, [pose], tex, lt, (detector, light_fits[lt]), mask=mk)[0]
        opt.append(_mask_grads(mk, e))
        mk = Mask(s.mask_params, learnable=True)
        e = predict_full(rig, detector, pose, tex, lt, mask=mk, grad=True)
        full.append(_mask_grads(mk, e))
    ren, opt, full = np.array(ren), np.array(opt), np.array(full)  # (P, 3, 4)
    out = {"light": lt, "poses": len(poses)}
    for nm, sim in (("after_optics", opt), ("after_full", full)):
        d = {p: _cos(ren[:, i], sim[:, i]) for i, p in enumerate(("xi0", "sigma", "alpha"))}
        scale = np.linalg.norm(ren, axis=(0, 2), keepdims=True)
        d["all"] = _cos(ren / scale, sim / scale)
        d["unnormalised"] = _cos(ren, sim)
        dr = np.stack([ren[..., 0] - ren[..., 1], ren[..., 2] - ren[..., 3]], -1)
        dsim = np.stack([sim[..., 0] - sim[..., 1], sim[..., 2] - sim[..., 3]], -1)
        d["diff_xi0"] = _cos(dr[:, 0], dsim[:, 0])
        d["rel_rms"] = float(np.linalg.norm(sim - ren) / np.linalg.norm(ren))
        out[nm] = d
    out["noise_rel"] = float(np.linalg.norm(np.array(se)) / np.linalg.norm(ren))
    return GradientStudy(out)


@dataclass(frozen=True)
class RecoveryStudy:
    """Fits on ambient renders made with non-default detector parameters.

    Attributes:
        results: case (``angular_exponent``, ``photodiode_side_scale``) -> ``true`` value,
            fitted ``exponent``, ``blur_scale``, ``gamma`` (value, stderr) and
            ``kernel_rel_rms``.
    """

    results: dict


def study_recovery(rig: Rig, progress=None) -> RecoveryStudy:
    """Render ambient kernels with a non-default angular exponent (and photodiode side),
    fit them, and report what the fit recovers."""
    s, spec = rig.settings, rig.settings.spec
    res = {}
    rng = np.random.default_rng(s.seed + 555)
    heights = (0.8, 1.2, 1.0, 0.9)[: max(1, spec.recovery_poses)]
    poses = draw_poses(rng, heights, s.geometry.h_nom_m)
    cases = [("angular_exponent", 2.0, s.geometry)]
    if spec.recover_side_scale:
        g2 = s.geometry.replace(
            photodiode_side_m=spec.recover_side_scale * s.geometry.photodiode_side_m
        )
        cases.append(("photodiode_side_scale", spec.recover_side_scale, g2))
    for name, true, geom in cases:
        cfg = light_config("ambient", angular_exponent=true if name == "angular_exponent" else 1.0)
        rend = (
            rig.renderer
            if geom is s.geometry
            else Renderer(geom, s.mask_params, rig.cache, s.variant)
        )
        progress_fn(progress)(f"recovery: {name} = {true}")
        obs = kernel_observations(rig, "ambient", poses, spec.kernel_spp, cfg=cfg, renderer=rend)
        f = KernelFitter(rig.geometry, {"ambient": rig.weight_model(cfg)}, obs).fit(crosstalk=False)
        res[name] = {
            "true": true,
            "exponent": f.exponent,
            "blur_scale": f.blur_scale,
            "gamma": f.gamma["ambient"],
            "kernel_rel_rms": f.kernel_rel_rms["ambient"],
        }
    return RecoveryStudy(res)


@dataclass(frozen=True)
class TerrainStudy:
    """The planar, untilted full model against renders of undulating ground and tilt.

    Attributes:
        rows: per case a dict ``kind`` (planar, amplitude, pitch, roll), ``value`` (m or
            rad) and the signal metrics; the first row is planar.
    """

    rows: tuple


def study_terrain(rig: Rig, detector: DetectorFit, progress=None) -> TerrainStudy:
    """A finding, not a target: how far undulation and chassis tilt take the renders from
    the planar model."""
    s, spec = rig.settings, rig.settings.spec
    lt = s.study_light
    tex = builtin_texture("gravel", pixel_size_m=VAL_PIXEL_M)
    rng = np.random.default_rng(s.seed + 999)
    poses = draw_poses(
        rng, rng.uniform(0.9, 1.1, spec.terrain_poses), s.geometry.h_nom_m, yaw0=False
    )
    ext = (-0.25, 0.25, -0.25, 0.25)
    cases = [("planar", 0.0, light_config(lt))]
    for a in spec.terrain_amplitudes_m:
        terrain = Terrain(
            kind="undulating", amplitude_m=a, wavelength_m=0.05, seed=s.seed, extent_m=ext
        )
        cases.append(("amplitude", a, light_config(lt, terrain=terrain)))
    for t in spec.tilts_rad:
        cases.append(("pitch", t, light_config(lt, pitch_rad=t)))
        cases.append(("roll", t, light_config(lt, roll_rad=t)))
    progress_fn(progress)(f"terrain and tilt: {len(cases)} cases x {len(poses)} poses")
    with torch.no_grad():
        pred = np.stack([predict_full(rig, detector, p, tex, lt).numpy() for p in poses])
    rows = []
    for kind, val, cfg in cases:
        ren = np.stack(
            [
                rig.renderer.measure(cfg, tex, p, spec.signal_spp, s.seed + 31 + i)["irradiance"]
                for i, p in enumerate(poses)
            ]
        )
        rows.append({"kind": kind, "value": val, **signal_metrics(ren, pred)})
    return TerrainStudy(tuple(rows))


def make_calibration(
    settings: CalibrationSettings,
    detector: DetectorFit,
    light_fits: dict,
    validation: Validation,
) -> Calibration:
    """The calibration file's content: the fitted detector, each light's optics fit, the
    crosstalk weight (inverse-variance mean over lights) and the validation figures."""
    f = detector.fit
    n, b = f.exponent, f.blur_scale
    a = settings.geometry.photodiode_side_m
    lights = {
        lt: LightCalibration(
            reference_irradiance_w_m2=of.e_ref,
            illumination=of.illumination,
            crosstalk=of.crosstalk,
            stderr=of.stderr,
        )
        for lt, of in light_fits.items()
    }
    xt = list(f.crosstalk.values())
    if xt:
        w = np.array([1 / max(s, 1e-9) ** 2 for _, s in xt])
        xs = float(np.sum(w * np.array([v for v, _ in xt])) / w.sum())
        xse = float(1 / math.sqrt(w.sum()))
    else:
        xs, xse = None, None
    stderr = {"directional_exponent": n[1], "photodiode_side_m": b[1] * a}
    if xse is not None:
        stderr["crosstalk_scale"] = xse
    metrics = {}
    for lt, d in validation.metrics.items():
        metrics[f"rel_rms_detectors_before_{lt}"] = d["before"]["rel_rms_detectors"]
        metrics[f"rel_rms_detectors_after_optics_{lt}"] = d["after_optics"]["rel_rms_detectors"]
        metrics[f"rel_rms_detectors_after_full_{lt}"] = d["after_full"]["rel_rms_detectors"]
    shield = shield_optics(settings.geometry, light_config("led").housing)
    return Calibration(
        directional_exponent=n[0],
        photodiode_side_m=b[0] * a,
        lights=lights,
        h_nom_m=settings.geometry.h_nom_m,
        crosstalk_scale=xs,
        crosstalk_fraction=validation.crosstalk_fraction,
        shield_half_side_m=shield.shield_half_side_m,
        shield_depth_m=shield.shield_depth_m,
        stderr=stderr,
        metrics=metrics,
        source=f"mvio calibrate --scale {settings.scale} (seed {settings.seed})",
        fast_resolution=settings.fast_resolution,
    )
