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
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import queue
import signal
import sys
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from optics.io import (
    OutputInUseError,
    atomic_write_text,
    derive_seed,
    lock_output_dir,
    locks_output_dir,
)
from optics.masks import FIXED_GABOR, Mask

from . import data as D
from .analytic import AnalyticalDecoder
from .config import Config, loads_config, recorded_source
from .run import load_run
from .run_folder import CHECKPOINT, is_finished, read_metrics
from .stats import (
    UNRESOLVED,
    WITHIN,
    WORSE,
    MeanStd,
    mean_std,
    paired_bootstrap_rmse_ci,
    paired_bootstrap_rmse_ratio_ci,
    paired_t_ci,
    ratio_verdict,
    t_ci,
)
from .train import (
    SplitData,
    error_stats,
    load_checkpoint,
    machine_description,
    predict_split,
    restores_torch_threads,
    select_device,
    train,
)

TEST_ERR = "test_err_m_s"
"""Key of a cell's per-window test errors (prediction - target, m/s; ablation and curve
cells alike), in the order of the data set's test windows, drawn with the run's seeded
evaluation noise (the draws of its own test evaluation)."""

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
# the provenance of a cell written before cells recorded the machine and threads that
# computed them
NOT_RECORDED = "not recorded"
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
    """Data sets and prepared views per (band layout, height range, split), each built on
    first use (a process that only reads complete cells builds nothing but the split)."""

    def __init__(self, cfg: Config, progress: bool = True):
        self.cfg = cfg
        self.progress = progress
        self.cache: dict = {}
        self.datasets: dict = {}
        self._inputs: tuple | None = None

    def dataset(self, train_range: float, test_range: float) -> D.Dataset:
        key = (train_range, test_range)
        if key not in self.datasets:
            if self._inputs is None:
                self._inputs = (D.load_trajectories(self.cfg), D.load_textures(self.cfg))
            self.datasets[key] = D.build_dataset(
                self.cfg,
                trajs=self._inputs[0],
                textures=self._inputs[1],
                height_range=train_range,
                test_height_range=test_range,
            )
        return self.datasets[key]

    def get(self, layout: str, split: str, rng: float, windows: D.Windows) -> D.PreparedSet:
        key = (layout, split, rng)
        if key not in self.cache:
            self.cache[key] = D.prepare_windows(
                windows,
                _band_mask(layout, self.cfg),
                self.cfg,
                desc=f"prepare {split} {rng:g}",
                progress=self.progress,
            )
        return self.cache[key]

    def for_dataset(self, layout: str, ds: D.Dataset, ranges: tuple[float, float]):
        tr, te = ranges
        return {
            "train": self.get(layout, "train", tr, ds.windows["train"]),
            "val": self.get(layout, "val", tr, ds.windows["val"]),
            "test": self.get(layout, "test", te, ds.windows["test"]),
        }

    def test_sets(self, height_ranges) -> dict:
        """Table II's test windows and views at each range (the training range is the
        config's: only the test windows' heights change)."""
        tr = self.cfg.data.height_range_frac
        self.retain("gabor")
        out = {}
        for q in height_ranges:
            w = self.dataset(tr, q).windows["test"]
            out[q] = (w, self.get("gabor", "test", q, w))
        return out

    def retain(self, layout: str, train_range: float | None = None) -> None:
        """Before preparing views of ``layout`` (at ``train_range``, where given): drop the
        views no later cell needs (cells come in :func:`study_cells` order): Freeform's once
        a Gabor cell needs data, and the training / validation views of the other height
        ranges. Test views stay (Table II tests on every range)."""
        for k in list(self.cache):
            lay, split, rng = k
            other_layout = lay != layout and lay == "freeform"
            other_range = (
                train_range is not None and lay == layout and split != "test" and rng != train_range
            )
            if other_layout or other_range:
                del self.cache[k]


# --------------------------------------------------------------------------------- cells
def seeded_config(cfg: Config, key: str, seed: int, height_range: float | None = None) -> Config:
    """The config of one (variant, seed) cell: the seed changes the initialisation, batch
    order, reversal flags, dropout and electronics noise; the data seed stays ``cfg``'s."""
    c = variant_config(cfg, key, height_range).replace(seed=seed)
    return c.with_section("data", seed=cfg.data_seed)


