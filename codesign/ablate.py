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
seeds, and for Learned vs Fixed Gabor, TCN vs analytical decoder and streaming decoder vs
TCN the paired RMSE difference with two 95 % intervals (:mod:`codesign.stats`): over seeds
(paired t, n - 1 dof) and over the held-out test windows (paired bootstrap, the same windows
for both variants). The streaming decoder also gets its RMSE ratio to the TCN with the same
two intervals and a verdict against issue 16's target (within 10 %: :data:`RATIOS`).

Data reuse: the mask-independent simulation of the windows is prepared once per height
range and shared by every variant and seed of that layout (all Gabor variants share one;
freeform masks have their own band layout and get one more).

Cells and resuming: each (variant, seed[, height range]) cell lives in
``DIR/runs/<variant>-s<seed>-<hash>/``, where ``hash`` is the content hash of the cell's
resolved config (:func:`cell_hash`): a changed config gets a new folder and never reuses a
stale cell. The folder is a normal training run folder (TCN variants) plus ``cell.json``
(Table I: test errors per window) and/or ``height_cell.json`` (Table II: summaries and
per-window errors per test range), each written atomically once the cell is complete.
Re-running the same command reuses complete cells, continues a partly trained one from its
``checkpoint.pt`` (``train(..., resume=True)``) and computes the rest. The Table II row at
the base height range has the same config as Table I's Learned Gabor, hence the same folder:
it is trained once.

Jobs: ``jobs=N`` computes the incomplete cells first in N spawned worker processes of one
torch thread each (:func:`compute_cells_in_jobs`): each claims a cell with a non-blocking
``flock`` on the cell folder's ``.lock`` (the lock ``train`` takes), skips cells another job
holds or that are complete, and prepares only the data of the cells it computes. The parent
holds the output folder's lock meanwhile, and assembles the tables from the complete cells
afterwards exactly as ``jobs=1`` does; the cells are the same files either way.

Outputs: ``DIR/ablation.md``, ``DIR/height.md`` (the paper's layout, RMSE and MAE in m/s,
with the config, scale, seeds and machine), ``DIR/results.json`` (every per-seed value and
per-window test error of Table I: the tables can be rebuilt from it; ``config_hash`` of the
resolved config and ``finished_utc`` once every table is assembled), ``DIR/config.toml``.
:mod:`codesign.published` turns a finished study into the files committed under
``docs/results/``.

Where the parts live: the variants and their cell configs in :mod:`codesign.variants`, the
cell store and its ``--jobs`` scheduler in :mod:`codesign.cells`, the summaries, comparisons
and markdown in :mod:`codesign.ablation_tables`; this module runs a study with them.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from common.io import (
    atomic_write_text,
    locks_output_dir,
)

from .ablation_tables import COMPARISONS, RATIOS, compare, compare_ratio, seed_summary, write_tables
from .cells import (
    AblationError,
    Cell,
    PreparedData,
    cell_hash,
    cell_result,
    compute_cells_in_jobs,
    study_cells,
)
from .config import Config, recorded_source
from .host import machine_description
from .threads import restores_torch_threads
from .variants import HEIGHT_RANGES, NOT_RECORDED, TABLES, VARIANTS, range_names


def _parse_seeds(seeds, cfg: Config) -> tuple[int, ...]:
    seeds = (cfg.seed,) if seeds is None else tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("at least one seed is needed")
    if len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"seeds must be distinct and >= 0, got {list(seeds)}")
    return seeds


