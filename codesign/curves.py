"""Learning curves of one config and what limits them: ``mvio curve``.

For a config, :func:`curve` trains a set of normal run folders (:func:`codesign.train.train`)
on ONE data set, the config's own (``[data] n_train_windows`` at its scale):

=====================  ===================================================================
training-set sizes     ``windows=(375, 750, 1500, 3000)``: run N trains on the FIRST N
                       training windows of that data set, so a smaller set is a subset of
                       every larger one (:func:`subset_dataset`); validation and test
                       windows are the same in every run
schedules              named override sets (:data:`BUILTIN_SCHEDULES`, or tables of a TOML
                       file, :func:`load_override_sets`), each trained at every size; the
                       first one is the primary schedule of the verdict
noise variants         ``noise_scales=(0.1, 0)``: the primary schedule at the largest size
                       with the electronics noise scaled (:func:`noise_scaled`): the
                       signal-to-noise diagnostic
=====================  ===================================================================

The capacity diagnostic needs no extra run: after training, every run's final model is also
evaluated on its own training windows (eval mode, seeded electronics noise as the validation
and test evaluations draw it, no reversal), so its train RMSE and validation RMSE compare
like with like. :func:`limit_verdict` turns the numbers into the verdict (data,
signal-to-noise, capacity), by the rule :meth:`LimitRule.text` states.

Steps: by default every run keeps its schedule's epochs, so a run on N windows takes
epochs x ceil(N / batch) steps (the paper's way: fewer windows, fewer steps).
``equal_steps=True`` gives every size the step count of the largest (more epochs for the
smaller sets), which separates "more data" from "more steps".

Folders and resuming: each run lives in ``OUT/runs/<schedule>-n<N>[-noise<q>]-s<seed>-<hash>``
(:func:`codesign.cells.cell_dir`: ``hash`` is the content hash of its resolved config,
whose ``name`` records the subset, ``<config>/curve/<schedule>/n<N>of<N_full>[/noise<q>]``).
The run is trained or continued by :func:`codesign.cells.train_cell`; ``curve_cell.json``
(the train-set errors, the per-window test errors and the config hash, written atomically)
marks it complete. Rerunning the same command reuses complete runs, continues interrupted
ones from their checkpoint and trains the rest. ``mvio train --resume`` refuses a subset
run (its config alone rebuilds other windows; :func:`codesign.train.train` compares them
with the checkpoint's split): resume it by rerunning the curve command. The run on all the
windows is the config's own data set, which ``mvio train --resume`` can continue too.

Outputs, written atomically (``curves.json`` and ``curves.md`` after every run that trained
anything, the figures at the end or on an interruption; ``complete`` in ``curves.json`` and
the first line of ``curves.md`` say whether every run is done): ``curves.json`` (every run's
validation curve from its ``log.csv`` through :func:`codesign.run_folder.read_log`, best / last
validation, train, test RMSE with a bootstrap interval over the test windows, wall time,
every other run's paired test-RMSE difference to the primary schedule's run at its size
with its interval (:func:`test_differences`), the verdict), ``curves.md`` (the tables and
the verdict with its rule), ``curve_steps.png`` (validation RMSE against steps, one line per
run, log y) and ``curve_windows.png`` (final validation / test RMSE against training
windows, log-log, with the paper's 0.004 m/s).
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from common.io import atomic_write_text, load_toml, locks_output_dir, save_figure_atomic

from . import data as D
from .ablation_tables import provenance_text
from .cells import cell_dir, cell_hash, predict_run, read_cell, train_cell
from .config import Config, ConfigError, config_from_dict, recorded_source
from .distributed import Dist
from .host import machine_description
from .model import build_mask
from .run import load_run
from .run_folder import LOG_FILE, has_checkpoint, is_finished, read_log, read_metrics
from .splits import evaluate, make_split_data
from .stats import bootstrap_rmse_ci, paired_bootstrap_rmse_ci
from .variants import NOT_RECORDED, TEST_ERR

PAPER_RMSE_M_S = 0.004
"""Held-out speed RMSE of the paper's robot model (Sec. V-C), m/s."""
CELL_FILE = "curve_cell.json"
PLATEAU_TOL = 0.05
"""A run has reached a plateau when its validation RMSE is within this fraction above it."""
OVERRIDE_TABLES = ("train", "tcn", "streaming", "electronics")
"""Config tables an override set may change: none of them changes the data set or the
sensor's prepared views, which every run of a curve shares."""
OVERRIDE_KEYS = ("decoder",)
"""Top-level config keys an override set may change."""
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


class CurveError(ValueError):
    """A learning-curve request that cannot be run (names the offending value or file)."""


# ------------------------------------------------------------------------- overrides
def _fast(cfg: Config) -> dict:
    t = cfg.train
    return {
        "train": {"lr": 10 * t.lr, "lr_decay": 0.01, "epochs": max(1, math.ceil(0.4 * t.epochs))}
    }