def cell_hash(vcfg: Config) -> str:
    """Content hash of a cell's resolved config (:meth:`Config.identity`): a config that
    changes a result never reuses a cell."""
    return hashlib.sha256(vcfg.identity().encode()).hexdigest()[:12]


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
    if is_finished(run_dir):
        return float(read_metrics(run_dir).get("wall_s", 0.0))
    ck = run_dir / CHECKPOINT
    if ck.exists():  # an interrupted cell: the checkpoint must be this config's
        stored = loads_config(load_checkpoint(ck)["config"], f"{ck}:config")
        if cell_hash(stored) != cell_hash(vcfg):
            raise AblationError(f"{ck} was written by another config than {run_dir.name}")
    t0 = time.time()
    res = train(
        vcfg, run_dir, resume=ck.exists(), dataset=ds, prepared=prep_fn(), progress=progress
    )
    return float(res.metrics.get("wall_s", time.time() - t0))


def predict_run(model, windows: D.Windows, prepared: D.PreparedSet, cfg: Config) -> np.ndarray:
    """Per-window speed of a trained model with the cell's seeded evaluation noise (the same
    draws as the training's own test evaluation)."""
    sd = SplitData(windows, prepared, None)
    if not any(p.requires_grad for p in model.mask.parameters()):
        sd = SplitData(windows, None, D.optical_signals(prepared, model.mask, cfg))
    pred, _ = predict_split(model, sd, torch.device("cpu"), seed=derive_seed(cfg.seed, 0, "eval"))
    return pred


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
        m = read_metrics(d)
        pred = predict_run(load_run(d).model(), ds.windows["test"], prep_fn()["test"], vcfg)
        extra = {"val": m["val"], "mask": m.get("mask"), "wall_s": wall}
    d.mkdir(parents=True, exist_ok=True)
    cell = {
        "variant": key,
        "seed": vcfg.seed,
        "config_hash": h,
        "run": str(d.relative_to(out)),
        "test": error_stats(pred, target),
        TEST_ERR: (pred - target).tolist(),
        "computed_on": machine_description(select_device(vcfg)),
        **extra,
    }
    atomic_write_text(d / "cell.json", json.dumps(cell, indent=1))
    return cell


def _range_names(height_ranges) -> list[str]:
    return [f"{q:g}" for q in height_ranges]


def _height_cell(
    vcfg: Config, out: Path, ds_r, prep_fn, test_sets_fn, ranges: list[str], progress: bool
) -> dict:
    """One Table II row for one seed: trained at its range, tested on every range
    (``test_sets_fn()``: {range: (windows, prepared views)}, in the order of ``ranges``)."""
    d = cell_dir(out, "learned_gabor", vcfg)
    h = cell_hash(vcfg)
    cell = read_cell(d / "height_cell.json", h)
    if cell is not None and cell["ranges"] == ranges:
        return cell
    wall = train_cell(vcfg, d, ds_r, prep_fn, progress)
    model = load_run(d).model()
    test_sets = test_sets_fn()
    row, errs = {}, {}
    for q, (w, pq) in test_sets.items():
        pred, target = predict_run(model, w, pq, vcfg), w.target.numpy()
        row[f"{q:g}"] = error_stats(pred, target)
        # per-window errors on every test range: Table II's rows pair window for window
        errs[f"{q:g}"] = (pred - target).tolist()
    cell = {
        "variant": "learned_gabor",
        "seed": vcfg.seed,
        "config_hash": h,
        "run": str(d.relative_to(out)),
        "ranges": ranges,
        "test": row,
        TEST_ERR: errs,
        "wall_s": wall,
        "computed_on": machine_description(select_device(vcfg)),
    }
    atomic_write_text(d / "height_cell.json", json.dumps(cell, indent=1))
    return cell


# ------------------------------------------------------------------------- the cell list
@dataclass(frozen=True)
class Cell:
    """One cell of a study: a (variant, seed) of Table I or a (train height range, seed) of
    Table II, with its resolved config (:func:`seeded_config`).

    Attributes:
        table: ``"ablation"`` (Table I) or ``"height"`` (Table II).
        key: the variant (Table II: ``"learned_gabor"``).
        seed: the training seed.
        height_range: Table II's training (and own test) height range, a fraction of h_nom
            in [0, 1); None for Table I (the config's ranges).
        vcfg: the cell's config; its :func:`cell_hash` names the folder.
    """

    table: str
    key: str
    seed: int
    height_range: float | None
    vcfg: Config

    def folder(self, out: Path) -> Path:
        return cell_dir(out, self.key, self.vcfg)

    @property
    def layout(self) -> str:
        return "freeform" if VARIANTS[self.key]["kind"] == "freeform" else "gabor"

    def describe(self) -> str:
        if self.table == "ablation":
            return f"{VARIANTS[self.key]['label']}, seed {self.seed}"
        return f"Table II, train height range {self.height_range:g}, seed {self.seed}"


