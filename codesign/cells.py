"""The ablation's cell store and its scheduler, shared by :mod:`codesign.ablate`,
:mod:`codesign.curves` and :mod:`codesign.fixed_map`.

A cell is one (variant, seed[, height range]) of a study, stored in
``DIR/runs/<variant>-s<seed>-<hash>/`` (:func:`cell_dir`; ``hash`` is :func:`cell_hash` of the
cell's resolved config): a normal run folder (:mod:`codesign.run_folder`) plus its result
file (``cell.json``: Table I's test errors per window; ``height_cell.json``: Table II's errors
per test range), written atomically once complete. :func:`cell_result` reads a complete cell
or computes it under the folder's lock (training or continuing its run); the data the cells
share are built once per layout and height range (:class:`PreparedData`).
:func:`compute_cells_in_jobs` computes a study's incomplete cells in N spawned worker
processes (each claims a cell with a non-blocking lock on its folder).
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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from common.io import (
    OutputInUseError,
    atomic_write_text,
    derive_seed,
    lock_output_dir,
)
from optics.masks import FIXED_GABOR, Mask

from . import data as D
from .analytic import AnalyticalDecoder
from .checkpoint import load_checkpoint
from .config import Config, loads_config
from .host import machine_description, select_device
from .run import load_run
from .run_folder import CHECKPOINT, is_finished, read_metrics
from .splits import SplitData, error_stats, predict_split
from .train import train
from .variants import TEST_ERR, VARIANTS, band_mask, range_names, seeded_config


class PreparedData:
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
                band_mask(layout, self.cfg),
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
    return c if c is not None and c["ranges"] == range_names(height_ranges) else None


def _compute_claimed(cell: Cell, out: Path, P: PreparedData, height_ranges, progress: bool) -> dict:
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
        range_names(height_ranges),
        progress,
    )


def cell_result(cell: Cell, out: Path, P: PreparedData, height_ranges, progress: bool) -> dict:
    """A complete cell's result, computed here (under the cell folder's lock) if needed."""
    done = read_complete_cell(cell, out, height_ranges)
    if done is not None:
        return done
    with lock_output_dir(cell.folder(out)):
        return _compute_claimed(cell, out, P, height_ranges, progress)


# ------------------------------------------------------------------------------ --jobs N
class JobError(RuntimeError):
    """A worker of ``ablate(..., jobs=N)`` failed or died; the message names its cell."""


_OUR_PACKAGES = ("codesign", "common", "optics")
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
    P = PreparedData(cfg, progress=False)  # jobs show no progress bars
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
    with the cell folder's non-blocking ``flock`` (:func:`common.io.lock_output_dir`, the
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
