"""``report.md`` and its PNG figures for a calibration run: they read the frozen
:class:`~scenes.calibrate.result.CalibrationResult` only."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from common.io import atomic_write_text, dumps_toml, save_figure_atomic
from optics.geometry import DETECTOR_NAMES

from .pipeline import DetectorFit, TerrainStudy, TrajectoryStudy, Validation
from .result import CalibrationResult

SUMMARY_NAME = "summary.json"
SUMMARY_SCHEMA = "mvio-calibration-summary/1"


def _se(res, name: str, stderr: float) -> str:
    """A fitted parameter's standard error, or "held" for one kept at the design's value."""
    return "held" if name in res.held else f"{stderr:.4f}"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    return save_figure_atomic(fig, path, dpi=110, bbox_inches="tight")


def _fig_scatter(val: Validation, path):
    plt = _plt()
    lights = list(val.records)
    fig, axes = plt.subplots(
        1, len(lights), figsize=(4.2 * len(lights), 4.4), squeeze=False, layout="constrained"
    )
    for ax, lt in zip(axes[0], lights):
        r = val.records[lt]
        for key, lab, c in (
            ("before", "before", "0.6"),
            ("optics", "after (simulator)", "C0"),
            ("full", "after (full model)", "C3"),
        ):
            ax.scatter(r["ren"].ravel(), r[key].ravel(), s=9, c=c, label=lab)
        lo, hi = 0, max(r["ren"].max(), r["full"].max()) * 1.05
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_title(f"{lt}: detector irradiance")
        ax.set_xlabel("rendered, W/m$^2$")
        ax.set_ylabel("simulated, W/m$^2$")
    fig.legend(  # below the panels, off the points
        *axes[0][0].get_legend_handles_labels(),
        loc="outside lower center",
        ncol=3,
        fontsize=8,
        frameon=False,
    )
    return _save(fig, path)


def _fig_residuals(val: Validation, path):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4), sharey=True, layout="constrained")
    for lt, r in val.records.items():
        for key, mk in (("optics", "o"), ("full", "x")):
            rel = (r[key] / r["ren"] - 1).mean(1) * 100
            name = {"optics": "simulator", "full": "full model"}[key]
            axes[0].scatter(r["h"] * 100, rel, marker=mk, label=f"{lt} ({name})", s=18)
            axes[1].scatter(np.degrees(r["yaw"]), rel, marker=mk, s=18)
    axes[0].set_xlabel("height h, cm")
    axes[1].set_xlabel("yaw, deg")
    for ax in axes:
        ax.axhline(0, c="k", lw=0.7)
    axes[0].set_ylabel("simulated / rendered - 1, %\n(mean of the 4 detectors)")
    fig.legend(  # below the panels, off the points
        *axes[0].get_legend_handles_labels(),
        loc="outside lower center",
        ncol=4,
        fontsize=8,
        frameon=False,
    )
    return _save(fig, path)


def _fig_timeseries(traj: TrajectoryStudy, path):
    plt = _plt()
    tr = traj.series
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.2), sharex=True, layout="constrained")
    for ax, (i, j, name) in zip(axes, ((0, 1, "s_cos"), (2, 3, "s_sin"))):
        for key, lab, st in (
            ("ren", "rendered", "k-"),
            ("before", "before", "0.6"),
            ("optics", "after (simulator)", "C0--"),
            ("full", "after (full model)", "C3:"),
        ):
            x = tr[key]
            ax.plot(tr["t"], x[:, i] - x[:, j], st, lw=1.1, label=lab)
        ax.set_ylabel(f"{name}, W/m$^2$")
    fig.legend(  # below the panels, off the traces
        *axes[0].get_legend_handles_labels(),
        loc="outside lower center",
        ncol=4,
        fontsize=8,
        frameon=False,
    )
    axes[1].set_xlabel("t, s")
    axes[0].set_title(f"straight run at 0.3 m/s, {tr['light']} light")
    return _save(fig, path)


def _fig_kernels(det: DetectorFit, path):
    plt = _plt()
    lights = det.fitter.lights
    fig, axes = plt.subplots(
        len(lights), 2, figsize=(10, 2.9 * len(lights) + 0.5), squeeze=False, layout="constrained"
    )
    bases = det.fitter.bases(det.fit.exponent[0], det.fit.blur_scale[0])
    b0 = det.fitter.bases(1.0, 1.0)
    for row, lt in zip(axes, lights):
        i = next(i for i, o in enumerate(det.fitter.obs) if o.light == lt)
        o = det.fitter.obs[i]
        g = det.fit.gamma[lt][0]
        d = g * det.fit.crosstalk.get(lt, (0.0, 0.0))[0]
        model = g * bases[i][0] + d * bases[i][1]
        before = b0[i][0]
        x = o.window.x * 1000
        for k, ax in zip((0, 2), row):
            ax.plot(x, o.K[k].sum(0), "k-", lw=1, label="rendered (Mitsuba)")
            ax.plot(x, before[k].sum(0), c="0.6", lw=1, label="before (nominal, no crosstalk)")
            ax.plot(x, model[k].sum(0), "C3--", lw=1, label="fitted full model")
            ax.set_title(
                f"{lt}, {DETECTOR_NAMES[k]}: kernel summed over y (h = "
                f"{o.pose[3] * 100:.1f} cm, yaw {math.degrees(o.pose[2]):.0f} deg)",
                fontsize=8,
            )
            ax.set_xlabel("world x, mm")
            ax.set_ylabel("dE/d(albedo), summed over y,\nW/m$^2$ per unit albedo", fontsize=8)
    # one legend for all panels, below them: off the traces
    fig.legend(
        *axes[0][0].get_legend_handles_labels(),
        loc="outside lower center",
        ncol=3,
        fontsize=8,
        frameon=False,
    )
    return _save(fig, path)


def _fig_terrain(terrain: TerrainStudy, path):
    plt = _plt()
    rows = terrain.rows
    fig, axes = plt.subplots(1, 2, figsize=(9, 4), layout="constrained")
    am = [r for r in rows if r["kind"] in ("planar", "amplitude")]
    axes[0].plot(
        [r["value"] * 1000 for r in am],
        [r["rel_rms_detectors"] * 100 for r in am],
        "o-",
        label="detectors",
    )
    axes[0].plot(
        [r["value"] * 1000 for r in am],
        [r["rel_rms_diff"] * 100 for r in am],
        "s-",
        label="s_cos, s_sin",
    )
    axes[0].set_xlabel("undulation r.m.s. amplitude, mm")
    for kind, mk in (("pitch", "o-"), ("roll", "s-")):
        rr = [rows[0]] + [r for r in rows if r["kind"] == kind]
        axes[1].plot(
            [math.degrees(r["value"]) for r in rr],
            [r["rel_rms_detectors"] * 100 for r in rr],
            mk,
            label=f"{kind}: detectors",
        )
    axes[1].set_xlabel("tilt, deg")
    for ax in axes:
        ax.set_ylabel("relative RMS error, %")
        # below each panel, off the points
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    return _save(fig, path)


def _pct(v):
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.2f} %"


def _plain(o):
    """JSON-ready: numpy scalars and arrays to Python, tuples to lists, NaN/inf to None."""
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple, np.ndarray)):
        return [_plain(v) for v in o]
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (int, np.integer)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if o is None or isinstance(o, str):
        return o
    raise TypeError(f"summary.json: cannot write a {type(o).__name__}")


def summary(res: CalibrationResult) -> dict:
    """What ``summary.json`` holds (schema in docs/calibration.md): the differential
    validation per light first, then the four-detector validation, the fitted parameters
    and the render counts; plain JSON values (NaN as null)."""
    st = res.settings
    dv = res.differential
    return _plain(
        {
            "schema": SUMMARY_SCHEMA,
            "scale": st.scale,
            "seed": st.seed,
            "lights": list(st.lights),
            "files": {"calibration": res.calibration_path.name, "report": "report.md"},
            "targets": dv.targets,
            "differential": {
                lt: {
                    "spp_pose": dv.spp[lt][0],
                    "spp_trajectory": dv.spp[lt][1],
                    **m,
                }
                for lt, m in dv.metrics.items()
            },
            "detectors": res.validation.metrics,
            "parameters": res.parameters,
            "held": res.held,
            "renders": res.renders,
        }
    )


def write_summary(res: CalibrationResult) -> Path:
    """Write ``summary.json`` beside ``report.md`` atomically (the run's last file)."""
    text = json.dumps(summary(res), indent=1, allow_nan=False)
    return atomic_write_text(res.settings.out_dir / SUMMARY_NAME, text + "\n")


def load_summary(path: str | Path) -> dict:
    """Read a ``summary.json``; a file of another schema is an error naming it."""
    path = Path(path)
    d = json.loads(path.read_text())
    if not isinstance(d, dict) or d.get("schema") != SUMMARY_SCHEMA:
        got = d.get("schema") if isinstance(d, dict) else type(d).__name__
        raise ValueError(
            f"{path}: not a calibration summary of schema {SUMMARY_SCHEMA!r} ({got!r})"
        )
    return d


def _num(v, fmt: str, scale: float = 1.0) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v * scale)