BUILTIN_SCHEDULES: dict[str, Callable[[Config], dict]] = {
    "base": lambda cfg: {},
    "fast": _fast,
}
"""Named override sets built from the config: ``base`` is the config's own schedule (for
``robot`` the paper's: Adam 1e-4, constant, 100 epochs of batch 32); ``fast`` is a candidate
for the same plateau in fewer steps: 10x the learning rate, cosine decay of both learning
rates to 1 %, 40 % of the epochs (rounded up). Whether it gets there is what the curves
measure."""


def load_override_sets(path: str | Path) -> dict[str, dict]:
    """Named override sets from a TOML file: each top-level table is a set, its sub-tables
    are config tables (:data:`OVERRIDE_TABLES`) and its keys :data:`OVERRIDE_KEYS`::

        [slow.train]
        lr = 3e-5
        epochs = 200

    Raises :class:`CurveError` naming the file and the set."""
    doc = load_toml(path, "override sets file", CurveError)
    if not doc:
        raise CurveError(f"override sets file {str(path)!r} defines no sets")
    out = {}
    for name, tables in doc.items():
        if not _NAME.match(name):
            raise CurveError(
                f"{str(path)!r}: override set name {name!r} must be a letter followed by "
                "letters, digits or _ (it names run folders)"
            )
        if name in BUILTIN_SCHEDULES:
            raise CurveError(f"{str(path)!r}: override set {name!r} is a built-in schedule")
        if not isinstance(tables, dict):
            raise CurveError(f"{str(path)!r}: override set {name!r} must be a table [{name}]")
        _check_tables(name, tables, str(path))
        out[name] = tables
    return out


def _check_tables(name: str, tables: dict, where: str) -> None:
    allowed = list(OVERRIDE_TABLES) + list(OVERRIDE_KEYS)
    for k, v in tables.items():
        if k not in allowed:
            raise CurveError(
                f"{where}: override set {name!r} changes {k!r}, which every run of a curve "
                f"shares (one data set, one sensor); an override set may change {allowed}"
            )
        if k in OVERRIDE_TABLES and not isinstance(v, dict):
            raise CurveError(f"{where}: override set {name!r}: {k} must be a table [{name}.{k}]")


def apply_overrides(cfg: Config, name: str, tables: dict) -> Config:
    """``cfg`` with an override set applied, validated as a config file is (a wrong key or
    value raises :class:`CurveError` naming the set, the table and the key)."""
    _check_tables(name, tables, "overrides")
    d = cfg.to_dict()
    for k, v in tables.items():
        d[k] = {**d[k], **v} if k in OVERRIDE_TABLES else v
    try:
        return config_from_dict(d, f"override set {name!r}").replace(source=cfg.source)
    except ConfigError as e:
        raise CurveError(str(e)) from e


def noise_scaled(cfg: Config, q: float) -> Config:
    """``cfg`` with its electronics noise scaled by ``q`` >= 0, q != 1: read noise times q,
    and the ADC given round(log2(1 / q)) more bits (its uniform quantisation noise, LSB /
    sqrt(12), scales by 2^-bits, about q), within [1, 32] bits. ``q = 0``: no read noise and no
    quantisation noise (gain and saturation unchanged)."""
    if not (math.isfinite(q) and q >= 0) or q == 1:
        raise CurveError(f"noise scale must be >= 0 and not 1 (the base run), got {q!r}")
    if q == 0:
        return cfg.with_section("electronics", read_noise=False, quantisation=False)
    e = cfg.electronics
    bits = min(32, max(1, e.adc_bits + round(math.log2(1 / q))))
    return cfg.with_section("electronics", read_noise_v=e.read_noise_v * q, adc_bits=bits)


# ------------------------------------------------------------------------------- plan
@dataclass(frozen=True)
class CurveRun:
    """One run of a curve.

    Attributes:
        key: its folder prefix, ``<schedule>-n<N>[-noise<q>]``.
        schedule: the override set's name.
        noise_scale: electronics noise relative to the config's (1: unchanged).
        windows: training windows (the first N of the curve's data set).
        config: the run's resolved config.
        run_dir: its run folder.
    """

    key: str
    schedule: str
    noise_scale: float
    windows: int
    config: Config
    run_dir: Path

    @property
    def steps(self) -> int:
        """Steps of a single-process run: epochs x ceil(windows / batch)."""
        return self.config.train.epochs * max(
            1, math.ceil(self.windows / self.config.train.batch_size)
        )


