"""Fixed-Gabor test RMSE over a grid of (xi0, sigma): is the paper's (6, 1, 1) near the optimum?

Learned Gabor masks can only beat Fixed ones by as much as the Fixed masks' (xi0, sigma) are
off the best design for the sensor's conditions. This map trains the TCN behind fixed Gabor
masks at every grid point, on the ablation's own windows and recipe, and tests each on the
same held-out windows, so the points, Table I's Fixed Gabor row (the grid point (6, 1)) and
its Learned Gabor row are paired window for window.

Cells are the ablation's (:mod:`codesign.ablate`): ``DIR/runs/fixed_gabor-s<seed>-<hash>/``
with its ``cell.json``, the hash that of the cell's config with the grid point's ``[mask]
xi0, sigma`` (alpha stays 1). A map in the folder of a finished ablation reuses its Fixed
Gabor cell at (6, 1); an interrupted map resumes with the same call.

Outputs: ``DIR/fixed_map.json`` (every point's per-seed test RMSE and config hash, the best
point and its paired difference against (6, 1) over test windows, the learned masks of the
ablation if there is one), ``DIR/fixed_map.md`` and ``DIR/fixed_map.png``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from common.io import atomic_write_text, locks_output_dir
from optics.masks import FIXED_GABOR, SIGMA_BOUNDS, XI0_BOUNDS

from .ablation_tables import seed_summary
from .cells import Cell, PreparedData, cell_hash, cell_result, compute_cells_in_jobs
from .config import Config, recorded_source
from .stats import paired_bootstrap_rmse_ci
from .variants import HEIGHT_RANGES, TEST_ERR, seeded_config

N_BOOT = 4000


def _check_grid(name: str, values, bounds) -> tuple[float, ...]:
    vals = tuple(float(v) for v in values)
    if not vals or len(set(vals)) != len(vals):
        raise ValueError(f"fixed map: {name} must be distinct values, got {list(values)}")
    lo, hi = bounds
    for v in vals:
        if not lo < v < hi:
            raise ValueError(f"fixed map: {name} = {v:g} is outside ({lo:g}, {hi:g})")
    return tuple(sorted(vals))


def map_cells(cfg: Config, xi0s, sigmas, seeds) -> list[Cell]:
    """One Fixed Gabor cell per (xi0, sigma, seed) of the resolved ``cfg``."""
    cells = []
    for x in xi0s:
        for s in sigmas:
            for seed in seeds:
                vcfg = seeded_config(cfg, "fixed_gabor", seed).with_section("mask", xi0=x, sigma=s)
                cells.append(Cell("ablation", "fixed_gabor", seed, None, vcfg))
    return cells


@locks_output_dir("out_dir")
def fixed_gabor_map(
    cfg: Config,
    out_dir: str | Path,
    xi0s,
    sigmas,
    seeds=(0,),
    *,
    jobs: int = 1,
    progress: bool = True,
) -> dict:
    """Train and test Fixed Gabor masks at every (xi0, sigma); write and return the map."""
    xi0s = _check_grid("xi0", xi0s, XI0_BOUNDS)
    sigmas = _check_grid("sigma", sigmas, SIGMA_BOUNDS)
    seeds = tuple(int(s) for s in seeds)
    t0 = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = cfg.resolved()
    cells = map_cells(cfg, xi0s, sigmas, seeds)
    if jobs > 1:
        compute_cells_in_jobs(cfg, out, cells, HEIGHT_RANGES, jobs)
    P = PreparedData(cfg, progress)
    points = []
    by_point: dict[tuple[float, float], dict] = {}
    for x in xi0s:
        for s in sigmas:
            per_seed = {}
            for c in (c for c in cells if c.vcfg.mask.xi0 == x and c.vcfg.mask.sigma == s):
                per_seed[str(c.seed)] = cell_result(c, out, P, HEIGHT_RANGES, progress)
            by_point[(x, s)] = per_seed
            points.append(
                {
                    "xi0": x,
                    "sigma": s,
                    "config_hashes": {k: v["config_hash"] for k, v in per_seed.items()},
                    "test_rmse_m_s": {k: v["test"]["rmse_m_s"] for k, v in per_seed.items()},
                    "rmse_m_s": seed_summary(per_seed, "rmse_m_s"),
                }
            )
    best = min(points, key=lambda p: p["rmse_m_s"]["mean"])
    paper = (float(FIXED_GABOR.xi0), float(FIXED_GABOR.sigma))
    res = {
        "config": cfg.name,
        "config_source": recorded_source(cfg.source),
        "config_hash": cell_hash(cfg),
        "seeds": list(seeds),
        "xi0s": list(xi0s),
        "sigmas": list(sigmas),
        "points": points,
        "best": {"xi0": best["xi0"], "sigma": best["sigma"], "rmse_m_s": best["rmse_m_s"]},
        "paper_point": {"xi0": paper[0], "sigma": paper[1]},
    }
    if paper in by_point:
        a = by_point[(best["xi0"], best["sigma"])]
        b = by_point[paper]
        common = [k for k in a if k in b]
        ea = np.array([a[k][TEST_ERR] for k in common])
        eb = np.array([b[k][TEST_ERR] for k in common])
        res["best_minus_paper_windows_ci"] = paired_bootstrap_rmse_ci(
            ea, eb, n_boot=N_BOOT, seed=0
        ).to_dict()
    learned = _learned_masks(out)
    if learned:
        res["learned_masks"] = learned
    res["wall_s"] = round(time.time() - t0, 2)
    res["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    atomic_write_text(out / "fixed_map.json", json.dumps(res, indent=1) + "\n")
    atomic_write_text(out / "fixed_map.md", map_markdown(res))
    plot_map(res, out / "fixed_map.png")
    return res


def _learned_masks(out: Path) -> dict:
    """The Learned Gabor masks per seed of an ablation in the same folder ({} if none)."""
    path = out / "results.json"
    if not path.is_file():
        return {}
    lg = json.loads(path.read_text()).get("ablation", {}).get("learned_gabor", {})
    return {s: c["mask"] for s, c in lg.get("seeds", {}).items() if c.get("mask")}


def map_markdown(res: dict) -> str:
    xs, ss = res["xi0s"], res["sigmas"]
    grid = {(p["xi0"], p["sigma"]): p for p in res["points"]}
    n = len(res["seeds"])
    lines = [
        f"### Fixed Gabor test RMSE (m/s) over (xi0, sigma), config `{res['config']}`",
        "",
        f"Mean over {n} seed(s) ({', '.join(map(str, res['seeds']))}); alpha = 1. Rows: "
        "xi0 (cycles per mask width); columns: sigma (envelope width, units of u). Every "
        "point trains the TCN behind fixed masks on the same windows and is tested on the "
        "same held-out windows.",
        "",
        "| xi0 \\ sigma | " + " | ".join(f"{s:g}" for s in ss) + " |",
        "|---" * (len(ss) + 1) + "|",
    ]
    for x in xs:
        cells = []
        for s in ss:
            v = f"{grid[(x, s)]['rmse_m_s']['mean']:.4f}"
            if (x, s) == (res["best"]["xi0"], res["best"]["sigma"]):
                v = f"**{v}**"
            cells.append(v)
        lines.append(f"| {x:g} | " + " | ".join(cells) + " |")
    b = res["best"]
    lines += ["", f"Best point: xi0 = {b['xi0']:g}, sigma = {b['sigma']:g}."]
    ci = res.get("best_minus_paper_windows_ci")
    if ci:
        lines.append(
            f"Best − paper's (6, 1): {ci['estimate']:+.4f} m/s, 95 % CI over test windows "
            f"[{ci['lo']:+.4f}, {ci['hi']:+.4f}] "
            f"({'significant' if ci['significant'] else 'not significant'})."
        )
    if res.get("learned_masks"):
        lines.append(
            "Learned Gabor masks of the ablation: "
            + "; ".join(
                f"seed {s}: xi0 = {m['xi0']:.2f}, sigma = {m['sigma']:.2f}"
                for s, m in res["learned_masks"].items()
            )
            + "."
        )
    return "\n".join(lines) + "\n"


def plot_map(res: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs, ss = res["xi0s"], res["sigmas"]
    grid = {(p["xi0"], p["sigma"]): p["rmse_m_s"]["mean"] for p in res["points"]}
    z = np.array([[grid[(x, s)] for s in ss] for x in xs])
    fig, ax = plt.subplots(figsize=(5.2, 4.0), dpi=120)
    im = ax.imshow(z, origin="lower", cmap="viridis_r", aspect="auto")
    ax.set_xticks(range(len(ss)), [f"{s:g}" for s in ss])
    ax.set_yticks(range(len(xs)), [f"{x:g}" for x in xs])
    ax.set_xlabel("sigma (envelope width, units of u)")
    ax.set_ylabel("xi0 (cycles per mask width)")
    for i in range(len(xs)):
        for j in range(len(ss)):
            ax.text(j, i, f"{z[i, j]:.3f}", ha="center", va="center", color="w", fontsize=8)
    fig.colorbar(im, ax=ax, label="Fixed Gabor test RMSE (m/s)")
    ax.set_title(f"{res['config']}: Fixed Gabor masks, TCN trained")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path
