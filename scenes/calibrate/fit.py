"""Fitting the simulator's free parameters to rendered response kernels.

Two models share the detector parameters (directional exponent n, blur scale b = effective /
nominal photodiode side):

* the **full model** (:mod:`.model`): own-film weights plus the crosstalk term, under the
  scene's illumination (ambient, tilted LED, shadowed daylight); per light a level factor
  gamma (1 = the nominal light) and a crosstalk amplitude delta (delta / gamma = the
  crosstalk visibility factor, 1 = geometric);
* the **optics model**: what ``optics.simulate`` represents: its crosstalk term (weight
  delta / gamma from the full fit) and its ``Illumination``: uniform or shadowed ambient
  light (E_ref fitted), or a tilted square cos^m LED (tilt, azimuth and size from the
  scene; position, height, exponent and E_ref fitted).

The full model is fitted first, by variable projection: for given (n, b) the kernels are
linear in (gamma, delta) per light, solved exactly; (n, b) minimise the projected residual.
The optics model's illumination is then fitted with (n, b) fixed. Standard errors come from
the Jacobian at the optimum with the residual variance, inflated by the measured
correlation of neighbouring kernel texels (the renderer's bilinear splats correlate them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from scipy.optimize import least_squares

from optics.geometry import SensorGeometry
from optics.simulator import Illumination

from .model import TexelWindow, WeightModel, optics_field, tent, texel_mean


@dataclass
class KernelObs:
    """Rendered kernels of the four detectors for one pose and light.

    Attributes:
        light: light name. pose: (x, y, yaw, h). window: the texel window.
        K: (4, nr, nc) rendered dE_k/d albedo, W/m^2 per unit albedo.
        field: (nr, nc) the scene's ground irradiance for the full model, W/m^2.
    """

    light: str
    pose: tuple
    window: TexelWindow
    K: np.ndarray
    field: np.ndarray


@dataclass(frozen=True)
class FitResult:
    """Fitted parameters (value, standard error) and kernel-fit diagnostics."""

    exponent: tuple[float, float]
    blur_scale: tuple[float, float]
    gamma: dict  # light -> (value, se)
    crosstalk: dict  # light -> (delta/gamma, se), only lights with a crosstalk term
    kernel_rel_rms: dict  # light -> relative RMS of 4 mm-binned kernels (after)
    kernel_noise_rel: dict  # light -> estimated MC noise floor of that number
    cost: float
    fixed: dict = field(default_factory=dict)


def _bin2(a: np.ndarray) -> np.ndarray:
    nr, nc = a.shape[-2] // 2 * 2, a.shape[-1] // 2 * 2
    a = a[..., :nr, :nc]
    return a.reshape(*a.shape[:-2], nr // 2, 2, nc // 2, 2).sum((-1, -3))


class KernelFitter:
    """Holds the observations and evaluates the models' kernels."""

    def __init__(self, geometry: SensorGeometry, models: dict, obs: list[KernelObs]):
        self.geometry = geometry
        self.models = models  # light -> WeightModel (per housing)
        self.obs = obs
        self.lights = sorted({o.light for o in obs})
        self.norm = {
            lt: float(
                np.sqrt(np.mean(np.concatenate([o.K.ravel() for o in obs if o.light == lt]) ** 2))
            )
            for lt in self.lights
        }

    def bases(self, exponent: float, blur: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per observation (B_own, B_xt), each (4, nr, nc): kernels for gamma = delta = 1."""
        out = []
        with torch.no_grad():
            for o in self.obs:
                wm: WeightModel = self.models[o.light]
                own, xt = wm.weights(
                    o.window.gx,
                    o.window.gy,
                    o.pose[3],
                    exponent=exponent,
                    blur_scale=blur,
                    texel_area_m2=o.window.pixel_size_m**2,
                )
                fld = torch.as_tensor(o.field)
                out.append(
                    ((tent(own * fld) / math.pi).numpy(), (tent(xt * fld) / math.pi).numpy())
                )
        return out

    def _linear(self, bases, crosstalk: bool):
        """Per light (gamma, delta) by linear least squares."""
        lin = {}
        for lt in self.lights:
            idx = [i for i, o in enumerate(self.obs) if o.light == lt]
            a_own = np.concatenate([bases[i][0].ravel() for i in idx])
            a_xt = np.concatenate([bases[i][1].ravel() for i in idx])
            y = np.concatenate([self.obs[i].K.ravel() for i in idx])
            use_xt = crosstalk and np.any(a_xt != 0)
            a = np.stack([a_own, a_xt], 1) if use_xt else a_own[:, None]
            coef, *_ = np.linalg.lstsq(a, y, rcond=None)
            lin[lt] = (float(coef[0]), float(coef[1]) if use_xt else 0.0)
        return lin

    def residuals(self, bases, lin) -> np.ndarray:
        r = []
        for o, (bo, bx) in zip(self.obs, bases):
            g, d = lin[o.light]
            r.append(((g * bo + d * bx - o.K) / self.norm[o.light]).ravel())
        return np.concatenate(r)

    def fit(
        self,
        *,
        fit_exponent: bool = True,
        fit_blur: bool = True,
        crosstalk: bool = True,
        x0=(1.0, 1.0),
    ) -> FitResult:
        free = [i for i, on in enumerate((fit_exponent, fit_blur)) if on]
        x = np.array(x0, dtype=np.float64)

        def full(xf):
            xx = x.copy()
            xx[free] = xf
            return xx

        def fun(xf):
            xx = full(xf)
            b = self.bases(xx[0], xx[1])
            return self.residuals(b, self._linear(b, crosstalk))

        if free:
            sol = least_squares(
                fun,
                x[free],
                bounds=(np.array([0.0, 0.05])[free], np.array([20.0, 5.0])[free]),
                diff_step=1e-3,
                x_scale=1.0,
                xtol=1e-5,
                ftol=1e-7,
            )
            x = full(sol.x)
        bases = self.bases(x[0], x[1])
        lin = self._linear(bases, crosstalk)
        res = self.residuals(bases, lin)
        # Jacobian over all parameters (n, b, then gamma/delta per light) for the errors
        cols, names = [], []
        for i in free:
            step = 1e-3 * max(1.0, abs(x[i]))
            xp = x.copy()
            xp[i] += step
            bp = self.bases(xp[0], xp[1])
            cols.append((self.residuals(bp, lin) - res) / step)
            names.append(("n", "b")[i])
        for lt in self.lights:
            for j, nm in enumerate(("gamma", "delta")):
                if j == 1 and lin[lt][1] == 0.0:
                    continue
                col = []
                for o, bs in zip(self.obs, bases):
                    col.append(
                        (bs[j] / self.norm[o.light]).ravel()
                        if o.light == lt
                        else np.zeros(o.K.size)
                    )
                cols.append(np.concatenate(col))
                names.append((nm, lt))
        jac = np.stack(cols, 1)
        cov = _covariance(jac, res, self._correlation_factor(bases, lin))
        se = dict(zip(names, np.sqrt(np.clip(np.diag(cov), 0, None))))
        idx = {nm: i for i, nm in enumerate(names)}
        gamma = {lt: (lin[lt][0], float(se[("gamma", lt)])) for lt in self.lights}
        xtalk = {}
        for lt in self.lights:
            g, d = lin[lt]
            if d == 0.0:
                continue
            ig, id_ = idx[("gamma", lt)], idx[("delta", lt)]
            jg = np.array([-d / g**2, 1.0 / g])
            sub = cov[np.ix_([ig, id_], [ig, id_])]
            xtalk[lt] = (d / g, float(np.sqrt(max(jg @ sub @ jg, 0.0))))
        rel, noise = self.kernel_metrics(bases, lin)
        return FitResult(
            exponent=(float(x[0]), float(se.get("n", 0.0))),
            blur_scale=(float(x[1]), float(se.get("b", 0.0))),
            gamma=gamma,
            crosstalk=xtalk,
            kernel_rel_rms=rel,
            kernel_noise_rel=noise,
            cost=float(0.5 * res @ res),
            fixed={"exponent": not fit_exponent, "blur": not fit_blur},
        )

    def _correlation_factor(self, bases, lin) -> float:
        """Var(sum of 2x2 residual blocks) / (4 Var(residual)): 1 for independent texels."""
        num, den = 0.0, 0.0
        for o, (bo, bx) in zip(self.obs, bases):
            g, d = lin[o.light]
            r = (g * bo + d * bx - o.K) / self.norm[o.light]
            num += float((_bin2(r) ** 2).sum())
            den += float((r**2).sum())
        return max(1.0, num / max(den, 1e-300))

    def kernel_metrics(self, bases, lin):
        """Relative RMS of 4-texel-binned kernels per light, and a noise-floor estimate
        (the same statistic between the rendered kernel and its 2x2 smoothed self)."""
        rel, noise = {}, {}
        for lt in self.lights:
            num = den = nn = 0.0
            for o, (bo, bx) in zip(self.obs, bases):
                if o.light != lt:
                    continue
                g, d = lin[lt]
                kb, mb = _bin2(o.K), _bin2(g * bo + d * bx)
                num += float(((mb - kb) ** 2).sum())
                den += float((kb**2).sum())
                # noise: difference of the two diagonal 2x2 halves of each bin estimates it
                k = o.K[..., : o.K.shape[-2] // 2 * 2, : o.K.shape[-1] // 2 * 2]
                a = k[..., 0::2, 0::2] + k[..., 1::2, 1::2]
                b = k[..., 0::2, 1::2] + k[..., 1::2, 0::2]
                m_ = g * bo + d * bx
                m_ = m_[..., : k.shape[-2], : k.shape[-1]]
                ma = m_[..., 0::2, 0::2] + m_[..., 1::2, 1::2]
                mbb = m_[..., 0::2, 1::2] + m_[..., 1::2, 0::2]
                nn += float((((a - b) - (ma - mbb)) ** 2).sum())
            rel[lt] = math.sqrt(num / den)
            noise[lt] = math.sqrt(nn / den)
        return rel, noise


def _covariance(jac: np.ndarray, res: np.ndarray, corr: float) -> np.ndarray:
    dof = max(1, len(res) - jac.shape[1])
    s2 = float(res @ res) / dof * corr
    jtj = jac.T @ jac
    return np.linalg.pinv(jtj) * s2


# ------------------------------------------------------------ optics model
@dataclass(frozen=True)
class OpticsLightFit:
    """Fitted optics Illumination and its reference irradiance for one light."""

    illumination: Illumination
    e_ref: float
    stderr: dict
    kernel_rel_rms: float
    crosstalk: float = 0.0


def fit_optics_light(
    fitter: KernelFitter,
    light: str,
    exponent: float,
    blur: float,
    initial: Illumination,
    e_ref0: float,
    crosstalk: float = 0.0,
    fit_exponent: bool = False,
) -> OpticsLightFit:
    """Fit optics' Illumination for ``light`` (LED: position, height, exponent; otherwise
    E_ref only) on the kernels, with the detector parameters and the crosstalk weight fixed
    (0: own film only). The LED's cos^m exponent stays at ``initial``'s unless
    ``fit_exponent``: on 2 mm kernels it trades off against the LED's height and position
    (fitted m = 0.76 for the scene's Lambertian LED, and a worse validation error)."""
    g = fitter.geometry
    obs = [o for o in fitter.obs if o.light == light]
    owns = []
    with torch.no_grad():
        for o in obs:
            own, xt = fitter.models[light].weights(
                o.window.gx,
                o.window.gy,
                o.pose[3],
                exponent=exponent,
                blur_scale=blur,
                texel_area_m2=o.window.pixel_size_m**2,
                crosstalk=crosstalk > 0,
            )
            owns.append(own + crosstalk * xt)
    y = np.concatenate([o.K.ravel() for o in obs])
    norm = fitter.norm[light]

    def basis(ill: Illumination):
        cols = []
        for o, own in zip(obs, owns):
            fld = texel_mean(
                lambda x, y, h=o.pose[3]: optics_field(ill, g, x, y, h), o.window.gx, o.window.gy
            )
            fld = torch.as_tensor(fld)
            cols.append((tent(own * fld) / math.pi).numpy().ravel())
        return np.concatenate(cols)

    def make(p) -> Illumination:
        return replace(
            initial,
            ambient=0.0,
            led_irradiance=1.0,
            led_xy_m=(float(p[0]), float(p[1])),
            led_height_above_mask_m=float(p[2]),
            led_exponent=float(p[3]),
        )

    def project(a):
        e = float(a @ y / (a @ a))
        return e, (e * a - y) / norm

    def binned_rel(a, e):
        # the full model's statistic (KernelFitter.kernel_metrics): 2 x 2-binned kernels
        num = den = 0.0
        i = 0
        for o in obs:
            n = o.K.size
            kb = _bin2(o.K)
            mb = _bin2(e * a[i : i + n].reshape(o.K.shape))
            num += float(((mb - kb) ** 2).sum())
            den += float((kb**2).sum())
            i += n
        return math.sqrt(num / den)

    if initial.led_irradiance == 0:
        a = basis(initial)
        e, r = project(a)
        jac = (a / norm)[:, None]
        se = np.sqrt(np.diag(_covariance(jac, r, 1.0)))
        rel = binned_rel(a, e)
        return OpticsLightFit(
            initial,
            e * initial.ambient,
            {"reference_irradiance_w_m2": float(se[0])},
            rel,
            crosstalk,
        )
    h_min = min(o.pose[3] for o in obs)
    p0 = np.array([*initial.led_xy_m, initial.led_height_above_mask_m, initial.led_exponent])
    lo = np.array([-0.3, -0.3, -h_min + 2e-3, 0.0])
    hi = np.array([0.3, 0.3, 0.5, 50.0])
    nf = 4 if fit_exponent else 3

    def full_p(q):
        return np.concatenate([q, p0[nf:]])

    sol = least_squares(
        lambda q: project(basis(make(full_p(q))))[1],
        np.clip(p0, lo, hi)[:nf],
        bounds=(lo[:nf], hi[:nf]),
        diff_step=1e-3,
        x_scale=np.array([0.01, 0.01, 0.01, 1.0])[:nf],
    )
    ill = make(full_p(sol.x))
    a = basis(ill)
    e, r = project(a)
    jac = np.concatenate([sol.jac, (a / norm)[:, None]], 1)
    se = np.sqrt(np.clip(np.diag(_covariance(jac, r, 1.0)), 0, None))
    se = np.concatenate([se[:nf], [0.0] * (4 - nf), se[nf:]])
    rel = binned_rel(a, e)
    return OpticsLightFit(
        ill,
        e,
        {
            "led_xy_m": (float(se[0]), float(se[1])),
            "led_height_above_mask_m": float(se[2]),
            "led_exponent": float(se[3]),
            "reference_irradiance_w_m2": float(se[4]),
        },
        rel,
        crosstalk,
    )
