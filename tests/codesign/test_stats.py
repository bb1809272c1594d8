import math
import statistics

import numpy as np
import pytest
from scipy.stats import t as student_t

from codesign.stats import (
    UNRESOLVED,
    WITHIN,
    WORSE,
    bootstrap_rmse_ci,
    mean_std,
    paired_bootstrap_rmse_ci,
    paired_bootstrap_rmse_ratio_ci,
    paired_delta_rmse_ci,
    paired_t_ci,
    ratio_verdict,
    rmse_difference,
    rmse_ratio,
    t_ci,
)


def test_mean_std_is_the_sample_std_and_a_single_value_has_none():
    v = [0.061, 0.072, 0.058]
    ms = mean_std(v)
    assert ms.mean == pytest.approx(statistics.mean(v)) and ms.n == 3
    assert ms.std == pytest.approx(statistics.stdev(v))  # ddof 1
    one = mean_std([0.07])
    assert one.mean == 0.07 and math.isnan(one.std) and one.format() == "0.0700"
    assert mean_std([1.0, 3.0]).format(1) == "2.0 ± 1.4"
    with pytest.raises(ValueError, match="non-finite"):
        mean_std([1.0, float("nan")])


def test_paired_t_interval_matches_the_closed_form():
    a = np.array([0.070, 0.059, 0.066])
    b = np.array([0.084, 0.080, 0.079])
    ci = paired_t_ci(a, b)
    d = a - b
    # t_{2, 0.975} = 4.3027 (textbook table) and scipy agree
    assert student_t.ppf(0.975, 2) == pytest.approx(4.302652729911275)
    half = 4.302652729911275 * np.std(d, ddof=1) / math.sqrt(3)
    assert ci.estimate == pytest.approx(d.mean())
    assert (ci.lo, ci.hi) == pytest.approx((d.mean() - half, d.mean() + half))
    assert ci.n == 3 and "2 dof" in ci.method
    assert ci.significant == (ci.hi < 0 or ci.lo > 0)
    # a 90 % interval is narrower by the ratio of the t quantiles
    ci90 = paired_t_ci(a, b, level=0.90)
    ratio = (ci90.hi - ci90.lo) / (ci.hi - ci.lo)
    assert ratio == pytest.approx(student_t.ppf(0.95, 2) / student_t.ppf(0.975, 2))


def test_paired_t_interval_has_zero_width_for_a_constant_difference():
    ci = paired_t_ci([0.3, 0.5, 0.9], [0.2, 0.4, 0.8])
    assert ci.lo == pytest.approx(0.1) and ci.hi == pytest.approx(0.1) and ci.significant
    with pytest.raises(ValueError, match="at least 2"):
        paired_t_ci([0.1], [0.2])
    with pytest.raises(ValueError, match="equal lengths"):
        paired_t_ci([0.1, 0.2], [0.2])


def test_bootstrap_of_identical_errors_is_exactly_zero_and_not_significant():
    e = np.random.default_rng(1).normal(0, 0.05, (2, 50))
    ci = paired_bootstrap_rmse_ci(e, e.copy(), n_boot=200)
    assert (ci.estimate, ci.lo, ci.hi) == (0.0, 0.0, 0.0) and not ci.significant


def test_bootstrap_estimate_is_the_mean_over_seeds_of_rmse_differences():
    rng = np.random.default_rng(2)
    a, b = rng.normal(0, 0.05, (3, 40)), rng.normal(0, 0.08, (3, 40))
    want = np.mean([np.sqrt(np.mean(a[s] ** 2)) - np.sqrt(np.mean(b[s] ** 2)) for s in range(3)])
    assert rmse_difference(a, b) == pytest.approx(want)
    assert paired_bootstrap_rmse_ci(a, b, n_boot=200).estimate == pytest.approx(want)
    # a fixed resampling seed makes the interval reproducible
    assert paired_bootstrap_rmse_ci(a, b, seed=5) == paired_bootstrap_rmse_ci(a, b, seed=5)


def _pair(rng, n, sa, sb, rho):
    z1, z2 = rng.standard_normal((2, n))
    return sa * z1, sb * (rho * z1 + math.sqrt(1 - rho**2) * z2)


def test_bootstrap_covers_the_true_rmse_difference_at_about_the_nominal_rate():
    """Errors N(0, sa^2), N(0, sb^2), correlated: the population RMSE difference is sa - sb."""
    rng = np.random.default_rng(12345)
    sa, sb, n, reps = 0.06, 0.07, 120, 300
    hits = 0
    for r in range(reps):
        a, b = _pair(rng, n, sa, sb, 0.6)
        ci = paired_bootstrap_rmse_ci(a, b, n_boot=400, seed=r)
        hits += ci.lo <= sa - sb <= ci.hi
    # 300 replications: the coverage estimate has sd ~ 0.013 around 0.95
    assert 0.90 <= hits / reps <= 0.99


def test_bootstrap_agrees_with_the_delta_method_for_many_windows():
    rng = np.random.default_rng(7)
    a, b = _pair(rng, 3000, 0.05, 0.06, 0.5)
    boot = paired_bootstrap_rmse_ci(a, b, n_boot=2000)
    delta = paired_delta_rmse_ci(a, b)
    assert boot.estimate == delta.estimate
    assert (boot.hi - boot.lo) == pytest.approx(delta.hi - delta.lo, rel=0.1)
    assert boot.lo == pytest.approx(delta.lo, abs=0.1 * (delta.hi - delta.lo))


