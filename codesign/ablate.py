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

Data reuse: the mask-independent simulation of the windows is prepared once per height
range and shared by every variant of that layout (all Gabor variants share one; freeform
masks have their own band layout and get one more). Each trained variant is a normal run
folder under ``DIR/<variant>/``; a variant whose ``metrics.json`` exists is not trained
again, so an interrupted ablation resumes by running the same command.

Outputs: ``DIR/ablation.md``, ``DIR/height.md`` (the paper's layout, RMSE and MAE in m/s,
with the config, scale and machine), ``DIR/results.json``, ``DIR/config.toml``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from optics.io import atomic_write_text
from optics.masks import FIXED_GABOR, Mask

from . import data as D
from .analytic import AnalyticalDecoder
from .config import Config
from .train import (
    SplitData,
    error_stats,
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


def _train_or_reuse(
    vcfg: Config, run_dir: Path, ds, prepared, progress: bool
) -> tuple[dict, float]:
    mfile = run_dir / "metrics.json"
    if mfile.exists():
        m = json.loads(mfile.read_text())
        return m, float(m.get("wall_s", 0.0))
    t0 = time.time()
    # an interrupted variant (checkpoint but no metrics) continues where it stopped
    resume = (run_dir / "checkpoint.pt").exists()
    res = train(vcfg, run_dir, resume=resume, dataset=ds, prepared=prepared, progress=progress)
    return res.metrics, time.time() - t0


def _analytic(cfg: Config, ds: D.Dataset, prep: dict) -> dict:
    mask = Mask(FIXED_GABOR, learnable=False)
    out = {}
    win = {}
    for s in ("train", "test"):
        opt = D.optical_signals(prep[s], mask, cfg)
        g = torch.Generator().manual_seed(D._seed_of(cfg.seed, 0, "eval"))
        win[s] = D.to_windows(opt, cfg.electronics, generator=g).numpy()
    dec = AnalyticalDecoder(FIXED_GABOR.xi0, cfg.geometry)
    dec.calibrate(win["train"], ds.windows["train"].target.numpy())
    pred, _ = dec.predict(win["test"])
    out["test"] = error_stats(pred, ds.windows["test"].target.numpy())
    out["decoder"] = dec.to_dict()
    return out


def _eval_model(model, windows: D.Windows, prepared: D.PreparedSet, cfg: Config) -> dict:
    sd = SplitData(windows, prepared, None)
    if not any(p.requires_grad for p in model.mask.parameters()):
        sd = SplitData(windows, None, D.optical_signals(prepared, model.mask, cfg))
    pred, _ = predict_split(model, sd, torch.device("cpu"), seed=D._seed_of(cfg.seed, 0, "eval"))
    return error_stats(pred, windows.target.numpy())


def ablate(
    cfg: Config,
    out_dir: str | Path,
    *,
    tables: tuple[str, ...] = TABLES,
    variants: tuple[str, ...] | None = None,
    height_ranges: tuple[float, ...] = HEIGHT_RANGES,
    progress: bool = True,
) -> dict:
    """Train and test every variant; write the tables. Returns the results dict."""
    for t in tables:
        if t not in TABLES:
            raise ValueError(f"unknown table {t!r}; choose from {list(TABLES)}")
    variants = tuple(VARIANTS) if variants is None else tuple(variants)
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"unknown ablation variant {v!r}; choose from {list(VARIANTS)}")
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
        "machine": machine_description(torch.device("cpu")),
        "windows": {
            "train": cfg.data.n_train_windows,
            "val": cfg.data.n_val_windows,
            "test": cfg.data.n_test_windows,
        },
        "epochs": cfg.train.epochs,
        "ablation": {},
        "height": {},
    }

    if "ablation" in tables:
        ds = P.dataset(*base_ranges)
        atomic_write_text(out / "split.json", ds.split_json())
        order = sorted(variants, key=lambda v: VARIANTS[v]["kind"] == "freeform")
        for key in order:
            layout = "freeform" if VARIANTS[key]["kind"] == "freeform" else "gabor"
            prep = P.for_dataset(layout, ds, base_ranges)
            t0 = time.time()
            if key == "analytic":
                r = _analytic(cfg, ds, prep)
                r["wall_s"] = round(time.time() - t0, 2)
            else:
                m, wall = _train_or_reuse(variant_config(cfg, key), out / key, ds, prep, progress)
                r = {"test": m["test"], "val": m["val"], "mask": m.get("mask"), "wall_s": wall}
            results["ablation"][key] = r
            print(f"{VARIANTS[key]['label']}: test RMSE {r['test']['rmse_m_s']:.4f} m/s")
            if layout == "freeform":
                P.drop_layout("freeform")
            _write(out, results)

    if "height" in tables:
        cells: dict = {}
        test_sets = {}
        for q in height_ranges:
            dsq = P.dataset(base_ranges[0], q)
            test_sets[q] = (dsq.windows["test"], P.get("gabor", "test", q, dsq.windows["test"]))
        for r in height_ranges:
            ds_r = P.dataset(r, r)
            prep = P.for_dataset("gabor", ds_r, (r, r))
            run_dir = out / f"height_{int(round(r * 100)):02d}"
            reuse = out / "learned_gabor"
            if r == base_ranges[0] == base_ranges[1] and (reuse / "metrics.json").exists():
                run_dir = reuse
            vcfg = variant_config(cfg, "learned_gabor", r)
            m, wall = _train_or_reuse(vcfg, run_dir, ds_r, prep, progress)
            model = load_trained_model(run_dir)
            row = {}
            for q in height_ranges:
                w, pq = test_sets[q]
                row[f"{q:g}"] = _eval_model(model, w, pq, cfg)
            cells[f"{r:g}"] = {"test": row, "wall_s": wall, "run": run_dir.name}
            results["height"] = {"ranges": list(height_ranges), "rows": cells}
            _write(out, results)
    results["wall_s"] = round(time.time() - t_start, 2)
    _write(out, results)
    return results


def _pct(r: float) -> str:
    return "$h_{nom}$" if r == 0 else f"$h_{{nom}} \\pm {r * 100:g}\\%$"


def _header(res: dict, title: str) -> list[str]:
    w = res["windows"]
    return [
        f"### {title}",
        "",
        f"Config `{res['config']}` ({res.get('config_source', '')}), scale {res['scale']:g}: "
        f"{w['train']} train / {w['val']} val / {w['test']} test windows (held-out textures "
        f"and trajectories), {res['epochs']} epochs. Machine: {res['machine']}.",
        "",
    ]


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
            t = r["test"]
            lines.append(
                f"| {VARIANTS[key]['label']} | {t['rmse_m_s']:.4f} | {t['mae_m_s']:.4f} | "
                f"{r.get('wall_s', 0):.0f} |"
            )
        if gi < len(groups) - 1:
            lines.append("| | | | |")
    learned = res["ablation"].get("learned_gabor", {}).get("mask")
    if learned:
        lines += [
            "",
            "Learned Gabor masks: " + ", ".join(f"{k} = {v:.3f}" for k, v in learned.items()),
        ]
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
            f"{row['test'][f'{q:g}']['rmse_m_s']:.4f} ({row['test'][f'{q:g}']['mae_m_s']:.4f})"
            for q in ranges
        ]
        lines.append(f"| {_pct(r)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _write(out: Path, res: dict) -> None:
    atomic_write_text(out / "results.json", json.dumps(res, indent=1, default=float))
    if res.get("ablation"):
        atomic_write_text(out / "ablation.md", ablation_markdown(res))
    if res.get("height"):
        atomic_write_text(out / "height.md", height_markdown(res))
