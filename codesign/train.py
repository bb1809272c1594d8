"""Joint training of the film masks and the TCN through the differentiable simulator.

``train(cfg, out_dir)`` runs one experiment and fills the run folder (its files, their names,
writers and readers: :mod:`codesign.run_folder`; the trained run is loaded back by
:func:`codesign.run.load_run`).

Reproducibility: every random draw of step ``n`` (batch order of its epoch, reversal flags,
electronics noise, dropout) comes from generators seeded by (seed, rank, epoch / step), so
a run is a pure function of its config, and ``resume=True`` continues bit-identically from
the last checkpoint (weights, Adam moments, step, RNG states are stored; the cached data are
rebuilt deterministically from the config). Checkpoints hold only tensors and plain values
(config and split as TOML / JSON strings) and are read with ``torch.load(weights_only=True)``
(:mod:`codesign.checkpoint`).

Distributed: under ``torchrun --nproc_per_node=N`` each process owns the windows
``rank::N`` of every split (it prepares only those), gradients of the TCN and of the mask are
averaged by DistributedDataParallel (gloo on CPU, nccl on CUDA), rank 0 writes the files,
and validation / test errors are summed over all processes (:mod:`codesign.distributed`).

This module is the loop and its steps; what it trains is :mod:`codesign.model`, the cached
windows and their errors :mod:`codesign.splits`, the device and machine record
:mod:`codesign.host`, and the automatic thread count :mod:`codesign.threads`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from tqdm import tqdm

from common.io import derive_seed, locks_output_dir
from optics.masks import Mask
from optics.simulator import signals_from_prepared

from . import data as D
from .checkpoint import load_checkpoint, rng_state, save_checkpoint
from .config import Config, loads_config
from .distributed import (
    Dist,
    all_reduce,
    average_gradients,
    close_distributed,
    init_distributed,
    rank_fingerprints,
    shard,
)
from .host import machine_description, select_device
from .model import (
    CodesignModel,
    build_decoder,
    build_mask,
    describe_decoder,
    mask_is_learned,
    mask_values,
)
from .run_folder import (
    CHECKPOINT,
    CONFIG_FILE,
    METRICS_FILE,
    RunLog,
    TrainError,
    is_finished,
    kept_checkpoint_name,
    write_config,
    write_masks,
    write_metrics,
    write_split,
)
from .splits import (
    SplitData,
    evaluate,
    make_split_data,
    seeded_generator,
)
from .tcn import gaussian_nll, mse_loss
from .threads import configure_threads, restores_torch_threads

_CPU = torch.device("cpu")


def training_step(
    model: CodesignModel,
    opt: torch.optim.Optimizer,
    source,
    flip: torch.Tensor | None,
    noise_generator: torch.Generator,
    target: torch.Tensor,
    *,
    nll: bool = True,
    grad_clip: float = 0.0,
    mask_params=(),
    dist: Dist = Dist(),
    ends=None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One optimisation step: simulator mask part, TCN, loss, backward, clip, Adam.

    The loss (Gaussian NLL, or MSE when ``nll`` is False) is computed in float32 from the
    TCN's float32 outputs whatever its precision, over every target: (B,) at the windows'
    last samples, or (B, K) at the samples ``ends`` (a streaming decoder's supervision).
    Returns the detached (loss, speed), speed shaped like the target.
    """
    speed, logvar = model(source, flip, noise_generator, ends)
    s_scale = float(model.tcn.speed_scale)
    if nll:
        loss = gaussian_nll(speed, logvar, target, s_scale)
    else:
        loss = mse_loss(speed, target, s_scale)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if dist.world > 1 and mask_params:
        average_gradients(mask_params, dist, target.device)
    if grad_clip > 0:
        nn.utils.clip_grad_norm_(model.tcn.parameters(), grad_clip)
    opt.step()
    return loss.detach(), speed.detach()


@dataclass
class TrainResult:
    out_dir: Path
    metrics: dict
    model: CodesignModel
    steps: int
    main: bool = True
    """Whether this process is the one that reports (rank 0 of a torchrun launch)."""


def _lr_factor(step: int, total: int, final: float) -> float:
    if final >= 1.0 or total <= 1:
        return 1.0
    return final + (1 - final) * 0.5 * (1 + math.cos(math.pi * min(step, total) / total))


