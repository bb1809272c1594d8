"""The paper's two simulation tables, reproduced on one data set: ``mvio ablate``.

Table I (mask designs and components), all trained and tested on the same windows:

=======================  ==================================================================
Learned Gabor            Gabor masks (xi0, sigma, alpha) learned jointly with the TCN
Fixed Gabor              the paper's (6, 1, 1) masks, fixed; TCN trained
Freeform                 n x n freeform pixel masks learned jointly with the TCN
No sine masks            only the cosine pair (sine films opaque at t_min); learned
No Gaussian envelope     cosine / sine without the envelope; learned
Analytical decoder       Fixed Gabor signals, speed from fitted phase rate (no network;
                         direction, span, centre and weights chosen on the training windows)
Streaming decoder        Learned Gabor with the causal per-sample GRU instead of the TCN
                         (``decoder = "streaming"``, docs/decoder.md)
=======================  ==================================================================

Table II (height robustness): Learned Gabor trained with heights h_nom (1 + U(-r, r)) for
r in {0, 10, 25, 50} % and tested on each of the same ranges. The windows (positions,
trajectories, textures, mosaic seeds) are the same in every cell; only their heights change
(deviations proportional to the range).

Seeds: ``seeds=(0, 1, 2)`` trains every variant once per seed on the same windows (the data
seed is the config's ``Config.data_seed``; a training seed changes the initialisation, batch
order, reversal flags, dropout and electronics noise). The tables give mean +- sample std over
seeds, and for Learned vs Fixed Gabor and TCN vs analytical decoder the paired RMSE
difference with two 95 % intervals (:mod:`codesign.stats`): over seeds (paired t, n - 1 dof)
and over the held-out test windows (paired bootstrap, the same windows for both variants).

Data reuse: the mask-independent simulation of the windows is prepared once per height
range and shared by every variant and seed of that layout (all Gabor variants share one;
freeform masks have their own band layout and get one more).

Cells and resuming: each (variant, seed[, height range]) cell lives in
``DIR/runs/<variant>-s<seed>-<hash>/``, where ``hash`` is the content hash of the cell's
resolved config (:func:`cell_hash`): a changed config gets a new folder and never reuses a
stale cell. The folder is a normal training run folder (TCN variants) plus ``cell.json``
(Table I: test errors per window) and/or ``height_cell.json`` (Table II: errors per test
range), each written atomically once the cell is complete. Re-running the same command reuses
complete cells, continues a partly trained one from its ``checkpoint.pt`` (``train(...,
resume=True)``) and computes the rest. The Table II row at the base height range has the same
config as Table I's Learned Gabor, hence the same folder: it is trained once.

Outputs: ``DIR/ablation.md``, ``DIR/height.md`` (the paper's layout, RMSE and MAE in m/s,
with the config, scale, seeds and machine), ``DIR/results.json`` (every per-seed value and
per-window test error of Table I: the tables can be rebuilt from it), ``DIR/config.toml``.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from optics.io import atomic_write_text, derive_seed, locks_output_dir
from optics.masks import FIXED_GABOR, Mask

from . import data as D
from .analytic import AnalyticalDecoder
from .config import Config, loads_config
from .stats import MeanStd, mean_std, paired_bootstrap_rmse_ci, paired_t_ci
from .train import (
    SplitData,
    error_stats,
    load_checkpoint,
    load_trained_model,
    machine_description,
    predict_split,
    train,
)

VARIANTS: dict[str, dict] = {
    "learned_gabor": {"label": "Learned Gabors (ours)", "kind": "gabor", "learnable": True},
    "fixed_gabor": {"label": "Fixed Gabors", "kind": "gabor", "learnable": False},
    "freeform": {"label": "Freeform", "kind": "freeform", "learnable": True},
    "no_sine": {"label": "No sine masks", "kind": "gabor_single_pair", "learnable": True},
    "no_envelope": {
        "label": "No Gaussian envelope",
        "kind": "gabor_no_envelope",
        "learnable": True,
    },
    "analytic": {"label": "Analytical decoder", "kind": "gabor", "learnable": False},
    "streaming": {
        "label": "Streaming GRU decoder",
        "kind": "gabor",
        "learnable": True,
        "decoder": "streaming",
    },
}
HEIGHT_RANGES = (0.0, 0.10, 0.25, 0.50)
TABLES = ("ablation", "height")


def variant_config(cfg: Config, key: str, height_range: float | None = None) -> Config:
    v = VARIANTS[key]
    kw = {"kind": v["kind"], "learnable": v["learnable"], "init": ""}
    if key in ("fixed_gabor", "analytic"):
        kw.update(xi0=FIXED_GABOR.xi0, sigma=FIXED_GABOR.sigma, alpha=FIXED_GABOR.alpha)
    c = cfg.with_section("mask", **kw).replace(decoder=v.get("decoder", cfg.decoder))
    if height_range is not None:
        c = c.with_section(
            "data", height_range_frac=height_range, test_height_range_frac=height_range
        )
    return c.replace(name=f"{cfg.name}/{key}")


def _band_mask(kind: str, cfg: Config) -> Mask:
    if kind == "freeform":
        return Mask.freeform(cfg.mask.freeform_pixels, seed=cfg.seed)
    return Mask(FIXED_GABOR)


class _Prepared:
    """Prepared views per (band layout, height range, split), built on first use."""

    def __init__(self, cfg: Config, progress: bool):
        self.cfg = cfg
        self.progress = progress
        self.cache: dict = {}
        self.datasets: dict = {}
        self.trajs = D.load_trajectories(cfg)
        self.textures = D.load_textures(cfg)

    def dataset(self, train_range: float, test_range: float) -> D.Dataset:
        key = (train_range, test_range)
        if key not in self.datasets:
            self.datasets[key] = D.build_dataset(
                self.cfg,
                trajs=self.trajs,
                textures=self.textures,
                height_range=train_range,
                test_height_range=test_range,
            )
        return self.datasets[key]

    def get(self, layout: str, split: str, rng: float, windows: D.Windows) -> D.PreparedSet:
        key = (layout, split, rng)
        if key not in self.cache:
            self.cache[key] = D.prepare_windows(
                windows, _band_mask(layout, self.cfg), self.cfg, desc=f"prepare {split} {rng:g}"
            )
        return self.cache[key]

    def for_dataset(self, layout: str, ds: D.Dataset, ranges: tuple[float, float]):
        tr, te = ranges
        return {
            "train": self.get(layout, "train", tr, ds.windows["train"]),
            "val": self.get(layout, "val", tr, ds.windows["val"]),
            "test": self.get(layout, "test", te, ds.windows["test"]),
        }

    def drop_layout(self, layout: str) -> None:
        for k in [k for k in self.cache if k[0] == layout]:
            del self.cache[k]


# --------------------------------------------------------------------------------- cells
def seeded_config(cfg: Config, key: str, seed: int, height_range: float | None = None) -> Config:
    """The config of one (variant, seed) cell: the seed changes the initialisation, batch
    order, reversal flags, dropout and electronics noise; the data seed stays ``cfg``'s."""
    c = variant_config(cfg, key, height_range).replace(seed=seed)
    return c.with_section("data", seed=cfg.data_seed)


