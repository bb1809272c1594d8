"""Training throughput: one full co-design training step, today's path against the default one.

A step is what ``codesign.train.train`` runs (``codesign.train.training_step``): the
simulator's mask part on cached prepared views (learned Gabor masks, gradients reach them),
the electronics and reversal augmentation, the paper's TCN (184K parameters, dropout 0.1)
at batch 32 on 1000-sample windows, the Gaussian NLL, backward, gradient clipping and Adam.

* ``fp32 path``: the code before this benchmark: float32 TCN, ``torch.nn.Dropout``,
  torch's default threads (all cores);
* ``default path``: today's ``[train]`` defaults: ``precision = "auto"`` (bfloat16
  autocast of the residual blocks where the CPU has bf16 hardware, AMX or AVX512-BF16,
  else float32), the TCN's cheap-mask :class:`codesign.tcn.Dropout`, ``threads = 0``
  (automatic, from the load).

The two run alternately, ``--steps`` steps per timing, ``--pairs`` pairs after a warm-up:
the host is shared, its load drifts, and the ratio of two timings taken back to back is the
fair comparison; the spread of those ratios shows the noise. ``--levers`` times each lever
alone against the fp32 path the same way; ``--compile`` adds ``torch.compile`` (and prints
its compilation time). The last line is ``speed-up: N.NNx`` (median pair ratio).

    PYTHONPATH=. .venv/bin/python benchmarks/train.py [--pairs 6] [--steps 2] [--levers]
        [--compile]
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics
import time
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from codesign import data as D
from codesign.config import load_config
from codesign.model import CodesignModel, build_mask
from codesign.splits import make_split_data
from codesign.tcn import TCN, Dropout, TCNSettings
from codesign.threads import configure_threads
from codesign.train import training_step


@dataclass
class StepPath:
    """One way to run the step: its own model copy, optimiser and thread count."""

    name: str
    model: CodesignModel
    opt: torch.optim.Optimizer
    threads: int
    step: int = 0


class Conv1dAs2d(nn.Module):
    """A Conv1d's weights applied as a (1, k) conv2d to (B, C, 1, T) tensors (layout lever)."""

    def __init__(self, conv: nn.Conv1d):
        super().__init__()
        self.conv = conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = self.conv
        w = c.weight.unsqueeze(2)
        return F.conv2d(x, w, c.bias, padding=(0, c.padding[0]), dilation=(1, c.dilation[0]))


def make_path(
    name,
    base: CodesignModel,
    cfg,
    *,
    precision="fp32",
    torch_dropout=False,
    threads=None,
    pool_mean=False,
    no_norm=False,
    compile_=False,
    channels_last=False,
) -> StepPath:
    m = copy.deepcopy(base)
    m.tcn.precision = precision
    for mod in list(m.tcn.modules()):
        for k, child in list(mod.named_children()):
            if torch_dropout and isinstance(child, Dropout):
                setattr(mod, k, nn.Dropout(child.p))  # the old path: a Bernoulli draw
            if no_norm and isinstance(child, nn.GroupNorm):
                setattr(mod, k, nn.Identity())  # lever cost only: not the paper's model
    if channels_last:  # lever: the blocks on (B, C, 1, T) channels-last tensors, bf16
        tcn = m.tcn
        for mod in list(tcn.blocks.modules()):
            for k, child in list(mod.named_children()):
                if isinstance(child, nn.Conv1d):
                    setattr(mod, k, Conv1dAs2d(child))

        def features(x):
            x4 = (x.to(torch.float32) * tcn.input_scale)[:, :, None, :]
            x4 = x4.contiguous(memory_format=torch.channels_last)
            with torch.autocast(x.device.type, dtype=torch.bfloat16):
                return tcn.blocks(x4)[:, :, 0, :].float()

        tcn.features = features
    if pool_mean:
        m.tcn.pool.forward = lambda x: (x.mean(-1), None)  # lever cost only
    if compile_:
        m.decoder = torch.compile(m.tcn)
    params = [{"params": list(m.tcn.parameters()), "lr": cfg.train.lr}]
    params.append(
        {"params": [p for p in m.mask.parameters() if p.requires_grad], "lr": cfg.train.mask_lr}
    )
    n = threads if threads is not None else (os.cpu_count() or 1)
    return StepPath(name, m, torch.optim.Adam(params), n)


def run_steps(p: StepPath, sd, cfg, n: int) -> float:
    """n training steps of path p (each a fresh batch of 32 with seeded noise), seconds."""
    torch.set_num_threads(p.threads)
    t0 = time.perf_counter()
    bs = cfg.train.batch_size
    for _ in range(n):
        g = torch.Generator().manual_seed(p.step)
        idx = torch.randperm(len(sd), generator=g)[:bs]
        flip = D.reversal_flags(len(idx), cfg.data.reverse_prob, g)
        target = D.targets(sd.windows, idx, flip)
        torch.manual_seed(p.step)
        training_step(
            p.model, p.opt, sd.source(idx), flip, g, target, nll=True, grad_clip=cfg.train.grad_clip
        )
        p.step += 1
    return time.perf_counter() - t0


