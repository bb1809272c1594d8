"""Realistic wheels: the per-run slip offset that gives the paper's Encoders + IMU drift.

The suite's wheels (:data:`mvio.evaluation.SCENARIOS`, ``robot``) slip by a slowly varying
process around a fixed mean, which a run's length averages out: the *ideal* wheels, the best
case after calibration (about 1 % of distance, Pentzer et al. 2014; ``odometry.baselines``).
The paper's own Leo Rover, uncalibrated on real floors and ground, drifted 1.62 +- 1.66 %
indoors and 1.37 +- 1.20 % outdoors with Encoders + IMU (arXiv 2605.19990, Table III;
:data:`codesign.paper.TABLE_III_DRIFT_PCT`). The *realistic* wheels add one slip offset per
run, N(0, sigma^2), the same for the four wheels (:func:`odometry.baselines.realistic_robot`),
with sigma per environment chosen so that the suite's trajectories give the paper's mean
Encoders + IMU drift:

    mean_k drift_k(sigma) = paper's drift,   k over ``n_runs`` suite trajectories,

solved by bisection with common random numbers (run k's offset is sigma z_k with the same
z_k for every sigma, so the mean is a continuous function of sigma). Where the ideal wheels
already drift more than the paper's robot, sigma is 0 and :class:`WheelFit` says so.

``python tools/fit_wheel_slip.py`` prints the fit; the suite's ``realistic_run_slip_std``
values are its output, and ``tests/mvio/test_wheels.py`` checks that they still reproduce the
paper's drift on fresh trajectories.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codesign.paper import TABLE_III_DRIFT_PCT
from odometry import baselines as bl
from odometry.fusion import estimate_gyro_bias, pose_at, simulate_gyro
from odometry.metrics import evaluate_pair
from optics.geometry import SensorGeometry

from .evaluation import SCENARIOS, EvalConfig, TrajectorySpec, make_trajectory, suite


@dataclass(frozen=True)
class WheelFit:
    """The fitted per-run slip offset of one environment.

    Attributes:
        environment: ``indoor`` or ``outdoor``.
        target_drift_pct: the paper's mean Encoders + IMU drift there (%).
        run_slip_std: the fitted sigma (dimensionless slip ratio).
        ideal_drift_pct: mean drift of the ideal wheels (sigma = 0) on the same runs (%).
        fitted_drift_pct: mean drift at the fitted sigma (%).
        fitted_drift_std_pct: its sample standard deviation over the runs (%).
        n_runs: suite trajectories in the fit.
        duration_s: their moving duration (s).
    """

    environment: str
    target_drift_pct: float
    run_slip_std: float
    ideal_drift_pct: float
    fitted_drift_pct: float
    fitted_drift_std_pct: float
    n_runs: int
    duration_s: float

    @property
    def ideal_exceeds_target(self) -> bool:
        return self.ideal_drift_pct >= self.target_drift_pct


def fit_specs(environment: str, n_runs: int, duration_s: float, seed: int):
    """``(cfg, specs)``: ``n_runs`` trajectories of the suite's ``environment`` (no flow), as
    the suite draws them for base seed ``seed``."""
    if environment not in SCENARIOS:
        raise ValueError(f"environment must be one of {sorted(SCENARIOS)}, got {environment!r}")
    if n_runs < 2:
        raise ValueError(f"n_runs must be >= 2 (a mean and a spread), got {n_runs}")
    n = {"n_indoor": 0, "n_outdoor": 0, f"n_{environment}": n_runs}
    cfg = EvalConfig(duration_s=duration_s, seed=seed, flow_resolutions=(), **n)
    return cfg, [s for s in suite(cfg) if s.scenario.environment == environment]


def encoders_imu_drift(
    spec: TrajectorySpec,
    cfg: EvalConfig,
    robot: bl.SkidSteerRobot,
    geometry: SensorGeometry | None = None,
    traj=None,
) -> float:
    """Encoders + IMU endpoint drift (%) of one suite trajectory with ``robot``'s wheels:
    the same trajectory, gyro, gyro-bias estimate and encoder seed as ``mvio evaluate``."""
    geo = geometry or SensorGeometry()
    if traj is None:
        traj = make_trajectory(spec, cfg, geo.h_nom_m, geo.mount_offset_m)
    ref = traj.resample(100.0)
    gt, gw = simulate_gyro(traj, spec.scenario.gyro, seed=spec.seed + 1)
    bias = estimate_gyro_bias(gt, gw, static_duration_s=spec.scenario.static_s - 0.1)
    te, ws = bl.simulate_wheel_encoders(traj, robot, seed=spec.seed + 2)
    est = bl.encoder_imu_odometry(te, ws, gt, gw, bias, start_pose=pose_at(traj, traj.t_s[0]))
    return float(evaluate_pair(est, ref)["drift_percent"])


def fit_run_slip_std(
    environment: str,
    n_runs: int = 24,
    duration_s: float = 60.0,
    seed: int = 1000,
    target_drift_pct: float | None = None,
    tol: float = 1e-4,
) -> WheelFit:
    """Bisect sigma in [0, 0.2] until the mean Encoders + IMU drift over the runs equals
    ``target_drift_pct`` (default: the paper's for ``environment``) to ``tol`` in sigma.

    ``seed`` picks trajectories other than the suite's own (its base seed is 0), so the fit
    is not tuned to the runs it is later compared on.
    """
    target = float(
        TABLE_III_DRIFT_PCT["encoders_imu"][environment]
        if target_drift_pct is None
        else target_drift_pct
    )
    cfg, specs = fit_specs(environment, n_runs, duration_s, seed)
    geo = SensorGeometry()
    trajs = [make_trajectory(s, cfg, geo.h_nom_m, geo.mount_offset_m) for s in specs]

    def drifts(sigma: float) -> np.ndarray:
        return np.array(
            [
                encoders_imu_drift(s, cfg, bl.realistic_robot(s.scenario.robot, sigma), geo, t)
                for s, t in zip(specs, trajs)
            ]
        )

    ideal = drifts(0.0)
    lo, hi = 0.0, 0.2
    if ideal.mean() >= target:
        hi = 0.0
    else:
        if drifts(hi).mean() < target:
            raise ValueError(f"{environment}: sigma = {hi} still drifts less than {target} %")
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if drifts(mid).mean() < target else (lo, mid)
    sigma = 0.5 * (lo + hi)
    fitted = drifts(sigma)
    return WheelFit(
        environment,
        target,
        round(sigma, 4),
        float(ideal.mean()),
        float(fitted.mean()),
        float(fitted.std(ddof=1)),
        len(specs),
        float(duration_s),
    )
