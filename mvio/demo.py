"""``mvio demo``: the whole study, end to end, on built-in data.

Steps (each writes under ``OUT/<step>/`` and a completion record ``OUT/steps/<step>.json``):

1. ``calibration``: render a calibration and validation set with Mitsuba, fit the analytic
   simulator to it and validate it (figures) -- :func:`scenes.calibrate.run_calibration`;
2. ``codesign``: the co-design loop on the ``quick`` config (Learned Gabor), with the Fixed
   Gabor and analytical-decoder baselines on the same data -- :func:`codesign.ablate.ablate`;
3. ``odometry``: planar odometry on synthetic indoor/outdoor trajectories over held-out
   textures, against the encoder baselines -- :func:`mvio.evaluation.run_evaluation`;
4. ``masks``: the learned masks as print-ready SVG and PDF for the ``inkjet`` and
   ``film-20k`` processes, with their check reports -- :mod:`mask_fab`;
5. ``OUT/report.md`` and ``OUT/report.html``: every table and figure, each number read from
   the files the steps wrote.

A second run reuses every completed step (a step's record holds a key of its settings; a
changed setting recomputes it), and an interrupted step resumes from its own caches
(render cache, finished ablation variants, per-trajectory evaluation records).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import re
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from common.io import LOCK_NAME, atomic_write_text, locks_output_dir

from .report_html import markdown_to_html

STEPS = ("calibration", "codesign", "odometry", "masks")


@dataclass(frozen=True)
class DemoScale:
    """How big each step is.

    Attributes:
        calibration: scale of :func:`run_calibration` (tiny, small, full).
        calibration_lights: lights fitted and validated.
        calibration_extras: also the trajectory, gradient, recovery and terrain studies.
        train_scale: multiplies the quick config's window and trajectory counts.
        seeds: training seeds of the ablation (same data; mean +- std and paired intervals);
            the odometry and the printed masks use the seed with the best validation RMSE.
        epochs: training epochs (None: the config's).
        eval_scale: :class:`EvalConfig` scale; eval_overrides: its fields to override.
        mc_samples: Monte Carlo samples of the mask fabrication check.
    """

    calibration: str = "tiny"
    calibration_lights: tuple[str, ...] = ("ambient", "led", "daylight")
    calibration_extras: bool = True
    train_scale: float = 1.0
    seeds: tuple[int, ...] = (0, 1)
    epochs: int | None = None
    eval_scale: str = "tiny"
    eval_overrides: dict = field(default_factory=dict)
    mc_samples: int = 20


DEMO_SCALES = {
    "standard": DemoScale(),
    "smoke": DemoScale(
        calibration="tiny",
        calibration_lights=("ambient",),
        calibration_extras=False,
        train_scale=0.1,
        epochs=1,
        eval_overrides={
            "n_indoor": 1,
            "n_outdoor": 0,
            "duration_s": 4.0,
            "rates": (15,),
            "flow_resolutions": (8, 2),
            "flow_segment_s": 2.0,
        },
        mc_samples=4,
    ),
}


@dataclass(frozen=True)
class DemoSummary:
    out_dir: Path
    report_md: Path
    report_html: Path
    steps: dict
    reused: tuple[str, ...]
    seconds: float


def _key(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _step(out: Path, name: str, key: str, fn: Callable[[], dict], log) -> tuple[dict, bool]:
    """Run a step unless its completion record with the same key exists."""
    rec_path = out / "steps" / f"{name}.json"
    if rec_path.exists():
        rec = json.loads(rec_path.read_text())
        if rec.get("key") == key:
            log(f"[{name}] done already ({rec['seconds']:.1f} s then): reusing")
            return rec, True
    log(f"[{name}] running")
    t0 = time.time()
    result = fn()
    rec = {"key": key, "seconds": time.time() - t0, "result": result}
    atomic_write_text(rec_path, json.dumps(rec, indent=1, default=str))
    log(f"[{name}] finished in {rec['seconds']:.1f} s")
    return rec, False


# ----------------------------------------------------------------------------- steps
def _calibration(out: Path, sc: DemoScale, log) -> dict:
    from scenes.calibrate import CalibrationSettings, run_calibration

    settings = CalibrationSettings(
        out_dir=out / "calibration",
        scale=sc.calibration,
        lights=sc.calibration_lights,
        extras=sc.calibration_extras,
    )
    s = run_calibration(settings, progress=log)
    from scenes.calibrate.report import differential_table, load_summary

    return {
        "calibration_path": str(s.calibration_path),
        "report_path": str(s.report_path),
        "summary_path": str(s.summary_path),
        "differential_table": differential_table(load_summary(s.summary_path)["differential"]),
        "figures": {k: str(v) for k, v in s.figures.items()},
        "parameters": {k: [float(x) for x in v] for k, v in s.parameters.items()},
        "held": dict(s.held),
        "validation": s.validation.metrics,
        "trajectory": s.trajectory.metrics if s.trajectory else {},
        "gradients": s.gradients.metrics if s.gradients else {},
        "renders": s.renders,
        "seconds": s.seconds,
    }


def _codesign_config(sc: DemoScale):
    import dataclasses

    from codesign.config import load_config

    cfg = load_config(_config_path("quick"))
    cfg = dataclasses.replace(cfg, scale=cfg.scale * sc.train_scale)
    if sc.epochs is not None:
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, epochs=sc.epochs))
    return cfg


def _config_path(name: str) -> Path:
    here = Path(__file__).resolve().parents[1] / "configs" / f"{name}.toml"
    if here.exists():
        return here
    raise FileNotFoundError(f"shipped config {name!r} not found at {here}")


def _codesign(out: Path, sc: DemoScale, log) -> dict:
    from codesign.ablate import ablate

    cfg = _codesign_config(sc)
    res = ablate(
        cfg,
        out / "codesign",
        tables=("ablation",),
        variants=("learned_gabor", "fixed_gabor", "analytic"),
        seeds=sc.seeds,
        progress=True,
    )
    return {"results": res, "learned_run": str(_learned_run(out))}


def _learned_run(out: Path) -> Path:
    """The demo's Learned Gabor run: the ablation's best-validation seed."""
    from codesign.ablate import ablation_run

    return ablation_run(out / "codesign", "learned_gabor")


def _odometry(out: Path, sc: DemoScale, log) -> dict:
    from .evaluation import EvalConfig, resolve_run, run_evaluation

    run = _learned_run(out)
    cfg = EvalConfig.from_scale(sc.eval_scale, **sc.eval_overrides)
    summary = run_evaluation(cfg, resolve_run(run), out / "odometry", progress=True)
    return {
        "table3": (out / "odometry" / "table3.md").read_text(),
        "table4": (out / "odometry" / "table4.md").read_text(),
        "plots": sorted(str(p) for p in (out / "odometry" / "plots").glob("*.png")),
        "n_trajectories": len(summary["trajectories"]),
        "ate_default": summary["ate_default"],
    }


def _masks(out: Path, sc: DemoScale, log) -> dict:
    from mask_fab.checks import CheckSettings, run_checks
    from mask_fab.export import make_layout, resolve_process
    from mask_fab.writers import write_artwork

    from .runs import trained_design

    trained = trained_design(_learned_run(out))  # codesign.run.load_run
    design = trained.design
    files, reports = {}, {}
    for proc_name in ("inkjet", "film-20k"):
        # one layout and one check run per process, written in both formats; artwork is
        # written even when a hard rule fails, and the report says so
        layout = make_layout(
            design, resolve_process(proc_name, design, None), title="mvio demo, learned Gabor"
        )
        settings = CheckSettings(
            monte_carlo_samples=sc.mc_samples,
            decoder=trained.decoder,
            decoder_name=trained.decoder_name,
            decoder_window_samples=trained.window_samples,
        )
        report = run_checks(layout, settings)
        for fmt in ("svg", "pdf"):
            path = write_artwork(layout, out / "masks" / f"masks_{proc_name}.{fmt}", fmt)
            files[f"{proc_name}.{fmt}"] = str(path)
        text = report.text()
        atomic_write_text(out / "masks" / f"check_{proc_name}.txt", text + "\n")
        reports[proc_name] = {"ok": bool(report.ok), "text": text}
    return {"files": files, "reports": reports, "params": asdict(design.params)}


# ---------------------------------------------------------------------------- report
def _fmt(x, digits: int = 4) -> str:
    if isinstance(x, bool) or x is None:
        return str(x)
    if isinstance(x, int | np.integer):
        return str(int(x))
    if isinstance(x, float | np.floating):
        if x == 0 or 1e-3 <= abs(x) < 1e5:
            return f"{x:.{digits}g}"
        return f"{x:.3e}"
    return str(x)


def _pct(x, digits: int = 2) -> str:
    """A fraction as percent, with its unit."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{100 * x:.{digits}f} %"


def _num(x, spec: str = ".2f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(x, spec)


def _rel(path: str | Path, base: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(base.resolve()))
    except ValueError:
        return str(path)


def _and(items: list[str]) -> str:
    items = [str(x) for x in items]
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


_REPO = Path(__file__).resolve().parents[1]


def _docs_link(page: str, out: Path, text: str | None = None) -> str:
    """A Markdown link from the report's folder to ``docs/<page>`` of this checkout, or the
    page's name in words where the package runs without its repository."""
    path, _, anchor = page.partition("#")
    target = _REPO / "docs" / path
    text = text or f"docs/{path}"
    if not target.exists():
        return f"{text} (in the repository)"
    rel = os.path.relpath(target, out.resolve())
    return f"[{text}]({rel}{'#' + anchor if anchor else ''})"


# The differential checks (scenes.calibrate.differential_validation.target_checks), each
# with the render-noise floor that decides whether this run's renders can test it.
NOT_TESTABLE = "below render noise: not testable at this scale"

_CHECKS = {
    "excess_rel_rms": "error beyond render noise, s_cos and s_sin (held-out poses)",
    "correlation": "correlation with the renders, s_cos and s_sin (held-out poses)",
    "frequency_rel_error": "frequency error along a straight run",
    "phase_error_deg": "cos-sin phase error along a straight run",
}


def _or(x, default: float) -> float:
    """``x``, or ``default`` where summary.json holds null (a NaN)."""
    return default if x is None else x


def differential_checks(differential: dict, targets: dict) -> list[dict]:
    """One row per light and differential check: what it measured, its target, the floor
    the renders' own noise puts under it, and its result.

    A check that failed while the noise floor is beyond its target cannot pass at this
    render budget whatever the simulator does: its result is :data:`NOT_TESTABLE`, not a
    failure. The floors (from ``summary.json``): the smallest error beyond noise that the
    poses resolve (``excess_resolution``), the correlation an exact prediction would reach
    (``correlation_ceiling``), and the 1-sigma frequency and phase scatter of the noise
    alone along the run."""
    rows = []
    for light, m in differential.items():
        p, t, ok = m["poses"], m["trajectory"], m["pass"]
        # the signal that decides each pose check, with its own floor
        worst = max(("s_cos", "s_sin"), key=lambda s: _or(p[s]["excess_rel_rms"], math.inf))
        least = min(("s_cos", "s_sin"), key=lambda s: _or(p[s]["correlation"], -math.inf))
        figures = {
            "excess_rel_rms": (
                p[worst]["excess_rel_rms"],
                p[worst].get("excess_resolution"),
                lambda v: _pct(v),
                lambda g: f"≤ {_pct(g, 0)}",
                lambda f, g: f > g,
            ),
            "correlation": (
                p[least]["correlation"],
                p[least].get("correlation_ceiling"),
                lambda v: _num(v, ".4f"),
                lambda g: f"≥ {g:g}",
                lambda f, g: f < g,
            ),
            "frequency_rel_error": (
                t["frequency_rel_error"],
                t["frequency_noise_rel_std"],
                lambda v: _pct(v, 3),
                lambda g: f"≤ {_pct(g, 1)}",
                lambda f, g: f > g,
            ),
            "phase_error_deg": (
                t["phase_error_deg"],
                t["phase_noise_std_deg"],
                lambda v: f"{_num(v, '+.2f')} deg",
                lambda g: f"within {g:g} deg",
                lambda f, g: f > g,
            ),
        }
        for key, label in _CHECKS.items():
            if key not in ok:
                continue
            value, floor, show, show_target, beyond = figures[key]
            target = targets[key]
            floor = floor if floor is not None and math.isfinite(floor) else None
            if ok[key]:
                result = "pass"
            elif floor is not None and beyond(floor, target):
                result = NOT_TESTABLE
            else:
                result = "FAIL"
            rows.append(
                {
                    "light": light,
                    "check": label,
                    "target": show_target(target),
                    "measured": show(value),
                    "noise_floor": show(floor).lstrip("+"),
                    "result": result,
                }
            )
    return rows


def checks_table(rows: list[dict]) -> list[str]:
    L = [
        "| light | check | target | measured | render-noise floor | result |",
        "|---|---|---|---:|---:|---|",
    ]
    for r in rows:
        res = "**FAIL**" if r["result"] == "FAIL" else r["result"]
        L.append(
            f"| {r['light']} | {r['check']} | {r['target']} | {r['measured']} | "
            f"{r['noise_floor']} | {res} |"
        )
    return L


def _differential_errors_table(differential: dict) -> list[str]:
    L = [
        "| light | signal | relative RMS error (%) | beyond render noise (%) | "
        "render noise (%) | smallest resolvable (%) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for light, m in differential.items():
        for s in ("s_cos", "s_sin"):
            q = m["poses"][s]
            cells = [
                _num(100 * q[k]) if q.get(k) is not None else "n/a"
                for k in ("rel_rms", "excess_rel_rms", "noise_rel", "excess_resolution")
            ]
            L.append(f"| {light} | {s} | " + " | ".join(cells) + " |")
    return L


_STAGES = {
    "before": "before the fit",
    "after_optics": "after: simulator",
    "after_full": "after: full model",
}
_VALIDATION_ROWS = {
    "rel_rms_detectors": "four detectors: relative RMS error",
    "excess_rel_rms_detectors": "four detectors: beyond render noise",
    "noise_rel_detectors": "four detectors: render noise",
    "rel_rms_diff": "s_cos, s_sin: relative RMS error",
    "excess_rel_rms_diff": "s_cos, s_sin: beyond render noise",
    "noise_rel_diff": "s_cos, s_sin: render noise",
}


def _validation_table(val: dict) -> list[str]:
    """light -> stage -> metrics as one Markdown table in percent (stages as columns), and
    the correlations in a sentence (they have no unit)."""
    L, corr = [], []
    for light, stages in val.items():
        if not isinstance(stages, dict):
            continue
        names = [k for k, v in stages.items() if isinstance(v, dict)]
        if not names:
            continue
        if not L:
            L += [
                "| light | quantity (% of the rendered signal's RMS) | "
                + " | ".join(_STAGES.get(n, n.replace("_", " ")) for n in names)
                + " |",
                "|---|---|" + "---:|" * len(names),
            ]
        for key, label in _VALIDATION_ROWS.items():
            if not any(key in stages[n] for n in names):
                continue
            cells = [_num(100 * stages[n][key]) if key in stages[n] else "" for n in names]
            L.append(f"| {light} | {label} | " + " | ".join(cells) + " |")
        last = "after_optics" if "after_optics" in names else names[-1]
        parts = [
            f"{_num(stages[last][k], '.4f')} ({what})"
            for k, what in (("corr_detectors", "detectors"), ("corr_diff", "s_cos, s_sin"))
            if k in stages[last]
        ]
        n = stages[last].get("n")
        if parts:
            corr.append(f"{light}{f' ({n} poses)' if n else ''}: " + ", ".join(parts))
    if corr:
        L += [
            "",
            f"Correlation with the renders ({_STAGES.get(last, last)}): " + "; ".join(corr) + ".",
        ]
    return L


def param_label(name: str) -> tuple[str, float]:
    """A fitted parameter's label with its unit, and the factor to that unit."""
    fixed = {
        "directional_exponent": ("photodiodes' directional exponent n (1 = cosine)", 1.0),
        "blur_scale": ("blur scale (effective / nominal photodiode side)", 1.0),
        "photodiode_side_m": ("effective photodiode side, mm", 1e3),
    }
    if name in fixed:
        return fixed[name]
    for prefix, label in (
        ("light_level_", "light level, {} (1 = nominal)"),
        ("crosstalk_scale_", "crosstalk visibility, {} (1 = geometric)"),
        ("reference_irradiance_w_m2_", "reference irradiance, {}, W/m²"),
    ):
        if name.startswith(prefix):
            return label.format(name[len(prefix) :]), 1.0
    return name.replace("_", " "), 1.0


_FIGURES = {
    "kernels": "Response kernels dE/d(albedo) of one cos and one sin detector, summed across "
    "the direction of travel: rendered with Mitsuba, the simulator on its defaults, and the "
    "fitted model.",
    "scatter": "Detector irradiance on held-out renders: simulated against rendered, before "
    "and after the fit (the dashed line is equality).",
    "residuals": "Relative error of the simulated detector irradiance on held-out renders, "
    "against the sensor's height and yaw.",
    "timeseries": "s_cos and s_sin along a straight run, rendered and simulated.",
    "terrain": "Relative RMS error of the simulator on undulating and tilted ground.",
}


def _seeds_ci_text(comp: dict | None) -> str:
    if comp is None:
        return "not compared"
    s, w = comp.get("seeds_ci"), comp["windows_ci"]
    if s is not None and s["significant"]:
        return (
            f"a difference resolved across retraining (95 % interval over seeds "
            f"[{1000 * s['lo']:+.1f}, {1000 * s['hi']:+.1f}] mm/s)"
        )
    iv = s if s is not None else w
    over = "seeds" if s is not None else "test windows"
    extra = "; the test windows alone resolve it" if s is not None and w["significant"] else ""
    return (
        f"not resolved at this scale (95 % interval over {over} "
        f"[{1000 * iv['lo']:+.1f}, {1000 * iv['hi']:+.1f}] mm/s{extra})"
    )


def _ours_key(records: list[dict], rates) -> str | None:
    for r in sorted((int(x) for x in rates), reverse=True):
        if any(f"ours_{r}hz" in rec["methods"] for rec in records):
            return f"ours_{r}hz"
    return None


def _mean_drift(records: list[dict], key: str, env: str) -> float | None:
    v = [
        r["methods"][key]["drift_percent"]
        for r in records
        if r["environment"] == env and key in r["methods"]
    ]
    v = [x for x in v if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def _summary(out: Path, facts: dict) -> list[str]:
    """The report's opening: what ran and what it shows, every figure from this run, the
    paper's from :mod:`codesign.paper`, the study's as links to docs/results/."""
    from codesign import paper

    f = facts
    n_traj = len(f["records"])
    runs = f"{n_traj} synthetic {'trajectory' if n_traj == 1 else 'trajectories'}"
    steps = f"{f['steps']} training steps" if f["steps"] else "a few training steps"
    what = (
        f"This run (demo scale `{f['scale']}`, {f['total_s']:.0f} s on {f['cpu']}) fitted the "
        f"analytic simulator to Mitsuba renders of the sensor ({_and(f['lights'])} light), "
        "trained the masks together with the TCN speed decoder on the `quick` config against "
        f"Fixed Gabor masks and an analytical decoder ({len(f['seeds'])} seeds), ran planar "
        f"odometry on {runs} and wrote print-ready masks."
    )
    bullets = []
    # the simulator
    det = [
        st["after_optics"]["rel_rms_detectors"]
        for st in f["validation"].values()
        if isinstance(st, dict) and "rel_rms_detectors" in st.get("after_optics", {})
    ]
    if det:
        n = {r: sum(c["result"] == r for c in f["checks"]) for r in ("pass", "FAIL", NOT_TESTABLE)}
        span = _pct(max(det)) if len(det) == 1 else f"{_pct(min(det))} to {_pct(max(det))}"
        bullets.append(
            f"**Simulator:** after the fit it matches held-out renders of the four detectors "
            f"to {span} RMS; of the {len(f['checks'])} checks of the differential signals, "
            f"{n['pass']} pass, {n['FAIL']} fail and {n[NOT_TESTABLE]} lie below the render "
            "noise of this budget (not testable here)."
        )
    # co-design
    ab = f["ablation"]

    def rmse(k):
        return ab[k]["rmse_m_s"]["mean"] if k in ab else None

    lg, fg, an = rmse("learned_gabor"), rmse("fixed_gabor"), rmse("analytic")
    comp = next(
        (c for c in f["comparisons"] if (c["a"], c["b"]) == ("learned_gabor", "fixed_gabor")),
        None,
    )
    if lg is not None and fg is not None:
        d = 1000 * (lg - fg)
        diff = (
            "the same to 0.1 mm/s"
            if abs(d) < 0.05
            else f"learned {abs(d):.1f} mm/s {'better' if d < 0 else 'worse'}"
        )
        bullets.append(
            f"**Co-design:** held-out speed RMSE {lg:.4f} m/s with learned masks and "
            f"{fg:.4f} m/s with fixed ones"
            + (f" (analytical decoder {an:.4f} m/s)" if an is not None else "")
            + f": {diff}, {_seeds_ci_text(comp)}. The paper's Table I has "
            f"{paper.TABLE_I_RMSE_M_S['learned_gabor']:.3f} against "
            f"{paper.TABLE_I_RMSE_M_S['fixed_gabor']:.3f} m/s (at 20 cm; this sensor is at "
            f"{100 * f['h_nom_m']:.0f} cm); "
            f"{_docs_link('results/study/README.md', out, 'the co-design study')} has the "
            "figures at a larger budget."
        )
    # odometry
    rec, key = f["records"], _ours_key(f["records"], f["rates"])
    if key:
        envs = [e for e in ("indoor", "outdoor") if any(r["environment"] == e for r in rec)]
        ours = [_mean_drift(rec, key, e) for e in envs]
        enc = [_mean_drift(rec, "encoders_imu", e) for e in envs]
        real = [_mean_drift(rec, "encoders_imu_realistic", e) for e in envs]
        rate = int(key[len("ours_") : -len("hz")])
        pd, po = paper.TABLE_III_DRIFT_PCT["ours_1000hz"], paper.TABLE_III_DRIFT_PCT["encoders_imu"]
        bullets.append(
            f"**Odometry:** 4-Pixel + IMU ({_rate_label(rate)}) drifts "
            + " / ".join(f"{_num(x)} %" for x in ours)
            + " of the path length "
            + " / ".join(envs)
            + " against "
            + " / ".join(f"{_num(x)} %" for x in enc)
            + " for Encoders + IMU with ideal wheels"
            + (
                " and "
                + " / ".join(f"{_num(x)} %" for x in real)
                + " with realistic ones (fitted to the paper's robot)"
                if all(x is not None for x in real)
                else ""
            )
            + f" ({runs}); the paper's Table III has "
            f"{pd['indoor']:.2f} % indoor / {pd['outdoor']:.2f} % outdoor against "
            f"{po['indoor']:.2f} % / {po['outdoor']:.2f} % "
            f"({_docs_link('results/odometry/README.md', out, 'the odometry study')})."
        )
    # what the scale can show, once
    noise = [
        m["poses"][s]["noise_rel"]
        for m in f["differential"].values()
        for s in ("s_cos", "s_sin")
        if m["poses"][s].get("noise_rel") is not None
    ]
    limits = (
        f"{steps} and {len(f['seeds'])} seeds on {f['windows']['test']} test windows do not "
        "resolve differences of a few mm/s between designs: read a comparison from its paired "
        "95 % intervals (section 2), not from the means. "
        f"Odometry on {runs} {'is an example' if n_traj == 1 else 'gives examples'}, "
        "not a mean."
    )
    if noise:
        limits += (
            f" The renders' noise is {_pct(min(noise), 0)} to {_pct(max(noise), 0)} of the "
            "differential signals, above some targets: those checks read "
            f'"{NOT_TESTABLE}" (section 1; '
            f"{_docs_link('results/calibration/README.md', out, 'the calibration study')} "
            "has a full render budget)."
        )
    L = ["## Summary", "", what, ""]
    L += [f"- {b}" for b in bullets] + [""]
    return L + [f"**What this scale can and cannot show.** {limits}", ""]


def _rate_label(rate: int) -> str:
    return "1 kHz" if rate == 1000 else f"{rate} Hz"


def _table_lines(text: str) -> list[str]:
    """A Markdown block's lines without empty table rows (``| | |`` spacers)."""
    return [ln for ln in text.strip().splitlines() if not re.fullmatch(r"\s*\|[\s|]*", ln)]


def _log_steps(run: Path) -> int | None:
    from codesign.run_folder import read_log

    try:
        log = read_log(run)
    except Exception:  # a run without a readable log: the summary says "a few"
        return None
    return int(log.steps.max()) if len(log) else None


def write_report(out: Path, steps: dict, timings: dict, scale_name: str) -> tuple[Path, Path]:
    from codesign.host import cpu_model
    from mvio.evaluation import table3_markdown, table4_markdown
    from scenes.calibrate.report import load_summary

    cal = steps["calibration"]["result"]
    cod = steps["codesign"]["result"]
    odo = steps["odometry"]["result"]
    msk = steps["masks"]["result"]
    cal_sum = load_summary(cal["summary_path"])
    res = json.loads((out / "codesign" / "results.json").read_text())
    ev = json.loads((out / "odometry" / "summary.json").read_text())
    records, ev_cfg = ev["trajectories"], ev["config"]
    differential = cal_sum["differential"]
    checks = differential_checks(differential, cal_sum["targets"])
    learned = Path(cod["learned_run"])
    cfg = _codesign_config(DEMO_SCALES[scale_name]) if scale_name in DEMO_SCALES else None
    facts = {
        "scale": scale_name,
        "total_s": sum(timings.values()),
        "cpu": f"{cpu_model()}, {os.cpu_count()} cores",
        "lights": list(differential),
        "steps": _log_steps(learned),
        "seeds": res["seeds"],
        "windows": res["windows"],
        "validation": cal["validation"],
        "checks": checks,
        "differential": differential,
        "ablation": res["ablation"],
        "comparisons": res.get("comparisons") or [],
        "records": records,
        "rates": ev_cfg["rates"],
        "h_nom_m": cfg.geometry.h_nom_m if cfg is not None else 0.06,
    }
    L = ["# Minimalist VIO: demo report", ""]
    L += _summary(out, facts)
    L += [
        "## About this run",
        "",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores ({platform.system()}), "
        f"Python {platform.python_version()}. Demo scale: `{scale_name}`. Step times: "
        + ", ".join(f"{k} {timings[k]:.0f} s" for k in STEPS)
        + ". Every number in this report was read from the files this run wrote under this "
        "folder; the paper's figures come from codesign/paper.py.",
        "",
    ]
    # 1 -------------------------------------------------------------------------
    L += ["## 1. The analytic simulator against Mitsuba renders", ""]
    L += [
        "Mitsuba 3 renders the physical sensor (photodiodes, films, shield, LED, ground) and "
        "the analytic simulator, which training uses, is fitted to the rendered irradiance "
        f"(the fitted values: `{_rel(cal['calibration_path'], out)}`; the calibration's "
        f"own report: [{_rel(cal['report_path'], out)}]({_rel(cal['report_path'], out)})). "
        "The decoder reads the differential signals s_cos = E(cos+) - E(cos-) and s_sin = "
        "E(sin+) - E(sin-), so those are checked against renders of them first.",
        "",
        "Checks of the differential signals. A check whose render-noise floor lies beyond "
        "its target cannot pass at this render budget whatever the simulator does; it reads "
        f'"{NOT_TESTABLE}" rather than FAIL.',
        "",
    ]
    L += checks_table(checks) + [""]
    L += [
        "Errors of the differential signals on the held-out poses, in % of the rendered "
        "signal's RMS (smallest resolvable: the smallest error beyond noise that this many "
        "poses resolve):",
        "",
    ]
    L += _differential_errors_table(differential) + [""]
    L += ["Validation of the four detector signals on renders not used in the fit:", ""]
    L += _validation_table(cal["validation"]) + [""]
    L += ["Fitted parameters:", "", "| parameter | value | standard error |", "|---|---:|---:|"]
    for k, (v, e) in cal["parameters"].items():
        label, f = param_label(k)
        L.append(f"| {label} | {_fmt(v * f)} | {_fmt(e * f)} |")
    if cal["held"]:
        held = "; ".join(
            f"{param_label(k)[0]} = {_fmt(v * param_label(k)[1])}" for k, v in cal["held"].items()
        )
        L += ["", f"Held at the design's values (not fitted): {held}."]
    L += [""]
    for name, p in sorted(cal["figures"].items()):
        L += [f"![{name}]({_rel(p, out)})", ""]
        if name in _FIGURES:
            L += [f"Figure: {_FIGURES[name]}", ""]
    # 2 -------------------------------------------------------------------------
    L += ["## 2. Co-design: masks learned with the TCN", ""]
    L += [
        "The `quick` config: the robot sensor, the paper's TCN, synthetic differential-drive "
        "trajectories over built-in textures; train, validation and test windows come from "
        "different textures and trajectories. Learned Gabor trains the mask parameters with "
        "the TCN; Fixed Gabor keeps the paper's masks; the analytical decoder fits phase and "
        "frequency of s_cos, s_sin without a network. Each is trained once per seed "
        f"({', '.join(map(str, res['seeds']))}) on the same windows. Speed errors on "
        "held-out textures, in m/s:",
        "",
    ]
    L += _table_lines((out / "codesign" / "ablation.md").read_text())
    mp = msk["params"]
    L += [
        "",
        "The odometry and the printed masks below use the Learned Gabor seed with the "
        f"lowest validation RMSE (`{_rel(learned, out)}`).",
        "",
        f"Learned masks: xi0 = {_fmt(mp['xi0'])} cycles per mask width, sigma = "
        f"{_fmt(mp['sigma'])}, alpha = {_fmt(mp['alpha'])} "
        f"(`{_rel(learned / 'mask_params.toml', out)}`).",
        "",
    ]
    curve = out / "codesign" / "training_curve.png"
    if curve.exists():
        L += [f"![training curve]({_rel(curve, out)})", "", f"Figure: {TRAINING_CURVE_CAPTION}", ""]
    # 3 -------------------------------------------------------------------------
    L += ["## 3. Planar odometry", ""]
    n_traj = len(records)
    L += [
        f"{n_traj} synthetic {'trajectory' if n_traj == 1 else 'trajectories'} over held-out "
        "textures; the learned sensor's speed fused with the gyroscope's yaw rate, against "
        "wheel encoders alone and encoders with the same gyroscope. ATE (m) is "
        f"{odo['ate_default']} (docs/odometry.md); drift is the endpoint error in % of the "
        "path length.",
        "",
    ]
    sensor = [
        ln
        for ln in (out / "odometry" / "table3.md").read_text().splitlines()
        if ln.startswith("Sensor:")
    ]
    L += _table_lines(table3_markdown(records, ev_cfg["rates"])) + [""] + sensor + [""]
    L += ["Optical flow from a downward camera at the same height and field of view:", ""]
    L += _table_lines(table4_markdown(records, ev_cfg["flow_resolutions"], omit_not_run=True))
    L += [""]
    for p in odo["plots"]:
        L += [f"![{Path(p).stem}]({_rel(p, out)})", ""]
        kind, _, ident = Path(p).stem.partition("_")
        caption = {
            "speed": f"Forward speed along {ident}: the decoder's estimate with its predicted "
            "±2σ band, and the reference.",
            "trajectory": f"Trajectory {ident} in the plane: the reference, 4-Pixel + IMU and "
            "Encoders + IMU.",
        }.get(kind)
        if caption:
            L += [f"Figure: {caption}", ""]
    # 4 -------------------------------------------------------------------------
    L += ["## 4. Masks for printing", ""]
    L += ["| file | process | all hard checks pass |", "|---|---|---|"]
    for k, p in sorted(msk["files"].items()):
        proc = k.rsplit(".", 1)[0]
        L.append(
            f"| [{_rel(p, out)}]({_rel(p, out)}) | {proc} | "
            f"{'yes' if msk['reports'][proc]['ok'] else 'no'} |"
        )
    for proc, r in msk["reports"].items():
        L += ["", f"Checks for `{proc}`:", "", "```", r["text"], "```"]
    L += [
        "",
        "## What the numbers mean",
        "",
        "- Relative RMS error: RMS of (simulated - rendered) over RMS of rendered, in %; beyond"
        " render noise: what is left of it once the renders' own Monte Carlo noise is taken"
        " out; correlation: Pearson's r of the two.",
        f'- "{NOT_TESTABLE}": the renders\' noise alone puts the figure beyond its target, so'
        " a larger render budget (a larger calibration scale) is needed to test it.",
        "- RMSE / MAE: speed errors (m/s) of 1 s windows against the mean speed of their last"
        " 0.1 s, on windows whose textures and trajectories were never trained on.",
        "- ATE: RMS position error of the whole trajectory (m); drift: final position error over"
        " the distance travelled (%).",
        "- Check lines: PASS / FAIL / WARN of each fabrication rule with its numbers"
        " (docs/mask_fab.md); artwork is written even when a rule fails (the demo forces it),"
        " and the table says whether every hard rule passed.",
        "",
    ]
    md = "\n".join(L) + "\n"
    md_path = atomic_write_text(out / "report.md", md)
    html_path = atomic_write_text(out / "report.html", markdown_to_html(md, "mvio demo report"))
    return md_path, html_path


TRAINING_CURVE_CAPTION = (
    "Training of the Learned Gabor run. Left: the training loss, the Gaussian negative "
    "log-likelihood of the speed in units of the config's speed scale, 0.5 (log var + "
    "error^2 / var) without its constant 0.5 log 2 pi, so it goes below zero once the "
    "predicted variance is small (the first steps of the `quick` config are a mean-squared-"
    "error warm-up). Right: speed RMSE (m/s) on the training batches and on the validation "
    "windows (once per epoch)."
)


def _training_curve(out: Path) -> None:
    """PNG of the learned run's loss and speed RMSE against step (from its log.csv)."""
    from codesign.run_folder import read_log

    run = _learned_run(out)
    if not (run / "log.csv").exists():
        return
    log = read_log(run)
    if not len(log):
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    step = log.columns["step"]
    labels = {"rmse": "training batches", "val_rmse": "validation windows"}
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4), layout="constrained")
    for k, col in log.columns.items():
        keep = ~np.isnan(col)  # validation rows only once per epoch
        style = "o-" if keep.sum() < 8 else "-"  # a handful of points: markers show them
        if k == "loss":
            ax[0].plot(step[keep], col[keep], style, ms=4, label="training loss")
        if k in labels:
            ax[1].plot(step[keep], col[keep], style, ms=4, label=labels[k])
    if np.nanmin(log.columns["loss"]) < 0:
        ax[0].axhline(0.0, color="0.7", lw=0.6)
    ax[0].set_xlabel("training step")
    ax[0].set_ylabel("Gaussian NLL (normalised speed)")
    ax[0].set_title("training loss (can be negative)", fontsize=9)
    ax[1].set_xlabel("training step")
    ax[1].set_ylabel("speed RMSE (m/s)")
    ax[1].set_title("speed error", fontsize=9)
    fig.legend(  # below the panels, off the traces
        *ax[1].get_legend_handles_labels(),
        loc="outside lower center",
        ncol=2,
        fontsize=8,
        frameon=False,
    )
    from common.io import save_figure_atomic

    save_figure_atomic(fig, out / "codesign" / "training_curve.png", dpi=100)


@locks_output_dir("out_dir")
def run_demo(
    out_dir: str | Path, scale: str = "standard", log=print, fresh: bool = False
) -> DemoSummary:
    """Run (or resume) the demo into ``out_dir`` and write its report; ``fresh`` first
    deletes a previous demo there (:func:`clean`, under the same lock)."""
    if scale not in DEMO_SCALES:
        raise ValueError(f"demo scale must be one of {sorted(DEMO_SCALES)}, got {scale!r}")
    if fresh:
        clean(out_dir)
    sc = DEMO_SCALES[scale]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    base = asdict(sc)
    fns = {
        "calibration": lambda: _calibration(out, sc, log),
        "codesign": lambda: _codesign(out, sc, log),
        "odometry": lambda: _odometry(out, sc, log),
        "masks": lambda: _masks(out, sc, log),
    }
    keys = {
        "calibration": _key(
            # the literal: records from before the differential table, or before the held
            # parameters and the renders' supersampled films (diff-2), are run again
            [base["calibration"], base["calibration_lights"], base["calibration_extras"], "diff-2"]
        ),
        "codesign": _key(
            [base["train_scale"], base["epochs"], base["seeds"], _config_path("quick").read_text()]
        ),
    }
    # the literals mark outputs of the run loader (the run's own masks and decoder), so a
    # demo folder from before it is recomputed
    keys["odometry"] = _key(
        [keys["codesign"], base["eval_scale"], base["eval_overrides"], "run-masks"]
    )
    keys["masks"] = _key([keys["codesign"], base["mc_samples"], "run-decoder-mc"])
    steps, reused = {}, []
    for name in STEPS:
        rec, was = _step(out, name, keys[name], fns[name], log)
        steps[name] = rec
        if was:
            reused.append(name)
        if name == "codesign":
            _training_curve(out)
    timings = {k: steps[k]["seconds"] for k in STEPS}
    md, html_path = write_report(out, steps, timings, scale)
    log(f"wrote {md} and {html_path}")
    return DemoSummary(
        out,
        md,
        html_path,
        {k: v["result"] for k, v in steps.items()},
        tuple(reused),
        time.time() - t0,
    )


def clean(out_dir: str | Path) -> None:
    """Remove a demo folder (used by ``mvio demo --fresh``)."""
    out = Path(out_dir)
    if (out / "steps").exists() or (out / "report.md").exists():
        for p in out.iterdir():  # the lock file stays: the caller may hold it
            if p.name == LOCK_NAME:
                continue
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