def study_cells(
    cfg: Config,
    tables: tuple[str, ...],
    variants: tuple[str, ...],
    height_ranges: tuple[float, ...],
    seeds: tuple[int, ...],
) -> list[Cell]:
    """Every cell of an ablation of the resolved ``cfg``, in the order they are computed:
    Table I's variants (Freeform last: its own band layout), each for every seed, then
    Table II's ranges, each for every seed."""
    cells = []
    if "ablation" in tables:
        for key in sorted(variants, key=lambda v: VARIANTS[v]["kind"] == "freeform"):
            cells += [Cell("ablation", key, s, None, seeded_config(cfg, key, s)) for s in seeds]
    if "height" in tables:
        for r in height_ranges:
            cells += [
                Cell("height", "learned_gabor", s, r, seeded_config(cfg, "learned_gabor", s, r))
                for s in seeds
            ]
    return cells


def read_complete_cell(cell: Cell, out: Path, height_ranges) -> dict | None:
    """The cell's result file (``cell.json`` / ``height_cell.json``) when complete, else
    None; a file of another config is an :class:`AblationError`."""
    d, h = cell.folder(out), cell_hash(cell.vcfg)
    if cell.table == "ablation":
        return read_cell(d / "cell.json", h)
    c = read_cell(d / "height_cell.json", h)
    return c if c is not None and c["ranges"] == _range_names(height_ranges) else None


def _compute_claimed(cell: Cell, out: Path, P: _Prepared, height_ranges, progress: bool) -> dict:
    """Compute (or finish) one cell; the caller holds the cell folder's lock."""
    cfg = P.cfg
    base = (cfg.data.height_range_frac, cfg.data.test_height_range_frac)
    if cell.table == "ablation":
        ds = P.dataset(*base)

        def prep_fn():
            P.retain(cell.layout, base[0])
            return P.for_dataset(cell.layout, ds, base)

        return _ablation_cell(cell.key, cell.vcfg, out, ds, prep_fn, progress)
    r = cell.height_range
    ds_r = P.dataset(r, r)

    def prep_fn():
        P.retain("gabor", r)
        return P.for_dataset("gabor", ds_r, (r, r))

    return _height_cell(
        cell.vcfg,
        out,
        ds_r,
        prep_fn,
        lambda: P.test_sets(height_ranges),
        _range_names(height_ranges),
        progress,
    )


def _cell_result(cell: Cell, out: Path, P: _Prepared, height_ranges, progress: bool) -> dict:
    """A complete cell's result, computed here (under the cell folder's lock) if needed."""
    done = read_complete_cell(cell, out, height_ranges)
    if done is not None:
        return done
    with lock_output_dir(cell.folder(out)):
        return _compute_claimed(cell, out, P, height_ranges, progress)


# ------------------------------------------------------------------------------ --jobs N
class JobError(RuntimeError):
    """A worker of ``ablate(..., jobs=N)`` failed or died; the message names its cell."""