DIFFERENTIAL_HEADER = (
    "| light | s_cos rel. RMS | beyond noise | render noise | s_sin rel. RMS | beyond noise "
    "| render noise | corr. s_cos | corr. s_sin | frequency error | phase error, deg "
    "| targets |"
)


def differential_table(differential: dict) -> list[str]:
    """Markdown table of the differential validation, one row per light, from
    ``summary()["differential"]`` (what report.md and the demo's report show first)."""
    L = [DIFFERENTIAL_HEADER, "|---|" + "---:|" * 10 + "---|"]
    for lt, m in differential.items():
        p, t = m["poses"], m["trajectory"]
        failed = [k for k, ok in m["pass"].items() if not ok]
        verdict = "pass" if m["all_pass"] else "FAIL: " + ", ".join(failed)
        cells = [lt]
        for sig in ("s_cos", "s_sin"):
            q = p[sig]
            cells += [
                _num(q[k], "{:.2f} %", 100) for k in ("rel_rms", "excess_rel_rms", "noise_rel")
            ]
        cells += [_num(p[sig]["correlation"], "{:.5f}") for sig in ("s_cos", "s_sin")]
        cells += [
            _num(t["frequency_rel_error"], "{:.3f} %", 100),
            _num(t["phase_error_deg"], "{:+.2f}"),
            verdict,
        ]
        L.append("| " + " | ".join(cells) + " |")
    return L