def alternate(a: StepPath, b: StepPath, sd, cfg, pairs: int, steps: int, warmup: int = 1):
    """Times of a and b run alternately; returns (a s/step list, b s/step list, ratios)."""
    for _ in range(warmup):
        run_steps(a, sd, cfg, 1)
        run_steps(b, sd, cfg, 1)
    ta, tb = [], []
    for i in range(pairs):
        order = (a, b) if i % 2 == 0 else (b, a)  # neither always runs first
        t = {p.name: run_steps(p, sd, cfg, steps) / steps for p in order}
        ta.append(t[a.name])
        tb.append(t[b.name])
    return ta, tb, sorted(x / y for x, y in zip(ta, tb))


def spread(r: list[float]) -> str:
    return f"median {statistics.median(r):.2f}x, min {r[0]:.2f}x, max {r[-1]:.2f}x ({len(r)} pairs)"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pairs", type=int, default=6, help="alternate timed pairs")
    ap.add_argument("--steps", type=int, default=2, help="training steps per timing")
    ap.add_argument("--levers", action="store_true", help="time each lever alone too")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile")
    ap.add_argument("--batch-size", type=int, default=32, help="windows per step")
    ap.add_argument("--windows", type=int, default=32, help="training windows prepared")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    cfg = load_config("quick")
    cfg = cfg.replace(tcn=TCNSettings()).with_section("train", batch_size=args.batch_size)
    cfg = cfg.resolved().with_section(
        "data", n_trajectories=3, n_train_windows=args.windows, n_val_windows=4, n_test_windows=4
    )
    t0 = time.perf_counter()
    ds = D.build_dataset(cfg)
    mask = build_mask(cfg)
    sd = make_split_data(ds.windows["train"], mask, cfg, desc="prepare")
    t_prep = time.perf_counter() - t0
    torch.manual_seed(0)
    base = CodesignModel(TCN(cfg.tcn, input_scale=50.0, speed_scale=0.4), mask, cfg)
    auto = configure_threads(cfg.train.threads)
    old = make_path("fp32 path", base, cfg, torch_dropout=True)
    new = make_path("default path", base, cfg, precision=cfg.train.precision, threads=auto)

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}; load average {load0[0]:.1f} / {load0[1]:.1f} / "
        f"{load0[2]:.1f} (1 / 5 / 15 min) at start"
    )
    print(
        f"{base.tcn.num_parameters():,}-parameter TCN, batch {cfg.train.batch_size}, "
        f"{cfg.data.window_samples}-sample windows, learned {mask.kind} mask "
        f"({len(sd)} windows prepared in {t_prep:.0f} s); default path: precision "
        f"{cfg.train.precision}, {auto} thread(s); fp32 path: {old.threads} thread(s)"
    )
    if args.levers:
        ref = make_path("fp32 path, automatic threads", base, cfg, torch_dropout=True, threads=auto)
        levers = [
            ("cheap dropout mask", ref, dict(threads=auto)),
            ("bf16 autocast", ref, dict(torch_dropout=True, precision="bf16", threads=auto)),
            (
                "bf16, channels-last",
                ref,
                dict(torch_dropout=True, precision="bf16", channels_last=True, threads=auto),
            ),
            ("bf16 + cheap dropout", ref, dict(precision="bf16", threads=auto)),
            (
                "channels-last vs bf16",
                make_path("bf16 + cheap dropout", base, cfg, precision="bf16", threads=auto),
                dict(precision="bf16", channels_last=True, threads=auto),
            ),
            ("no GroupNorm (cost)", ref, dict(torch_dropout=True, no_norm=True, threads=auto)),
            ("mean pooling (cost)", ref, dict(torch_dropout=True, pool_mean=True, threads=auto)),
            (f"threads {auto} (auto)", old, dict(torch_dropout=True, threads=auto)),
        ]
        n = max(2, args.pairs // 2)
        print(
            f"levers, each against a reference path ({n} pairs of {args.steps} steps; ratio = "
            f"reference time / lever time); reference: fp32 path at {auto} thread(s), for the "
            f"threads lever the fp32 path at {old.threads}:"
        )
        for name, r0, kw in levers:
            lev = make_path(name, base, cfg, **kw)
            ta, tb, r = alternate(r0, lev, sd, cfg, n, args.steps)
            print(
                f"  {name:22s} {statistics.median(tb):6.3f} s/step vs "
                f"{statistics.median(ta):6.3f}: {spread(r)}",
                flush=True,
            )
    if args.compile:
        comp = make_path(
            "compiled default",
            base,
            cfg,
            precision=cfg.train.precision,
            threads=auto,
            compile_=True,
        )
        t0 = time.perf_counter()
        run_steps(comp, sd, cfg, 2)  # compiles forward and backward
        t_comp = time.perf_counter() - t0
        ta, tb, r = alternate(new, comp, sd, cfg, max(2, args.pairs // 2), args.steps)
        print(
            f"torch.compile of the default path: first 2 steps {t_comp:.0f} s (compilation); "
            f"then {statistics.median(tb):.3f} s/step vs {statistics.median(ta):.3f} "
            f"uncompiled: {spread(r)}"
        )
    ta, tb, r = alternate(old, new, sd, cfg, args.pairs, args.steps)
    load1 = os.getloadavg()
    print(f"fp32 path    : {1 / statistics.median(ta):.2f} steps/s (median of {args.pairs})")
    print(f"default path : {1 / statistics.median(tb):.2f} steps/s")
    print(f"pair ratios fp32 time / default time: {spread(r)}; load average at end {load1[0]:.1f}")
    print(f"speed-up: {statistics.median(r):.2f}x")


if __name__ == "__main__":
    main()
