"""Calibration of the analytic simulator (optics) against rendered irradiance (scenes).

``run_calibration(CalibrationSettings(out_dir, scale=...))`` renders a calibration set (cached
by content), fits the simulator's free parameters on response kernels, validates on separate
textures and poses (study functions with frozen results), and writes ``calibration.toml``
(read by :mod:`optics.calibration`) and ``report.md``. See docs/calibration.md.
"""

from .pipeline import SCALES, CalibrationSettings
from .result import CalibrationResult
from .run import run_calibration

__all__ = ["SCALES", "CalibrationResult", "CalibrationSettings", "run_calibration"]
