"""Summaries and paired confidence intervals for comparing trained variants.

Two sources of spread, two intervals (both 95 % by default, both for a difference A - B):

* over seeds -- :func:`paired_t_ci`: the per-seed differences d_s = A_s - B_s of a metric,
  mean +- t_{n-1, (1+level)/2} * sd(d) / sqrt(n) (Student t with n - 1 degrees of freedom).
  It covers training variability (initialisation, batching, noise) but with 2-3 seeds it is
  wide.
* over test windows -- :func:`paired_bootstrap_rmse_ci`: the same held-out windows seen by
  both variants; the windows are resampled with replacement (the same indices for A and B,
  and for every seed), and the statistic is the mean over seeds of RMSE(A) - RMSE(B). It
  covers the finite test set, not training variability. :func:`paired_delta_rmse_ci` is
  its first-order closed form (delta method), used to check it.

A difference is called significant only when its interval excludes zero.

A ratio A / B of RMSEs (the streaming decoder against the TCN) gets the same two intervals:
:func:`t_ci` of the per-seed ratios and :func:`paired_bootstrap_rmse_ratio_ci` over the
windows; :func:`ratio_verdict` says whether it is within a limit (e.g. 1.10) by both.
One model's RMSE alone (a learning curve's run) gets :func:`bootstrap_rmse_ci`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MeanStd:
    """Mean and sample standard deviation (ddof 1; NaN for a single value) of n values."""

    mean: float
    std: float
    n: int

    def format(self, digits: int = 4) -> str:
        if self.n < 2:
            return f"{self.mean:.{digits}f}"
        return f"{self.mean:.{digits}f} ± {self.std:.{digits}f}"


@dataclass(frozen=True)
class Interval:
    """A difference A - B with its confidence interval [lo, hi].

    Attributes:
        estimate: the point estimate of the difference.
        lo, hi: interval bounds (same units).
        level: coverage probability, in (0, 1).
        n: number of paired units (seeds or windows).
        method: how the interval was computed (written into table captions).
    """

    estimate: float
    lo: float
    hi: float
    level: float
    n: int
    method: str

    @property
    def significant(self) -> bool:
        """True when the interval excludes zero."""
        return self.lo > 0 or self.hi < 0

    def format(self, digits: int = 4) -> str:
        return f"{self.estimate:+.{digits}f} [{self.lo:+.{digits}f}, {self.hi:+.{digits}f}]"

    def to_dict(self) -> dict:
        return {
            "estimate": self.estimate,
            "lo": self.lo,
            "hi": self.hi,
            "level": self.level,
            "n": self.n,
            "method": self.method,
            "significant": self.significant,
        }


def _check_level(level: float) -> None:
    if not 0 < level < 1:
        raise ValueError(f"confidence level must be in (0, 1), got {level}")


def mean_std(values) -> MeanStd:
    """Mean and sample std (ddof 1) of a non-empty sequence of finite numbers."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        raise ValueError("mean_std needs at least one value")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"mean_std got non-finite values: {v.tolist()}")
    std = float(np.std(v, ddof=1)) if v.size > 1 else math.nan
    return MeanStd(float(np.mean(v)), std, int(v.size))


def paired_t_ci(a, b, level: float = 0.95) -> Interval:
    """Student-t interval of mean(a - b) over paired units (seeds); needs n >= 2."""
    from scipy.stats import t as student_t

    _check_level(level)
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired values need equal lengths, got {a.size} and {b.size}")
    if a.size < 2:
        raise ValueError(f"a t interval needs at least 2 pairs, got {a.size}")
    d = a - b
    n = d.size
    half = float(student_t.ppf(0.5 + level / 2, n - 1)) * float(np.std(d, ddof=1)) / math.sqrt(n)
    m = float(np.mean(d))
    return Interval(m, m - half, m + half, level, n, f"paired t over {n} seeds ({n - 1} dof)")