def cell_hash(vcfg: Config) -> str:
    """Content hash of a cell's resolved config: a changed config never reuses a cell."""
    return hashlib.sha256(vcfg.resolved().dumps().encode()).hexdigest()[:12]


def cell_dir(out: Path, key: str, vcfg: Config) -> Path:
    """``OUT/runs/<variant>-s<seed>-<hash>``: a run folder (TCN variants) and cell files."""
    return out / "runs" / f"{key}-s{vcfg.seed}-{cell_hash(vcfg)}"


class AblationError(ValueError):
    """A cell folder that does not belong to its config (names the folder)."""


def read_cell(path: Path, want_hash: str) -> dict | None:
    """A cell file (JSON with ``config_hash``) if it exists, None if not; one that records
    another hash than ``want_hash`` raises :class:`AblationError` naming it."""
    if not path.exists():
        return None
    cell = json.loads(path.read_text())
    if cell.get("config_hash") != want_hash:
        raise AblationError(
            f"{path} records config hash {cell.get('config_hash')!r}, its folder name says "
            f"{want_hash!r}: a stale or moved cell; delete the folder to recompute it"
        )
    return cell


def train_cell(vcfg: Config, run_dir: Path, ds, prep_fn, progress: bool) -> float:
    """Train the cell's run (or continue it from its checkpoint, which must hold this
    config); nothing when it is finished (``metrics.json``). Returns the training seconds.
    ``prep_fn()`` gives the prepared views of ``ds`` (called only when training)."""
    if (run_dir / "metrics.json").exists():
        return float(json.loads((run_dir / "metrics.json").read_text()).get("wall_s", 0.0))
    ck = run_dir / "checkpoint.pt"
    if ck.exists():  # an interrupted cell: the checkpoint must be this config's
        stored = loads_config(load_checkpoint(ck)["config"], f"{ck}:config")
        if cell_hash(stored) != cell_hash(vcfg):
            raise AblationError(f"{ck} was written by another config than {run_dir.name}")
    t0 = time.time()
    res = train(
        vcfg, run_dir, resume=ck.exists(), dataset=ds, prepared=prep_fn(), progress=progress
    )
    return float(res.metrics.get("wall_s", time.time() - t0))


