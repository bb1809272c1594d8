"""Differential validation: s_cos, s_sin rendered directly (:mod:`scenes.differential`) against
the calibrated optics simulator, on held-out textures and poses and along a straight run.

The metrics are plain functions of arrays (tested against closed forms); the study
:func:`validate_differential` renders, predicts and applies them per light.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from optics.textures import builtin_texture
from optics.trajectory import straight_run

from .pipeline import (
    DAYLIGHT_SPP_FACTOR,
    VAL_PIXEL_M,
    dominant_frequency,
    draw_poses,
    predict_optics,
    progress_fn,
)
from .renders import light_config

# the targets (issue 15)
TARGETS = {
    "excess_rel_rms": 0.02,  # relative RMS error of s_cos, s_sin beyond render noise, at most
    "correlation": 0.999,  # at least
    "frequency_rel_error": 1e-3,  # dominant frequency along a straight run, at most
    "phase_error_deg": 0.5,  # |cos-sin phase error| at the dominant frequency, at most
}
TRAJ_SPEED_M_S = 0.3
TRAJ_RATE_HZ = 250.0
TRAJ_TEXTURE = ("pebbles-1", 1e-3)  # not in the fit (fractal) nor the pose set
NOISE_DRAWS = 32  # Gaussian draws of the render noise for the spread of frequency and phase


def signal_error_metrics(ren: np.ndarray, se: np.ndarray, sim: np.ndarray) -> dict:
    """Relative RMS error, its part beyond the render noise, and correlation of one signal.

    ``ren`` rendered values with standard errors ``se``, ``sim`` predicted, any shape
    (flattened). With ren = s + noise, E mean((sim - ren)^2) = mean((sim - s)^2) + mean(se^2)
    and E mean(ren^2) = mean(s^2) + mean(se^2), so

        rel_rms        = RMS(sim - ren) / RMS(ren)
        excess_rel_rms = sqrt(max(0, mean((sim - ren)^2) - mean(se^2)) / (mean(ren^2) - mean(se^2)))
        noise_rel      = RMS(se) / sqrt(mean(ren^2) - mean(se^2))

    (the signal power in the denominators is the noise-corrected one). ``correlation`` is
    Pearson's over the samples. ``excess_resolution`` = noise_rel (2 / n)^(1/4) is the
    figure one standard deviation of the n-sample noise power (Gaussian: sqrt(2 / n)
    mean(se^2)) alone produces: an excess below it is not resolved.
    ``correlation_ceiling`` = sqrt(1 - mean(se^2) / var(ren)) is the correlation an exact
    prediction has with renders of this noise. ``gain`` = sum(ren sim) / sum(sim^2) (the
    least-squares ren ~ gain sim) and ``excess_after_gain``, the beyond-noise error of
    gain x sim, tell a scale error from a shape error.
    """
    ren, se, sim = (np.ravel(np.asarray(a, float)) for a in (ren, se, sim))
    if not (ren.shape == se.shape == sim.shape) or ren.size < 2:
        raise ValueError(
            f"ren, se, sim must have one shape with >= 2 samples, got {ren.shape}, {se.shape}, "
            f"{sim.shape}"
        )
    err2, n2, p2 = np.mean((sim - ren) ** 2), np.mean(se**2), np.mean(ren**2)
    sig2 = max(p2 - n2, 1e-300)
    ok = ren.std() > 0 and sim.std() > 0
    corr = float(np.corrcoef(ren, sim)[0, 1]) if ok else float("nan")
    ceil = math.sqrt(max(1.0 - n2 / ren.var(), 0.0)) if ren.std() > 0 else float("nan")
    ss = float(np.sum(sim**2))
    gain = float(np.sum(ren * sim) / ss) if ss > 0 else float("nan")
    err2g = np.mean((gain * sim - ren) ** 2) if ss > 0 else float("nan")
    return {
        "rel_rms": float(math.sqrt(err2 / p2)),
        "excess_rel_rms": float(math.sqrt(max(err2 - n2, 0.0) / sig2)),
        "noise_rel": float(math.sqrt(n2 / sig2)),
        "excess_resolution": float(math.sqrt(n2 / sig2) * (2.0 / ren.size) ** 0.25),
        "correlation": corr,
        "correlation_ceiling": ceil,
        "gain": gain,
        "excess_after_gain": float(math.sqrt(max(err2g - n2, 0.0) / sig2)),
        "n": int(ren.size),
    }


def _detrend_window(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Least-squares line removed and a Hann window applied (as
    :func:`~scenes.calibrate.pipeline.dominant_frequency` does before its search)."""
    a = np.polyfit(t - t.mean(), x, 1)
    win = np.hanning(len(t)) if len(t) > 2 else np.ones(len(t))
    return (x - np.polyval(a, t - t.mean())) * win