@dataclass
class _Loop:
    """What the steps of one training invocation share; ``step`` advances as it trains."""

    cfg: Config
    out: Path
    device: torch.device
    d: Dist
    ds: D.Dataset
    splits: dict[str, SplitData]
    model: CodesignModel
    opt: torch.optim.Optimizer
    base_lrs: list[float]
    mask_params: list[torch.Tensor]
    ends: tuple[int, ...] | None  # the samples of a window where the loss is taken (None: last)
    span: int
    spe: int  # steps per epoch
    total: int
    step: int
    t_start: float


@restores_torch_threads
@locks_output_dir("out_dir")
def train(
    cfg: Config,
    out_dir: str | Path,
    *,
    resume: bool = False,
    dataset: D.Dataset | None = None,
    prepared: dict[str, D.PreparedSet] | None = None,
    stop_after_steps: int | None = None,
    progress: bool = True,
    evaluate_test: bool = True,
    overwrite: bool = False,
) -> TrainResult:
    """Train one run into ``out_dir`` (see the module docstring for the folder layout).

    Args:
        cfg: the experiment (its ``scale`` is applied here).
        resume: continue from ``out_dir/checkpoint.pt`` (the stored config is used).
        dataset, prepared: reuse windows / prepared views built elsewhere (the ablation
            shares one data set across variants); single-process only.
        stop_after_steps: stop (with a checkpoint) after this many steps in total, as an
            interruption would; a later ``resume`` finishes the run. >= 1, and on resume
            more than the checkpoint's step.
        evaluate_test: compute held-out errors at the end (metrics.json).
        overwrite: replace the ``metrics.json`` of a folder that holds no checkpoint (else
            refused: it would be lost).

    ``out_dir`` is locked (:func:`common.io.lock_output_dir`) while the run trains; the wall
    time in ``metrics.json`` adds up every invocation of an interrupted run (the checkpoint
    stores the time spent so far).
    """
    out = Path(out_dir)
    t_start = time.time()
    cfg, ckpt = _open_run(cfg, out, resume, stop_after_steps, overwrite)
    if ckpt is not None:
        t_start -= float(ckpt.get("wall_s", 0.0))  # wall time of the earlier invocations
    device, d = _set_up_processes(cfg, shared_data=dataset is not None or prepared is not None)
    if d.main:
        out.mkdir(parents=True, exist_ok=True)
    ds, mask, splits = _prepare_data(cfg, out, ckpt, d, dataset, prepared, progress)
    loop = _build_loop(cfg, out, ckpt, device, d, ds, mask, splits, t_start)
    if d.main and not resume:
        write_config(out, cfg)
        write_split(out, ds.split_json())
    _announce(loop)
    log = RunLog(out, loop.step, d.main)
    end = loop.total if stop_after_steps is None else min(loop.total, stop_after_steps)
    _run_steps(loop, end, log, progress)
    metrics = _finish(loop, evaluate_test) if loop.step >= loop.total else {}
    log.close()
    close_distributed(d)
    return TrainResult(out, metrics, loop.model, loop.step, d.main)


def _open_run(
    cfg: Config, out: Path, resume: bool, stop_after_steps: int | None, overwrite: bool
) -> tuple[Config, dict | None]:
    """The config to train and the checkpoint it continues (None: a new run), once the
    folder and the stop are checked: a new run refuses a folder holding a run, a resume
    one that is finished or already past the stop."""
    if stop_after_steps is not None and stop_after_steps < 1:
        raise TrainError(f"stop after {stop_after_steps} steps: must be >= 1")
    if resume:
        if is_finished(out):
            raise TrainError(f"{out} is a finished run ({METRICS_FILE}): nothing to resume")
        ckpt = load_checkpoint(out / CHECKPOINT)
        stored = loads_config(ckpt["config"], f"{out / CHECKPOINT}:config")
        if stop_after_steps is not None and stop_after_steps <= int(ckpt["step"]):
            raise TrainError(
                f"stop after {stop_after_steps} steps: the run in {out} is already at step "
                f"{int(ckpt['step'])}"
            )
        return stored, ckpt
    if (out / CHECKPOINT).exists():
        raise TrainError(
            f"{out} already holds a run (checkpoint.pt); use --resume to continue it or "
            "choose a new output folder"
        )
    if is_finished(out):
        if not overwrite:
            raise TrainError(
                f"{out} holds a metrics.json (a finished result) but no checkpoint; "
                "choose a new output folder or pass --overwrite to replace it"
            )
        (out / METRICS_FILE).unlink()
    return cfg.resolved(), None