def test_bad_inputs_name_the_problem():
    with pytest.raises(ValueError, match="equal shapes"):
        paired_bootstrap_rmse_ci(np.zeros(5), np.zeros(6))
    with pytest.raises(ValueError, match="level"):
        paired_bootstrap_rmse_ci(np.ones(5), np.ones(5), level=1.5)
    with pytest.raises(ValueError, match="n_boot"):
        paired_bootstrap_rmse_ci(np.ones(5), np.ones(5), n_boot=10)


def test_t_interval_of_a_mean_matches_the_closed_form():
    ci = t_ci([1.0, 2.0, 3.0])
    half = 4.302652729911275 / math.sqrt(3)  # t_{0.975, 2} * sd (= 1) / sqrt(3)
    assert (ci.estimate, ci.lo, ci.hi, ci.n) == pytest.approx((2.0, 2.0 - half, 2.0 + half, 3))


def test_ratio_of_proportional_errors_is_exact_in_every_resample():
    """err_A = c_s err_B in seed s: every resample's ratio is mean(c), so the interval has
    no width."""
    rng = np.random.default_rng(3)
    b = rng.normal(0, 0.05, (2, 40))
    a = np.array([[1.05], [1.15]]) * b
    assert rmse_ratio(a, b) == pytest.approx(1.10, abs=1e-12)
    ci = paired_bootstrap_rmse_ratio_ci(a, b, n_boot=500)
    assert (ci.estimate, ci.lo, ci.hi) == pytest.approx((1.10, 1.10, 1.10), abs=1e-12)


def test_ratio_bootstrap_covers_the_true_rmse_ratio_at_about_the_nominal_rate():
    """Errors N(0, sa^2), N(0, sb^2), correlated: the population RMSE ratio is sa / sb."""
    rng = np.random.default_rng(2024)
    sa, sb, n, reps = 0.066, 0.06, 120, 200
    hits = 0
    for r in range(reps):
        a, b = _pair(rng, n, sa, sb, 0.6)
        ci = paired_bootstrap_rmse_ratio_ci(a, b, n_boot=400, seed=r)
        hits += ci.lo <= sa / sb <= ci.hi
    # 200 replications: the coverage estimate has sd ~ 0.015 around 0.95
    assert 0.89 <= hits / reps <= 0.99


@pytest.mark.parametrize(
    ("intervals", "want"),
    [
        ([(0.95, 1.08), (1.00, 1.10)], WITHIN),  # the limit itself is within
        ([(0.95, 1.08), (1.00, 1.11)], UNRESOLVED),  # one upper bound above
        ([(1.11, 1.30), (1.20, 1.40)], WORSE),
        ([(1.10, 1.30), (1.20, 1.40)], UNRESOLVED),  # worse needs lo > limit
        ([(0.90, 1.20), (0.95, 1.15)], UNRESOLVED),  # both straddle the limit
        ([None, (1.00, 1.05)], UNRESOLVED),  # one seed: no interval over seeds
        ([None, (1.20, 1.30)], UNRESOLVED),
    ],
)
def test_ratio_verdict(intervals, want):
    assert ratio_verdict(intervals, 1.10) == want


def test_ratio_verdict_rejects_an_inverted_interval():
    with pytest.raises(ValueError, match="lo <= hi"):
        ratio_verdict([(1.2, 1.1)])


def test_rmse_bootstrap_of_gaussian_errors_has_the_closed_form_width():
    # e ~ N(0, s^2): RMSE^2 = mean(e^2) has sd s^2 sqrt(2 / n), so sd(RMSE) = s / sqrt(2 n)
    # (delta method) and the 95 % interval is about RMSE +- 1.96 s / sqrt(2 n)
    s, n = 0.03, 4000
    e = np.random.default_rng(3).normal(0.0, s, n)
    ci = bootstrap_rmse_ci(e, n_boot=2000)
    assert ci.estimate == pytest.approx(math.sqrt(np.mean(e**2)), rel=1e-12)
    assert ci.lo < s < ci.hi
    half = 1.959964 * s / math.sqrt(2 * n)
    assert (ci.hi - ci.lo) / 2 == pytest.approx(half, rel=0.1)
    assert ci.n == n and "4000 test windows" in ci.method


def test_rmse_bootstrap_scales_with_the_errors_and_refuses_bad_input():
    e = np.random.default_rng(4).normal(0.0, 1.0, 300)
    a, b = bootstrap_rmse_ci(e, seed=2), bootstrap_rmse_ci(10 * e, seed=2)
    assert (b.lo, b.estimate, b.hi) == pytest.approx((10 * a.lo, 10 * a.estimate, 10 * a.hi))
    with pytest.raises(ValueError, match="1-D with >= 2 windows"):
        bootstrap_rmse_ci(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        bootstrap_rmse_ci([0.1, float("nan")])
    with pytest.raises(ValueError, match="n_boot"):
        bootstrap_rmse_ci(e, n_boot=10)
