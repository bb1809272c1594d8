"""Joint training of the film masks and the TCN through the differentiable simulator.

``train(cfg, out_dir)`` runs one experiment and fills the run folder (its files, their names,
writers and readers: :mod:`codesign.run_folder`; the trained run is loaded back by
:func:`codesign.run.load_run`).

Reproducibility: every random draw of step ``n`` (batch order of its epoch, reversal flags,
electronics noise, dropout) comes from generators seeded by (seed, rank, epoch / step), so
a run is a pure function of its config, and ``resume=True`` continues bit-identically from
the last checkpoint (weights, Adam moments, step, RNG states are stored; the cached data are
rebuilt deterministically from the config). Checkpoints hold only tensors and plain values
(config and split as TOML / JSON strings) and are read with ``torch.load(weights_only=True)``.

Distributed: under ``torchrun --nproc_per_node=N`` each process owns the windows
``rank::N`` of every split (it prepares only those), gradients of the TCN and of the mask are
averaged by DistributedDataParallel (gloo on CPU, nccl on CUDA), rank 0 writes the files,
and validation / test errors are summed over all processes.
"""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from optics.io import atomic_write_bytes, derive_seed, locks_output_dir
from optics.masks import Mask
from optics.simulator import PreparedViews, signals_from_prepared

from . import data as D
from .config import Config, loads_config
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
from .streaming import StreamingDecoder
from .streaming import describe as describe_streaming
from .tcn import TCN, describe, gaussian_nll, mse_loss

_CPU = torch.device("cpu")


# ------------------------------------------------------------------------------ model
def build_mask(cfg: Config) -> Mask:
    m = cfg.mask
    if m.kind == "freeform":
        mask = Mask.freeform(m.freeform_pixels, seed=cfg.seed, t_min=m.t_min, t_max=m.t_max)
        if not m.learnable:
            mask.raw_pixels.requires_grad_(False)
        return mask
    return Mask(m.params(), learnable=m.learnable)


def build_decoder(
    cfg: Config, *, input_scale: float = 1.0, speed_scale: float = 1.0
) -> TCN | StreamingDecoder:
    """The speed decoder ``cfg.decoder`` names: the paper's TCN (``[tcn]``) or the causal
    streaming GRU (``[streaming]``). Both map (B, 2, T) windows to (speed, logvar) (B,)."""
    if cfg.decoder == "streaming":
        return StreamingDecoder(cfg.streaming, input_scale=input_scale, speed_scale=speed_scale)
    return TCN(
        cfg.tcn,
        input_scale=input_scale,
        speed_scale=speed_scale,
        precision=cfg.resolved().train.precision,
    )


def describe_decoder(model: TCN | StreamingDecoder) -> str:
    if isinstance(model, StreamingDecoder):
        return describe_streaming(model)
    return describe(model)


def mask_is_learned(mask: Mask) -> bool:
    return any(p.requires_grad for p in mask.parameters())


class CodesignModel(nn.Module):
    """Simulator (mask) + electronics + decoder: ``forward(source, flip, gen) -> speed, logvar``.

    ``tcn`` is the run's speed decoder (the paper's TCN or the streaming GRU, see
    :func:`build_decoder`); the attribute keeps its historical name.

    ``source`` is either prepared views (the mask is applied, gradients reach it) or cached
    optical signals (B, T, 4) of a fixed mask. The mask and the TCN live on the training
    device; the prepared views are cached on the CPU and each batch moves to the mask's
    device, where the simulator's mask part runs. The electronics noise is drawn from a CPU
    generator, so a seed gives the same noise on any device.
    """

    def __init__(self, tcn: TCN | StreamingDecoder, mask: Mask, cfg: Config):
        super().__init__()
        self.tcn = tcn
        self.mask = mask
        self.optics = cfg.optics
        self.electronics = cfg.electronics
        self.decoder: nn.Module = tcn  # the DistributedDataParallel wrapper under torchrun

    def optical(self, source) -> torch.Tensor:
        if isinstance(source, PreparedViews):
            if source.profiles.device != self.mask.device:
                source = source.select(slice(None), device=self.mask.device)
            return signals_from_prepared(source, self.mask, self.optics)
        return source

    def forward(self, source, flip=None, generator=None, ends=None):
        """(speed, logvar) at each window's last sample (B,), or, for a streaming decoder, at
        the samples ``ends`` (B, K)."""
        x = D.to_windows(self.optical(source), self.electronics, generator=generator, flip=flip)
        x = x.to(self.tcn.input_scale.device)
        return self.decoder(x) if ends is None else self.decoder(x, ends)