@dataclass(frozen=True)
class CurvePlan:
    """Every run of a curve, built and validated before anything trains.

    Attributes:
        out: the curve's folder (runs under ``out/runs/``).
        base: the resolved config with the data seed pinned (``[data] seed``).
        scale: the config's data scale before it was resolved.
        full_windows: training windows of the data set the runs take subsets of.
        windows: the training-set sizes, ascending.
        schedules: name -> override tables, in the given order (the first is primary).
        noise_scales: the noise variants of the primary schedule at the largest size.
        equal_steps: every size gets the largest one's steps (else its schedule's epochs).
        runs: the runs, sizes of each schedule first, then the noise variants.
    """

    out: Path
    base: Config
    scale: float
    full_windows: int
    windows: tuple[int, ...]
    schedules: dict
    noise_scales: tuple[float, ...]
    equal_steps: bool
    runs: tuple[CurveRun, ...]

    @property
    def primary(self) -> str:
        return next(iter(self.schedules))


def parse_windows(windows: Sequence[int], full: int, config_name: str = "") -> tuple[int, ...]:
    """The training-set sizes, ascending; each an integer in [1, ``full``], distinct."""
    ws = list(windows)
    if not ws:
        raise CurveError("give at least one number of training windows (--windows)")
    for n in ws:
        if isinstance(n, bool) or not isinstance(n, int | np.integer):
            raise CurveError(f"training windows must be integers, got {n!r}")
        if n < 1:
            raise CurveError(f"training windows must be >= 1, got {n}")
        if n > full:
            raise CurveError(
                f"{n} training windows asked for, but the data set of config "
                f"{config_name!r} has {full} ([data] n_train_windows at its scale): every run "
                "trains on a subset of it"
            )
    if len(set(ws)) != len(ws):
        raise CurveError(f"training windows must be distinct, got {ws}")
    return tuple(sorted(int(n) for n in ws))


def plan_curve(
    cfg: Config,
    out_dir: str | Path,
    *,
    windows: Sequence[int],
    schedules: Sequence[str] = ("base",),
    override_sets: dict[str, dict] | None = None,
    noise_scales: Sequence[float] = (),
    equal_steps: bool = False,
) -> CurvePlan:
    """Build and validate every run of a curve (nothing is trained or written).

    Args:
        cfg: the experiment; its scale is applied, and its data set (``n_train_windows``)
            is the one every run takes the first N training windows of.
        windows: training-set sizes.
        schedules: names of override sets, from :data:`BUILTIN_SCHEDULES` or
            ``override_sets`` (:func:`load_override_sets`); the first is primary.
        noise_scales: noise variants (:func:`noise_scaled`) of the primary schedule at the
            largest size.
        equal_steps: give every size the step count of the largest.

    Raises:
        CurveError: a bad size, an unknown or invalid override set, a bad noise scale.
    """
    out = Path(out_dir)
    scale = cfg.scale
    base = cfg.resolved()
    base = base.with_section("data", seed=base.data_seed)
    full = base.data.n_train_windows
    ws = parse_windows(windows, full, base.name)
    sets = dict(override_sets or {})
    names = list(schedules)
    if not names:
        raise CurveError("give at least one schedule (--schedules)")
    if len(set(names)) != len(names):
        raise CurveError(f"schedules must be distinct, got {names}")
    tables = {}
    for s in names:
        if s in BUILTIN_SCHEDULES:
            tables[s] = BUILTIN_SCHEDULES[s](base)
        elif s in sets:
            tables[s] = sets[s]
        else:
            raise CurveError(
                f"unknown schedule {s!r}; built-in: {list(BUILTIN_SCHEDULES)}"
                + (f", from the override file: {list(sets)}" if sets else "")
            )
    qs = [float(q) for q in noise_scales]
    for q in qs:
        noise_scaled(base, q)  # validates q
    if len(set(qs)) != len(qs):
        raise CurveError(f"noise scales must be distinct, got {qs}")

    def run(sname: str, c_s: Config, n: int, q: float = 1.0) -> CurveRun:
        c = c_s.with_section("data", n_train_windows=n)
        if equal_steps:
            b = c.train.batch_size
            total = c_s.train.epochs * math.ceil(ws[-1] / b)
            c = c.with_section("train", epochs=math.ceil(total / math.ceil(n / b)))
        key = f"{sname}-n{n}"
        name = f"{base.name}/curve/{sname}/n{n}of{full}"
        if q != 1.0:
            c = noise_scaled(c, q)
            key += f"-noise{q:g}"
            name += f"/noise{q:g}"
        c = c.replace(name=name)
        return CurveRun(key, sname, q, n, c, cell_dir(out, key, c))

    runs = []
    cfgs = {s: apply_overrides(base, s, t) for s, t in tables.items()}
    for s in names:
        runs += [run(s, cfgs[s], n) for n in ws]
    runs += [run(names[0], cfgs[names[0]], ws[-1], q) for q in qs]
    return CurvePlan(out, base, scale, full, ws, tables, tuple(qs), equal_steps, tuple(runs))


