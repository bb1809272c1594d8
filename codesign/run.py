"""The one loader of a trained run folder: decoder, masks, geometry, split, config, hashes.

    run = load_run("runs/robot")            # TrainedRun, decoder on the CPU
    run = load_run("paper-tcn")             # a shipped model by name (codesign.shipped)
    run.decoder.predict(windows)            # the run's TCN (codesign.inference.RunDecoder)
    run.mask()                              # optics Mask of RUN/mask_params.toml (fixed)
    load_run_decoder("runs/robot")          # load_run("runs/robot").decoder

A run folder is what :func:`codesign.train.train` writes (its file names, writers and the
readers of its log and metrics: :mod:`codesign.run_folder`). This module is the only loader
of a trained run, for evaluation, the ablations and curves, the demo, the benchmarks and the
mask tools (``mvio.runs.trained_design``); every piece is required and a missing or damaged
one raises :class:`RunLoadError` naming the file:

======================  ===================================================================
``config.toml``         the resolved experiment (TCN architecture, geometry, data)
``checkpoint.pt``       TCN weights and the masks' raw parameters (``weights_only`` load)
``mask_params.toml``    the masks the TCN was trained with (must equal the checkpoint's)
``split.json``          textures, trajectories and windows of train / val / test
======================  ===================================================================

Content hashes (sha256, hex) identify what the run computes, independent of the folder's
name: ``checkpoint_sha256`` of the checkpoint file's bytes, ``masks_sha256`` of the mask
parameters (:func:`mask_params_sha256`). Evaluation caches are keyed on them.

``load_run`` also takes the name of a shipped model (:mod:`codesign.shipped`: a run folder
installed with the package, with a model card): an existing path comes first, a name that
is neither is an error listing the shipped names. A folder holding a ``card.json`` is
checked file by file against the card's sha256 before anything is read from it.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from common.io import derive_seed
from optics.geometry import SensorGeometry
from optics.masks import Mask, MaskParams

from . import data as D
from .checkpoint import CheckpointError, checkpoint_from_bytes
from .config import Config, load_config
from .inference import RunDecoder, run_decoder
from .model import CodesignModel, build_decoder, build_mask
from .run_folder import RUN_FILES
from .shipped import (
    CARD_FILE,
    ShippedModelError,
    is_shipped_name,
    names_text,
    shipped_model_dir,
    verify_model_files,
)
from .splits import make_split_data, seeded_generator

MASK_AGREEMENT_REL = 1e-6
"""Largest relative difference between mask_params.toml and the checkpoint's masks."""


class RunLoadError(ValueError):
    """A run folder that cannot be loaded (names the file and what is wrong with it)."""


@dataclass(frozen=True)
class TrainedRun:
    """Everything a trained run folder holds, validated.

    Attributes:
        run_dir: the folder.
        decoder: the TCN in evaluation mode (``predict(windows) -> (speed m/s, logvar)``).
        masks: the masks the TCN was trained with (``mask_params.toml``).
        geometry: the sensor geometry of the run (``config.toml [geometry]``).
        split: ``split.json`` as parsed JSON.
        config: the resolved experiment config.
        checkpoint_sha256: sha256 of ``checkpoint.pt``'s bytes.
        masks_sha256: :func:`mask_params_sha256` of ``masks``.
        mask_state: the checkpoint's mask state dict (:meth:`model` loads it into the
            config's mask).
        model_name: the shipped model's name when loaded by name, else None.
        card: the folder's model card (``card.json``, verified), None for a plain run.
    """

    run_dir: Path
    decoder: RunDecoder
    masks: MaskParams
    geometry: SensorGeometry
    split: dict
    config: Config
    checkpoint_sha256: str
    masks_sha256: str
    mask_state: dict | None = field(default=None, repr=False, compare=False)
    model_name: str | None = None
    card: dict | None = field(default=None, repr=False, compare=False)

    @property
    def name(self) -> str:
        """The shipped model's name, else the folder as given."""
        return self.model_name or str(self.run_dir)

    def mask(self) -> Mask:
        """A fresh, fixed (not learnable) optics Mask of the run's masks."""
        return Mask(self.masks, learnable=False)

    def model(self) -> CodesignModel:
        """The run's mask and decoder as it trained them (evaluation mode): the config's
        mask (learnable where the run learned it) holding the checkpoint's state, and
        :attr:`decoder`'s network (the same module, on its device)."""
        if self.mask_state is None:
            raise RunLoadError(f"{self.name!r}: loaded without the checkpoint's mask state")
        mask = build_mask(self.config)
        mask.load_state_dict(self.mask_state)
        tcn = self.decoder.tcn
        return CodesignModel(tcn, mask.to(tcn.input_scale.device), self.config).eval()