def _predict_model(model, windows: D.Windows, prepared: D.PreparedSet, cfg: Config) -> np.ndarray:
    """Per-window speed of a trained model with the cell's seeded evaluation noise (the same
    draws as the training's own test evaluation)."""
    sd = SplitData(windows, prepared, None)
    if not any(p.requires_grad for p in model.mask.parameters()):
        sd = SplitData(windows, None, D.optical_signals(prepared, model.mask, cfg))
    pred, _ = predict_split(model, sd, torch.device("cpu"), seed=derive_seed(cfg.seed, 0, "eval"))
    return pred


def _eval_model(model, windows: D.Windows, prepared: D.PreparedSet, cfg: Config) -> dict:
    return error_stats(_predict_model(model, windows, prepared, cfg), windows.target.numpy())


def _analytic(cfg: Config, ds: D.Dataset, prep: dict) -> tuple[dict, np.ndarray]:
    """The analytical decoder on Fixed Gabor signals: (its fitted settings, test speeds)."""
    mask = Mask(FIXED_GABOR, learnable=False)
    win = {}
    for s in ("train", "test"):
        opt = D.optical_signals(prep[s], mask, cfg)
        g = torch.Generator().manual_seed(derive_seed(cfg.seed, 0, "eval"))
        win[s] = D.to_windows(opt, cfg.electronics, generator=g).numpy()
    dec = AnalyticalDecoder(FIXED_GABOR.xi0, cfg.geometry)
    dec.calibrate(win["train"], ds.windows["train"].target.numpy())
    pred, _ = dec.predict(win["test"])
    return dec.to_dict(), np.asarray(pred, np.float64)


def _ablation_cell(key: str, vcfg: Config, out: Path, ds, prep_fn, progress: bool) -> dict:
    """One Table I cell, computed once: ``cell.json`` is written atomically when complete."""
    d = cell_dir(out, key, vcfg)
    h = cell_hash(vcfg)
    cell = read_cell(d / "cell.json", h)
    if cell is not None:
        return cell
    target = ds.windows["test"].target.numpy()
    t0 = time.time()
    if key == "analytic":
        decoder, pred = _analytic(vcfg, ds, prep_fn())
        extra = {"decoder": decoder, "wall_s": round(time.time() - t0, 2)}
    else:
        wall = train_cell(vcfg, d, ds, prep_fn, progress)
        m = json.loads((d / "metrics.json").read_text())
        pred = _predict_model(load_trained_model(d), ds.windows["test"], prep_fn()["test"], vcfg)
        extra = {"val": m["val"], "mask": m.get("mask"), "wall_s": wall}
    d.mkdir(parents=True, exist_ok=True)
    cell = {
        "variant": key,
        "seed": vcfg.seed,
        "config_hash": h,
        "run": str(d.relative_to(out)),
        "test": error_stats(pred, target),
        "test_err_m_s": (pred - target).tolist(),
        **extra,
    }
    atomic_write_text(d / "cell.json", json.dumps(cell, indent=1))
    return cell


def _height_cell(vcfg: Config, out: Path, ds_r, prep_fn, test_sets: dict, progress: bool) -> dict:
    """One Table II row for one seed: trained at its range, tested on every range."""
    d = cell_dir(out, "learned_gabor", vcfg)
    h = cell_hash(vcfg)
    ranges = [f"{q:g}" for q in test_sets]
    cell = read_cell(d / "height_cell.json", h)
    if cell is not None and cell["ranges"] == ranges:
        return cell
    wall = train_cell(vcfg, d, ds_r, prep_fn, progress)
    model = load_trained_model(d)
    row = {f"{q:g}": _eval_model(model, w, pq, vcfg) for q, (w, pq) in test_sets.items()}
    cell = {
        "variant": "learned_gabor",
        "seed": vcfg.seed,
        "config_hash": h,
        "run": str(d.relative_to(out)),
        "ranges": ranges,
        "test": row,
        "wall_s": wall,
    }
    atomic_write_text(d / "height_cell.json", json.dumps(cell, indent=1))
    return cell