_OUR_PACKAGES = ("codesign", "optics")
_STOP_GRACE_S = 120.0  # a SIGTERMed job writes its checkpoint, then exits


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _job_main(index, cfg, out, cells, height_ranges, stop, msgs, parent_pid) -> None:
    """A worker process: compute the cells no other job holds, one intra-op thread, no
    progress bars (two would overwrite each other)."""
    # Ctrl-C reaches the whole process group: only the parent reacts, and stops the jobs
    # with one SIGTERM each (a second signal could interrupt a checkpoint being written).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _interrupt)
    os.environ["OMP_NUM_THREADS"] = "1"  # configure_threads(0) in train: 1, no probe
    torch.set_num_threads(1)
    sys.stdout.reconfigure(line_buffering=True)  # whole lines from both jobs
    out = Path(out)
    P = _Prepared(cfg, progress=False)  # jobs show no progress bars
    current: list[Cell] = []

    def send(kind: str, text: str = "") -> None:
        c = current[0] if current else None
        msgs.put((kind, index, str(c.folder(out)) if c else "", c.describe() if c else "", text))

    try:
        while not stop.is_set() and os.getppid() == parent_pid:
            pending = False
            for cell in cells:
                if stop.is_set():
                    return
                if read_complete_cell(cell, out, height_ranges) is not None:
                    continue
                pending = True
                with contextlib.ExitStack() as claim:
                    try:
                        claim.enter_context(lock_output_dir(cell.folder(out)))
                    except OutputInUseError:
                        continue  # another job computes it
                    if read_complete_cell(cell, out, height_ranges) is not None:
                        continue  # finished by another job between the check and the claim
                    current[:] = [cell]
                    send("start")
                    print(f"[job {index}] {cell.describe()}: computing {cell.folder(out).name}")
                    t0 = time.time()
                    try:
                        _compute_claimed(cell, out, P, height_ranges, progress=False)
                    except BaseException:
                        stop.set()  # before the claim is released: no other job retries it
                        raise
                    print(f"[job {index}] {cell.describe()}: done in {time.time() - t0:.0f} s")
                    send("done")
                    current.clear()
                    break  # rescan from the first cell: a shared folder may be free now
            else:
                if not pending:
                    return
                time.sleep(1.0)  # every remaining cell is held by another job
    except KeyboardInterrupt:
        send("interrupted")
        sys.exit(130)
    except BaseException as e:
        ours = type(e).__module__.split(".")[0] in _OUR_PACKAGES or isinstance(e, OSError)
        text = f"{type(e).__name__}: {e}"
        if not ours:  # a bug: keep its traceback
            text += "\n" + traceback.format_exc()
        send("error", text)
        sys.exit(1)


def _stop_jobs(procs, msgs) -> None:
    """SIGTERM each live job once (it checkpoints a training in progress and exits)."""
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.time() + _STOP_GRACE_S
    while any(p.is_alive() for p in procs) and time.time() < deadline:
        with contextlib.suppress(queue.Empty):  # a job exits only once its messages are read
            msgs.get(timeout=0.2)
    for p in procs:
        if p.is_alive():
            p.kill()
        p.join()


def _died(i: int, exitcode: int, cell: tuple[str, str] | None) -> str:
    where = f"while computing cell {cell[0]} ({cell[1]})" if cell else "outside any cell"
    return f"ablate job {i} died (exit code {exitcode}, e.g. killed for memory) {where}"


def compute_cells_in_jobs(
    cfg: Config, out: Path, cells: list[Cell], height_ranges, jobs: int
) -> None:
    """Compute the incomplete ``cells`` in ``jobs`` spawned worker processes (torch is not
    fork-safe), one intra-op thread each.

    Every job walks the cells in order and claims the first incomplete one nobody holds
    with the cell folder's non-blocking ``flock`` (:func:`optics.io.lock_output_dir`, the
    lock ``train`` takes too), so no cell is computed twice and a partly trained cell
    resumes from its checkpoint; each job prepares only the data of the cells it computes.
    A job that fails stops the others (SIGTERM: a training writes its checkpoint) and
    raises :class:`JobError` naming the cell; so does Ctrl-C (KeyboardInterrupt). The
    caller holds the output folder's lock.
    """
    todo = [c for c in cells if read_complete_cell(c, out, height_ranges) is None]
    if not todo:
        return
    n = min(jobs, len(todo))
    print(f"ablate: {len(todo)} of {len(cells)} cells to compute in {n} jobs, 1 thread each")
    ctx = mp.get_context("spawn")
    stop, msgs = ctx.Event(), ctx.Queue()
    args = (cfg, str(out), todo, tuple(height_ranges), stop, msgs, os.getpid())
    procs = [
        ctx.Process(target=_job_main, args=(i, *args), name=f"ablate-job-{i}")
        for i in range(1, n + 1)
    ]
    current: dict[int, tuple[str, str]] = {}
    failure: str | None = None

    def handle(msg) -> None:
        nonlocal failure
        kind, i, folder, what, text = msg
        if kind == "start":
            current[i] = (folder, what)
        elif kind == "done":
            current.pop(i, None)
        elif failure is None:
            word = "failed" if kind == "error" else "was interrupted"
            where = f"on cell {folder} ({what})" if folder else "before claiming a cell"
            failure = f"ablate job {i} {word} {where}" + (f": {text}" if text else "")

    try:
        for p in procs:
            p.start()
        while failure is None:
            try:
                handle(msgs.get(timeout=0.5))
                continue
            except queue.Empty:
                pass
            if not any(p.is_alive() for p in procs):
                break
            for i, p in enumerate(procs, 1):
                if p.exitcode not in (None, 0) and failure is None:
                    failure = _died(i, p.exitcode, current.get(i))
        while True:  # messages sent just before a job exited
            try:
                handle(msgs.get(timeout=0.1))
            except queue.Empty:
                break
        if failure is None:
            for i, p in enumerate(procs, 1):
                p.join()
                if p.exitcode != 0:
                    failure = _died(i, p.exitcode, current.get(i))
                    break
    except KeyboardInterrupt:
        stop.set()
        _stop_jobs(procs, msgs)
        raise
    if failure is not None:
        stop.set()
        _stop_jobs(procs, msgs)
        raise JobError(
            failure + "\nComplete cells are kept and partly trained ones resume from their "
            "checkpoint: fix the cause and rerun the same command."
        )
    left = [c for c in todo if read_complete_cell(c, out, height_ranges) is None]
    if left:
        raise JobError(
            "the jobs ended but these cells are incomplete: "
            + ", ".join(str(c.folder(out)) for c in left)
        )