def cos_sin_phase_deg(t, s_cos, s_sin, frequency_hz: float) -> float:
    """Phase (deg) of s_cos relative to s_sin at ``frequency_hz``: the argument of the
    cross-spectrum C(f) S(f)*, C, S the Fourier coefficients of the detrended, windowed
    signals (+90 deg for s_cos = cos(2 pi f t), s_sin = sin(2 pi f t))."""
    t = np.asarray(t, float)
    e = np.exp(-2j * np.pi * float(frequency_hz) * t)
    c = np.sum(_detrend_window(t, np.asarray(s_cos, float)) * e)
    s = np.sum(_detrend_window(t, np.asarray(s_sin, float)) * e)
    return float(np.degrees(np.angle(c * np.conj(s))))


def _wrap_deg(x: float) -> float:
    return float((x + 180.0) % 360.0 - 180.0)


def spectral_metrics(
    t, ren_cos, ren_sin, sim_cos, sim_sin, min_abs_hz: float = 0.0, expected_hz=None
) -> dict:
    """Dominant frequency (Hz, signed) of the rendered and predicted s_cos + i s_sin, the
    predicted one's relative error, and the cos-sin phase of both at the rendered
    dominant frequency (the same frequency for both, so the phase error is not a
    frequency error in disguise); ``expected_hz`` (the geometric xi_g v) is reported."""
    f_ren = dominant_frequency(t, ren_cos, ren_sin, min_abs_hz)["frequency_hz"]
    f_sim = dominant_frequency(t, sim_cos, sim_sin, min_abs_hz)["frequency_hz"]
    ph_ren = cos_sin_phase_deg(t, ren_cos, ren_sin, f_ren)
    ph_sim = cos_sin_phase_deg(t, sim_cos, sim_sin, f_ren)
    out = {
        "frequency_rendered_hz": f_ren,
        "frequency_predicted_hz": f_sim,
        "frequency_rel_error": abs(f_sim / f_ren - 1.0),
        "phase_rendered_deg": ph_ren,
        "phase_predicted_deg": ph_sim,
        "phase_error_deg": _wrap_deg(ph_sim - ph_ren),
    }
    if expected_hz is not None:
        out["frequency_expected_hz"] = float(expected_hz)
        out["frequency_rendered_vs_expected"] = abs(abs(f_ren) / expected_hz - 1.0)
    return out


def noise_spread(t, s_cos, s_sin, se_cos, se_sin, min_abs_hz: float, draws: int, seed: int):
    """What render noise of the given standard errors alone does to the frequency and phase
    estimates of the series (s_cos, s_sin): (relative std of the frequency, std of the phase
    in deg) over ``draws`` Gaussian draws."""
    rng = np.random.default_rng(seed)
    fs, ps = [], []
    for _ in range(draws):
        c = s_cos + rng.standard_normal(len(t)) * se_cos
        s = s_sin + rng.standard_normal(len(t)) * se_sin
        f = dominant_frequency(t, c, s, min_abs_hz)["frequency_hz"]
        fs.append(f)
        ps.append(cos_sin_phase_deg(t, c, s, f))
    ps = np.unwrap(np.radians(ps))
    return float(np.std(fs) / abs(np.mean(fs))), float(np.degrees(np.std(ps)))