def _differential_section(res: CalibrationResult, table: list[str]) -> list[str]:
    dv = res.differential
    tg = dv.targets
    lights = list(dv.metrics)
    spp = ", ".join(f"{lt} {dv.spp[lt][0]} / {dv.spp[lt][1]}" for lt in lights)
    L = [
        "## Differential signals (s_cos, s_sin rendered directly) against the optics simulator",
        "",
        "s_cos = E(cos+) - E(cos-), s_sin = E(sin+) - E(sin-) rendered with mirrored common "
        "random numbers and per-pose standard errors (`scenes.differential`), against "
        "`optics.simulate` with this run's calibration. Rel. RMS, *beyond noise* and "
        "correlation on the held-out textures and poses; frequency (of s_cos + i s_sin) "
        "and cos-sin phase (cross-spectrum at the rendered dominant frequency) along a "
        f"straight run over pebbles at 0.3 m/s. Paths per detector (pose / run step): {spp}.",
        "",
        *table,
        "",
        f"Targets: beyond noise <= {100 * tg['excess_rel_rms']:g} %, correlation >= "
        f"{tg['correlation']:g}, frequency within {100 * tg['frequency_rel_error']:g} %, phase "
        f"within {tg['phase_error_deg']:g} deg. Along the run:",
        "",
        "| light | rendered f, Hz | expected xi_g v, Hz | noise alone: f (1 sigma) "
        "| phase (1 sigma), deg | rel. RMS s_cos, s_sin | corr. s_cos, s_sin |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for lt in lights:
        t = dv.metrics[lt]["trajectory"]
        L.append(
            f"| {lt} | {t['frequency_rendered_hz']:.3f} | {t['frequency_expected_hz']:.3f} | "
            f"{_num(t['frequency_noise_rel_std'], '{:.3f} %', 100)} | "
            f"{t['phase_noise_std_deg']:.2f} | {_pct(t['s_cos']['rel_rms'])}, "
            f"{_pct(t['s_sin']['rel_rms'])} | {t['s_cos']['correlation']:.5f}, "
            f"{t['s_sin']['correlation']:.5f} |"
        )
    L += [
        "",
        "What the render noise alone allows on the poses: *resolution* = noise (2 / n)^(1/4) "
        "(an error beyond noise below it is not resolved by n poses), *correlation "
        "ceiling* = the correlation of an exact prediction with renders of this noise.",
        "",
        "*Gain*: the least-squares rendered / predicted scale; *beyond noise after gain*: "
        "the error left once the prediction is scaled by it (a scale error vanishes there).",
        "",
        "| light | poses | resolution s_cos, s_sin | correlation ceiling s_cos, s_sin "
        "| gain s_cos, s_sin | beyond noise after gain s_cos, s_sin |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for lt in lights:
        p = dv.metrics[lt]["poses"]
        c, s = p["s_cos"], p["s_sin"]
        L.append(
            f"| {lt} | {c['n']} | {_pct(c['excess_resolution'])}, "
            f"{_pct(s['excess_resolution'])} | "
            f"{_num(c['correlation_ceiling'], '{:.5f}')}, "
            f"{_num(s['correlation_ceiling'], '{:.5f}')} | "
            f"{_num(c['gain'], '{:.4f}')}, {_num(s['gain'], '{:.4f}')} | "
            f"{_pct(c['excess_after_gain'])}, {_pct(s['excess_after_gain'])} |"
        )
    return L + [""]


def write_report(res: CalibrationResult) -> tuple[dict, Path]:
    """Write ``report.md`` and ``figures/*.png`` under the run's folder; (figures, path)."""
    st = res.settings
    out = st.out_dir
    fig_dir = out / "figures"
    figs = {
        "kernels": _fig_kernels(res.detector, fig_dir / "kernels.png"),
        "scatter": _fig_scatter(res.validation, fig_dir / "scatter.png"),
        "residuals": _fig_residuals(res.validation, fig_dir / "residuals.png"),
    }
    if res.trajectory:
        figs["timeseries"] = _fig_timeseries(res.trajectory, fig_dir / "timeseries.png")
    if res.terrain and res.terrain.rows:
        figs["terrain"] = _fig_terrain(res.terrain, fig_dir / "terrain.png")
    f = res.detector.fit
    a = st.geometry.photodiode_side_m
    mp = st.mask_params
    L = [
        f"# Calibration of the analytic simulator against Mitsuba renders (scale `{st.scale}`)",
        "",
        f"Mask: {mp.kind} xi0={mp.xi0:g} sigma={mp.sigma:g} alpha={mp.alpha:g}; "
        f"h_nom = {st.geometry.h_nom_m * 100:g} cm; lights: "
        f"{', '.join(st.lights)}. Renders: {res.renders['rendered']} rendered "
        f"({res.renders['render_seconds']:.0f} s), {res.renders['cached']} from the cache. "
        "Definitions and method: docs/calibration.md; the figures as JSON: summary.json.",
        "",
        *_differential_section(res, differential_table(summary(res)["differential"])),
        "## Fitted parameters (kernel fit; standard errors from the Jacobian, MC-correlation "
        "corrected)",
        "",
        "| parameter | value | stderr | nominal |",
        "|---|---:|---:|---:|",
        f"| directional exponent n | {f.exponent[0]:.4f} | "
        f"{_se(res, 'directional_exponent', f.exponent[1])} | 1 |",
        f"| blur scale (effective / nominal photodiode side) | {f.blur_scale[0]:.4f} | "
        f"{_se(res, 'blur_scale', f.blur_scale[1])} | 1 |",
        f"| effective photodiode side, mm | {f.blur_scale[0] * a * 1e3:.4f} | "
        f"{_se(res, 'photodiode_side_m', f.blur_scale[1] * a * 1e3)} | {a * 1e3:g} |",
    ]
    for lt, (v, s) in f.gamma.items():
        L.append(f"| light level {lt} (full model, 1 = nominal) | {v:.4f} | {s:.4f} | 1 |")
    for lt, (v, s) in f.crosstalk.items():
        L.append(f"| crosstalk visibility factor {lt} (1 = geometric) | {v:.4f} | {s:.4f} | 1 |")
    for lt, of in res.light_fits.items():
        il = of.illumination
        se = of.stderr
        L.append(
            f"| optics E_ref {lt}, W/m^2 | {of.e_ref:.4g} | "
            f"{se.get('reference_irradiance_w_m2', 0):.2g} | |"
        )
        if il.shadow_half_side_m > 0:
            L.append(
                f"| optics {lt} shadow box half side, depth, mm (from the housing) | "
                f"{il.shadow_half_side_m * 1e3:.1f}, {il.shadow_depth_m * 1e3:.1f} | | |"
            )
        if of.crosstalk > 0:
            L.append(
                f"| optics crosstalk weight {lt} (from the full fit) | {of.crosstalk:.4f} | | 1 |"
            )
        if il.led_irradiance > 0:
            L.append(
                f"| optics LED tilt, azimuth, deg; size, mm (from the scene) | "
                f"{math.degrees(il.led_tilt_rad):.1f}, {math.degrees(il.led_azimuth_rad):.1f}; "
                f"{il.led_size_m * 1e3:.1f} | | 60, 180; 3 |"
            )
            L.append(
                f"| optics LED x, y, mm | {il.led_xy_m[0] * 1e3:.2f}, {il.led_xy_m[1] * 1e3:.2f}"
                f" | {se['led_xy_m'][0] * 1e3:.2f}, {se['led_xy_m'][1] * 1e3:.2f} | 60, 0 |"
            )
            L.append(
                f"| optics LED height above mask, mm | {il.led_height_above_mask_m * 1e3:.2f}"
                f" | {se['led_height_above_mask_m'] * 1e3:.2f} | -38.6 |"
            )
            L.append(
                f"| optics LED exponent m | {il.led_exponent:.3f} | {se['led_exponent']:.3f} |"
                " 1 (Lambertian) |"
            )
    L += [
        "",
        "## Kernels (fit set): relative RMS of 4-texel-binned kernels",
        "",
        "| light | before | after (optics) | after (full) | MC noise floor |",
        "|---|---:|---:|---:|---:|",
    ]
    for lt in res.detector.fitter.lights:
        L.append(
            f"| {lt} | {_pct(res.detector.kernel_before[lt])} | "
            f"{_pct(res.light_fits[lt].kernel_rel_rms)} | {_pct(f.kernel_rel_rms[lt])} | "
            f"{_pct(f.kernel_noise_rel[lt])} |"
        )
    L += [
        "",
        "![kernels](figures/kernels.png)",
        "",
        "## Validation signals (textures and poses not in the fit)",
        "",
        "*before*: the idealised simulator, unfitted (n = 1, nominal blur, no crosstalk, "
        "unshadowed daylight, a downward point LED); "
        "*after (optics)*: `optics.simulate` with `calibration.toml` (crosstalk, shield, "
        "shadowed daylight, tilted LED; what training uses with `--calibration`); "
        "*after (full)*: the weight-map model, an independent implementation of the same "
        "terms on the render's texel grid with the scene's own light.",
        "",
        "Relative RMS error = RMS(simulated - rendered) / RMS(rendered); *beyond noise* "
        "removes the renders' own Monte Carlo variance: sqrt(err^2 - noise^2).",
        "",
        "| light | model | rel. RMS detectors | beyond noise | corr. | rel. RMS s_cos,s_sin "
        "| beyond noise | corr. | MC noise (det / diff) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for lt, d in res.validation.metrics.items():
        for key in ("before", "after_optics", "after_full"):
            m = d[key]
            L.append(
                f"| {lt} | {key} | {_pct(m['rel_rms_detectors'])} | "
                f"{_pct(m.get('excess_rel_rms_detectors'))} | "
                f"{m['corr_detectors']:.4f} | {_pct(m['rel_rms_diff'])} | "
                f"{_pct(m.get('excess_rel_rms_diff'))} | "
                f"{m['corr_diff']:.4f} | {_pct(m.get('noise_rel_detectors'))} / "
                f"{_pct(m.get('noise_rel_diff'))} |"
            )
        L.append(
            f"| {lt} | rendered crosstalk fraction | "
            + ", ".join(f"{100 * v:.1f} %" for v in d["crosstalk_fraction"])
            + " | | | | | | |"
        )
    L += [
        "",
        "Targets on planar ground after calibration: relative RMS <= 3 %.",
        "",
        "![scatter](figures/scatter.png)",
        "",
        "![residuals](figures/residuals.png)",
        "",
    ]
    if res.trajectory:
        t = res.trajectory.metrics
        L += [
            "## Moving trajectory",
            "",
            f"Straight run at {t['speed_m_s']} m/s, h = {t['h_m'] * 100:g} cm, "
            f"{t['steps']} steps at 250 Hz, {t['light']} light. Geometric expectation "
            f"{t['expected_frequency_hz']:.3f} Hz; rendered "
            f"{t['ren']['frequency_hz']:.3f} Hz, cos-sin phase {t['ren']['phase_deg']:.1f} deg. "
            "The renders' Monte Carlo noise alone moves the frequency estimate by "
            f"{_pct(t['ren'].get('frequency_mc_rel_std', float('nan')))} (1 sigma: the full "
            "model's series with noise of the renders' standard errors, 64 draws).",
            "",
            "| model | frequency, Hz | rel. error | phase error, deg | rel. RMS detectors |",
            "|---|---:|---:|---:|---:|",
        ]
        for k in ("before", "optics", "full"):
            m = t[k]
            L.append(
                f"| {k} | {m['frequency_hz']:.3f} | {_pct(m['frequency_rel_error'])} | "
                f"{m['phase_error_deg']:.2f} | {_pct(m['rel_rms_detectors'])} |"
            )
        L += ["", "![timeseries](figures/timeseries.png)", ""]
    if res.gradients:
        g = res.gradients.metrics
        L += [
            "## Mask-parameter gradients",
            "",
            f"Dr.Jit d(irradiance)/d(xi0, sigma, alpha) against the simulator's (autograd) on "
            f"{g['poses']} poses ({g['light']}); cosine similarity over detectors x poses. "
            f"MC noise of the rendered gradients: {_pct(g['noise_rel'])}.",
            "",
            "| model | xi0 | sigma | alpha | all (per-parameter normalised) | all (raw) "
            "| xi0 of s_cos,s_sin | rel. RMS |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for k in ("after_optics", "after_full"):
            m = g[k]
            L.append(
                f"| {k} | {m['xi0']:.4f} | {m['sigma']:.4f} | {m['alpha']:.4f} | "
                f"{m['all']:.4f} | {m['unnormalised']:.4f} | {m['diff_xi0']:.4f} | "
                f"{_pct(m['rel_rms'])} |"
            )
        L += ["", "Target: cosine similarity >= 0.95.", ""]
    if res.recovery and res.recovery.results:
        L += [
            "## Recovery of non-default detector parameters (ambient renders)",
            "",
            "| rendered with | fitted n | fitted blur scale | kernel rel. RMS |",
            "|---|---:|---:|---:|",
        ]
        for name, r in res.recovery.results.items():
            L.append(
                f"| {name} = {r['true']} | {r['exponent'][0]:.3f} +- {r['exponent'][1]:.3f} "
                f"| {r['blur_scale'][0]:.3f} +- {r['blur_scale'][1]:.3f} | "
                f"{_pct(r['kernel_rel_rms'])} |"
            )
        L.append("")
    if res.terrain and res.terrain.rows:
        L += [
            "## Undulating ground and chassis tilt (finding, not a target)",
            "",
            "Full model (planar, untilted) against renders on the same poses.",
            "",
            "| case | value | rel. RMS detectors | beyond noise | rel. RMS s_cos,s_sin "
            "| beyond noise | corr. s_cos,s_sin |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for r in res.terrain.rows:
            v = (
                f"{r['value'] * 1000:.1f} mm"
                if r["kind"] in ("planar", "amplitude")
                else f"{math.degrees(r['value']):.1f} deg"
            )
            L.append(
                f"| {r['kind']} | {v} | {_pct(r['rel_rms_detectors'])} | "
                f"{_pct(r.get('excess_rel_rms_detectors'))} | {_pct(r['rel_rms_diff'])} | "
                f"{_pct(r.get('excess_rel_rms_diff'))} | {r['corr_diff']:.4f} |"
            )
        L += ["", "![terrain](figures/terrain.png)", ""]
    L += [
        "## calibration.toml",
        "",
        "```toml",
        dumps_toml(res.calibration.to_toml_dict()),  # what calibration.toml holds
        "```",
        "",
    ]
    path = atomic_write_text(out / "report.md", "\n".join(L))
    return figs, path
