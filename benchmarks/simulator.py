"""Simulator throughput: fast path vs reference path on the same batch of 1 s windows.

Prints detector-samples per second for each path and their ratio, the cost of a backward pass
to the mask parameters, and simulated windows/s next to TCN training steps/s at batch 32.

    .venv/bin/python benchmarks/simulator.py [--windows 8] [--ref-windows 1] [--repeat 5]
        [--device cuda]
"""

from __future__ import annotations

import argparse
import math
import platform
import time
from dataclasses import replace

import torch

from optics import Mask, SensorGeometry
from optics.simulator import (
    Electronics,
    Illumination,
    OpticsSettings,
    prepare,
    signals_from_prepared,
    simulate,
)
from optics.textures import builtin_texture


def windows(n: int, geometry: SensorGeometry, seed: int = 0, samples: int = 1000) -> torch.Tensor:
    """n windows of ``samples`` at 1 kHz (one second by default): varied speed, yaw rate and
    height."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(samples, dtype=torch.float64) / 1000
    out = []
    for _ in range(n):
        v = 0.05 + 0.35 * torch.rand((), generator=g, dtype=torch.float64)
        w = (torch.rand((), generator=g, dtype=torch.float64) - 0.5) * 1.0
        yaw = w * t
        x = torch.cumsum(v * torch.cos(yaw), 0) / 1000
        y = torch.cumsum(v * torch.sin(yaw), 0) / 1000
        h = geometry.h_nom_m * (1 + 0.05 * torch.sin(2 * torch.pi * 7 * t))
        out.append(torch.stack([t, x, y, yaw, h], dim=-1))
    return torch.stack(out)


def _sync() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def timed(fn, repeat: int = 3) -> float:
    """Best of ``repeat`` runs after a warm-up (caches, allocator), s: shared cores make
    single runs vary by 2x, and the minimum is the run least disturbed."""
    fn()
    best = math.inf
    for _ in range(repeat):
        _sync()
        t0 = time.perf_counter()
        fn()
        _sync()
        best = min(best, time.perf_counter() - t0)
    return best


def timed_pair(fa, fb, repeat: int) -> tuple[float, float, list[float]]:
    """Best times of fa and fb run alternately (after a warm-up of each), and the ratio
    t_b / t_a of every alternate pair: the host's load drifts over a minute, so a ratio of
    runs taken back to back is the fair one, and their spread shows the noise."""
    fa()
    fb()
    ta, tb, ratios = [], [], []
    for _ in range(repeat):
        pair = []
        for fn in (fa, fb):
            _sync()
            t0 = time.perf_counter()
            fn()
            _sync()
            pair.append(time.perf_counter() - t0)
        ta.append(pair[0])
        tb.append(pair[1])
        ratios.append(pair[1] / pair[0])
    return min(ta), min(tb), ratios


def _spread(r: list[float]) -> str:
    return f"min {r[0]:.1f}x, median {r[len(r) // 2]:.1f}x, max {r[-1]:.1f}x ({len(r)} pairs)"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--windows", type=int, default=8, help="windows for the fast path")
    ap.add_argument("--ref-windows", type=int, default=1, help="windows for the reference")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--repeat", type=int, default=5, help="alternate timed pairs per path")
    ap.add_argument("--device", default="cpu", help="torch device for mask, poses and TCN")
    ap.add_argument("--samples", type=int, default=1000, help="samples per window (1 kHz)")
    args = ap.parse_args(argv)
    dev = torch.device(args.device)
    torch.set_num_threads(args.threads)
    geo = SensorGeometry()
    tex = builtin_texture("gravel")
    mask = Mask().to(dev)
    el = Electronics()
    opt = OpticsSettings()
    pf = windows(args.windows, geo, samples=args.samples).to(dev)
    pr = pf[: args.ref_windows]

    n_f, n_r = pf.shape[0], pr.shape[0]
    t_fast, t_ref, r_fwd = timed_pair(
        lambda: simulate(pf, tex, mask, geo, optics=opt, electronics=el),
        lambda: simulate(pr, tex, mask, geo, optics=opt, electronics=el, path="reference"),
        args.repeat,
    )
    fast_sps = n_f * pf.shape[1] * 4 / t_fast
    ref_sps = n_r * pr.shape[1] * 4 / t_ref

    def fwd_bwd(path, p):
        mask.zero_grad()
        r = simulate(p, tex, mask, geo, optics=opt, electronics=el, path=path)
        (r.s_cos.pow(2).mean() + r.s_sin.pow(2).mean()).backward()

    tb_fast, tb_ref, r_bwd = timed_pair(
        lambda: fwd_bwd("fast", pf), lambda: fwd_bwd("reference", pr), args.repeat
    )
    # per window: the paths may run different numbers of windows
    r_fwd = sorted(r * n_f / n_r for r in r_fwd)
    r_bwd = sorted(r * n_f / n_r for r in r_bwd)
    prep = prepare(pf, tex, mask, geo, opt)
    t_prep = timed(lambda: prepare(pf, tex, mask, geo, opt))

    def cached_step():
        mask.zero_grad()
        signals_from_prepared(prep, mask, opt).pow(2).mean().backward()

    t_cached = timed(cached_step, 3)

    # TCN training step at batch 32 (codesign's decoder when available, else skipped)
    tcn_line = "TCN: codesign.tcn not importable"
    try:
        from codesign.tcn import TCN

        net = TCN().to(dev)
        optim = torch.optim.Adam(net.parameters(), 1e-4)
        xb = torch.randn(32, 2, 1000, device=dev)

        def tcn_step():
            optim.zero_grad()
            out = net(xb)
            speed = out[0] if isinstance(out, tuple) else out[:, 0]
            speed.pow(2).mean().backward()
            optim.step()

        t_tcn = timed(tcn_step, 2)
        tcn_line = (
            f"TCN training step, batch 32: {1 / t_tcn:.2f} steps/s ({32 / t_tcn:.1f} windows/s)"
        )
    except ImportError:
        pass

    print(
        f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} "
        f"threads, torch {torch.__version__}, device {dev}"
        + (f" ({torch.cuda.get_device_name(dev)})" if dev.type == "cuda" else "")
    )
    print(
        f"fast path      : {fast_sps:12.0f} detector-samples/s  "
        f"({pf.shape[0] / t_fast:.2f} windows/s)"
    )
    print(
        f"reference path : {ref_sps:12.0f} detector-samples/s  "
        f"({pr.shape[0] / t_ref:.3f} windows/s)"
    )
    print(
        f"ratio fast/reference (forward): {fast_sps / ref_sps:.1f}x best/best; "
        f"alternate pairs {_spread(r_fwd)}"
    )
    print(
        f"forward+backward per window: fast {tb_fast / n_f * 1e3:.1f} ms, "
        f"reference {tb_ref / n_r * 1e3:.1f} ms, "
        f"ratio {tb_ref / n_r / (tb_fast / n_f):.1f}x best/best; alternate pairs {_spread(r_bwd)}"
    )
    print(
        f"fast path split: prepare (texture, no grad) {t_prep / pf.shape[0] * 1e3:.1f} ms/window, "
        f"mask part fwd+bwd on prepared views {t_cached / pf.shape[0] * 1e3:.2f} ms/window"
    )
    print(
        f"simulated windows/s (fast, fwd+bwd): {pf.shape[0] / tb_fast:.2f}; "
        f"with prepared views cached: {pf.shape[0] / t_cached:.1f}"
    )
    print(tcn_line)

    # the housing terms (crosstalk through neighbours' films, shadowed sky): the same windows
    opt_h = replace(opt, crosstalk=1.0)
    sky = Illumination(shadow_half_side_m=0.045)
    prep_h = prepare(pf, tex, mask, geo, opt_h, sky)
    t_prep_h = timed(lambda: prepare(pf, tex, mask, geo, opt_h, sky))

    def cached_step_h():
        mask.zero_grad()
        signals_from_prepared(prep_h, mask, opt_h).pow(2).mean().backward()

    t_cached_h = timed(cached_step_h, 3)
    print(
        f"with crosstalk + shadowed sky: prepare {t_prep_h / pf.shape[0] * 1e3:.1f} ms/window "
        f"({t_prep_h / t_prep:.1f}x), cached mask part {t_cached_h / pf.shape[0] * 1e3:.2f} "
        f"ms/window ({t_cached_h / t_cached:.1f}x), cached views "
        f"{prep_h.nbytes / prep.nbytes:.1f}x the bytes "
        f"({prep_h.nbytes / pf.shape[0] / 2**20:.1f} MiB/window)"
    )


if __name__ == "__main__":
    main()