def target_checks(poses: dict, trajectory: dict) -> dict:
    """name -> bool for each of :data:`TARGETS`: s_cos and s_sin beyond noise and
    correlation on the held-out poses, frequency and phase along the run."""
    return {
        "excess_rel_rms": max(poses["s_cos"]["excess_rel_rms"], poses["s_sin"]["excess_rel_rms"])
        <= TARGETS["excess_rel_rms"],
        "correlation": min(poses["s_cos"]["correlation"], poses["s_sin"]["correlation"])
        >= TARGETS["correlation"],
        "frequency_rel_error": trajectory["frequency_rel_error"] <= TARGETS["frequency_rel_error"],
        "phase_error_deg": abs(trajectory["phase_error_deg"]) <= TARGETS["phase_error_deg"],
    }


def differential_metrics(
    ren: dict,
    sim: dict,
    traj_ren: dict,
    traj_sim: dict,
    min_abs_hz: float,
    expected_hz: float,
    seed: int = 0,
    noise_draws: int = NOISE_DRAWS,
) -> dict:
    """All differential figures of one light.

    ``ren``: ``s_cos``, ``s_sin``, ``s_cos_stderr``, ``s_sin_stderr`` (P,) at the held-out
    poses; ``sim``: ``s_cos``, ``s_sin`` (P,) predicted there; ``traj_ren`` / ``traj_sim``
    the same along the run, plus ``t`` (T,) s in ``traj_ren``. Returns ``poses`` and
    ``trajectory`` (per signal :func:`signal_error_metrics`; the run's
    :func:`spectral_metrics` and the noise-alone spread over ``noise_draws`` draws),
    ``pass`` (:func:`target_checks`) and ``all_pass``.
    """

    def per_signal(r, s):
        return {k: signal_error_metrics(r[k], r[f"{k}_stderr"], s[k]) for k in ("s_cos", "s_sin")}

    poses = per_signal(ren, sim)
    tr = per_signal(traj_ren, traj_sim)
    t = np.asarray(traj_ren["t"], float)
    tr.update(
        spectral_metrics(
            t,
            traj_ren["s_cos"],
            traj_ren["s_sin"],
            traj_sim["s_cos"],
            traj_sim["s_sin"],
            min_abs_hz,
            expected_hz,
        )
    )
    f_std, p_std = noise_spread(
        t,
        np.asarray(traj_sim["s_cos"], float),
        np.asarray(traj_sim["s_sin"], float),
        np.asarray(traj_ren["s_cos_stderr"], float),
        np.asarray(traj_ren["s_sin_stderr"], float),
        min_abs_hz,
        noise_draws,
        seed,
    )
    tr["frequency_noise_rel_std"], tr["phase_noise_std_deg"] = f_std, p_std
    tr["steps"] = int(len(t))
    checks = target_checks(poses, tr)
    return {"poses": poses, "trajectory": tr, "pass": checks, "all_pass": all(checks.values())}


@dataclass(frozen=True)
class DifferentialValidation:
    """Directly rendered s_cos, s_sin against the calibrated optics simulator.

    Attributes:
        metrics: light -> :func:`differential_metrics` (plain numbers and bools).
        records: light -> ``poses``: arrays ``ren_cos``, ``ren_sin``, ``se_cos``,
            ``se_sin``, ``sim_cos``, ``sim_sin`` (P,) W/m^2, ``h`` m, ``yaw`` rad;
            ``trajectory``: ``t`` s and the same six arrays (T,).
        spp: light -> (paths per detector at a pose, along the run).
        targets: :data:`TARGETS`.
    """

    metrics: dict
    records: dict
    spp: dict
    targets: dict


def _rendered(r: dict) -> dict:
    """A record's rendered signals under :func:`differential_metrics`'s names."""
    return {
        "s_cos": r["ren_cos"],
        "s_sin": r["ren_sin"],
        "s_cos_stderr": r["se_cos"],
        "s_sin_stderr": r["se_sin"],
    }