# ----------------------------------------------------------------------------- summaries
COMPARISONS = (
    ("learned_gabor", "fixed_gabor", "Learned − Fixed Gabor (both TCN)"),
    ("fixed_gabor", "analytic", "TCN − analytical decoder (both Fixed Gabor masks)"),
    ("learned_gabor", "analytic", "Learned Gabor TCN − analytical decoder"),
)
N_BOOT = 4000


def _summary(per_seed: dict, metric: str, sub: str | None = None) -> dict:
    vals = [c["test"][sub][metric] if sub else c["test"][metric] for c in per_seed.values()]
    d = asdict(mean_std(vals))
    return {**d, "std": None if d["n"] < 2 else d["std"]}  # strict JSON: no NaN


def compare(res_ablation: dict, a: str, b: str) -> dict:
    """Paired RMSE difference a - b: over seeds (t, needs >= 2) and over test windows."""
    sa, sb = res_ablation[a]["seeds"], res_ablation[b]["seeds"]
    seeds = [s for s in sa if s in sb]
    out: dict = {"a": a, "b": b, "seeds": [int(s) for s in seeds]}
    ra = [sa[s]["test"]["rmse_m_s"] for s in seeds]
    rb = [sb[s]["test"]["rmse_m_s"] for s in seeds]
    out["seeds_ci"] = paired_t_ci(ra, rb).to_dict() if len(seeds) >= 2 else None
    ea = np.array([sa[s]["test_err_m_s"] for s in seeds])
    eb = np.array([sb[s]["test_err_m_s"] for s in seeds])
    out["windows_ci"] = paired_bootstrap_rmse_ci(ea, eb, n_boot=N_BOOT, seed=0).to_dict()
    return out


def _parse_seeds(seeds, cfg: Config) -> tuple[int, ...]:
    seeds = (cfg.seed,) if seeds is None else tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("at least one seed is needed")
    if len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"seeds must be distinct and >= 0, got {list(seeds)}")
    return seeds


@locks_output_dir("out_dir")
def ablate(
    cfg: Config,
    out_dir: str | Path,
    *,
    tables: tuple[str, ...] = TABLES,
    variants: tuple[str, ...] | None = None,
    height_ranges: tuple[float, ...] = HEIGHT_RANGES,
    seeds: tuple[int, ...] | None = None,
    progress: bool = True,
) -> dict:
    """Train and test every variant once per seed; write the tables. Returns the results.

    Args:
        seeds: training seeds (default: the config's seed). Every seed trains on the same
            windows (the data seed is ``cfg.data_seed``).
    """
    for t in tables:
        if t not in TABLES:
            raise ValueError(f"unknown table {t!r}; choose from {list(TABLES)}")
    variants = tuple(VARIANTS) if variants is None else tuple(variants)
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"unknown ablation variant {v!r}; choose from {list(VARIANTS)}")
    seeds = _parse_seeds(seeds, cfg)
    t_start = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scale = cfg.scale
    cfg = cfg.resolved()
    cfg.save(out / "config.toml")
    P = _Prepared(cfg, progress)
    base_ranges = (cfg.data.height_range_frac, cfg.data.test_height_range_frac)
    results: dict = {
        "config": cfg.name,
        "config_source": cfg.source,
        "scale": scale,
        "seeds": list(seeds),
        "data_seed": cfg.data_seed,
        "machine": machine_description(torch.device("cpu")),
        "windows": {
            "train": cfg.data.n_train_windows,
            "val": cfg.data.n_val_windows,
            "test": cfg.data.n_test_windows,
        },
        "epochs": cfg.train.epochs,
        "ablation": {},
        "comparisons": [],
        "height": {},
    }

    if "ablation" in tables:
        ds = P.dataset(*base_ranges)
        atomic_write_text(out / "split.json", ds.split_json())
        order = sorted(variants, key=lambda v: VARIANTS[v]["kind"] == "freeform")
        for key in order:
            layout = "freeform" if VARIANTS[key]["kind"] == "freeform" else "gabor"

            def prep_fn(layout=layout):
                return P.for_dataset(layout, ds, base_ranges)

            per_seed = {}
            for s in seeds:
                vcfg = seeded_config(cfg, key, s)
                c = _ablation_cell(key, vcfg, out, ds, prep_fn, progress)
                per_seed[str(s)] = c
                print(
                    f"{VARIANTS[key]['label']}, seed {s}: test RMSE {c['test']['rmse_m_s']:.4f} m/s"
                )
            results["ablation"][key] = {
                "label": VARIANTS[key]["label"],
                "seeds": per_seed,
                "rmse_m_s": _summary(per_seed, "rmse_m_s"),
                "mae_m_s": _summary(per_seed, "mae_m_s"),
            }
            if layout == "freeform":
                P.drop_layout("freeform")
            results["comparisons"] = [
                compare(results["ablation"], a, b)
                for a, b, _ in COMPARISONS
                if a in results["ablation"] and b in results["ablation"]
            ]
            _write(out, results)

    if "height" in tables:
        test_sets = {}
        for q in height_ranges:
            dsq = P.dataset(base_ranges[0], q)
            test_sets[q] = (dsq.windows["test"], P.get("gabor", "test", q, dsq.windows["test"]))
        rows: dict = {}
        for r in height_ranges:
            ds_r = P.dataset(r, r)

            def prep_fn(ds_r=ds_r, r=r):
                return P.for_dataset("gabor", ds_r, (r, r))

            per_seed = {}
            for s in seeds:
                vcfg = seeded_config(cfg, "learned_gabor", s, r)
                per_seed[str(s)] = _height_cell(vcfg, out, ds_r, prep_fn, test_sets, progress)
            rows[f"{r:g}"] = {
                "seeds": per_seed,
                "rmse_m_s": {f"{q:g}": _summary(per_seed, "rmse_m_s", f"{q:g}") for q in test_sets},
                "mae_m_s": {f"{q:g}": _summary(per_seed, "mae_m_s", f"{q:g}") for q in test_sets},
            }
            results["height"] = {"ranges": list(height_ranges), "rows": rows}
            _write(out, results)
    results["wall_s"] = round(time.time() - t_start, 2)
    _write(out, results)
    return results


