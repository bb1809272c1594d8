"""The intra-op thread count of a training process: the automatic choice leaves the cores
that other processes keep busy alone (their busy time sampled from /proc/stat, the 1-min
load average where there is none), and :func:`restores_torch_threads` keeps the choice from
leaking into the caller's process."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import torch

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