def mask_params_sha256(mp: MaskParams) -> str:
    """sha256 of mask parameters: kind, xi0, sigma, alpha, t_min, t_max (exact float reprs)
    and, for freeform masks, the pixel array's shape and float64 bytes."""
    h = hashlib.sha256()
    d = {k: (v if isinstance(v, str) else repr(v)) for k, v in mask_summary(mp).items()}
    h.update(json.dumps(d, sort_keys=True).encode())
    if mp.pixels is not None:
        px = np.ascontiguousarray(mp.pixels, dtype=np.float64)
        h.update(repr(px.shape).encode())
        h.update(px.tobytes())
    return h.hexdigest()


def mask_summary(mp: MaskParams) -> dict:
    """The simulated masks as plain values (summary files, reports)."""
    return {
        "kind": mp.kind,
        "xi0": float(mp.xi0),
        "sigma": float(mp.sigma),
        "alpha": float(mp.alpha),
        "t_min": float(mp.t_min),
        "t_max": float(mp.t_max),
    }


def _agree(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=MASK_AGREEMENT_REL, abs_tol=1e-12)


def _check_masks_match(mp: MaskParams, ckpt_masks: MaskParams, mask_file: Path, ckpt: Path):
    bad = [
        f"{k} {getattr(mp, k)!r} vs {getattr(ckpt_masks, k)!r}"
        for k in ("xi0", "sigma", "alpha", "t_min", "t_max")
        if not _agree(float(getattr(mp, k)), float(getattr(ckpt_masks, k)))
    ]
    if mp.kind != ckpt_masks.kind:
        bad.insert(0, f"kind {mp.kind!r} vs {ckpt_masks.kind!r}")
    if mp.pixels is not None and not np.allclose(mp.pixels, ckpt_masks.pixels, atol=1e-6):
        bad.append("freeform pixels differ")
    if bad:
        raise RunLoadError(
            f"{str(mask_file)!r} disagrees with the masks stored in {str(ckpt)!r} "
            f"({'; '.join(bad)}): the files come from different trainings"
        )


def resolve_run_dir(run_dir: str | Path) -> tuple[Path, str | None]:
    """(folder, shipped model name or None) of ``run_dir``: an existing folder as it is,
    else the shipped model of that name (:func:`codesign.shipped.shipped_model_dir`).

    Raises:
        RunLoadError: neither a folder nor a shipped model (the message lists the shipped
            names).
    """
    run = Path(run_dir)
    if run.is_dir():
        return run, None
    if is_shipped_name(run_dir):
        return shipped_model_dir(str(run_dir)), str(run_dir)
    raise RunLoadError(
        f"run folder not found: {str(run)!r} (nor a shipped model; shipped models: {names_text()})"
    )


def load_run(run_dir: str | Path, device: str | torch.device = "cpu") -> TrainedRun:
    """Load and validate a trained run folder, or a shipped model by name (see the module
    docstring).

    Raises:
        RunLoadError: the folder is missing or not a run (and not a shipped model's name),
            one of its files is missing, unreadable, or inconsistent with the others, or
            differs from the folder's model card (the message names the file).
    """
    run, model_name = resolve_run_dir(run_dir)
    card = None
    if (run / CARD_FILE).is_file():
        try:
            card = verify_model_files(run)
        except ShippedModelError as e:
            raise RunLoadError(str(e)) from e
    missing = [f for f in RUN_FILES if not (run / f).is_file()]
    if len(missing) == len(RUN_FILES):
        raise RunLoadError(
            f"{str(run)!r} is not a training run folder (none of {', '.join(RUN_FILES)})"
        )
    if missing:
        raise RunLoadError(
            f"run folder {str(run)!r} is incomplete: missing {str(run / missing[0])!r}"
            + (f" (and {', '.join(missing[1:])})" if len(missing) > 1 else "")
        )
    cfg_file, ckpt_file, mask_file, split_file = (run / f for f in RUN_FILES)
    try:
        cfg = load_config(cfg_file)
    except (ValueError, OSError) as e:
        raise RunLoadError(f"cannot read {str(cfg_file)!r}: {e}") from e
    try:
        masks = MaskParams.load(mask_file)
    except (ValueError, OSError) as e:
        raise RunLoadError(f"cannot read {str(mask_file)!r}: {e}") from e
    try:
        split = json.loads(split_file.read_text())
    except (ValueError, OSError) as e:
        raise RunLoadError(f"cannot read {str(split_file)!r}: {e}") from e
    if not isinstance(split, dict):
        raise RunLoadError(f"{str(split_file)!r} must hold a JSON object, got {type(split)}")
    data = ckpt_file.read_bytes()  # hashed and loaded from the same bytes
    try:
        ckpt = checkpoint_from_bytes(data, ckpt_file)
    except CheckpointError as e:
        raise RunLoadError(str(e)) from e
    tcn = build_decoder(cfg)  # the config's decoder: the paper's TCN or the streaming one
    try:
        tcn.load_state_dict(ckpt["model"])
    except (RuntimeError, TypeError, AttributeError) as e:
        raise RunLoadError(
            f"the weights in {str(ckpt_file)!r} do not fit the {cfg.decoder} decoder of "
            f"{str(cfg_file)!r}: {e}"
        ) from e
    stored = Mask(masks, learnable=False)
    try:
        stored.load_state_dict(ckpt["mask"])
    except (RuntimeError, TypeError, AttributeError) as e:
        raise RunLoadError(
            f"the masks in {str(ckpt_file)!r} do not fit {str(mask_file)!r}: {e}"
        ) from e
    _check_masks_match(masks, stored.to_params(), mask_file, ckpt_file)
    tcn.to(device)
    return TrainedRun(
        run_dir=run,
        decoder=run_decoder(tcn, cfg, masks, run),
        masks=masks,
        geometry=cfg.geometry,
        split=split,
        config=cfg,
        checkpoint_sha256=hashlib.sha256(data).hexdigest(),
        masks_sha256=mask_params_sha256(masks),
        mask_state=ckpt["mask"],
        model_name=model_name,
        card=card,
    )


