"""Realistic wheels: the fitted per-run slip offset reproduces the paper's Encoders + IMU drift."""

import numpy as np
import pytest

from codesign.paper import TABLE_III_DRIFT_PCT
from mvio.evaluation import SCENARIOS
from mvio.wheels import encoders_imu_drift, fit_run_slip_std, fit_specs
from odometry import baselines as bl


def test_suite_indoor_offset_gives_the_papers_drift_on_fresh_runs():
    """The shipped sigma was fitted on seed-1000 runs; on 12 other runs its mean drift is
    the paper's 1.62 % within the sampling error of a 12-run mean (drift spread ~1.3 %)."""
    cfg, specs = fit_specs("indoor", 12, 60.0, seed=2000)
    sigma = SCENARIOS["indoor"].realistic_run_slip_std
    real = [encoders_imu_drift(s, cfg, bl.realistic_robot(s.scenario.robot, sigma)) for s in specs]
    ideal = [encoders_imu_drift(s, cfg, s.scenario.robot) for s in specs]
    target = TABLE_III_DRIFT_PCT["encoders_imu"]["indoor"]
    se = np.std(real, ddof=1) / np.sqrt(len(real))
    assert abs(np.mean(real) - target) < 2.5 * se + 0.1
    # the offset is what makes the difference: the ideal wheels drift clearly less
    assert np.mean(ideal) < 0.6 * target


def test_bisection_hits_its_target_and_is_zero_when_the_ideal_wheels_exceed_it():
    f = fit_run_slip_std("indoor", n_runs=3, duration_s=20.0, target_drift_pct=3.0, tol=1e-3)
    assert f.run_slip_std > 0
    assert f.fitted_drift_pct == pytest.approx(3.0, abs=0.15)
    g = fit_run_slip_std("indoor", n_runs=3, duration_s=20.0, target_drift_pct=0.01)
    assert g.run_slip_std == 0.0 and g.ideal_exceeds_target
    assert g.fitted_drift_pct == g.ideal_drift_pct


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="environment"):
        fit_specs("moon", 4, 20.0, 0)
    with pytest.raises(ValueError, match="n_runs"):
        fit_specs("indoor", 1, 20.0, 0)