def run_state(r: CurveRun) -> str:
    """``done`` (curve cell written), ``trained`` (metrics, no train-set errors yet),
    ``partial`` (a checkpoint) or ``new``."""
    d = r.run_dir
    if (d / CELL_FILE).exists():
        return "done"
    if is_finished(d):
        return "trained"
    return "partial" if has_checkpoint(d) else "new"


def plan_text(plan: CurvePlan) -> str:
    """The runs of a plan with their steps and states (what ``mvio curve --plan`` prints)."""
    lines = [
        f"curve of {plan.base.name!r}: {plan.full_windows} training windows in the data set; "
        f"steps {'equal to the largest size' if plan.equal_steps else 'epochs x ceil(N / batch)'}",
        f"{'run':32s} {'windows':>7s} {'epochs':>6s} {'steps':>7s}  state  folder",
    ]
    for r in plan.runs:
        lines.append(
            f"{r.key:32s} {r.windows:7d} {r.config.train.epochs:6d} {r.steps:7d}  "
            f"{run_state(r):5s}  {r.run_dir}"
        )
    todo = sum(r.steps for r in plan.runs if run_state(r) != "done")
    lines.append(f"total {sum(r.steps for r in plan.runs)} steps; {todo} in runs not done")
    return "\n".join(lines)


# ------------------------------------------------------------------------------- data
def subset_dataset(ds: D.Dataset, n: int) -> D.Dataset:
    """The data set with only its first ``n`` training windows (validation and test kept);
    its split record says so (``train_subset``) and lists those windows. ``n`` = all of
    them: ``ds`` itself (the config rebuilds it: ``mvio train --resume`` can continue it)."""
    full = len(ds.windows["train"])
    if not 1 <= n <= full:
        raise CurveError(f"a subset of {n} training windows of a set of {full}")
    if n == full:
        return ds
    train = ds.windows["train"].select(slice(0, n))
    split = json.loads(ds.split_json())
    split["windows"]["train"] = train.record()
    split["train_subset"] = {"first": n, "of": full}
    return D.Dataset({**ds.windows, "train": train}, split)


class _Data:
    """The curve's data set and its prepared views, built on first use (a rerun whose runs
    are all complete builds nothing)."""

    def __init__(self, base: Config, progress: bool = True):
        self.base = base
        self.progress = progress
        self.ds: D.Dataset | None = None
        self.prepared: dict[str, D.PreparedSet] = {}

    def subset(self, n: int) -> tuple[D.Dataset, dict[str, D.PreparedSet]]:
        if self.ds is None:
            self.ds = D.build_dataset(self.base)
            band = build_mask(self.base)  # prepared views depend on the band layout only
            for s in D.SPLITS:
                self.prepared[s] = D.prepare_windows(
                    self.ds.windows[s], band, self.base, progress=self.progress
                )
        train = D.PreparedSet(self.prepared["train"].all.select(slice(0, n)))  # a view
        return subset_dataset(self.ds, n), {**self.prepared, "train": train}


def _complete(r: CurveRun, data: _Data, progress: bool) -> tuple[dict, str]:
    """Train / continue / reuse one run; its curve cell and what was done.

    A cell written before cells held the per-window test errors (:data:`TEST_ERR`) is
    completed from the run's checkpoint, without training (action ``evaluated``)."""
    h = cell_hash(r.config)
    cell = read_cell(r.run_dir / CELL_FILE, h)
    if cell is not None and TEST_ERR in cell:
        return cell, "reused"
    ds, prep = data.subset(r.windows)
    if cell is None:
        state = run_state(r)
        train_cell(r.config, r.run_dir, ds, lambda: prep, progress)
        model = load_run(r.run_dir).model()
        sd = make_split_data(ds.windows["train"], model.mask, r.config, prep["train"])
        fit = evaluate(model, sd, torch.device("cpu"), Dist(), r.config.seed)
        cell = {"key": r.key, "config_hash": h, "train": fit}
        action = {"new": "trained", "partial": "resumed", "trained": "evaluated"}[state]
    else:
        model = load_run(r.run_dir).model()
        action = "evaluated"
    test = ds.windows["test"]
    pred = predict_run(model, test, prep["test"], r.config)
    cell[TEST_ERR] = (pred - test.target.numpy()).tolist()
    atomic_write_text(r.run_dir / CELL_FILE, json.dumps(cell, indent=1))
    return cell, action