def load_run_decoder(run_dir: str | Path, device: str | torch.device = "cpu") -> RunDecoder:
    """The decoder of a run folder: ``load_run(run_dir, device).decoder`` (the one loader;
    it validates every file of the run)."""
    return load_run(run_dir, device).decoder


def heldout_windows(
    run_dir: str | Path | TrainedRun,
    split: str = "test",
    batch: int = 64,
    n: int | None = None,
    progress: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """A run's held-out windows as its decoder saw them in the final evaluation: (B, 2, T)
    zero-mean (s_cos, s_sin) volts through the run's learned masks, the electronics noise
    drawn as :func:`evaluate` draws it (same seed, same batches), and the targets (B,) m/s.
    Decoding them gives metrics.json's errors (single-process runs).

    ``n``: only the split's first ``n`` windows (a reproducible subset: the same windows,
    the noise drawn as for ``n`` windows in batches of ``batch``; with ``n`` < ``batch``
    the draws differ from the full evaluation's, so the errors agree with it up to the
    electronics noise only)."""
    if split not in D.SPLITS:
        raise ValueError(f"split must be one of {list(D.SPLITS)}, got {split!r}")
    run = run_dir if isinstance(run_dir, TrainedRun) else load_run(run_dir)
    cfg, model = run.config, run.model()
    ds = D.build_dataset(cfg, splits=(split,))
    windows = ds.windows[split]
    if n is not None:
        if not 1 <= n <= len(windows):
            raise ValueError(f"n must be in [1, {len(windows)}], got {n}")
        windows = windows.select(slice(0, n))
    sd = make_split_data(windows, model.mask, cfg, desc=f"prepare {split}", progress=progress)
    g = seeded_generator(derive_seed(cfg.seed, 0, "eval"), torch.device("cpu"))
    out = []
    with torch.no_grad():
        for i0 in range(0, len(sd), batch):
            idx = torch.arange(i0, min(len(sd), i0 + batch))
            x = D.to_windows(model.optical(sd.source(idx)), cfg.electronics, generator=g)
            out.append(x.numpy())
    return np.concatenate(out), sd.windows.target.numpy().astype(np.float64)


def heldout_errors(
    run: str | Path | TrainedRun, split: str = "test", n: int | None = None
) -> np.ndarray:
    """Per-window errors (prediction - target, m/s) of a run's decoder on its held-out
    windows (:func:`heldout_windows`, the first ``n`` of them where given)."""
    tr = run if isinstance(run, TrainedRun) else load_run(run)
    x, target = heldout_windows(tr, split, n=n, progress=False)
    speed, _ = tr.decoder.predict(x)
    return np.asarray(speed, np.float64) - target


def fab_speed_decoder(decoder: RunDecoder) -> Callable[[np.ndarray, np.ndarray, float], np.ndarray]:
    """The run's TCN as a :mod:`mask_fab.montecarlo` decoder: ``(s_cos, s_sin, fs_hz) ->
    speed`` with (B, T) differential volts, T the run's window and fs its 1 kHz rate."""
    rate_hz = 1000.0  # the decoder rate of every run (docs/conventions.md)

    def decode(s_cos, s_sin, fs_hz):
        if not math.isclose(float(fs_hz), rate_hz):
            raise ValueError(f"the run's decoder reads {rate_hz:g} Hz windows, got {fs_hz} Hz")
        speed, _ = decoder.predict(np.stack([np.asarray(s_cos), np.asarray(s_sin)], axis=1))
        return speed

    return decode