# ------------------------------------------------------------------------- distributed
@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: torch.device) -> Dist:
    """Join the torchrun process group when launched by torchrun (else a single process)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend)
    local = int(os.environ.get("LOCAL_RANK", "0"))
    local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
    if device.type == "cpu":
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // local_world))
    return Dist(dist.get_rank(), dist.get_world_size(), local)


def close_distributed(d: Dist) -> None:
    """Leave the process group once every rank is done. Left to interpreter exit, gloo's
    threads can outlive it and abort the process (SIGABRT, "terminate called without an
    active exception") after a run that finished."""
    if d.world <= 1:
        return
    import torch.distributed as dist

    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def _all_reduce(t: torch.Tensor, d: Dist, op: str = "sum") -> torch.Tensor:
    if d.world == 1:
        return t
    import torch.distributed as dist

    dist.all_reduce(t, op=dist.ReduceOp.MAX if op == "max" else dist.ReduceOp.SUM)
    return t


def _average_gradients(params, d: Dist, device: torch.device) -> None:
    """All-reduce (mean) the mask gradients (CPU tensors) over the processes."""
    import torch.distributed as dist

    comm = device if dist.get_backend() == "nccl" else _CPU
    for p in params:
        if p.grad is None:
            p.grad = torch.zeros_like(p)
        buf = p.grad.detach().to(comm)
        dist.all_reduce(buf)
        p.grad.copy_(buf.to(p.grad.device) / d.world)


def select_device(cfg: Config, local_rank: int = 0) -> torch.device:
    if cfg.device == "cpu":
        return torch.device("cpu")
    if cfg.device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise TrainError(f"config asks for device {cfg.device!r} but CUDA is not available")
        return torch.device(cfg.device if ":" in cfg.device else f"cuda:{local_rank}")
    if torch.cuda.is_available():
        return torch.device(f"cuda:{local_rank}")
    return torch.device("cpu")


def cpu_model() -> str:
    """The CPU's model name ("AMD EPYC", "Intel(R) Xeon(R) ..."): results differ between
    CPUs (bf16 hardware, vector widths), so run records name it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:  # not Linux
        pass
    return platform.processor() or platform.machine()


def machine_description(device: torch.device) -> str:
    s = f"{platform.system()} {cpu_model()}, {os.cpu_count()} CPU cores, torch {torch.__version__}"
    if device.type == "cuda":
        s += f", {torch.cuda.get_device_name(device)}"
    else:
        s += f", {torch.get_num_threads()} threads, no GPU"
    return s


_WALL0, _CPU0 = time.monotonic(), time.process_time()
PROC_STAT = Path("/proc/stat")
PROBE_S = 0.25  # the busy-time sample of the automatic thread choice


def other_load() -> float:
    """The 1-min load average less this process's own share of it (the fallback of
    :func:`other_busy_cores` where there is no /proc/stat).

    The kernel's average decays with a 60 s time constant, so a process that has used u
    cores for t seconds contributes about u (1 - exp(-t / 60 s)); u is this process's CPU
    time over its wall time since this module was imported.
    """
    t = max(time.monotonic() - _WALL0, 1e-3)
    own = (time.process_time() - _CPU0) / t * (1 - math.exp(-t / 60.0))
    return max(0.0, os.getloadavg()[0] - own)


def cpu_times(stat_text: str, cpus: set[int] | None = None) -> tuple[int, int, int]:
    """(busy, total, n): clock ticks summed over the ``cpuN`` lines of a /proc/stat text
    whose N is in ``cpus`` (None: all), and the number n of those CPUs.

    Columns: user nice system idle iowait irq softirq steal guest guest_nice; busy = user +
    nice + system + irq + softirq (the processes of this machine), total adds idle, iowait
    and steal (a hypervisor's); guest / guest_nice are left out (already in user / nice).
    """
    busy = total = n = 0
    for line in stat_text.splitlines():
        head, *cols = line.split()
        if not (head.startswith("cpu") and head[3:].isdigit()):
            continue
        if cpus is not None and int(head[3:]) not in cpus:
            continue
        t = [int(c) for c in cols[:8]]
        t += [0] * (8 - len(t))
        total += sum(t)
        busy += sum(t) - t[3] - t[4] - t[7]
        n += 1
    if n == 0:
        raise ValueError(f"no per-CPU lines for CPUs {sorted(cpus or [])} in the /proc/stat text")
    return busy, total, n


def busy_cores(before: tuple[int, int, int], after: tuple[int, int, int]) -> float:
    """Cores' worth of busy time between two :func:`cpu_times` samples of the same CPUs:
    n * (delta busy) / (delta total); 0 when no tick elapsed."""
    d_total = after[1] - before[1]
    if d_total <= 0:
        return 0.0
    return after[2] * (after[0] - before[0]) / d_total


def other_busy_cores(interval_s: float = PROBE_S) -> tuple[float, str]:
    """Cores kept busy by other processes now, and how that was measured.

    Samples the busy time of the CPUs this process may run on from /proc/stat over
    ``interval_s`` seconds, less this process's own CPU time over the same interval
    (``time.process_time``). Where /proc/stat does not exist (not Linux), it falls back to
    :func:`other_load`, the 1-min load average, which lags: right after a job ends it still
    reads about 1.
    """
    if not PROC_STAT.exists():
        return other_load(), "1-min load average"
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    s0, c0, w0 = cpu_times(PROC_STAT.read_text(), cpus), time.process_time(), time.monotonic()
    time.sleep(interval_s)
    s1, c1, w1 = cpu_times(PROC_STAT.read_text(), cpus), time.process_time(), time.monotonic()
    own = (c1 - c0) / max(w1 - w0, 1e-6)
    return max(0.0, busy_cores(s0, s1) - own), f"CPU busy time over {interval_s:g} s"


def auto_threads(cores: int, other_busy: float, source: str = "") -> tuple[int, str | None]:
    """The automatic intra-op thread count on ``cores`` cores of which other processes
    keep ``other_busy`` (cores' worth, >= 0) busy, and a warning (None: nothing to say).

    cores - round(other_busy), at least 1: OpenMP threads that share a core with another
    busy process wait at every parallel region, which made a step several times slower on
    these 2 cores. The warning says when fewer threads than cores were chosen or the cores
    are all busy; on one core there is no choice, hence no warning.
    """
    if cores < 1 or other_busy < 0:
        raise ValueError(f"need cores >= 1 and other_busy >= 0, got {cores}, {other_busy}")
    n = max(1, min(cores, cores - int(round(other_busy))))
    if cores == 1 or (n == cores and other_busy <= cores - 0.5):
        return n, None
    how = f" ({source})" if source else ""
    return n, (
        f"warning: other processes keep {other_busy:.1f} of {cores} cores busy{how}: "
        f"training with {n} thread(s); steps will be slower than on idle cores. Set [train] "
        "threads to override."
    )


def configure_threads(requested: int = 0, *, load: float | None = None) -> int:
    """Set torch's intra-op threads for a training process; returns the number set.

    ``requested`` > 0 is used as given. 0 (automatic): :func:`auto_threads` of the cores
    this process may run on, at most OMP_NUM_THREADS where that is set, and of the cores
    other processes keep busy (``load`` where given, else :func:`other_busy_cores`: a
    0.25 s sample of /proc/stat, the 1-min load average where there is none). On one core
    nothing is probed or printed.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    cores = max(1, int(cores or 1))
    omp = os.environ.get("OMP_NUM_THREADS", "")
    if omp.isdigit() and int(omp) > 0:  # an explicit OMP_NUM_THREADS caps the choice
        cores = min(cores, int(omp))
    if requested > 0:
        n = requested
    elif cores == 1:
        n = 1
    else:
        source = "given"
        if load is None:
            load, source = other_busy_cores()
        n, warning = auto_threads(cores, load, source)
        if warning:
            print(warning)
    torch.set_num_threads(n)
    return n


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
        _average_gradients(mask_params, dist, target.device)
    if grad_clip > 0:
        nn.utils.clip_grad_norm_(model.tcn.parameters(), grad_clip)
    opt.step()
    return loss.detach(), speed.detach()


# ----------------------------------------------------------------------------- caches
@dataclass
class SplitData:
    """A split's windows as the training loop reads them (this process's shard)."""

    windows: D.Windows
    prepared: D.PreparedSet | None  # learned masks: mask-independent views
    optical: torch.Tensor | None  # fixed masks: (N, T, 4) optical signals

    def __len__(self) -> int:
        return len(self.windows)

    def source(self, idx) -> PreparedViews | torch.Tensor:
        """The simulator's input for windows idx (on the CPU, like the simulator)."""
        if self.prepared is not None:
            return self.prepared.views(idx)
        return self.optical[torch.as_tensor(idx, dtype=torch.long)]


def shard(w: D.Windows, rank: int, world: int) -> D.Windows:
    if world == 1:
        return w
    return w.select(np.arange(rank, len(w), world))


def make_split_data(
    windows: D.Windows,
    mask: Mask,
    cfg: Config,
    prepared: D.PreparedSet | None = None,
    desc: str = "",
    progress: bool = True,
) -> SplitData:
    """Cache a split for a mask: prepared views if it is learned, optical signals if fixed."""
    if prepared is None:
        prepared = D.prepare_windows(windows, mask, cfg, desc=desc, progress=progress)
    if mask_is_learned(mask):
        return SplitData(windows, prepared, None)
    return SplitData(windows, None, D.optical_signals(prepared, mask, cfg))


# --------------------------------------------------------------------------- evaluation
def seeded_generator(seed: int, device: torch.device) -> torch.Generator:
    """A torch generator seeded ``seed`` (on a CUDA device, else the CPU)."""
    g = torch.Generator(device=device if device.type == "cuda" else "cpu")
    g.manual_seed(seed)
    return g


def predict_split(
    model: CodesignModel, sd: SplitData, device, *, seed: int, batch: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """(speed, logvar) for every window of a split, with seeded electronics noise."""
    was = model.training
    model.eval()
    g = seeded_generator(seed, _CPU)
    sp, lv = [], []
    with torch.no_grad():
        for i0 in range(0, len(sd), batch):
            idx = torch.arange(i0, min(len(sd), i0 + batch))
            s, v = model(sd.source(idx), None, g)
            sp.append(s.double().cpu())
            lv.append(v.double().cpu())
    model.train(was)
    return torch.cat(sp).numpy(), torch.cat(lv).numpy()


def error_stats(pred: np.ndarray, target: np.ndarray) -> dict:
    e = np.asarray(pred, np.float64) - np.asarray(target, np.float64)
    return {
        "rmse_m_s": float(np.sqrt(np.mean(e**2))),
        "mae_m_s": float(np.mean(np.abs(e))),
        "n": int(e.size),
    }


def evaluate(model: CodesignModel, sd: SplitData, device, d: Dist, seed: int) -> dict:
    """RMSE / MAE over a split, summed over all processes."""
    pred, _ = predict_split(model, sd, device, seed=derive_seed(seed, d.rank, "eval"))
    e = pred - sd.windows.target.numpy()
    acc = torch.tensor([float(np.sum(e**2)), float(np.sum(np.abs(e))), float(e.size)])
    acc = _all_reduce(acc.double(), d)
    n = max(acc[2].item(), 1.0)
    return {
        "rmse_m_s": math.sqrt(acc[0].item() / n),
        "mae_m_s": acc[1].item() / n,
        "n": int(n),
    }


# ------------------------------------------------------------------------- checkpoints
def _mask_values(mask: Mask) -> dict:
    if mask.kind == "freeform":
        px = mask.pixels.detach()
        return {"xi0": float("nan"), "sigma": float("nan"), "alpha": float(px.mean())}
    return {
        "xi0": float(mask.xi0.detach()),
        "sigma": float(mask.sigma.detach()),
        "alpha": float(mask.alpha.detach()),
    }


def save_checkpoint(path: Path, state: dict) -> None:
    import io

    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


class CheckpointError(TrainError, ValueError):
    """A checkpoint file that is missing, truncated, not a torch file or not one of ours."""


CHECKPOINT_KEYS = ("model", "mask", "step", "config")
"""Entries every training checkpoint holds (:func:`train` writes more)."""


def checkpoint_from_bytes(data: bytes, source: str | Path) -> dict:
    """A training checkpoint from a file's bytes (``weights_only=True``: tensors and plain
    values only, nothing executed); ``source`` names the file in errors."""
    import io

    try:
        ckpt = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, ... here
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise CheckpointError(
            f"{str(source)!r} is not a readable checkpoint ({len(data)} bytes; truncated, "
            f"corrupted or not a torch file): {type(e).__name__}: {first[:200]}"
        ) from e
    if not isinstance(ckpt, dict) or any(k not in ckpt for k in CHECKPOINT_KEYS):
        keys = sorted(ckpt)[:8] if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(
            f"{str(source)!r} is not a training checkpoint: expected the entries "
            f"{list(CHECKPOINT_KEYS)}, got {keys}"
        )
    return ckpt


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint written by :func:`train`; :class:`CheckpointError` names the file
    when it is missing or not a readable training checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {str(path)!r}")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {str(path)!r}: {e}") from e
    return checkpoint_from_bytes(data, path)


def _rng_state(device: torch.device) -> dict:
    st = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        st["cuda"] = torch.cuda.get_rng_state(device)
    return st


# ------------------------------------------------------------------------------ train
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


def restores_torch_threads(fn):
    """Run ``fn`` and put torch's intra-op thread count back afterwards: training picks its
    own (:func:`configure_threads`), which must not leak into the caller's process."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        before = torch.get_num_threads()
        try:
            return fn(*args, **kwargs)
        finally:
            torch.set_num_threads(before)

    return wrapper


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

    ``out_dir`` is locked (:func:`optics.io.lock_output_dir`) while the run trains; the wall
    time in ``metrics.json`` adds up every invocation of an interrupted run (the checkpoint
    stores the time spent so far).
    """
    out = Path(out_dir)
    t_start = time.time()
    ckpt = None
    if stop_after_steps is not None and stop_after_steps < 1:
        raise TrainError(f"stop after {stop_after_steps} steps: must be >= 1")
    if resume:
        if is_finished(out):
            raise TrainError(f"{out} is a finished run ({METRICS_FILE}): nothing to resume")
        ckpt = load_checkpoint(out / CHECKPOINT)
        stored = loads_config(ckpt["config"], f"{out / CHECKPOINT}:config")
        cfg = stored
        t_start -= float(ckpt.get("wall_s", 0.0))  # wall time of the earlier invocations
        if stop_after_steps is not None and stop_after_steps <= int(ckpt["step"]):
            raise TrainError(
                f"stop after {stop_after_steps} steps: the run in {out} is already at step "
                f"{int(ckpt['step'])}"
            )
    else:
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
        cfg = cfg.resolved()
    device = select_device(cfg)
    d = init_distributed(device)
    if d.world == 1 and device.type == "cpu":
        configure_threads(cfg.train.threads)
    if d.world > 1:
        device = select_device(cfg, d.local_rank)
        if dataset is not None or prepared is not None:
            raise TrainError("shared datasets are for single-process runs only")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if d.main:
        out.mkdir(parents=True, exist_ok=True)

    # ---- data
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
    learned = mask_is_learned(mask)
    splits: dict[str, SplitData] = {}
    for s in D.SPLITS:
        w = shard(ds.windows[s], d.rank, d.world)
        pre = None if prepared is None else prepared.get(s)
        splits[s] = make_split_data(w, mask, cfg, pre, desc=f"prepare {s}", progress=progress)
    train_sd = splits["train"]
    if len(train_sd) < 1:
        raise TrainError("no training windows on this process")

    # ---- model
    tr = cfg.train
    input_scale, speed_scale = tr.input_scale, tr.speed_scale
    x0 = None
    streaming = cfg.decoder == "streaming" and ckpt is None  # its feature norm needs x0
    if input_scale == 0 or speed_scale == 0 or streaming:
        n0 = min(len(train_sd), 64)
        with torch.no_grad():
            opt0 = train_sd.source(torch.arange(n0))
            opt0 = signals_from_prepared(opt0, mask, cfg.optics) if learned else opt0
            x0 = D.to_windows(opt0, cfg.electronics, generator=seeded_generator(cfg.seed, _CPU))
        stats = torch.tensor(
            [float(x0.double().pow(2).mean()), float(train_sd.windows.target.abs().max())],
            dtype=torch.float64,
        )
        var = _all_reduce(stats[:1].clone(), d) / d.world
        top = _all_reduce(stats[1:].clone(), d, "max")
        if input_scale == 0:
            input_scale = 1.0 / max(math.sqrt(float(var)), 1e-9)
        if speed_scale == 0:
            speed_scale = max(float(top), 1e-3)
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
    if tr.compile:
        model.decoder = torch.compile(model.decoder)
    mask_params = [p for p in model.mask.parameters() if p.requires_grad]
    decoder_lr, mask_lr = tr.lr, tr.mask_lr
    ends = None  # the samples of a window where the loss is taken (None: the last only)
    if cfg.decoder == "streaming":
        decoder_lr = cfg.streaming.lr or tr.lr
        mask_lr = cfg.streaming.mask_lr or tr.mask_lr
        span = cfg.data.target_span_samples
        e = cfg.streaming.supervision_ends(cfg.data.window_samples, span)
        ends = e if len(e) > 1 else None
    groups = [
        {"params": list(model.tcn.parameters()), "lr": decoder_lr, "weight_decay": tr.weight_decay}
    ]
    if mask_params:
        groups.append({"params": mask_params, "lr": mask_lr, "weight_decay": 0.0})
    opt = torch.optim.Adam(groups)
    if ckpt is not None:
        opt.load_state_dict(ckpt["optimizer"])
    base_lrs = [decoder_lr, mask_lr][: len(groups)]

    n_local = len(train_sd)
    if d.world > 1:  # every process takes the same number of steps: the smallest shard's
        n_local = -int(_all_reduce(torch.tensor([-float(n_local)]), d, "max").item())
    spe = max(1, math.ceil(n_local / tr.batch_size))
    total = tr.epochs * spe
    step = int(ckpt["step"]) if ckpt is not None else 0
    if ckpt is not None and int(ckpt.get("world_size", 1)) != d.world:
        raise TrainError(
            f"{out}: checkpoint was written by {ckpt.get('world_size')} process(es); resume "
            f"with the same number (got {d.world})"
        )
    if ckpt is not None and "rng" in ckpt:
        torch.set_rng_state(ckpt["rng"]["torch"])
    if d.main:
        if not resume:
            write_config(out, cfg)
            write_split(out, ds.split_json())
        print(describe_decoder(model.tcn))
        print(
            f"mask: {mask.kind}, {'learned' if learned else 'fixed'}; data: "
            f"{len(ds.windows['train'])} train / {len(ds.windows['val'])} val / "
            f"{len(ds.windows['test'])} test windows; {total} steps ({tr.epochs} epochs x "
            f"{spe}); device {device}, {d.world} process(es)"
        )
    log = RunLog(out, step, d.main)

    def checkpoint(final: bool = False) -> None:
        if not d.main:
            return
        state = {
            "format": 1,
            "step": step,
            "epoch": step // spe,
            "total_steps": total,
            "world_size": d.world,
            "model": model.tcn.state_dict(),
            "mask": model.mask.state_dict(),
            "optimizer": opt.state_dict(),
            "rng": _rng_state(device),
            "config": cfg.dumps(),
            "split": ds.split_json(),
            "wall_s": time.time() - t_start,
        }
        save_checkpoint(out / CHECKPOINT, state)
        if tr.keep_checkpoints and not final:
            save_checkpoint(out / kept_checkpoint_name(step), state)
        write_masks(out, model.mask.to_params())

    pbar = tqdm(
        total=total, initial=step, desc=f"train {cfg.name}", disable=not (progress and d.main)
    )
    model.train()
    end = total if stop_after_steps is None else min(total, stop_after_steps)
    try:
        while step < end:
            epoch, k = divmod(step, spe)
            perm = torch.randperm(
                len(train_sd),
                generator=seeded_generator(derive_seed(cfg.seed, d.rank, epoch, "perm"), _CPU),
            )
            idx = perm[k * tr.batch_size : (k + 1) * tr.batch_size]
            if len(idx) == 0:
                idx = perm[: tr.batch_size]
            g_cpu = seeded_generator(derive_seed(cfg.seed, d.rank, step, "flip"), _CPU)
            g_noise = seeded_generator(derive_seed(cfg.seed, d.rank, step, "noise"), _CPU)
            torch.manual_seed(derive_seed(cfg.seed, d.rank, step, "dropout"))
            flip = D.reversal_flags(len(idx), cfg.data.reverse_prob, g_cpu)
            if ends is None:
                target = D.targets(train_sd.windows, idx, flip).to(device)
            else:
                target = D.targets_at(train_sd.windows, idx, ends, span, flip).to(device)
            fac = _lr_factor(step, total, tr.lr_decay)
            for gi, grp in enumerate(opt.param_groups):
                grp["lr"] = base_lrs[gi] * fac
            loss, speed = training_step(
                model,
                opt,
                train_sd.source(idx),
                flip,
                g_noise,
                target,
                nll=not (tr.loss == "mse" or step < tr.mse_warmup_steps),
                grad_clip=tr.grad_clip,
                mask_params=mask_params,
                dist=d,
                ends=ends,
            )
            step += 1
            if ends is not None:  # the logged error is the last sample's, as evaluated
                speed, target = speed[:, -1], target[:, -1]
            rmse = float(torch.sqrt(((speed - target) ** 2).mean()))
            pbar.update(1)
            pbar.set_postfix(loss=f"{loss.item():.4f}", rmse=f"{rmse:.4f}")
            row = None
            if step % tr.log_every == 0 or step % spe == 0 or step == end:
                row = dict(
                    step=step,
                    epoch=epoch,
                    loss=loss.item(),
                    rmse=rmse,
                    lr=opt.param_groups[0]["lr"],
                    mask_lr=opt.param_groups[1]["lr"] if len(groups) > 1 else "",
                    elapsed_s=round(time.time() - t_start, 2),
                    **_mask_values(model.mask),
                )
            if step % spe == 0:  # end of an epoch: validation
                vm = evaluate(model, splits["val"], device, d, cfg.seed)
                row.update(val_rmse=vm["rmse_m_s"], val_mae=vm["mae_m_s"])
            if row is not None:
                log.row(**row)
            if step % tr.checkpoint_every == 0 and step < total:
                checkpoint()
    except KeyboardInterrupt:
        checkpoint()
        log.close()
        pbar.close()
        raise
    pbar.close()
    checkpoint(final=step >= total)
    metrics = {}
    if step >= total:
        metrics = _finish(cfg, out, model, splits, device, d, ds, step, t_start, evaluate_test)
    log.close()
    close_distributed(d)
    return TrainResult(out, metrics, model, step, d.main)


def _fingerprint(model: nn.Module) -> str:
    import hashlib

    h = hashlib.sha256()
    for _, p in sorted(model.state_dict().items()):
        h.update(p.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def _finish(cfg, out, model, splits, device, d: Dist, ds, step, t_start, evaluate_test):
    metrics: dict = {
        "config": cfg.name,
        "mask_kind": model.mask.kind,
        "mask_learned": mask_is_learned(model.mask),
        "mask": {k: v for k, v in _mask_values(model.mask).items() if not math.isnan(v)},
        "steps": step,
        "train_windows": len(ds.windows["train"]),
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
        import torch.distributed as dist

        fps: list = [None] * d.world
        dist.all_gather_object(fps, _fingerprint(model))
        metrics["ddp"] = {"rank_fingerprints": fps, "in_sync": len(set(fps)) == 1}
    metrics["wall_s"] = round(time.time() - t_start, 2)
    if d.main:
        write_metrics(out, metrics)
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