def _set_up_processes(cfg: Config, shared_data: bool) -> tuple[torch.device, Dist]:
    """The training device and this process's place in a torchrun launch; a single CPU
    process also picks its thread count (:func:`codesign.threads.configure_threads`)."""
    device = select_device(cfg)
    d = init_distributed(device)
    if d.world == 1 and device.type == "cpu":
        configure_threads(cfg.train.threads)
    if d.world > 1:
        device = select_device(cfg, d.local_rank)
        if shared_data:
            raise TrainError("shared datasets are for single-process runs only")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return device, d


def _prepare_data(
    cfg: Config,
    out: Path,
    ckpt: dict | None,
    d: Dist,
    dataset: D.Dataset | None,
    prepared: dict[str, D.PreparedSet] | None,
    progress: bool,
) -> tuple[D.Dataset, Mask, dict[str, SplitData]]:
    """The windows (built, or the ones passed in: a resume checks they are the run's), the
    masks (the checkpoint's on a resume) and this process's shard of every split cached for
    them."""
    ds = dataset if dataset is not None else D.build_dataset(cfg)
    if ckpt is not None and "split" in ckpt and ckpt["split"] != ds.split_json():
        raise TrainError(
            f"{out}: the windows to resume with are not the ones this run was trained on "
            f"(the split stored in {CHECKPOINT} and split.json); a run trained on windows "
            "passed in (mvio ablate, mvio curve) resumes through the command that made it"
        )
    mask = build_mask(cfg)
    if ckpt is not None:
        mask.load_state_dict(ckpt["mask"])
    splits: dict[str, SplitData] = {}
    for s in D.SPLITS:
        w = shard(ds.windows[s], d.rank, d.world)
        pre = None if prepared is None else prepared.get(s)
        splits[s] = make_split_data(w, mask, cfg, pre, desc=f"prepare {s}", progress=progress)
    if len(splits["train"]) < 1:
        raise TrainError("no training windows on this process")
    return ds, mask, splits


def _decoder_scales(
    cfg: Config, mask: Mask, train_sd: SplitData, d: Dist, streaming: bool
) -> tuple[float, float, torch.Tensor | None]:
    """(input_scale, speed_scale, x0): the config's scales, those left at 0 measured on the
    first (up to 64) training windows x0 over all processes; x0 is None when nothing needed
    them (a streaming decoder's feature norm does)."""
    tr = cfg.train
    input_scale, speed_scale = tr.input_scale, tr.speed_scale
    x0 = None
    if input_scale == 0 or speed_scale == 0 or streaming:
        n0 = min(len(train_sd), 64)
        with torch.no_grad():
            opt0 = train_sd.source(torch.arange(n0))
            opt0 = signals_from_prepared(opt0, mask, cfg.optics) if mask_is_learned(mask) else opt0
            x0 = D.to_windows(opt0, cfg.electronics, generator=seeded_generator(cfg.seed, _CPU))
        stats = torch.tensor(
            [float(x0.double().pow(2).mean()), float(train_sd.windows.target.abs().max())],
            dtype=torch.float64,
        )
        var = all_reduce(stats[:1].clone(), d) / d.world
        top = all_reduce(stats[1:].clone(), d, "max")
        if input_scale == 0:
            input_scale = 1.0 / max(math.sqrt(float(var)), 1e-9)
        if speed_scale == 0:
            speed_scale = max(float(top), 1e-3)
    return input_scale, speed_scale, x0


