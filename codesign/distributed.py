"""Training under ``torchrun --nproc_per_node=N``: the process group, each process's shard of
the windows, and the sums, maxima and gradient means across the processes (gloo on CPU,
nccl on CUDA). A single process (no torchrun) is ``Dist()``, and every helper is then a
no-op."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from . import data as D

_CPU = torch.device("cpu")


@dataclass(frozen=True)
class Dist:
    """This process's place in the launch: rank, number of processes, rank on its machine."""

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


def all_reduce(t: torch.Tensor, d: Dist, op: str = "sum") -> torch.Tensor:
    """``t`` summed (``op="max"``: its maximum) over the processes, in place."""
    if d.world == 1:
        return t
    import torch.distributed as dist

    dist.all_reduce(t, op=dist.ReduceOp.MAX if op == "max" else dist.ReduceOp.SUM)
    return t


def average_gradients(params, d: Dist, device: torch.device) -> None:
    """All-reduce (mean) the mask gradients (CPU tensors) over the processes."""
    import torch.distributed as dist

    comm = device if dist.get_backend() == "nccl" else _CPU
    for p in params:
        if p.grad is None:
            p.grad = torch.zeros_like(p)
        buf = p.grad.detach().to(comm)
        dist.all_reduce(buf)
        p.grad.copy_(buf.to(p.grad.device) / d.world)


def shard(w: D.Windows, rank: int, world: int) -> D.Windows:
    """The windows ``rank::world`` of a split: the ones this process trains on."""
    if world == 1:
        return w
    return w.select(np.arange(rank, len(w), world))


def _fingerprint(model: nn.Module) -> str:
    import hashlib

    h = hashlib.sha256()
    for _, p in sorted(model.state_dict().items()):
        h.update(p.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def rank_fingerprints(model: nn.Module, d: Dist) -> list[str]:
    """Every process's hash of ``model``'s weights, in rank order: all equal when the
    processes ended in sync."""
    import torch.distributed as dist

    fps: list = [None] * d.world
    dist.all_gather_object(fps, _fingerprint(model))
    return fps
