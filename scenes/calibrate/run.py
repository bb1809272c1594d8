"""``run_calibration``: render, fit, validate, write ``calibration.toml`` and ``report.md``.

The studies (:mod:`scenes.calibrate.pipeline`, :mod:`scenes.calibrate.differential_validation`)
in order, composed into one :class:`~scenes.calibrate.result.CalibrationResult`, which is all
the report (:mod:`scenes.calibrate.report`) reads.
"""

from __future__ import annotations

import time
from dataclasses import replace

import torch

from common.io import lock_output_dir

from ..variant import set_variant
from .differential_validation import validate_differential
from .pipeline import (
    CalibrationSettings,
    Rig,
    fit_detector,
    fit_light,
    make_calibration,
    study_gradients,
    study_recovery,
    study_terrain,
    study_trajectory,
    validate,
)
from .report import SUMMARY_NAME, write_report, write_summary
from .result import CalibrationResult


def run_calibration(settings: CalibrationSettings, progress=None) -> CalibrationResult:
    """Render a calibration set, fit the simulator, validate it, write the report.

    The studies in order, each taking what it needs and returning a frozen result:
    :func:`fit_detector` -> :func:`fit_light` per light -> :func:`validate` ->
    :func:`~scenes.calibrate.differential_validation.validate_differential` -> (extras)
    :func:`study_trajectory`, :func:`study_gradients`, :func:`study_recovery`,
    :func:`study_terrain` -> :func:`make_calibration` (those without a module named are
    :mod:`scenes.calibrate.pipeline`'s); then ``calibration.toml`` and the
    report (:func:`~scenes.calibrate.report.write_report`, which reads the result only),
    and last ``summary.json`` (:func:`~scenes.calibrate.report.write_summary`).
    ``progress``: a callable taking a status line (e.g. ``print``), or None.
    """
    s = settings
    with lock_output_dir(s.out_dir):
        return _run_calibration_locked(s, progress)


def _run_calibration_locked(s: CalibrationSettings, progress) -> CalibrationResult:
    t0 = time.perf_counter()
    s.out_dir.mkdir(parents=True, exist_ok=True)
    # summary.json marks a finished run: a previous run's must not outlive this one's start
    (s.out_dir / SUMMARY_NAME).unlink(missing_ok=True)
    rig = Rig.build(s)
    set_variant(s.variant)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small tensors: one thread is faster, and the cores are shared
    try:
        detector = fit_detector(rig, progress)
        light_fits = {lt: fit_light(rig, detector, lt, progress) for lt in s.lights}
        validation = validate(rig, detector, light_fits, progress)
        differential = validate_differential(rig, detector, light_fits, progress)
        traj = grads = recovery = terrain = None
        if s.extras:
            traj = study_trajectory(rig, detector, light_fits, progress)
            grads = study_gradients(rig, detector, light_fits, progress)
            recovery = study_recovery(rig, progress)
            terrain = study_terrain(rig, detector, progress)
    finally:
        torch.set_num_threads(threads)
    cal = make_calibration(s, detector, light_fits, validation)
    cal_path = cal.save(s.out_dir / "calibration.toml")
    result = CalibrationResult(
        settings=s,
        detector=detector,
        light_fits=light_fits,
        validation=validation,
        differential=differential,
        trajectory=traj,
        gradients=grads,
        recovery=recovery,
        terrain=terrain,
        calibration=cal,
        calibration_path=cal_path,
        renders={
            "rendered": rig.cache.misses,
            "cached": rig.cache.hits,
            "render_seconds": rig.cache.seconds,
        },
        seconds=0.0,
    )
    figures, report_path = write_report(result)
    result = replace(
        result,
        figures=figures,
        report_path=report_path,
        seconds=time.perf_counter() - t0,
    )
    # last: a summary.json beside report.md means the run finished
    return replace(result, summary_path=write_summary(result))