def _build_model(
    cfg: Config, mask: Mask, train_sd: SplitData, ckpt: dict | None, device, d: Dist
) -> CodesignModel:
    """The decoder (seeded, scaled, the checkpoint's weights on a resume) joined with the
    masks on the device, wrapped for torchrun and compiled where the config asks."""
    streaming = cfg.decoder == "streaming" and ckpt is None  # its feature norm needs x0
    input_scale, speed_scale, x0 = _decoder_scales(cfg, mask, train_sd, d, streaming)
    torch.manual_seed(cfg.seed)
    tcn = build_decoder(cfg, input_scale=input_scale, speed_scale=speed_scale)
    if streaming:
        tcn.fit_feature_norm(x0)  # fixed for the run, stored with the weights
    if ckpt is not None:
        tcn.load_state_dict(ckpt["model"])
    model = CodesignModel(tcn.to(device), mask.to(device), cfg)
    if d.world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP

        model.decoder = DDP(tcn, device_ids=[device.index] if device.type == "cuda" else None)
    if cfg.train.compile:
        model.decoder = torch.compile(model.decoder)
    return model


def _build_optimizer(
    cfg: Config, model: CodesignModel, ckpt: dict | None
) -> tuple[torch.optim.Optimizer, list[float], list[torch.Tensor]]:
    """Adam over the decoder and the learned mask parameters (its state from the
    checkpoint on a resume), each group's base learning rate, and those mask parameters."""
    tr = cfg.train
    mask_params = [p for p in model.mask.parameters() if p.requires_grad]
    decoder_lr, mask_lr = tr.lr, tr.mask_lr
    if cfg.decoder == "streaming":
        decoder_lr = cfg.streaming.lr or tr.lr
        mask_lr = cfg.streaming.mask_lr or tr.mask_lr
    groups = [
        {"params": list(model.tcn.parameters()), "lr": decoder_lr, "weight_decay": tr.weight_decay}
    ]
    if mask_params:
        groups.append({"params": mask_params, "lr": mask_lr, "weight_decay": 0.0})
    opt = torch.optim.Adam(groups)
    if ckpt is not None:
        opt.load_state_dict(ckpt["optimizer"])
    return opt, [decoder_lr, mask_lr][: len(groups)], mask_params


def _build_loop(
    cfg: Config,
    out: Path,
    ckpt: dict | None,
    device,
    d: Dist,
    ds: D.Dataset,
    mask: Mask,
    splits: dict[str, SplitData],
    t_start: float,
) -> _Loop:
    """Model, optimizer and schedule of the run (every process takes the smallest shard's
    steps per epoch), at the checkpoint's step and RNG state on a resume."""
    train_sd = splits["train"]
    model = _build_model(cfg, mask, train_sd, ckpt, device, d)
    opt, base_lrs, mask_params = _build_optimizer(cfg, model, ckpt)
    span = cfg.data.target_span_samples
    ends = None
    if cfg.decoder == "streaming":
        e = cfg.streaming.supervision_ends(cfg.data.window_samples, span)
        ends = e if len(e) > 1 else None
    n_local = len(train_sd)
    if d.world > 1:  # every process takes the same number of steps: the smallest shard's
        n_local = -int(all_reduce(torch.tensor([-float(n_local)]), d, "max").item())
    spe = max(1, math.ceil(n_local / cfg.train.batch_size))
    step = int(ckpt["step"]) if ckpt is not None else 0
    if ckpt is not None and int(ckpt.get("world_size", 1)) != d.world:
        raise TrainError(
            f"{out}: checkpoint was written by {ckpt.get('world_size')} process(es); resume "
            f"with the same number (got {d.world})"
        )
    if ckpt is not None and "rng" in ckpt:
        torch.set_rng_state(ckpt["rng"]["torch"])
    total = cfg.train.epochs * spe
    return _Loop(
        cfg=cfg,
        out=out,
        device=device,
        d=d,
        ds=ds,
        splits=splits,
        model=model,
        opt=opt,
        base_lrs=base_lrs,
        mask_params=mask_params,
        ends=ends,
        span=span,
        spe=spe,
        total=total,
        step=step,
        t_start=t_start,
    )


def _announce(loop: _Loop) -> None:
    """Print the decoder and what the run trains on (rank 0)."""
    if not loop.d.main:
        return
    ds, tr, mask = loop.ds, loop.cfg.train, loop.model.mask
    print(describe_decoder(loop.model.tcn))
    print(
        f"mask: {mask.kind}, {'learned' if mask_is_learned(mask) else 'fixed'}; data: "
        f"{len(ds.windows['train'])} train / {len(ds.windows['val'])} val / "
        f"{len(ds.windows['test'])} test windows; {loop.total} steps ({tr.epochs} epochs x "
        f"{loop.spe}); device {loop.device}, {loop.d.world} process(es)"
    )