def ablation_run(out_dir: str | Path, variant: str, seed: int | None = None) -> Path:
    """The run folder of a trained Table I variant of a finished ablation (from its
    ``results.json``); ``seed=None``: the seed with the lowest validation RMSE."""
    out = Path(out_dir)
    path = out / "results.json"
    if not path.exists():
        raise AblationError(f"no ablation results at {str(path)!r}")
    res = json.loads(path.read_text())
    cells = res.get("ablation", {}).get(variant, {}).get("seeds")
    if not cells or variant == "analytic":
        raise AblationError(f"{path} has no trained {variant!r} runs")
    if seed is None:
        key = min(cells, key=lambda s: cells[s]["val"]["rmse_m_s"])
    elif str(seed) in cells:
        key = str(seed)
    else:
        raise AblationError(f"{path}: {variant!r} has seeds {list(cells)}, not {seed}")
    return out / cells[key]["run"]


def _pct(r: float) -> str:
    return "$h_{nom}$" if r == 0 else f"$h_{{nom}} \\pm {r * 100:g}\\%$"


def _ms(d: dict, digits: int = 4) -> str:
    return MeanStd(**d).format(digits)


def _seeds_text(res: dict) -> str:
    s = res.get("seeds", [])
    if len(s) < 2:
        return f"One seed ({', '.join(map(str, s))}): no spread over seeds."
    return (
        f"Mean ± sample std (ddof 1) over {len(s)} seeds ({', '.join(map(str, s))}); every "
        "seed trains on the same windows (the seed changes initialisation, batch order, "
        "reversals, dropout and noise)."
    )


def _header(res: dict, title: str) -> list[str]:
    w = res["windows"]
    return [
        f"### {title}",
        "",
        f"Config `{res['config']}` ({res.get('config_source', '')}), scale {res['scale']:g}: "
        f"{w['train']} train / {w['val']} val / {w['test']} test windows (held-out textures "
        f"and trajectories), {res['epochs']} epochs. Machine: {res['machine']}. "
        + _seeds_text(res),
        "",
    ]


def _ci_cell(ci: dict | None) -> str:
    if ci is None:
        return "n/a (one seed)"
    word = "significant" if ci["significant"] else "not significant"
    return f"[{ci['lo']:+.4f}, {ci['hi']:+.4f}] ({word})"