# ------------------------------------------------------------------------------ summary
def run_summary(r: CurveRun, out: Path, cell: dict) -> dict:
    """One complete run's row: its validation curve (from ``log.csv``), best / last
    validation, train, test RMSE (m/s) and wall time."""
    m = read_metrics(r.run_dir)
    steps, val = read_log(r.run_dir).validation()
    if len(val) == 0:
        raise CurveError(f"{r.run_dir / LOG_FILE} holds no validation rows")
    i = int(np.argmin(val))
    return {
        "key": r.key,
        "schedule": r.schedule,
        "noise_scale": r.noise_scale,
        "windows": r.windows,
        "epochs": r.config.train.epochs,
        "steps": int(m["steps"]),
        "run": str(r.run_dir.relative_to(out)) if r.run_dir.is_relative_to(out) else str(r.run_dir),
        "val_curve": {"steps": steps.tolist(), "val_rmse_m_s": val.tolist()},
        "best_val": {"step": int(steps[i]), "rmse_m_s": float(val[i])},
        "last_val_rmse_m_s": float(val[-1]),
        "val_rmse_m_s": m["val"]["rmse_m_s"],
        "train_rmse_m_s": cell["train"]["rmse_m_s"],
        "test_rmse_m_s": m["test"]["rmse_m_s"],
        "test_rmse_ci": bootstrap_rmse_ci(cell[TEST_ERR]).to_dict(),
        "wall_s": m.get("wall_s"),
        "computed_on": m.get("machine", NOT_RECORDED),  # the training process's record
    }


def test_differences(rows: list[dict], cells: dict[str, dict], primary: str) -> list[dict]:
    """Every other run against the primary schedule's run at the same size and the config's
    noise: test RMSE(A) - RMSE(B) with its paired bootstrap interval over the test windows
    (the same windows and evaluation noise draws in both)."""
    ref = {r["windows"]: r for r in rows if r["schedule"] == primary and r["noise_scale"] == 1}
    out = []
    for r in rows:
        b = ref.get(r["windows"])
        if b is None or b is r:
            continue
        iv = paired_bootstrap_rmse_ci(cells[r["key"]][TEST_ERR], cells[b["key"]][TEST_ERR])
        out.append({"a": r["key"], "b": b["key"], **iv.to_dict()})
    return out


def steps_to_reach(steps: Sequence[int], val: Sequence[float], level: float) -> int | None:
    """The first logged step whose validation RMSE is at most ``level`` (None: never)."""
    for s, v in zip(steps, val):
        if v <= level:
            return int(s)
    return None


def _plateau_steps(rows: list[dict], primary: str) -> None:
    """Each row's steps to within :data:`PLATEAU_TOL` of the primary schedule's best
    validation RMSE at the same size and noise (in place)."""
    best = {
        (r["windows"], r["noise_scale"]): r["best_val"]["rmse_m_s"]
        for r in rows
        if r["schedule"] == primary
    }
    for r in rows:
        b = best.get((r["windows"], r["noise_scale"]))
        c = r["val_curve"]
        r["steps_to_plateau"] = (
            None
            if b is None
            else steps_to_reach(c["steps"], c["val_rmse_m_s"], b * (1 + PLATEAU_TOL))
        )


# ------------------------------------------------------------------------------ verdict
LIMITS = ("data", "signal-to-noise", "capacity")


@dataclass(frozen=True)
class LimitRule:
    """Thresholds of :func:`limit_verdict`, fractions in (0, 1).

    Attributes:
        data_gain: the validation RMSE must fall by at least this fraction per doubling of
            the training windows (between the two largest sets) for "more data helps".
        fit_ratio: train RMSE / validation RMSE at or below this: the model fits its
            training windows clearly better than held-out ones.
        noise_gain: the run with the electronics noise scaled down must have at least this
            fraction less validation RMSE for "the noise limits".
    """

    data_gain: float = 0.10
    fit_ratio: float = 0.70
    noise_gain: float = 0.30

    def __post_init__(self) -> None:
        for k in ("data_gain", "fit_ratio", "noise_gain"):
            v = getattr(self, k)
            if not 0 < v < 1:
                raise ValueError(f"LimitRule.{k} must be in (0, 1), got {v!r}")

    def text(self, target_m_s: float = PAPER_RMSE_M_S) -> str:
        return (
            "Rule (primary schedule, final models, validation RMSE v): fit = train RMSE / v "
            "at the largest training set; gain = fractional drop of v per doubling of the "
            "training windows between the two largest sets; noise gain = fractional drop of "
            "v in the lowest-noise run (electronics noise scaled down, largest set). "
            f"Reached: v <= {target_m_s:g} m/s. "
            f"Signal-to-noise: noise gain >= {self.noise_gain:.0%}. "
            f"Data: fit <= {self.fit_ratio:g} (the model fits its training windows clearly "
            f"better than held-out ones) and gain >= {self.data_gain:.0%} (more windows "
            "still help; not required with one size). "
            f"Capacity/optimisation: fit > {self.fit_ratio:g} (it fits its training windows "
            "no better than held-out ones) and not signal-to-noise. "
            "Data and signal-to-noise may both hold; none: undetermined."
        )