def _checkpoint(loop: _Loop, final: bool = False) -> None:
    """Write ``checkpoint.pt`` (and a kept copy where the config asks, except the final
    one) and the masks (rank 0)."""
    if not loop.d.main:
        return
    model = loop.model
    state = {
        "format": 1,
        "step": loop.step,
        "epoch": loop.step // loop.spe,
        "total_steps": loop.total,
        "world_size": loop.d.world,
        "model": model.tcn.state_dict(),
        "mask": model.mask.state_dict(),
        "optimizer": loop.opt.state_dict(),
        "rng": rng_state(loop.device),
        "config": loop.cfg.dumps(),
        "split": loop.ds.split_json(),
        "wall_s": time.time() - loop.t_start,
    }
    save_checkpoint(loop.out / CHECKPOINT, state)
    if loop.cfg.train.keep_checkpoints and not final:
        save_checkpoint(loop.out / kept_checkpoint_name(loop.step), state)
    write_masks(loop.out, model.mask.to_params())


def _run_steps(loop: _Loop, end: int, log: RunLog, progress: bool) -> None:
    """Train up to step ``end``, logging and checkpointing on the way, and end with a
    checkpoint; an interruption (Ctrl-C) leaves one at the last finished step."""
    pbar = tqdm(
        total=loop.total,
        initial=loop.step,
        desc=f"train {loop.cfg.name}",
        disable=not (progress and loop.d.main),
    )
    loop.model.train()
    try:
        while loop.step < end:
            _one_step(loop, end, log, pbar)
    except KeyboardInterrupt:
        _checkpoint(loop)
        log.close()
        pbar.close()
        raise
    pbar.close()
    _checkpoint(loop, final=loop.step >= loop.total)


def _batch(loop: _Loop, epoch: int, k: int):
    """Step ``loop.step``'s windows (batch ``k`` of its epoch's seeded order), reversal
    flags, electronics-noise generator and targets; seeds the dropout."""
    cfg, d, step, sd = loop.cfg, loop.d, loop.step, loop.splits["train"]
    bs = cfg.train.batch_size
    perm = torch.randperm(
        len(sd),
        generator=seeded_generator(derive_seed(cfg.seed, d.rank, epoch, "perm"), _CPU),
    )
    idx = perm[k * bs : (k + 1) * bs]
    if len(idx) == 0:
        idx = perm[:bs]
    g_cpu = seeded_generator(derive_seed(cfg.seed, d.rank, step, "flip"), _CPU)
    g_noise = seeded_generator(derive_seed(cfg.seed, d.rank, step, "noise"), _CPU)
    torch.manual_seed(derive_seed(cfg.seed, d.rank, step, "dropout"))
    flip = D.reversal_flags(len(idx), cfg.data.reverse_prob, g_cpu)
    if loop.ends is None:
        target = D.targets(sd.windows, idx, flip).to(loop.device)
    else:
        target = D.targets_at(sd.windows, idx, loop.ends, loop.span, flip).to(loop.device)
    return idx, flip, g_noise, target


