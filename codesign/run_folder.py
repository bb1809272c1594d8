"""The run folder: its file names, the files :func:`codesign.train.train` writes into it,
and their readers. Every other module names these files and reads or writes them through
here; :func:`codesign.run.load_run` builds the validated run (decoder, masks, geometry,
split, config) on these names.

=========================  ================================================================
``config.toml``            the resolved config (every field; ``[geometry]`` = SensorGeometry)
``split.json``             textures, trajectories and windows of train / val / test
``mask_params.toml``       the (learned) masks, :meth:`optics.masks.MaskParams.save`
``checkpoint.pt``          latest checkpoint (atomic); ``checkpoint_step<N>.pt`` if kept
                           (:mod:`codesign.checkpoint` reads and writes them)
``log.csv``                one row per ``log_every`` steps (+ validation rows per epoch)
``tb/``                    TensorBoard events (loss, RMSE, learning rates, mask parameters)
``metrics.json``           held-out (test) and validation RMSE / MAE in m/s, cost, machine;
                           written last: a run folder holding it is finished
=========================  ================================================================
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.io import atomic_write_text
from optics.masks import MaskParams

from .config import Config

CONFIG_FILE = "config.toml"
CHECKPOINT = "checkpoint.pt"
MASK_FILE = "mask_params.toml"
SPLIT_FILE = "split.json"
METRICS_FILE = "metrics.json"
LOG_FILE = "log.csv"
TB_DIR = "tb"
RUN_FILES = (CONFIG_FILE, CHECKPOINT, MASK_FILE, SPLIT_FILE)
"""The files a trained run is loaded from (:func:`codesign.run.load_run`)."""


def kept_checkpoint_name(step: int) -> str:
    """The name of the checkpoint kept at ``step`` (``[train] keep_checkpoints``)."""
    return f"checkpoint_step{step:07d}.pt"


class TrainError(RuntimeError):
    """A run that cannot start or continue (names the folder and why)."""


# ------------------------------------------------------------------------------ writers
def write_config(out: Path, cfg: Config) -> None:
    """``config.toml``: the run's resolved config."""
    cfg.save(out / CONFIG_FILE)


def write_split(out: Path, split_json: str) -> None:
    """``split.json``: the data set's split record (:meth:`codesign.data.Dataset.split_json`)."""
    atomic_write_text(out / SPLIT_FILE, split_json)


def write_masks(out: Path, masks: MaskParams) -> None:
    """``mask_params.toml``: the masks as they stand at the checkpoint."""
    masks.save(out / MASK_FILE)


def write_metrics(out: Path, metrics: dict) -> None:
    """``metrics.json``, written once the run is finished."""
    atomic_write_text(out / METRICS_FILE, json.dumps(metrics, indent=1))


# ------------------------------------------------------------------------------ readers
def is_finished(run_dir: str | Path) -> bool:
    """Whether the folder holds a finished run (its ``metrics.json``)."""
    return (Path(run_dir) / METRICS_FILE).exists()


def has_checkpoint(run_dir: str | Path) -> bool:
    return (Path(run_dir) / CHECKPOINT).exists()


def read_metrics(run_dir: str | Path) -> dict:
    """A finished run's ``metrics.json``; :class:`TrainError` names the file when it is
    missing or not a JSON object."""
    path = Path(run_dir) / METRICS_FILE
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise TrainError(f"cannot read the run's metrics {str(path)!r}: {e}") from e
    if not isinstance(m, dict):
        raise TrainError(f"{str(path)!r} must hold a JSON object, got {type(m).__name__}")
    return m


# ------------------------------------------------------------------------------ the log
LOG_FIELDS = (
    "step",
    "epoch",
    "loss",
    "rmse",
    "lr",
    "mask_lr",
    "xi0",
    "sigma",
    "alpha",
    "val_rmse",
    "val_mae",
    "elapsed_s",
)


class RunLog:
    """log.csv (append, truncated to the resumed step) + TensorBoard, rank 0 only."""

    def __init__(self, out: Path, step0: int, enabled: bool):
        self.enabled = enabled
        self.path = out / LOG_FILE
        self.tb = None
        if not enabled:
            return
        rows = []
        if step0 > 0 and self.path.exists():
            with open(self.path, newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if int(r["step"]) <= step0]
        with open(self.path, "w", newline="") as fh:
            w = csv.DictWriter(fh, LOG_FIELDS)
            w.writeheader()
            w.writerows(rows)
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out / TB_DIR), purge_step=step0 if step0 else None)
        except ImportError:  # tensorboard is a declared dependency; keep training without
            self.tb = None

    def row(self, **kw) -> None:
        if not self.enabled:
            return
        with open(self.path, "a", newline="") as fh:
            csv.DictWriter(fh, LOG_FIELDS).writerow({k: kw.get(k, "") for k in LOG_FIELDS})
        if self.tb is not None:
            step = kw["step"]
            for k in ("loss", "rmse", "lr", "mask_lr", "xi0", "sigma", "alpha"):
                v = kw.get(k)
                if v not in (None, "") and not (isinstance(v, float) and math.isnan(v)):
                    self.tb.add_scalar(f"train/{k}", v, step)
            for k in ("val_rmse", "val_mae"):
                if kw.get(k) not in (None, ""):
                    self.tb.add_scalar(f"val/{k[4:]}", kw[k], step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.flush()
            self.tb.close()


@dataclass(frozen=True)
class TrainLog:
    """A run's ``log.csv`` as columns (:func:`read_log`).

    Attributes:
        path: the file read.
        columns: every :data:`LOG_FIELDS` column as a float64 array, one entry per row, NaN
            where the row leaves the cell empty (``val_rmse`` / ``val_mae`` outside the
            end-of-epoch rows, ``mask_lr`` without learned masks).
    """

    path: Path
    columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.columns["step"])

    @property
    def steps(self) -> np.ndarray:
        return self.columns["step"].astype(np.int64)

    def validation(self) -> tuple[np.ndarray, np.ndarray]:
        """(steps, validation RMSE in m/s) of the rows that hold a validation (one per
        epoch), in the file's order."""
        keep = ~np.isnan(self.columns["val_rmse"])
        return self.steps[keep], self.columns["val_rmse"][keep]


def read_log(run_dir: str | Path) -> TrainLog:
    """Read the ``log.csv`` that :class:`RunLog` writes in a run folder (the one reader of
    that file). Raises :class:`TrainError` naming the file when it is missing, its header is
    not :data:`LOG_FIELDS`, or a cell is not a number (with its line and column)."""
    path = Path(run_dir) / LOG_FILE
    if not path.is_file():
        raise TrainError(f"no training log at {str(path)!r}")
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(header) != LOG_FIELDS:
            raise TrainError(
                f"{str(path)!r} is not a training log: header {header!r}, expected "
                f"{list(LOG_FIELDS)}"
            )
        cols: dict[str, list[float]] = {k: [] for k in LOG_FIELDS}
        for line, row in enumerate(reader, start=2):
            if len(row) != len(LOG_FIELDS):
                raise TrainError(
                    f"{str(path)!r} line {line}: {len(row)} cells, expected {len(LOG_FIELDS)}"
                )
            for k, v in zip(LOG_FIELDS, row):
                try:
                    cols[k].append(float(v) if v != "" else math.nan)
                except ValueError:
                    raise TrainError(
                        f"{str(path)!r} line {line}: {k} = {v!r} is not a number"
                    ) from None
    return TrainLog(path, {k: np.asarray(v, dtype=np.float64) for k, v in cols.items()})