@dataclass(frozen=True)
class LimitVerdict:
    """What limits the validation RMSE (:func:`limit_verdict`).

    Attributes:
        reached: the validation RMSE at the largest set is at or below the target.
        limits: the limits that hold, in :data:`LIMITS` order (empty when reached or
            undetermined).
        reasons: one sentence per check, with its numbers.
        fit_ratio: train / validation RMSE at the largest set.
        gain_per_doubling: fractional validation-RMSE drop per doubling (None: one size).
        noise_gain: fractional drop with less noise (None: not measured).
    """

    reached: bool
    limits: tuple[str, ...]
    reasons: tuple[str, ...]
    fit_ratio: float
    gain_per_doubling: float | None
    noise_gain: float | None

    @property
    def label(self) -> str:
        if self.reached:
            return "target reached"
        return " + ".join(self.limits) if self.limits else "undetermined"


def limit_verdict(
    windows: Sequence[int],
    val_rmse_m_s: Sequence[float],
    train_rmse_m_s: float,
    low_noise_val_rmse_m_s: float | None = None,
    *,
    target_m_s: float = PAPER_RMSE_M_S,
    rule: LimitRule = LimitRule(),
) -> LimitVerdict:
    """Data, signal-to-noise or capacity: which limits the validation RMSE (the rule is
    :meth:`LimitRule.text`).

    Args:
        windows: training-set sizes, strictly increasing.
        val_rmse_m_s: final validation RMSE at each size (primary schedule, config noise).
        train_rmse_m_s: train-set RMSE of the largest size's final model.
        low_noise_val_rmse_m_s: validation RMSE of the same run with the electronics noise
            scaled down (None: not measured).
    """
    w = np.asarray(windows, dtype=np.float64)
    v = np.asarray(val_rmse_m_s, dtype=np.float64)
    if w.ndim != 1 or len(w) == 0 or w.shape != v.shape:
        raise ValueError(
            f"windows and val_rmse_m_s must be equal-length 1-D, got {w.shape}, {v.shape}"
        )
    if np.any(np.diff(w) <= 0) or w[0] < 1:
        raise ValueError(f"windows must be >= 1 and strictly increasing, got {list(windows)}")
    others = [train_rmse_m_s] + ([] if low_noise_val_rmse_m_s is None else [low_noise_val_rmse_m_s])
    if not (np.all(v > 0) and all(x >= 0 for x in others) and np.all(np.isfinite(v))):
        raise ValueError("RMSE values must be finite, validation ones > 0")
    vk = float(v[-1])
    fit = float(train_rmse_m_s) / vk
    gain = None
    if len(w) > 1:
        gain = 1.0 - (vk / v[-2]) ** (1.0 / math.log2(w[-1] / w[-2]))
    noise = None if low_noise_val_rmse_m_s is None else 1.0 - low_noise_val_rmse_m_s / vk
    reasons = [f"validation RMSE {vk:.4g} m/s at {int(w[-1])} windows (target {target_m_s:g})"]
    reasons.append(
        f"fit = train / validation RMSE = {fit:.2f} ("
        + ("fits its training windows clearly better" if fit <= rule.fit_ratio else "no better")
        + f" than held-out ones; threshold {rule.fit_ratio:g})"
    )
    reasons.append(
        "gain per doubling of the windows not measured (one size)"
        if gain is None
        else f"gain per doubling of the windows {gain:+.1%} (threshold {rule.data_gain:.0%})"
    )
    reasons.append(
        "noise gain not measured (no low-noise run): capacity assumes the noise does not limit"
        if noise is None
        else f"noise gain {noise:+.1%} (threshold {rule.noise_gain:.0%})"
    )
    if vk <= target_m_s:
        return LimitVerdict(True, (), tuple(reasons), fit, gain, noise)
    snr = noise is not None and noise >= rule.noise_gain
    fits_better = fit <= rule.fit_ratio
    holds = {
        "data": fits_better and (gain is None or gain >= rule.data_gain),
        "signal-to-noise": snr,
        "capacity": not fits_better and not snr,
    }
    limits = tuple(k for k in LIMITS if holds[k])
    if not limits:
        reasons.append(
            "undetermined: it fits its training windows better, but more windows no longer "
            "help and less noise does not either (regularisation or the schedule?)"
        )
    return LimitVerdict(False, limits, tuple(reasons), fit, gain, noise)


def curve_verdict(
    plan: CurvePlan, rows: list[dict], rule: LimitRule = LimitRule()
) -> LimitVerdict | None:
    """:func:`limit_verdict` of a plan's complete runs (None until the primary schedule's
    runs at every size are complete)."""
    prim = {
        r["windows"]: r for r in rows if r["schedule"] == plan.primary and r["noise_scale"] == 1
    }
    if set(prim) != set(plan.windows):
        return None
    low = [r for r in rows if r["noise_scale"] < 1]
    low_v = min(low, key=lambda r: r["noise_scale"])["val_rmse_m_s"] if low else None
    ws = list(plan.windows)
    return limit_verdict(
        ws,
        [prim[n]["val_rmse_m_s"] for n in ws],
        prim[ws[-1]]["train_rmse_m_s"],
        low_v,
        rule=rule,
    )