def _one_step(loop: _Loop, end: int, log: RunLog, pbar) -> None:
    """One step of the loop: batch, learning rates, optimisation, progress, the log row
    (with validation at the end of an epoch) and the periodic checkpoint."""
    cfg, tr, opt = loop.cfg, loop.cfg.train, loop.opt
    epoch, k = divmod(loop.step, loop.spe)
    idx, flip, g_noise, target = _batch(loop, epoch, k)
    fac = _lr_factor(loop.step, loop.total, tr.lr_decay)
    for gi, grp in enumerate(opt.param_groups):
        grp["lr"] = loop.base_lrs[gi] * fac
    loss, speed = training_step(
        loop.model,
        opt,
        loop.splits["train"].source(idx),
        flip,
        g_noise,
        target,
        nll=not (tr.loss == "mse" or loop.step < tr.mse_warmup_steps),
        grad_clip=tr.grad_clip,
        mask_params=loop.mask_params,
        dist=loop.d,
        ends=loop.ends,
    )
    loop.step += 1
    step = loop.step
    if loop.ends is not None:  # the logged error is the last sample's, as evaluated
        speed, target = speed[:, -1], target[:, -1]
    rmse = float(torch.sqrt(((speed - target) ** 2).mean()))
    pbar.update(1)
    pbar.set_postfix(loss=f"{loss.item():.4f}", rmse=f"{rmse:.4f}")
    row = None
    if step % tr.log_every == 0 or step % loop.spe == 0 or step == end:
        row = dict(
            step=step,
            epoch=epoch,
            loss=loss.item(),
            rmse=rmse,
            lr=opt.param_groups[0]["lr"],
            mask_lr=opt.param_groups[1]["lr"] if len(opt.param_groups) > 1 else "",
            elapsed_s=round(time.time() - loop.t_start, 2),
            **mask_values(loop.model.mask),
        )
    if step % loop.spe == 0:  # end of an epoch: validation
        vm = evaluate(loop.model, loop.splits["val"], loop.device, loop.d, cfg.seed)
        row.update(val_rmse=vm["rmse_m_s"], val_mae=vm["mae_m_s"])
    if row is not None:
        log.row(**row)
    if step % tr.checkpoint_every == 0 and step < loop.total:
        _checkpoint(loop)


def _finish(loop: _Loop, evaluate_test: bool) -> dict:
    """``metrics.json`` of the finished run: what it trained, its validation (and held-out
    test) errors, the machine, and for torchrun whether the processes ended in sync."""
    cfg, model, d, device, splits = loop.cfg, loop.model, loop.d, loop.device, loop.splits
    metrics: dict = {
        "config": cfg.name,
        "mask_kind": model.mask.kind,
        "mask_learned": mask_is_learned(model.mask),
        "mask": {k: v for k, v in mask_values(model.mask).items() if not math.isnan(v)},
        "steps": loop.step,
        "train_windows": len(loop.ds.windows["train"]),
        "decoder": cfg.decoder,
        "tcn_parameters": model.tcn.num_parameters(),
        "input_scale": float(model.tcn.input_scale),
        "speed_scale": float(model.tcn.speed_scale),
        "machine": machine_description(device),
        "world_size": d.world,
    }
    metrics["val"] = evaluate(model, splits["val"], device, d, cfg.seed)
    if evaluate_test:
        metrics["test"] = evaluate(model, splits["test"], device, d, cfg.seed)
    if d.world > 1:
        fps = rank_fingerprints(model, d)
        metrics["ddp"] = {"rank_fingerprints": fps, "in_sync": len(set(fps)) == 1}
    metrics["wall_s"] = round(time.time() - loop.t_start, 2)
    if d.main:
        write_metrics(loop.out, metrics)
        if "test" in metrics:
            print(
                f"held-out test: RMSE {metrics['test']['rmse_m_s']:.4f} m/s, MAE "
                f"{metrics['test']['mae_m_s']:.4f} m/s over {metrics['test']['n']} windows"
            )
    return metrics


@locks_output_dir("out_dir")
def resume_training(
    out_dir: str | Path,
    *,
    refuse: Callable[[Config], list[str]] | None = None,
    stop_after_steps: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> TrainResult | None:
    """Continue the run in ``out_dir`` exactly, with its stored ``config.toml``.

    ``refuse(stored)`` lists the caller's settings that would change the stored run (a
    resume continues it exactly, so they are refused rather than ignored). Returns None,
    training nothing, when the run is finished (``metrics.json``).

    Raises:
        ValueError: no checkpoint to resume, ``overwrite`` asked for, or settings refused.
    """
    from .config import load_config

    out = Path(out_dir)
    if is_finished(out):
        return None
    if not (out / CHECKPOINT).is_file():
        raise ValueError(f"nothing to resume in {str(out)!r}: no {CHECKPOINT}")
    if overwrite:
        raise ValueError("--overwrite starts a new run: it cannot go with --resume")
    stored = load_config(out / CONFIG_FILE)
    bad = refuse(stored) if refuse is not None else []
    if bad:
        raise ValueError(
            "train --resume continues the stored run exactly; these flags would change "
            "it: " + "; ".join(bad) + " (start a new run in another folder instead)"
        )
    return train(stored, out, resume=True, progress=progress, stop_after_steps=stop_after_steps)
