"""``run_calibration``: render, fit, validate, write ``calibration.toml`` and ``report.md``."""

from __future__ import annotations

import math
import time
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
from .fit import KernelFitter, KernelObs, fit_optics_light
from .model import (
    WeightModel,
    daylight_optics,
    led_ground_irradiance,
    optics_led_nominal,
    shield_optics,
    sky_view_fraction,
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
    ),
    "small": ScaleSpec(
        fit_heights=(0.75, 0.875, 1.0, 1.125, 1.25),
        kernel_spp=1 << 18,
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
    ),
}
DAYLIGHT_SPP_FACTOR = 4  # daylight under the shield is the noisy case
FIT_TEXTURE = ("fractal", 0, 2e-3)  # kernels do not depend on albedo values: only the grid
VAL_PIXEL_M = 0.5e-3
TRAJ_PIXEL_M = 1e-3


@dataclass(frozen=True)
class CalibrationSummary:
    """What :func:`run_calibration` produced (all metrics are plain floats).

    Attributes:
        out_dir, calibration_path, report_path: outputs. figures: name -> PNG path.
        parameters: name -> (value, standard error).
        validation: light -> {"before" | "after_optics" | "after_full": metrics dict}.
        trajectory, gradients, recovery, terrain, kernels: further results.
        renders: {"rendered": n, "cached": n, "render_seconds": s}. seconds: wall time.
    """

    out_dir: Path
    calibration_path: Path
    report_path: Path
    figures: dict
    parameters: dict
    validation: dict
    trajectory: dict
    gradients: dict
    recovery: dict
    terrain: dict
    kernels: dict
    renders: dict
    seconds: float
    scale: str
    lights: tuple = field(default=LIGHTS)


# ------------------------------------------------------------------ helpers
def _field_full(light: str, cfg, geometry, gx, gy, h) -> np.ndarray:
    if light == "ambient":
        return np.full(np.shape(gx), cfg.ambient_irradiance_w_m2)
    if light == "led":
        return texel_mean(lambda x, y: led_ground_irradiance(geometry, cfg.led, x, y, h), gx, gy)
    return cfg.daylight.irradiance_w_m2 * sky_view_fraction(geometry, cfg.housing, gx, gy, h)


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


def _poses(rng, heights, h_nom, yaw0=True):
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