@locks_output_dir("out_dir")
@restores_torch_threads
def ablate(
    cfg: Config,
    out_dir: str | Path,
    *,
    tables: tuple[str, ...] = TABLES,
    variants: tuple[str, ...] | None = None,
    height_ranges: tuple[float, ...] = HEIGHT_RANGES,
    seeds: tuple[int, ...] | None = None,
    progress: bool = True,
    jobs: int = 1,
) -> dict:
    """Train and test every variant once per seed; write the tables. Returns the results.

    Args:
        seeds: training seeds (default: the config's seed). Every seed trains on the same
            windows (the data seed is ``cfg.data_seed``).
        jobs: worker processes, >= 1. 1: the cells are computed here, one after another,
            with the config's threads (``[train] threads`` > 0 also sets them for the
            preparation and the predictions, restored on return). N > 1: the incomplete
            cells are computed first by N spawned processes of one intra-op thread each
            (:func:`compute_cells_in_jobs`; needs ``[train] threads`` 0 or 1), then the
            tables are assembled here from the complete cells. Cells and their folders are
            the same either way. The workers are spawned: a script that calls this must do
            so under ``if __name__ == "__main__":`` (``mvio`` does).
    """
    for t in tables:
        if t not in TABLES:
            raise ValueError(f"unknown table {t!r}; choose from {list(TABLES)}")
    variants = tuple(VARIANTS) if variants is None else tuple(variants)
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"unknown ablation variant {v!r}; choose from {list(VARIANTS)}")
    seeds = _parse_seeds(seeds, cfg)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    if jobs > 1 and cfg.train.threads > 1:
        raise ValueError(
            f"jobs = {jobs} runs one thread per job, but the config sets [train] threads = "
            f"{cfg.train.threads}; use threads = 0 (automatic) or 1 with jobs > 1"
        )
    t_start = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scale = cfg.scale
    cfg = cfg.resolved()
    cfg.save(out / "config.toml")
    cells = study_cells(cfg, tables, variants, height_ranges, seeds)
    if jobs > 1:
        compute_cells_in_jobs(cfg, out, cells, height_ranges, jobs)
    elif cfg.train.threads > 0:
        # the preparation's and prediction's float sums depend on the thread count: a cell
        # computed here matches a job's (or another machine's) bits only at the same count
        torch.set_num_threads(cfg.train.threads)
    P = PreparedData(cfg, progress)
    base_ranges = (cfg.data.height_range_frac, cfg.data.test_height_range_frac)
    results: dict = {
        "config": cfg.name,
        "config_source": recorded_source(cfg.source),
        "config_hash": cell_hash(cfg),
        "scale": scale,
        "seeds": list(seeds),
        "data_seed": cfg.data_seed,
        "machine": machine_description(torch.device("cpu"))
        + (f"; cells computed by {jobs} jobs of 1 thread each" if jobs > 1 else ""),
        "jobs": jobs,
        "windows": {
            "train": cfg.data.n_train_windows,
            "val": cfg.data.n_val_windows,
            "test": cfg.data.n_test_windows,
        },
        "epochs": cfg.train.epochs,
        "ablation": {},
        "comparisons": [],
        "ratios": [],
        "height": {},
    }

    computed_on: dict[str, int] = {}

    def result(cell: Cell) -> dict:
        r = cell_result(cell, out, P, height_ranges, progress)
        # cells may come from other processes (jobs, earlier runs): say what computed them
        where = r.get("computed_on", NOT_RECORDED)
        computed_on[where] = computed_on.get(where, 0) + 1
        results["cells_computed_on"] = dict(sorted(computed_on.items()))
        return r

    if "ablation" in tables:
        atomic_write_text(out / "split.json", P.dataset(*base_ranges).split_json())
        t1 = [c for c in cells if c.table == "ablation"]
        for key in dict.fromkeys(c.key for c in t1):
            per_seed = {}
            for cell in (c for c in t1 if c.key == key):
                per_seed[str(cell.seed)] = c = result(cell)
                print(f"{cell.describe()}: test RMSE {c['test']['rmse_m_s']:.4f} m/s")
            results["ablation"][key] = {
                "label": VARIANTS[key]["label"],
                "seeds": per_seed,
                "rmse_m_s": seed_summary(per_seed, "rmse_m_s"),
                "mae_m_s": seed_summary(per_seed, "mae_m_s"),
            }
            done = results["ablation"]
            results["comparisons"] = [
                compare(done, a, b) for a, b, _ in COMPARISONS if a in done and b in done
            ]
            results["ratios"] = [
                compare_ratio(done, a, b, limit)
                for a, b, _, limit in RATIOS
                if a in done and b in done
            ]
            write_tables(out, results)

    if "height" in tables:
        t2 = [c for c in cells if c.table == "height"]
        rows: dict = {}
        for r in height_ranges:
            per_seed = {str(c.seed): result(c) for c in t2 if c.height_range == r}
            rows[f"{r:g}"] = {
                "seeds": per_seed,
                "rmse_m_s": {
                    q: seed_summary(per_seed, "rmse_m_s", q) for q in range_names(height_ranges)
                },
                "mae_m_s": {
                    q: seed_summary(per_seed, "mae_m_s", q) for q in range_names(height_ranges)
                },
            }
            results["height"] = {"ranges": list(height_ranges), "rows": rows}
            write_tables(out, results)
    results["wall_s"] = round(time.time() - t_start, 2)
    results["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    write_tables(out, results)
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