def comparisons_markdown(res: dict) -> list[str]:
    comps = res.get("comparisons") or []
    if not comps:
        return []
    labels = {(a, b): t for a, b, t in COMPARISONS}
    lines = [
        "",
        "| Paired difference A − B | ΔRMSE (m/s) | 95 % CI over seeds | "
        "95 % CI over test windows |",
        "|---|---|---|---|",
    ]
    verdicts = []
    for c in comps:
        w = c["windows_ci"]
        lines.append(
            f"| {labels[(c['a'], c['b'])]} | {w['estimate']:+.4f} | {_ci_cell(c['seeds_ci'])} | "
            f"{_ci_cell(w)} |"
        )
        s = c["seeds_ci"]
        if s is not None and s["significant"]:
            verdicts.append(
                f"{labels[(c['a'], c['b'])]}: significant over seeds and windows"
                if w["significant"]
                else f"{labels[(c['a'], c['b'])]}: significant over seeds only"
            )
        elif w["significant"]:
            verdicts.append(
                f"{labels[(c['a'], c['b'])]}: significant over test windows only (not across "
                "retraining)"
                if s is not None
                else f"{labels[(c['a'], c['b'])]}: significant over test windows (one seed: "
                "retraining variability not measured)"
            )
        else:
            verdicts.append(f"{labels[(c['a'], c['b'])]}: not significant")
    n_w = comps[0]["windows_ci"]["n"]
    lines += [
        "",
        "ΔRMSE < 0: A is better. Over seeds: paired t interval of the per-seed test RMSE "
        "differences, n − 1 degrees of freedom (covers retraining: initialisation, batches, "
        f"noise). Over test windows: percentile paired bootstrap ({N_BOOT} resamples, fixed "
        f"seed 0) of the mean over seeds of RMSE(A) − RMSE(B), resampling the same {n_w} "
        "held-out windows for both variants and every seed (covers the finite test set "
        "only). A difference is called significant only when its interval excludes zero.",
        "",
    ]
    lines += [f"- {v}." for v in verdicts]
    return lines


def ablation_markdown(res: dict) -> str:
    lines = _header(res, "Ablation on mask designs and system components")
    lines += ["| Configuration | RMSE (m/s) | MAE (m/s) | train time (s) |", "|---|---|---|---|"]
    groups = (
        ("learned_gabor", "streaming"),
        ("fixed_gabor", "freeform"),
        ("no_sine", "no_envelope", "analytic"),
    )
    for gi, grp in enumerate(groups):
        for key in grp:
            r = res["ablation"].get(key)
            if r is None:
                continue
            wall = np.mean([c.get("wall_s", 0.0) for c in r["seeds"].values()])
            lines.append(
                f"| {VARIANTS[key]['label']} | {_ms(r['rmse_m_s'])} | {_ms(r['mae_m_s'])} | "
                f"{wall:.0f} |"
            )
        if gi < len(groups) - 1:
            lines.append("| | | | |")
    lines.append("")
    lines.append("Train time: mean seconds per seed.")
    lines += comparisons_markdown(res)
    learned = res["ablation"].get("learned_gabor")
    if learned:
        lines += ["", "Learned Gabor masks:"]
        for s, c in learned["seeds"].items():
            if c.get("mask"):
                lines.append(
                    f"- seed {s}: " + ", ".join(f"{k} = {v:.3f}" for k, v in c["mask"].items())
                )
    return "\n".join(lines) + "\n"


def height_markdown(res: dict) -> str:
    h = res.get("height") or {}
    if not h:
        return ""
    ranges = h["ranges"]
    lines = _header(res, "Speed RMSE (m/s) as height deviates from h_nom (MAE in brackets)")
    lines.append("| Train height range | " + " | ".join(_pct(q) for q in ranges) + " |")
    lines.append("|---" * (len(ranges) + 1) + "|")
    for r in ranges:
        row = h["rows"].get(f"{r:g}")
        if row is None:
            continue
        cells = [
            f"{_ms(row['rmse_m_s'][f'{q:g}'])} ({MeanStd(**row['mae_m_s'][f'{q:g}']).mean:.4f})"
            for q in ranges
        ]
        lines.append(f"| {_pct(r)} | " + " | ".join(cells) + " |")
    lines += ["", "Rows: the height range trained on; columns: the range tested on. MAE: mean."]
    return "\n".join(lines) + "\n"


def _write(out: Path, res: dict) -> None:
    atomic_write_text(out / "results.json", json.dumps(res, indent=1, default=float))
    if res.get("ablation"):
        atomic_write_text(out / "ablation.md", ablation_markdown(res))
    if res.get("height"):
        atomic_write_text(out / "height.md", height_markdown(res))