# ----------------------------------------------------------------- the run
class _Run:
    def __init__(
        self,
        out_dir,
        scale,
        cache_dir,
        lights,
        seed,
        variant,
        mask_params,
        geometry,
        crosstalk_term,
        fit_exponent,
        fit_blur,
        progress,
    ):
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.spec = SCALE_SPECS[scale]
        self.scale = scale
        self.geometry = geometry
        self.mask_params = mask_params
        self.lights = tuple(lights)
        self.seed = seed
        self.cache = RenderCache(Path(cache_dir) if cache_dir else self.out / "render_cache")
        self.renderer = Renderer(geometry, mask_params, self.cache, variant)
        self.variant = variant
        self.crosstalk_term = crosstalk_term
        self.fit_exponent, self.fit_blur = fit_exponent, fit_blur
        self.say = progress or (lambda s: None)
        self.rng = np.random.default_rng(seed)
        self.h_nom = geometry.h_nom_m
        self.mask = Mask(mask_params, learnable=False)

    def wm(self, cfg, mask=None) -> WeightModel:
        return WeightModel(self.geometry, mask or self.mask, cfg.housing)

    # ---------------------------------------------------------- kernels
    def kernel_obs(self, light, poses, spp, cfg=None, renderer=None) -> list[KernelObs]:
        cfg = cfg or light_config(light)
        renderer = renderer or self.renderer
        name, s, ps = FIT_TEXTURE
        tex = builtin_texture(name, s, ps)
        obs = []
        for i, pose in enumerate(poses):
            radius = window_radius(self.geometry, cfg.housing, pose[3])
            win = texel_window(tex.shape, ps, pose, self.geometry, radius)
            ks = [
                renderer.kernel(cfg, tex, pose, k, spp, self.seed + 1000 * i + k, win)["K"]
                for k in range(4)
            ]
            fld = _field_full(light, cfg, self.geometry, win.gx, win.gy, pose[3])
            obs.append(KernelObs(light, pose, win, np.stack(ks).astype(np.float64), fld))
        return obs

    def fit(self):
        spec = self.spec
        self.fit_poses = {}
        obs = []
        for li, lt in enumerate(self.lights):
            rng = np.random.default_rng(self.seed + 17 * li)
            poses = _poses(rng, spec.fit_heights, self.h_nom)
            self.fit_poses[lt] = poses
            spp = spec.kernel_spp * (DAYLIGHT_SPP_FACTOR if lt == "daylight" else 1)
            self.say(f"kernels: {lt}, {len(poses)} poses x 4 detectors at {spp} spp")
            obs += self.kernel_obs(lt, poses, spp)
        models = {lt: self.wm(light_config(lt)) for lt in self.lights}
        self.fitter = KernelFitter(self.geometry, models, obs)
        if "ambient" in self.lights and (self.fit_exponent or self.fit_blur):
            # the detector's parameters where the light is known exactly (the idealisation),
            # then each light's level and crosstalk with them fixed
            self.say("fitting the detector (n, blur) on the ambient kernels")
            amb = [o for o in obs if o.light == "ambient"]
            det = KernelFitter(self.geometry, {"ambient": models["ambient"]}, amb).fit(
                fit_exponent=self.fit_exponent, fit_blur=self.fit_blur, crosstalk=False
            )
            self.say("fitting each light's level and crosstalk on its kernels")
            self.full = self.fitter.fit(
                fit_exponent=False,
                fit_blur=False,
                crosstalk=self.crosstalk_term,
                x0=(det.exponent[0], det.blur_scale[0]),
            )
            self.full.exponent, self.full.blur_scale = det.exponent, det.blur_scale
            self.full.fixed = det.fixed
        else:
            self.say("fitting the full model (detector + crosstalk + illumination) on kernels")
            self.full = self.fitter.fit(
                fit_exponent=self.fit_exponent,
                fit_blur=self.fit_blur,
                crosstalk=self.crosstalk_term,
            )
        # before: nominal parameters, kernel metrics
        b0 = self.fitter.bases(1.0, 1.0)
        lin0 = {lt: (1.0, 0.0) for lt in self.fitter.lights}
        self.kernel_before = self.fitter.kernel_metrics(b0, lin0)[0]
        n, b = self.full.exponent[0], self.full.blur_scale[0]
        self.optics_fits = {}
        for lt in self.lights:
            ill0, e0 = _nominal_optics(lt, self.geometry, idealised=False)
            xt = self.full.crosstalk.get(lt, (0.0, 0.0))[0]
            self.say(f"fitting optics' illumination for {lt}")
            self.optics_fits[lt] = fit_optics_light(self.fitter, lt, n, b, ill0, e0, xt)

    def calibration(self) -> Calibration:
        n, b = self.full.exponent, self.full.blur_scale
        a = self.geometry.photodiode_side_m
        lights = {}
        for lt, of in self.optics_fits.items():
            lights[lt] = LightCalibration(
                reference_irradiance_w_m2=of.e_ref,
                illumination=of.illumination,
                crosstalk=of.crosstalk,
                stderr=of.stderr,
            )
        xt = [v for v in self.full.crosstalk.values()]
        if xt:
            w = np.array([1 / max(s, 1e-9) ** 2 for _, s in xt])
            xs = float(np.sum(w * np.array([v for v, _ in xt])) / w.sum())
            xse = float(1 / math.sqrt(w.sum()))
        else:
            xs, xse = None, None
        frac = self.crosstalk_fraction
        stderr = {"directional_exponent": n[1], "photodiode_side_m": b[1] * a}
        if xse is not None:
            stderr["crosstalk_scale"] = xse
        metrics = {}
        for lt, d in self.validation.items():
            metrics[f"rel_rms_detectors_before_{lt}"] = d["before"]["rel_rms_detectors"]
            metrics[f"rel_rms_detectors_after_optics_{lt}"] = d["after_optics"]["rel_rms_detectors"]
            metrics[f"rel_rms_detectors_after_full_{lt}"] = d["after_full"]["rel_rms_detectors"]
        return Calibration(
            directional_exponent=n[0],
            photodiode_side_m=b[0] * a,
            lights=lights,
            h_nom_m=self.h_nom,
            crosstalk_scale=xs,
            crosstalk_fraction=frac,
            shield_half_side_m=self.shield.shield_half_side_m,
            shield_depth_m=self.shield.shield_depth_m,
            stderr=stderr,
            metrics=metrics,
            source=f"mvio calibrate --scale {self.scale} (seed {self.seed})",
        )

    # ------------------------------------------------------- predictions
    def predict_optics(self, poses, tex, light, calibrated: bool, mask=None):
        """(N, 4) irradiance W/m^2 from optics.simulate (before: nominal; after: fitted)."""
        mask = mask or self.mask
        if calibrated:
            n, b = self.full.exponent[0], self.full.blur_scale[0]
            geom = self.geometry.replace(photodiode_side_m=b * self.geometry.photodiode_side_m)
            of = self.optics_fits[light]
            ill, e_ref = of.illumination, of.e_ref
            opt = replace(self.shield, directional_exponent=n, crosstalk=of.crosstalk)
        else:
            n, geom = 1.0, self.geometry
            ill, e_ref = _nominal_optics(light, self.geometry, idealised=True)
            opt = OpticsSettings()
        el = Electronics(gain_v=e_ref / math.pi, enabled=False)
        p = np.array([[0.0, *q] for q in poses])
        r = simulate(
            p,
            tex,
            mask,
            geom,
            optics=opt,
            electronics=el,
            illumination=ill,
        )
        return r.detectors_v[0]

    @property
    def shield(self) -> OpticsSettings:
        """The shield of the lights with crosstalk (the default housing) as optics settings."""
        return shield_optics(self.geometry, light_config("led").housing)

    def predict_full(self, pose, tex, light, cfg=None, mask=None, grad=False):
        cfg = cfg or light_config(light)
        wm = self.wm(cfg, mask)
        radius = window_radius(self.geometry, cfg.housing, pose[3])
        win = texel_window(
            tex.shape, tex.pixel_size_m, pose, self.geometry, radius, periodic_sums=True
        )
        ctx = torch.enable_grad() if grad else torch.no_grad()
        with ctx:
            own, xt = wm.weights(
                win.gx,
                win.gy,
                pose[3],
                exponent=self.full.exponent[0],
                blur_scale=self.full.blur_scale[0],
                texel_area_m2=tex.pixel_size_m**2,
                crosstalk=self.crosstalk_term,
            )
            fld = torch.as_tensor(_field_full(light, cfg, self.geometry, win.gx, win.gy, pose[3]))
            g = self.full.gamma[light][0]
            d = g * self.full.crosstalk.get(light, (0.0, 0.0))[0]
            alb = torch.as_tensor(win.take(tex.image.astype(np.float64)))
            return (tent(fld * (g * own + d * xt)) * alb).sum((-1, -2)) / math.pi

    # -------------------------------------------------------- validation
    def validate(self):
        spec = self.spec
        self.validation, self.val_records = {}, {}
        fr = []
        for li, lt in enumerate(self.lights):
            cfg = light_config(lt)
            rng = np.random.default_rng(self.seed + 1000 + li)
            spp = spec.signal_spp * (DAYLIGHT_SPP_FACTOR if lt == "daylight" else 1)
            rec = {k: [] for k in ("ren", "se", "before", "optics", "full", "h", "yaw", "xt")}
            self.say(f"validation signals: {lt}, {len(spec.val_textures)} textures at {spp} spp")
            for ti, tname in enumerate(spec.val_textures):
                tex = builtin_texture(tname, pixel_size_m=VAL_PIXEL_M)
                hs = rng.uniform(0.75, 1.25, spec.val_poses_per_texture)
                poses = _poses(rng, hs, self.h_nom, yaw0=False)
                for i, pose in enumerate(poses):
                    m = self.renderer.measure(cfg, tex, pose, spp, self.seed + 7 + 100 * ti + i)
                    rec["ren"].append(m["irradiance"])
                    rec["se"].append(m["stderr"])
                    bf = m["by_film"]
                    rec["xt"].append(1 - np.diag(bf[:, :4]) / np.maximum(bf.sum(1), 1e-30))
                    rec["full"].append(self.predict_full(pose, tex, lt).numpy())
                    rec["h"].append(pose[3])
                    rec["yaw"].append(pose[2])
                with torch.no_grad():
                    rec["before"] += list(self.predict_optics(poses, tex, lt, False).numpy())
                    rec["optics"] += list(self.predict_optics(poses, tex, lt, True).numpy())
            rec = {k: np.array(v) for k, v in rec.items()}
            self.val_records[lt] = rec
            if cfg.housing.baffles is False and cfg.housing.shield:
                fr.append(rec["xt"].mean(0))
            self.validation[lt] = {
                "before": signal_metrics(rec["ren"], rec["before"], rec["se"]),
                "after_optics": signal_metrics(rec["ren"], rec["optics"], rec["se"]),
                "after_full": signal_metrics(rec["ren"], rec["full"], rec["se"]),
                "crosstalk_fraction": rec["xt"].mean(0).tolist(),
            }
        self.crosstalk_fraction = tuple(np.mean(fr, 0).tolist()) if fr else None

    def trajectory(self):
        spec = self.spec
        lt = "led" if "led" in self.lights else self.lights[0]
        cfg = light_config(lt)
        tex = builtin_texture("pebbles-1", pixel_size_m=TRAJ_PIXEL_M)
        rate = 250.0
        traj = straight_run(0.3, spec.traj_steps / rate, rate, self.h_nom, 0.4, 0.01, -0.02)
        self.say(f"trajectory: {lt}, {len(traj)} steps at {spec.traj_spp} spp")
        ts = self.renderer.trajectory(cfg, tex, traj, spec.traj_spp, self.seed + 5)
        poses = [tuple(p[1:]) for p in traj.poses]
        with torch.no_grad():
            before = self.predict_optics(poses, tex, lt, False).numpy()
            optics = self.predict_optics(poses, tex, lt, True).numpy()
            full = np.stack([self.predict_full(p, tex, lt).numpy() for p in poses])
        self.traj = {
            "t": ts["t"],
            "ren": ts["irradiance"],
            "before": before,
            "optics": optics,
            "full": full,
            "light": lt,
        }
        out = {"light": lt, "steps": len(traj), "speed_m_s": 0.3, "h_m": self.h_nom}
        geo_f = (
            0.3
            * self.mask_params.xi0
            / self.geometry.mask_side_m
            / self.geometry.magnification(self.h_nom)
        )
        out["expected_frequency_hz"] = geo_f
        for k in ("ren", "before", "optics", "full"):
            x = self.traj[k]
            # the mask's passband lies near geo_f: drift below geo_f / 3 is not searched
            out[k] = dominant_frequency(
                ts["t"], x[:, 0] - x[:, 1], x[:, 2] - x[:, 3], min_abs_hz=geo_f / 3
            )
        fr = out["ren"]["frequency_hz"]
        # what the renders' Monte Carlo noise alone does to the estimate: the full model's
        # noise-free series plus Gaussian noise of the renders' standard errors, 64 draws
        rng = np.random.default_rng(self.seed + 9)
        x = self.traj["full"]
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
            out[k].update(signal_metrics(self.traj["ren"], self.traj[k], ts["stderr"]))
        self.traj_metrics = out

    def gradients(self):
        spec = self.spec
        lt = "led" if "led" in self.lights else self.lights[0]
        cfg = light_config(lt)
        tex = builtin_texture("tiles-2", pixel_size_m=VAL_PIXEL_M)
        rng = np.random.default_rng(self.seed + 77)
        poses = _poses(rng, rng.uniform(0.8, 1.2, spec.grad_poses), self.h_nom, yaw0=False)
        self.say(f"gradients: {lt}, {len(poses)} poses at {spec.grad_spp} x {spec.grad_passes}")
        ren, se, opt, full = [], [], [], []
        for i, pose in enumerate(poses):
            r = self.renderer.gradients(
                cfg, tex, pose, spec.grad_spp, self.seed + 3 + i, spec.grad_passes
            )
            ren.append(np.stack([r[f"grad_{n}"] for n in ("xi0", "sigma", "alpha")]))
            se.append(np.stack([r[f"grad_stderr_{n}"] for n in ("xi0", "sigma", "alpha")]))
            mk = Mask(self.mask_params, learnable=True)
            e = self.predict_optics([pose], tex, lt, True, mask=mk)[0]
            opt.append(_mask_grads(mk, e))
            mk = Mask(self.mask_params, learnable=True)
            e = self.predict_full(pose, tex, lt, mask=mk, grad=True)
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
        self.grad_metrics = out

    def recovery(self):
        """Fits on renders with a non-default angular exponent (and photodiode side)."""
        spec = self.spec
        res = {}
        rng = np.random.default_rng(self.seed + 555)
        heights = (0.8, 1.2, 1.0, 0.9)[: max(1, spec.recovery_poses)]
        poses = _poses(rng, heights, self.h_nom)
        cases = [("angular_exponent", 2.0, self.geometry)]
        if spec.recover_side_scale:
            g2 = self.geometry.replace(
                photodiode_side_m=spec.recover_side_scale * self.geometry.photodiode_side_m
            )
            cases.append(("photodiode_side_scale", spec.recover_side_scale, g2))
        for name, true, geom in cases:
            cfg = light_config(
                "ambient", angular_exponent=true if name == "angular_exponent" else 1.0
            )
            rend = (
                self.renderer
                if geom is self.geometry
                else Renderer(geom, self.mask_params, self.cache, self.variant)
            )
            self.say(f"recovery: {name} = {true}")
            obs = self.kernel_obs("ambient", poses, spec.kernel_spp, cfg=cfg, renderer=rend)
            f = KernelFitter(self.geometry, {"ambient": self.wm(cfg)}, obs).fit(crosstalk=False)
            res[name] = {
                "true": true,
                "exponent": f.exponent,
                "blur_scale": f.blur_scale,
                "gamma": f.gamma["ambient"],
                "kernel_rel_rms": f.kernel_rel_rms["ambient"],
            }
        self.recovery_res = res

    def terrain(self):
        spec = self.spec
        lt = "led" if "led" in self.lights else self.lights[0]
        tex = builtin_texture("gravel", pixel_size_m=VAL_PIXEL_M)
        rng = np.random.default_rng(self.seed + 999)
        poses = _poses(rng, rng.uniform(0.9, 1.1, spec.terrain_poses), self.h_nom, yaw0=False)
        ext = (-0.25, 0.25, -0.25, 0.25)
        rows = []
        base = None
        cases = [("planar", 0.0, light_config(lt))]
        for a in spec.terrain_amplitudes_m:
            cases.append(
                (
                    "amplitude",
                    a,
                    light_config(
                        lt,
                        terrain=Terrain(
                            kind="undulating",
                            amplitude_m=a,
                            wavelength_m=0.05,
                            seed=self.seed,
                            extent_m=ext,
                        ),
                    ),
                )
            )
        for t in spec.tilts_rad:
            cases.append(("pitch", t, light_config(lt, pitch_rad=t)))
            cases.append(("roll", t, light_config(lt, roll_rad=t)))
        self.say(f"terrain and tilt: {len(cases)} cases x {len(poses)} poses")
        with torch.no_grad():
            pred = np.stack([self.predict_full(p, tex, lt).numpy() for p in poses])
        for kind, val, cfg in cases:
            ren = np.stack(
                [
                    self.renderer.measure(cfg, tex, p, spec.signal_spp, self.seed + 31 + i)[
                        "irradiance"
                    ]
                    for i, p in enumerate(poses)
                ]
            )
            m = signal_metrics(ren, pred)
            if kind == "planar":
                base = m
            rows.append({"kind": kind, "value": val, **m})
        self.terrain_rows = rows
        self.terrain_base = base


