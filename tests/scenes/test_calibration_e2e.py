"""A small end-to-end calibration at low spp (scale ``tiny``): renders, fits, validates, writes
calibration.toml and report.md; a second run with other fit settings renders nothing."""

from __future__ import annotations

from dataclasses import replace

import pytest

from optics.calibration import apply_calibration, load_calibration

# slow: a tiny calibration renders with Mitsuba end to end (minutes on 2 cores)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", autouse=True)
def variant():
    from scenes.variant import set_variant

    return set_variant("llvm_ad_mono")


def test_tiny_calibration_end_to_end(tmp_path):
    from scenes.calibrate import CalibrationSettings, run_calibration

    cache = tmp_path / "cache"
    # by default the photodiodes' n and side are the design's (the kernel fit's biases on
    # them cost the differential signals: docs/calibration.md); here they are fitted
    default = CalibrationSettings(tmp_path / "x", "tiny")
    assert not default.fit_exponent and not default.fit_blur
    settings = CalibrationSettings(
        tmp_path / "a",
        "tiny",
        cache_dir=cache,
        lights=("ambient", "led"),
        fit_exponent=True,
        fit_blur=True,
    )
    s = run_calibration(settings)
    assert s.renders["rendered"] > 0
    # the fit on default renders (ideal cosine photodiodes, nominal side) recovers nominal
    n, nse = s.parameters["directional_exponent"]
    b, bse = s.parameters["blur_scale"]
    assert 0.85 < n < 1.15 and 0 < nse < 0.1
    assert 0.9 < b < 1.1 and 0 < bse < 0.05
    assert abs(s.parameters["light_level_ambient"][0] - 1) < 0.03
    assert 0.7 < s.parameters["crosstalk_scale_led"][0] < 1.3  # LED near field: see report
    # and a non-default angular exponent rendered by scenes
    assert abs(s.recovery.results["angular_exponent"]["exponent"][0] - 2.0) < 0.2
    # validation on other textures and poses: the simulator's idealisation within 3 %
    amb = s.validation.metrics["ambient"]
    assert amb["after_full"]["rel_rms_detectors"] < 0.03
    assert amb["after_optics"]["rel_rms_detectors"] < 0.03
    assert amb["after_full"]["corr_detectors"] > 0.99
    led = s.validation.metrics["led"]
    assert led["after_full"]["rel_rms_detectors"] < 0.1
    assert led["after_full"]["rel_rms_detectors"] < led["before"]["rel_rms_detectors"]
    assert max(led["crosstalk_fraction"]) > 0.05  # the shielded, unbaffled rig has crosstalk
    t = s.trajectory.metrics
    assert t["full"]["frequency_rel_error"] < 0.05
    g = s.gradients.metrics["after_full"]
    assert g["sigma"] > 0.95 and g["alpha"] > 0.95
    assert s.terrain.rows[0]["kind"] == "planar"
    # outputs
    cal = load_calibration(s.calibration_path)
    assert cal == s.calibration  # the file is the result's calibration
    assert cal.directional_exponent == pytest.approx(n)
    _opt, el, ill = apply_calibration(cal, "led")
    assert el.gain_v > 0 and not ill.uniform
    text = s.report_path.read_text()
    assert "Fitted parameters" in text and "Validation signals" in text
    for p in s.figures.values():
        assert p.exists() and p.stat().st_size > 1000
    _summary_matches_report(s)
    # other fit settings, same renders: nothing rendered again
    s2 = run_calibration(
        replace(
            settings,
            out_dir=tmp_path / "b",
            fit_exponent=False,
            fit_blur=False,
            crosstalk_term=False,
            extras=False,
        )
    )
    assert s2.renders["rendered"] == 0 and s2.renders["cached"] > 0
    assert s2.held == {
        "directional_exponent": 1.0,
        "blur_scale": 1.0,
        "photodiode_side_m": settings.geometry.photodiode_side_m,
    }
    assert "directional_exponent" not in s2.parameters and "blur_scale" not in s2.parameters
    assert s.held == {}  # the first run fitted both
    assert "crosstalk_scale_led" not in s2.parameters
    assert s2.trajectory is None and "Moving trajectory" not in s2.report_path.read_text()
    _summary_matches_report(s2)  # the differential validation is not an extra


def _summary_matches_report(s):
    """summary.json holds the result's figures, written last; report.md's first row per
    light (the differential table comes first) shows the same values."""
    import math

    from scenes.calibrate.report import DIFFERENTIAL_HEADER, load_summary

    sm = load_summary(s.summary_path)
    assert s.summary_path.parent == s.report_path.parent
    assert s.summary_path.stat().st_mtime_ns >= s.report_path.stat().st_mtime_ns
    assert sm["lights"] == list(s.settings.lights) and sm["scale"] == "tiny"
    md = s.report_path.read_text().splitlines()
    first_light_row = md.index(next(x for x in md if x.startswith("| ambient |")))
    assert first_light_row < md.index("## Validation signals (textures and poses not in the fit)")
    for lt, m in s.differential.metrics.items():
        d = sm["differential"][lt]
        assert d["all_pass"] == m["all_pass"] and d["pass"] == m["pass"]
        for sig in ("s_cos", "s_sin"):
            for k, v in m["poses"][sig].items():
                assert d["poses"][sig][k] == pytest.approx(v, rel=1e-12, nan_ok=True)
        assert d["trajectory"]["phase_error_deg"] == m["trajectory"]["phase_error_deg"]
        row = next(x for x in md if x.startswith(f"| {lt} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        hi = md.index(DIFFERENTIAL_HEADER)
        assert len(cells) == DIFFERENTIAL_HEADER.count("|") - 1 == md[hi + 1].count("|") - 1
        want = [
            (d["poses"][sig][k], 100, 0.005)
            for sig in ("s_cos", "s_sin")
            for k in ("rel_rms", "excess_rel_rms", "noise_rel")
        ]
        want += [(d["poses"][sig]["correlation"], 1, 5e-6) for sig in ("s_cos", "s_sin")]
        want += [(d["trajectory"]["frequency_rel_error"], 100, 5e-4)]
        want += [(d["trajectory"]["phase_error_deg"], 1, 0.005)]
        for cell, (v, scale, tol) in zip(cells[1:], want, strict=False):
            if v is None or (isinstance(v, float) and math.isnan(v)):
                assert cell == "n/a"
            else:
                assert float(cell.rstrip(" %")) == pytest.approx(v * scale, abs=tol * 1.001)
        assert cells[-1] == (
            "pass"
            if d["all_pass"]
            else "FAIL: " + ", ".join(k for k, ok in d["pass"].items() if not ok)
        )
    for lt, m in s.validation.metrics.items():
        got = sm["detectors"][lt]["after_optics"]["rel_rms_detectors"]
        assert got == m["after_optics"]["rel_rms_detectors"]


def test_calibration_settings_name_bad_values(tmp_path):
    from scenes.calibrate import CalibrationSettings

    with pytest.raises(ValueError, match="scale must be one of .* got 'huge'"):
        CalibrationSettings(tmp_path, "huge")
    with pytest.raises(ValueError, match="unknown light 'sun'"):
        CalibrationSettings(tmp_path, lights=("led", "sun"))
    with pytest.raises(ValueError, match="distinct"):
        CalibrationSettings(tmp_path, lights=("led", "led"))
    with pytest.raises(ValueError, match="seed must be an integer >= 0, got -1"):
        CalibrationSettings(tmp_path, seed=-1)
