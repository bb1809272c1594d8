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
import os
import platform
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from optics.io import LOCK_NAME, atomic_write_text, locks_output_dir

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


def _rel(path: str | Path, base: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(base.resolve()))
    except ValueError:
        return str(path)


def _validation_table(val: dict) -> list[str]:
    """light -> stage -> metrics as one Markdown table (stages as columns)."""
    lines = []
    for light, stages in val.items():
        if not isinstance(stages, dict):
            continue
        names = [k for k, v in stages.items() if isinstance(v, dict)]
        metrics = []
        for st in names:
            for k, v in stages[st].items():
                if isinstance(v, int | float) and k not in metrics:
                    metrics.append(k)
        if not metrics:
            continue
        lines += [
            f"**{light}**",
            "",
            "| metric | " + " | ".join(names) + " |",
            "|---|" + "---|" * len(names),
        ]
        for mk in metrics:
            cells = [_fmt(stages[st].get(mk, "")) for st in names]
            lines.append(f"| {mk} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def write_report(out: Path, steps: dict, timings: dict, scale_name: str) -> tuple[Path, Path]:
    from codesign.train import cpu_model

    cal = steps["calibration"]["result"]
    cod = steps["codesign"]["result"]
    odo = steps["odometry"]["result"]
    msk = steps["masks"]["result"]
    L = ["# Minimalist VIO: demo report", ""]
    L += [
        f"Machine: {cpu_model()}, {os.cpu_count()} cores ({platform.system()}), "
        f"Python {platform.python_version()}. Demo scale: `{scale_name}`. Step times: "
        + ", ".join(f"{k} {timings[k]:.0f} s" for k in STEPS)
        + ".",
        "",
        "Every number below was read from the files this run wrote under this folder.",
        "",
    ]
    # 1 -------------------------------------------------------------------------
    L += ["## 1. The analytic simulator against Mitsuba renders", ""]
    L += [
        "Mitsuba 3 renders the physical sensor (photodiodes, films, shield, LED, ground) and "
        "the analytic simulator is fitted to the rendered irradiance. `before` is the "
        "simulator on its documented defaults; `after` uses the fitted parameters "
        f"(`{_rel(cal['calibration_path'], out)}`). Full report: "
        f"[{_rel(cal['report_path'], out)}]({_rel(cal['report_path'], out)}).",
        "",
        "| fitted parameter | value | standard error |",
        "|---|---|---|",
    ]
    for k, (v, e) in cal["parameters"].items():
        L.append(f"| {k} | {_fmt(v)} | {_fmt(e)} |")
    if cal["held"]:
        held = ", ".join(f"{k} = {_fmt(v)}" for k, v in cal["held"].items())
        L += ["", f"Held at the design's values (not fitted): {held}."]
    L += ["", "Differential signals s_cos, s_sin rendered directly, against the simulator:", ""]
    L += cal["differential_table"] + [""]
    L += ["Validation on renders not used in the fit:", ""]
    L += _validation_table(cal["validation"])
    for name, p in sorted(cal["figures"].items()):
        L += [f"![{name}]({_rel(p, out)})", ""]
    # 2 -------------------------------------------------------------------------
    L += ["## 2. Co-design: masks learned with the TCN", ""]
    L += [
        "The `quick` config: the robot sensor, the paper's TCN, synthetic differential-drive "
        "trajectories over built-in textures; train, validation and test windows come from "
        "different textures and trajectories. Learned Gabor trains the mask parameters with "
        "the TCN; Fixed Gabor keeps the paper's masks; the analytical decoder fits phase and "
        "frequency of s_cos, s_sin without a network. Each is trained once per seed "
        f"({', '.join(map(str, cod['results']['seeds']))}) on the same windows. Speed errors "
        "on held-out textures:",
        "",
    ]
    L += (out / "codesign" / "ablation.md").read_text().strip().splitlines()
    mp = msk["params"]
    L += [
        "",
        "The odometry and the printed masks below use the Learned Gabor seed with the "
        f"lowest validation RMSE (`{_rel(Path(cod['learned_run']), out)}`).",
        "",
        f"Learned masks: xi0 = {_fmt(mp['xi0'])} cycles per mask width, sigma = "
        f"{_fmt(mp['sigma'])}, alpha = {_fmt(mp['alpha'])} "
        f"(`{_rel(Path(cod['learned_run']) / 'mask_params.toml', out)}`).",
        "",
    ]
    curve = out / "codesign" / "training_curve.png"
    if curve.exists():
        L += [f"![training curve]({_rel(curve, out)})", ""]
    # 3 -------------------------------------------------------------------------
    L += ["## 3. Planar odometry", ""]
    L += [
        f"{odo['n_trajectories']} synthetic trajectories over held-out textures; the learned "
        "sensor's speed fused with the gyroscope's yaw rate, against wheel encoders alone and "
        f"encoders with the same gyroscope. ATE is {odo['ate_default']} (docs/odometry.md); "
        "drift is the endpoint error in % of the path length.",
        "",
    ]
    L += odo["table3"].strip().splitlines() + [""]
    L += ["Optical flow from a downward camera at the same height and field of view:", ""]
    L += odo["table4"].strip().splitlines() + [""]
    for p in odo["plots"]:
        L += [f"![{Path(p).stem}]({_rel(p, out)})", ""]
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
        "- Relative RMS error: RMS of (simulated - rendered) over RMS of rendered; correlation:"
        " Pearson's r of the two; gradient cosine: cosine similarity of the simulator's and"
        " Mitsuba's d(irradiance)/d(xi0, sigma, alpha).",
        "- RMSE / MAE: speed errors (m/s) of 1 s windows against the mean speed of their last"
        " 0.1 s, on windows whose textures and trajectories were never trained on.",
        "- ATE: RMS position error of the whole trajectory; drift: final position error over"
        " the distance travelled.",
        "- Check lines: PASS / FAIL / WARN of each fabrication rule with its numbers"
        " (docs/mask_fab.md); artwork is written even when a rule fails (the demo forces it),"
        " and the table says whether every hard rule passed.",
        "",
    ]
    md = "\n".join(L) + "\n"
    md_path = atomic_write_text(out / "report.md", md)
    html_path = atomic_write_text(out / "report.html", markdown_to_html(md, "mvio demo report"))
    return md_path, html_path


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
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    for k, col in log.columns.items():
        if "loss" in k:
            ax[0].plot(step, col, label=k)
        if "rmse" in k:
            keep = ~np.isnan(col)  # validation rows only once per epoch
            ax[1].plot(step[keep], col[keep], label=k)
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("loss")
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("speed RMSE (m/s)")
    for a in ax:
        a.legend(fontsize=7)
    fig.tight_layout()
    from optics.io import save_figure_atomic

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