# ------------------------------------------------------------------------------ outputs
def _fmt(x, digits: int = 4) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _ci_text(ci: dict) -> str:
    return f"{ci['estimate']:.4f} [{ci['lo']:.4f}, {ci['hi']:.4f}]"


def curves_markdown(res: dict) -> str:
    """``curves.md`` from ``curves.json``'s content."""
    b = res["windows_data"]
    n_done, n_all = len(res["runs"]), len(res["planned"])
    lines = [
        f"### Learning curve of `{res['config']}`"
        + ("" if res["complete"] else f" (incomplete: {n_done} of {n_all} runs done)"),
        "",
        f"Config `{res['config']}` ({res['config_source']}), scale {res['scale']:g}: a data set "
        f"of {b['train']} train / {b['val']} val / {b['test']} test windows (held-out textures "
        "and trajectories); a run on N windows trains on the first N of its training windows "
        "and is validated and tested on the same windows as every other run. Steps: "
        + (
            "every size the largest one's."
            if res["equal_steps"]
            else "each schedule's epochs, epochs x ceil(N / batch)."
        )
        + f" Machine: {res['machine']} (the process that wrote this). "
        + provenance_text("Runs trained on", Counter(r["computed_on"] for r in res["runs"]), "run")
        + "Schedules: "
        + "; ".join(
            f"`{k}` {json.dumps(v) if v else '(the config)'}" for k, v in res["schedules"].items()
        )
        + ".",
        "",
        "| run | train windows | steps | best val RMSE (step) | last val RMSE | train RMSE | "
        "test RMSE [95 % CI] | steps to plateau | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["runs"]:
        bv = r["best_val"]
        lines.append(
            f"| {r['key']} | {r['windows']} | {r['steps']} | {bv['rmse_m_s']:.4f} ({bv['step']}) | "
            f"{r['last_val_rmse_m_s']:.4f} | {r['train_rmse_m_s']:.4f} | "
            f"{_ci_text(r['test_rmse_ci'])} | {_fmt(r['steps_to_plateau'], 0)} | "
            f"{_fmt(r['wall_s'], 0)} |"
        )
    lines += [
        "",
        "RMSE in m/s (paper: 0.004 m/s held-out). Train RMSE: the final model on its own "
        "training windows (eval mode, seeded noise, no reversal), as validation and test are "
        f"evaluated. Steps to plateau: the first validation at most {1 + PLATEAU_TOL:g} x the "
        f"best validation RMSE of `{res['primary']}` at the same size and noise. Test RMSE "
        "interval: bootstrap over the test windows (they are cut from a few trajectories and "
        "overlap, so it understates the test set's uncertainty; one training seed, so it says "
        "nothing about training variability).",
        "",
    ]
    if res.get("differences"):
        lines += [
            "| A | B | test RMSE A - B (m/s) [95 % CI] | significant |",
            "|---|---|---|---|",
        ]
        for d in res["differences"]:
            lines.append(
                f"| {d['a']} | {d['b']} | {d['estimate']:+.4f} [{d['lo']:+.4f}, {d['hi']:+.4f}] "
                f"| {'yes' if d['significant'] else 'no'} |"
            )
        lines += [
            "",
            "Paired differences: the same test windows and evaluation noise draws for A and "
            "B, resampled together (paired bootstrap over the windows, 4000 resamples); "
            "significant when the interval excludes zero.",
            "",
        ]
    v = res.get("verdict")
    if v is None:
        lines.append("**Limit: not judged until every run is done.**")
    else:
        lines.append(f"**Limit: {v['label']}.**")
        lines += [f"- {s}." for s in v["reasons"]]
    lines += ["", res["rule"], ""]
    return "\n".join(lines)


def _figures(out: Path, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = res["runs"]
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for r in runs:
        c = r["val_curve"]
        ax.plot(c["steps"], c["val_rmse_m_s"], marker=".", ms=3, label=r["key"])
    ax.axhline(PAPER_RMSE_M_S, color="k", ls=":", lw=1, label="paper 0.004 m/s")
    ax.set_yscale("log")
    ax.set_xlabel("training step")
    ax.set_ylabel("validation speed RMSE (m/s)")
    ax.set_title(f"{res['config']}: validation RMSE against steps")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure_atomic(fig, out / "curve_steps.png", dpi=110)

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for s in res["schedules"]:
        rs = sorted(
            (r for r in runs if r["schedule"] == s and r["noise_scale"] == 1),
            key=lambda r: r["windows"],
        )
        if not rs:
            continue
        n = [r["windows"] for r in rs]
        (line,) = ax.plot(n, [r["val_rmse_m_s"] for r in rs], "o-", label=f"{s}: validation")
        ax.plot(
            n, [r["test_rmse_m_s"] for r in rs], "s--", color=line.get_color(), label=f"{s}: test"
        )
        ax.plot(
            n,
            [r["train_rmse_m_s"] for r in rs],
            "^:",
            color=line.get_color(),
            alpha=0.6,
            label=f"{s}: train",
        )
    for r in runs:
        if r["noise_scale"] != 1:
            ax.plot(r["windows"], r["val_rmse_m_s"], "*", ms=10, label=f"{r['key']}: validation")
    ax.axhline(PAPER_RMSE_M_S, color="k", ls=":", lw=1, label="paper 0.004 m/s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ws = sorted({r["windows"] for r in runs})
    ax.set_xticks(ws, [str(n) for n in ws])
    ax.minorticks_off()
    ax.set_xlabel("training windows")
    ax.set_ylabel("final speed RMSE (m/s)")
    ax.set_title(f"{res['config']}: final RMSE against training windows")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure_atomic(fig, out / "curve_windows.png", dpi=110)


def _write(out: Path, res: dict) -> None:
    atomic_write_text(out / "curves.json", json.dumps(res, indent=1))
    atomic_write_text(out / "curves.md", curves_markdown(res))


# --------------------------------------------------------------------------------- run
@locks_output_dir("out_dir")
def curve(
    plan: CurvePlan,
    out_dir: str | Path,
    *,
    progress: bool = True,
    rule: LimitRule = LimitRule(),
    log: Callable[[str], None] = print,
) -> dict:
    """Train (or continue, or reuse) every run of ``plan`` and write the outputs (module
    docstring) under ``out_dir``, which must be the plan's folder. Returns ``curves.json``'s
    content; each run's ``action`` says what this call did: ``trained``, ``resumed`` (from a
    checkpoint), ``evaluated`` (only its train-set errors) or ``reused``."""
    out = Path(out_dir)
    if out.resolve() != plan.out.resolve():
        raise CurveError(f"the plan's runs live under {str(plan.out)!r}, not {str(out)!r}")
    out.mkdir(parents=True, exist_ok=True)
    plan.base.save(out / "config.toml")
    data = _Data(plan.base, progress)
    b = plan.base.data
    res: dict = {
        "config": plan.base.name,
        "config_source": recorded_source(plan.base.source),
        "scale": plan.scale,
        "machine": machine_description(torch.device("cpu")),
        "windows_data": {
            "train": b.n_train_windows,
            "val": b.n_val_windows,
            "test": b.n_test_windows,
        },
        "windows": list(plan.windows),
        "schedules": plan.schedules,
        "primary": plan.primary,
        "noise_scales": list(plan.noise_scales),
        "equal_steps": plan.equal_steps,
        "paper_rmse_m_s": PAPER_RMSE_M_S,
        "planned": [{"key": r.key, "windows": r.windows, "steps": r.steps} for r in plan.runs],
        "complete": False,
        "runs": [],
        "differences": [],
        "verdict": None,
        "rule": rule.text(),
    }
    for stale in ("curve_steps.png", "curve_windows.png"):  # redrawn at the end
        (out / stale).unlink(missing_ok=True)
    _write(out, res)
    try:
        _run_all(plan, out, res, data, progress, rule, log)
    finally:  # also after an interruption: the figures of the runs done so far
        if res["runs"]:
            _figures(out, res)
    return res


def _run_all(
    plan: CurvePlan, out: Path, res: dict, data: _Data, progress: bool, rule: LimitRule, log
) -> None:
    """Complete the runs in order, adding each one's row to ``res`` and rewriting
    ``curves.json`` / ``curves.md`` after every run that did something (and the last)."""
    cells: dict[str, dict] = {}
    for i, r in enumerate(plan.runs):
        cell, action = _complete(r, data, progress)
        cells[r.key] = cell
        row = run_summary(r, out, cell)
        row["action"] = action
        res["runs"].append(row)
        _plateau_steps(res["runs"], plan.primary)
        res["differences"] = test_differences(res["runs"], cells, plan.primary)
        log(
            f"curve run {i + 1}/{len(plan.runs)} {r.key} ({action}): val RMSE "
            f"{row['val_rmse_m_s']:.4f}, train {row['train_rmse_m_s']:.4f}, test "
            f"{row['test_rmse_m_s']:.4f} m/s after {row['steps']} steps"
        )
        last = i == len(plan.runs) - 1
        res["complete"] = last
        v = curve_verdict(plan, res["runs"], rule) if last else None
        res["verdict"] = (
            None
            if v is None
            else {
                "label": v.label,
                "reached": v.reached,
                "limits": list(v.limits),
                "reasons": list(v.reasons),
                "fit_ratio": v.fit_ratio,
                "gain_per_doubling": v.gain_per_doubling,
                "noise_gain": v.noise_gain,
            }
        )
        if action != "reused" or last:
            _write(out, res)