def run_calibration(
    out_dir,
    scale: str = "small",
    *,
    cache_dir=None,
    lights=LIGHTS,
    seed: int = 0,
    variant: str | None = None,
    mask_params: MaskParams = FIXED_GABOR,
    geometry: SensorGeometry | None = None,
    crosstalk_term: bool = True,
    fit_exponent: bool = True,
    fit_blur: bool = True,
    extras: bool = True,
    progress=None,
) -> CalibrationSummary:
    """Render a calibration set, fit the simulator, validate it, write the report.

    Args:
        out_dir: everything is written under it: ``calibration.toml``, ``report.md``,
            ``figures/*.png``, ``render_cache/`` (unless ``cache_dir``).
        scale: ``tiny`` (tests, demo: about a minute or two on 2 cores), ``small``, ``full``.
        cache_dir: content-addressed render cache (default ``out_dir/render_cache``); a
            rerun with other fit settings renders nothing.
        lights: which of ``ambient`` (idealised), ``led``, ``daylight`` to fit and validate.
        crosstalk_term, fit_exponent, fit_blur: fit settings (no effect on the renders).
        extras: also the trajectory, gradients, recovery and terrain/tilt studies.
        progress: callable taking a status line (e.g. ``print``), or None.
    """
    if scale not in SCALES:
        raise ValueError(f"scale must be one of {SCALES}, got {scale!r}")
    for lt in lights:
        if lt not in LIGHTS:
            raise ValueError(f"unknown light {lt!r}; choose from {LIGHTS}")
    t0 = time.perf_counter()
    geometry = geometry or SensorGeometry()
    run = _Run(
        out_dir,
        scale,
        cache_dir,
        lights,
        seed,
        variant,
        mask_params,
        geometry,
        crosstalk_term,
        fit_exponent,
        fit_blur,
        progress,
    )
    from ..variant import set_variant

    set_variant(variant)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small tensors: one thread is faster, and the cores are shared
    try:
        run.fit()
        run.validate()
        run.traj_metrics = run.grad_metrics = run.recovery_res = None
        run.terrain_rows = []
        if extras:
            run.trajectory()
            run.gradients()
            run.recovery()
            run.terrain()
    finally:
        torch.set_num_threads(threads)
    cal = run.calibration()
    cal_path = cal.save(run.out / "calibration.toml")
    from .report import write_report

    figures, report_path = write_report(run, cal)
    a = geometry.photodiode_side_m
    params = {
        "directional_exponent": run.full.exponent,
        "blur_scale": run.full.blur_scale,
        "photodiode_side_m": (run.full.blur_scale[0] * a, run.full.blur_scale[1] * a),
    }
    for lt, v in run.full.gamma.items():
        params[f"light_level_{lt}"] = v
    for lt, v in run.full.crosstalk.items():
        params[f"crosstalk_scale_{lt}"] = v
    for lt, of in run.optics_fits.items():
        params[f"reference_irradiance_w_m2_{lt}"] = (
            of.e_ref,
            of.stderr.get("reference_irradiance_w_m2", 0.0),
        )
    kernels = {
        lt: {
            "before": run.kernel_before[lt],
            "after_full": run.full.kernel_rel_rms[lt],
            "after_optics": run.optics_fits[lt].kernel_rel_rms,
            "noise": run.full.kernel_noise_rel[lt],
        }
        for lt in run.fitter.lights
    }
    return CalibrationSummary(
        out_dir=run.out,
        calibration_path=cal_path,
        report_path=report_path,
        figures=figures,
        parameters=params,
        validation=run.validation,
        trajectory=run.traj_metrics or {},
        gradients=run.grad_metrics or {},
        recovery=run.recovery_res or {},
        terrain={"rows": run.terrain_rows},
        kernels=kernels,
        renders={
            "rendered": run.cache.misses,
            "cached": run.cache.hits,
            "render_seconds": run.cache.seconds,
        },
        seconds=time.perf_counter() - t0,
        scale=scale,
        lights=tuple(lights),
    )
