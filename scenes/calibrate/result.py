"""What a calibration run produced: :class:`CalibrationResult`, the frozen composition of the
studies' results (:mod:`scenes.calibrate.pipeline`, :mod:`scenes.calibrate.differential_validation`)
that :func:`scenes.calibrate.run.run_calibration` returns and the report reads."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from optics.calibration import Calibration

from .differential_validation import DifferentialValidation
from .pipeline import (
    CalibrationSettings,
    DetectorFit,
    GradientStudy,
    RecoveryStudy,
    TerrainStudy,
    TrajectoryStudy,
    Validation,
)


@dataclass(frozen=True)
class CalibrationResult:
    """Everything :func:`run_calibration` produced.

    Attributes:
        settings: what was run.
        detector: the full model's fit. light_fits: light -> optics' fitted light.
        validation: signals on textures and poses not in the fit.
        differential: s_cos, s_sin rendered directly against the optics simulator
            (:func:`~scenes.calibrate.differential_validation.validate_differential`).
        trajectory, gradients, recovery, terrain: the extra studies (None without extras).
        calibration: what ``calibration.toml`` holds; calibration_path: that file.
        report_path: ``report.md``; summary_path: ``summary.json`` (written last);
        figures: name -> PNG path.
        renders: {"rendered": n, "cached": n, "render_seconds": s}. seconds: wall time.
    """

    settings: CalibrationSettings
    detector: DetectorFit
    light_fits: dict
    validation: Validation
    differential: DifferentialValidation
    trajectory: TrajectoryStudy | None
    gradients: GradientStudy | None
    recovery: RecoveryStudy | None
    terrain: TerrainStudy | None
    calibration: Calibration
    calibration_path: Path
    renders: dict
    seconds: float
    report_path: Path | None = None
    summary_path: Path | None = None
    figures: dict = field(default_factory=dict)

    @property
    def parameters(self) -> dict:
        """name -> (value, standard error) of every fitted parameter (those in :attr:`held`
        are not: they were not fitted)."""
        f = self.detector.fit
        a = self.settings.geometry.photodiode_side_m
        params = {}
        if not f.fixed.get("exponent", False):
            params["directional_exponent"] = f.exponent
        if not f.fixed.get("blur", False):
            params["blur_scale"] = f.blur_scale
            params["photodiode_side_m"] = (f.blur_scale[0] * a, f.blur_scale[1] * a)
        for lt, v in f.gamma.items():
            params[f"light_level_{lt}"] = v
        for lt, v in f.crosstalk.items():
            params[f"crosstalk_scale_{lt}"] = v
        for lt, of in self.light_fits.items():
            params[f"reference_irradiance_w_m2_{lt}"] = (
                of.e_ref,
                of.stderr.get("reference_irradiance_w_m2", 0.0),
            )
        return params

    @property
    def held(self) -> dict:
        """name -> value of the detector parameters held at the design's values (the
        settings' ``fit_exponent`` / ``fit_blur`` off)."""
        f = self.detector.fit
        out = {}
        if f.fixed.get("exponent", False):
            out["directional_exponent"] = float(f.exponent[0])
        if f.fixed.get("blur", False):
            out["blur_scale"] = float(f.blur_scale[0])
            out["photodiode_side_m"] = float(
                f.blur_scale[0] * self.settings.geometry.photodiode_side_m
            )
        return out

    @property
    def kernels(self) -> dict:
        """light -> kernel relative RMS before, after (optics), after (full), noise floor."""
        d = self.detector
        return {
            lt: {
                "before": d.kernel_before[lt],
                "after_full": d.fit.kernel_rel_rms[lt],
                "after_optics": self.light_fits[lt].kernel_rel_rms,
                "noise": d.fit.kernel_noise_rel[lt],
            }
            for lt in d.fitter.lights
        }