# ----------------------------------------------------------------------------- summaries
COMPARISONS = (
    ("learned_gabor", "fixed_gabor", "Learned − Fixed Gabor (both TCN)"),
    ("fixed_gabor", "analytic", "TCN − analytical decoder (both Fixed Gabor masks)"),
    ("learned_gabor", "analytic", "Learned Gabor TCN − analytical decoder"),
    ("streaming", "learned_gabor", "Streaming − TCN decoder (both learned Gabor masks)"),
    # every other row of Table I against the paper's reference row, Learned Gabor (TCN)
    ("freeform", "learned_gabor", "Freeform − Learned Gabor"),
    ("no_sine", "learned_gabor", "No sine masks − Learned Gabor"),
    ("no_envelope", "learned_gabor", "No Gaussian envelope − Learned Gabor"),
)
# (A, B, label, limit): RMSE(A) / RMSE(B) against a target; issue 16: the streaming decoder
# within 10 % of the TCN
RATIOS = (
    ("streaming", "learned_gabor", "Streaming / TCN decoder (both learned Gabor masks)", 1.10),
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
    ea = np.array([sa[s][TEST_ERR] for s in seeds])
    eb = np.array([sb[s][TEST_ERR] for s in seeds])
    out["windows_ci"] = paired_bootstrap_rmse_ci(ea, eb, n_boot=N_BOOT, seed=0).to_dict()
    return out


def _ratio_interval(iv) -> dict:
    d = iv.to_dict()
    del d["significant"]  # "excludes zero": meaningless for a ratio
    return d


def compare_ratio(res_ablation: dict, a: str, b: str, limit: float) -> dict:
    """RMSE ratio a / b: the mean over seeds of the per-seed ratios, with a t interval over
    seeds (needs >= 2) and a paired bootstrap over the test windows, and the
    :func:`codesign.stats.ratio_verdict` of both against ``limit``."""
    sa, sb = res_ablation[a]["seeds"], res_ablation[b]["seeds"]
    seeds = [s for s in sa if s in sb]
    ratios = [sa[s]["test"]["rmse_m_s"] / sb[s]["test"]["rmse_m_s"] for s in seeds]
    seeds_ci = _ratio_interval(t_ci(ratios)) if len(seeds) >= 2 else None
    ea = np.array([sa[s][TEST_ERR] for s in seeds])
    eb = np.array([sb[s][TEST_ERR] for s in seeds])
    windows_ci = _ratio_interval(paired_bootstrap_rmse_ratio_ci(ea, eb, n_boot=N_BOOT, seed=0))
    intervals = [None if seeds_ci is None else (seeds_ci["lo"], seeds_ci["hi"])]
    intervals.append((windows_ci["lo"], windows_ci["hi"]))
    return {
        "a": a,
        "b": b,
        "seeds": [int(s) for s in seeds],
        "per_seed_ratio": ratios,
        "limit": limit,
        "seeds_ci": seeds_ci,
        "windows_ci": windows_ci,
        "verdict": ratio_verdict(intervals, limit),
    }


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
    P = _Prepared(cfg, progress)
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
        r = _cell_result(cell, out, P, height_ranges, progress)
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
                "rmse_m_s": _summary(per_seed, "rmse_m_s"),
                "mae_m_s": _summary(per_seed, "mae_m_s"),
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
            _write(out, results)

    if "height" in tables:
        t2 = [c for c in cells if c.table == "height"]
        rows: dict = {}
        for r in height_ranges:
            per_seed = {str(c.seed): result(c) for c in t2 if c.height_range == r}
            rows[f"{r:g}"] = {
                "seeds": per_seed,
                "rmse_m_s": {
                    q: _summary(per_seed, "rmse_m_s", q) for q in _range_names(height_ranges)
                },
                "mae_m_s": {
                    q: _summary(per_seed, "mae_m_s", q) for q in _range_names(height_ranges)
                },
            }
            results["height"] = {"ranges": list(height_ranges), "rows": rows}
            _write(out, results)
    results["wall_s"] = round(time.time() - t_start, 2)
    results["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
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


def provenance_text(label: str, counts: dict[str, int] | None, noun: str) -> str:
    """``"LABEL: A (2 NOUNs); B (1 NOUN). "`` from machine -> count, sorted; "" if none."""
    if not counts:
        return ""
    return (
        f"{label}: "
        + "; ".join(f"{k} ({n} {noun}{'s' if n > 1 else ''})" for k, n in sorted(counts.items()))
        + ". "
    )


def _computed_on_text(res: dict) -> str:
    return provenance_text("Cells computed on", res.get("cells_computed_on"), "cell")


def _header(res: dict, title: str) -> list[str]:
    w = res["windows"]
    return [
        f"### {title}",
        "",
        f"Config `{res['config']}` ({res.get('config_source', '')}), scale {res['scale']:g}: "
        f"{w['train']} train / {w['val']} val / {w['test']} test windows (held-out textures "
        f"and trajectories), {res['epochs']} epochs. Machine: {res['machine']}. "
        + _computed_on_text(res)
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


def verdict_text(verdict: str, limit: float) -> str:
    pct = f"{(limit - 1) * 100:.3g} %"
    return {
        WITHIN: f"within {pct}",
        WORSE: f"more than {pct} worse",
        UNRESOLVED: "not resolved at this many seeds",
    }[verdict]


def _ratio_ci_cell(ci: dict | None) -> str:
    return "n/a (one seed)" if ci is None else f"[{ci['lo']:.3f}, {ci['hi']:.3f}]"


def ratios_markdown(res: dict) -> list[str]:
    ratios = res.get("ratios") or []
    if not ratios:
        return []
    labels = {(a, b): t for a, b, t, _ in RATIOS}
    lines = [
        "",
        "| RMSE ratio A / B | ratio | 95 % CI over seeds | 95 % CI over test windows |",
        "|---|---|---|---|",
    ]
    for r in ratios:
        lines.append(
            f"| {labels[(r['a'], r['b'])]} | {r['windows_ci']['estimate']:.3f} | "
            f"{_ratio_ci_cell(r['seeds_ci'])} | {_ratio_ci_cell(r['windows_ci'])} |"
        )
    lines += [
        "",
        "Ratio: the mean over seeds of the per-seed RMSE(A) / RMSE(B). Over seeds: t interval "
        "of the per-seed ratios, n − 1 degrees of freedom. Over test windows: percentile "
        f"paired bootstrap ({N_BOOT} resamples, fixed seed 0) of that mean, resampling the "
        "same held-out windows for both variants and every seed. Verdict against the limit "
        "L: within only when both upper bounds are <= L, worse only when both lower bounds "
        "exceed L (one seed: not resolved).",
        "",
    ]
    for r in ratios:
        lines.append(
            f"- {labels[(r['a'], r['b'])]}, target ratio <= {r['limit']:.2f}: "
            f"{verdict_text(r['verdict'], r['limit'])}."
        )
    return lines


def ablation_markdown(res: dict) -> str:
    lines = _header(res, "Ablation on mask designs and system components")
    lines += ["| Configuration | RMSE (m/s) | MAE (m/s) | train time (s) |", "|---|---|---|---|"]
    groups = (
        ("learned_gabor", "streaming"),
        ("fixed_gabor", "freeform"),
        ("no_sine", "no_envelope", "analytic"),
    )
    present = [[k for k in grp if k in res["ablation"]] for grp in groups]
    for gi, grp in enumerate(g for g in present if g):
        if gi:  # a blank row between groups, as the paper's rules
            lines.append("| | | | |")
        for key in grp:
            r = res["ablation"][key]
            wall = np.mean([c.get("wall_s", 0.0) for c in r["seeds"].values()])
            lines.append(
                f"| {VARIANTS[key]['label']} | {_ms(r['rmse_m_s'])} | {_ms(r['mae_m_s'])} | "
                f"{wall:.0f} |"
            )
    lines.append("")
    lines.append("Train time: mean seconds per seed.")
    lines += comparisons_markdown(res)
    lines += ratios_markdown(res)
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