def validate_differential(rig, detector, light_fits: dict, progress=None) -> DifferentialValidation:
    """Render s_cos, s_sin directly (mirrored common random numbers, per-pose standard
    errors) on the validation textures at poses drawn apart from :func:`validate`'s, and
    along a straight run over pebbles, for every light; predict them with the calibrated
    optics simulator; compare (:func:`differential_metrics`)."""
    s, spec, say = rig.settings, rig.settings.spec, progress_fn(progress)
    geo, h_nom = s.geometry, s.geometry.h_nom_m
    steps = spec.diff_traj_steps
    traj = straight_run(TRAJ_SPEED_M_S, steps / TRAJ_RATE_HZ, TRAJ_RATE_HZ, h_nom, 0.4, 0.01, -0.02)
    ttex = builtin_texture(TRAJ_TEXTURE[0], pixel_size_m=TRAJ_TEXTURE[1])
    # frequency of the mask's carrier on the ground: xi_g v, xi_g = xi0 / (W m(h))
    geo_f = TRAJ_SPEED_M_S * s.mask_params.xi0 / geo.mask_side_m / geo.magnification(h_nom)
    traj_poses = [tuple(p[1:]) for p in traj.poses]
    metrics, records, spps = {}, {}, {}
    for li, lt in enumerate(s.lights):
        cfg = light_config(lt)
        cal = (detector, light_fits[lt])
        mult = DAYLIGHT_SPP_FACTOR if lt == "daylight" else 1
        spp, tspp = spec.diff_spp * mult, spec.diff_traj_spp * mult
        spps[lt] = (spp, tspp)
        rng = np.random.default_rng(s.seed + 4000 + li)
        say(f"differential: {lt}, {len(spec.val_textures)} textures at {spp} spp")
        rec = {k: [] for k in ("ren_cos", "ren_sin", "se_cos", "se_sin", "sim", "h", "yaw")}
        for ti, tname in enumerate(spec.val_textures):
            tex = builtin_texture(tname, pixel_size_m=VAL_PIXEL_M)
            hs = rng.uniform(0.75, 1.25, spec.val_poses_per_texture)
            poses = draw_poses(rng, hs, h_nom, yaw0=False)
            for i, pose in enumerate(poses):
                m = rig.renderer.differential(cfg, tex, pose, spp, s.seed + 4100 + 100 * ti + i)
                rec["ren_cos"].append(float(m["s_cos"]))
                rec["ren_sin"].append(float(m["s_sin"]))
                rec["se_cos"].append(float(m["s_cos_stderr"]))
                rec["se_sin"].append(float(m["s_sin_stderr"]))
                rec["h"].append(pose[3])
                rec["yaw"].append(pose[2])
            with torch.no_grad():
                rec["sim"] += list(predict_optics(rig, poses, tex, lt, cal).numpy())
        sim = np.array(rec.pop("sim"))
        pr = {k: np.array(v) for k, v in rec.items()}
        pr["sim_cos"], pr["sim_sin"] = sim[:, 0] - sim[:, 1], sim[:, 2] - sim[:, 3]
        say(f"differential: {lt}, straight run of {len(traj)} steps at {tspp} spp")
        ts = rig.renderer.differential_trajectory(cfg, ttex, traj, tspp, s.seed + 4500)
        with torch.no_grad():
            st = predict_optics(rig, traj_poses, ttex, lt, cal).numpy()
        tr = {
            "t": np.asarray(ts["t"], float),
            "ren_cos": ts["s_cos"],
            "ren_sin": ts["s_sin"],
            "se_cos": ts["s_cos_stderr"],
            "se_sin": ts["s_sin_stderr"],
            "sim_cos": st[:, 0] - st[:, 1],
            "sim_sin": st[:, 2] - st[:, 3],
        }
        records[lt] = {"poses": pr, "trajectory": tr}
        metrics[lt] = differential_metrics(
            _rendered(pr),
            {"s_cos": pr["sim_cos"], "s_sin": pr["sim_sin"]},
            {**_rendered(tr), "t": tr["t"]},
            {"s_cos": tr["sim_cos"], "s_sin": tr["sim_sin"]},
            min_abs_hz=geo_f / 3,  # the texture's drift below a third of the carrier
            expected_hz=geo_f,
            seed=s.seed + 4900 + li,
        )
    return DifferentialValidation(metrics, records, spps, dict(TARGETS))