def t_ci(values, level: float = 0.95) -> Interval:
    """Student-t interval of the mean of n >= 2 values (e.g. per-seed RMSE ratios)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    d = paired_t_ci(v, np.zeros_like(v), level)
    return Interval(d.estimate, d.lo, d.hi, level, d.n, f"t over {d.n} seeds ({d.n - 1} dof)")


def _errors_2d(e) -> np.ndarray:
    e = np.asarray(e, dtype=np.float64)
    if e.ndim == 1:
        e = e[None, :]
    if e.ndim != 2 or e.shape[1] < 2:
        raise ValueError(f"per-window errors must be (windows,) or (seeds, windows), got {e.shape}")
    if not np.all(np.isfinite(e)):
        raise ValueError("per-window errors must be finite")
    return e


def _paired_errors(err_a, err_b) -> tuple[np.ndarray, np.ndarray]:
    a, b = _errors_2d(err_a), _errors_2d(err_b)
    if a.shape != b.shape:
        raise ValueError(f"paired per-window errors need equal shapes, got {a.shape}, {b.shape}")
    return a, b


def rmse_difference(err_a, err_b) -> float:
    """Mean over seeds (rows) of RMSE(A) - RMSE(B) over the windows (columns)."""
    a, b = _paired_errors(err_a, err_b)
    return float(np.mean(np.sqrt(np.mean(a**2, 1)) - np.sqrt(np.mean(b**2, 1))))


_BOOT_CHUNK = 256  # resamples drawn at once: keeps the index array small


def _bootstrap_quantiles(sq_errors, statistic, level: float, n_boot: int, seed: int):
    """Percentile interval (lo, hi) of ``statistic`` over window resamples.

    ``sq_errors``: squared per-window errors, arrays of shape (seeds, windows) with column j
    the same window in each; every resample draws window indices with replacement once and
    uses them for every array and every seed (pairing). ``statistic(*rmse)`` maps the
    resampled RMSEs, one (seeds, chunk) array per input, to a (chunk,) array.
    """
    _check_level(level)
    if n_boot < 100:
        raise ValueError(f"n_boot must be >= 100, got {n_boot}")
    n = sq_errors[0].shape[-1]
    rng = np.random.default_rng(seed)
    stats = np.empty(n_boot)
    for i0 in range(0, n_boot, _BOOT_CHUNK):
        idx = rng.integers(0, n, size=(min(_BOOT_CHUNK, n_boot - i0), n))
        rmse = tuple(np.sqrt(sq[:, idx].mean(-1)) for sq in sq_errors)
        stats[i0 : i0 + idx.shape[0]] = statistic(*rmse)
    lo, hi = np.quantile(stats, [0.5 - level / 2, 0.5 + level / 2])
    return float(lo), float(hi)


def paired_bootstrap_rmse_ci(
    err_a, err_b, level: float = 0.95, n_boot: int = 4000, seed: int = 0
) -> Interval:
    """Percentile bootstrap interval of :func:`rmse_difference` over test windows.

    Args:
        err_a, err_b: per-window errors (prediction - target) of A and B on the same windows,
            shape (windows,) or (seeds, windows) with column j the same window in every row.
        n_boot: bootstrap resamples (>= 100); seed: the resampling generator's seed (fixed,
            so a table is reproducible).
    """
    a, b = _paired_errors(err_a, err_b)
    n, k = a.shape[1], a.shape[0]
    lo, hi = _bootstrap_quantiles(
        (a**2, b**2), lambda ra, rb: (ra - rb).mean(0), level, n_boot, seed
    )
    return Interval(
        rmse_difference(a, b),
        lo,
        hi,
        level,
        n,
        f"paired bootstrap over {n} test windows ({n_boot} resamples"
        + (f", mean of {k} seeds)" if k > 1 else ")"),
    )


def bootstrap_rmse_ci(err, level: float = 0.95, n_boot: int = 4000, seed: int = 0) -> Interval:
    """Percentile bootstrap interval of one model's RMSE over its test windows.

    Args:
        err: per-window errors (prediction - target), shape (windows,).
        n_boot: bootstrap resamples (>= 100); seed: the resampling generator's seed.

    Windows cut from one trajectory are correlated, so this interval (like the paired ones
    over windows) covers the finite test set as if its windows were independent: it is a
    lower bound on the test-set uncertainty, and says nothing about training variability.
    """
    e = np.asarray(err, dtype=np.float64)
    if e.ndim != 1 or e.size < 2:
        raise ValueError(f"per-window errors must be 1-D with >= 2 windows, got {e.shape}")
    if not np.all(np.isfinite(e)):
        raise ValueError("per-window errors must be finite")
    n = e.size
    sq = e[None] ** 2
    lo, hi = _bootstrap_quantiles((sq,), lambda r: r[0], level, n_boot, seed)
    return Interval(
        float(np.sqrt(sq.mean())),
        lo,
        hi,
        level,
        n,
        f"bootstrap over {n} test windows ({n_boot} resamples)",
    )


def paired_delta_rmse_ci(err_a, err_b, level: float = 0.95) -> Interval:
    """Normal interval of :func:`rmse_difference` by the delta method over windows.

    RMSE = sqrt(m) with m = mean(e^2), so window j contributes u_j = (1/k) sum_s
    [a_sj^2 / (2 RMSE_A,s) - b_sj^2 / (2 RMSE_B,s)] to first order; the half-width is
    z * sd(u) / sqrt(n).
    """
    from scipy.stats import norm

    _check_level(level)
    a, b = _paired_errors(err_a, err_b)
    n = a.shape[1]
    ra = np.sqrt(np.mean(a**2, 1, keepdims=True))
    rb = np.sqrt(np.mean(b**2, 1, keepdims=True))
    if np.any(ra == 0) or np.any(rb == 0):
        raise ValueError("the delta method needs a non-zero RMSE for both variants")
    u = (a**2 / (2 * ra) - b**2 / (2 * rb)).mean(0)
    half = float(norm.ppf(0.5 + level / 2)) * float(np.std(u, ddof=1)) / math.sqrt(n)
    est = rmse_difference(a, b)
    return Interval(est, est - half, est + half, level, n, f"delta method over {n} test windows")


def rmse_ratio(err_a, err_b) -> float:
    """Mean over seeds (rows) of RMSE(A) / RMSE(B) over the windows (columns)."""
    a, b = _paired_errors(err_a, err_b)
    rb = np.sqrt(np.mean(b**2, 1))
    if np.any(rb == 0):
        raise ValueError("an RMSE ratio needs a non-zero RMSE of B in every seed")
    return float(np.mean(np.sqrt(np.mean(a**2, 1)) / rb))


def paired_bootstrap_rmse_ratio_ci(
    err_a, err_b, level: float = 0.95, n_boot: int = 4000, seed: int = 0
) -> Interval:
    """Percentile bootstrap interval of :func:`rmse_ratio` over test windows.

    The same resampled window indices for A and B and for every seed (as
    :func:`paired_bootstrap_rmse_ci`); the statistic is the mean over seeds of the per-seed
    ratio RMSE(A) / RMSE(B). ``significant`` of the result refers to zero, meaningless for
    a ratio: compare the bounds with the ratio of interest (:func:`ratio_verdict`).
    """
    est = rmse_ratio(err_a, err_b)
    a, b = _paired_errors(err_a, err_b)
    n, k = a.shape[1], a.shape[0]

    def mean_ratio(ra, rb):  # a resample of B's zero errors only: inf
        with np.errstate(divide="ignore", invalid="ignore"):
            return (ra / rb).mean(0)

    lo, hi = _bootstrap_quantiles((a**2, b**2), mean_ratio, level, n_boot, seed)
    return Interval(
        est,
        lo,
        hi,
        level,
        n,
        f"paired bootstrap over {n} test windows ({n_boot} resamples"
        + (f", mean of {k} seeds' ratios)" if k > 1 else ")"),
    )


WITHIN = "within"
WORSE = "worse"
UNRESOLVED = "unresolved"


def ratio_verdict(intervals, limit: float = 1.10) -> str:
    """Whether a ratio A / B (an error ratio: lower is better) is within ``limit``.

    ``intervals``: the ratio's confidence intervals as (lo, hi) pairs, None for one that
    could not be computed (a t interval from one seed). :data:`WITHIN` only when every
    interval exists and its upper bound is <= ``limit``; :data:`WORSE` only when every
    interval exists and its lower bound is > ``limit``; else :data:`UNRESOLVED`.
    """
    intervals = list(intervals)
    if not intervals or any(iv is None for iv in intervals):
        return UNRESOLVED
    for lo, hi in intervals:
        if not lo <= hi:
            raise ValueError(f"an interval needs lo <= hi, got ({lo}, {hi})")
    if all(hi <= limit for _, hi in intervals):
        return WITHIN
    if all(lo > limit for lo, _ in intervals):
        return WORSE
    return UNRESOLVED
