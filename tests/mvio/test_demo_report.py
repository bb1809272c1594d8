"""The demo report's pieces on synthetic inputs: check verdicts against the render noise,
Table III / IV cells and rows (fast; tests/mvio/test_demo.py runs the whole demo)."""

from mvio import evaluation as ev
from mvio.demo import NOT_TESTABLE, checks_table, differential_checks

TARGETS = {
    "excess_rel_rms": 0.02,
    "correlation": 0.999,
    "frequency_rel_error": 0.001,
    "phase_error_deg": 0.5,
}


def _light(excess, resolution, corr, ceiling, passed):
    """One light of ``summary.json["differential"]`` with the figures the checks read."""
    pose = {
        "rel_rms": 0.1,
        "excess_rel_rms": excess,
        "noise_rel": 0.1,
        "excess_resolution": resolution,
        "correlation": corr,
        "correlation_ceiling": ceiling,
        "n": 4,
    }
    return {
        "poses": {"s_cos": dict(pose), "s_sin": dict(pose)},
        "trajectory": {
            "frequency_rel_error": 0.0008,
            "frequency_noise_rel_std": 0.0011,
            "phase_error_deg": 0.3,
            "phase_noise_std_deg": 1.2,
        },
        "pass": {
            "excess_rel_rms": passed,
            "correlation": passed,
            "frequency_rel_error": True,
            "phase_error_deg": True,
        },
    }


def test_a_check_below_the_render_noise_is_not_testable_rather_than_failed():
    differential = {
        # the noise floor (11 % resolution, 0.990 ceiling) is beyond both targets
        "noisy": _light(0.13, 0.11, 0.994, 0.990, passed=False),
        # the renders resolve 0.5 % and correlate to 0.99999: a real failure
        "clean": _light(0.05, 0.005, 0.99, 0.99999, passed=False),
        "good": _light(0.01, 0.005, 0.9995, 0.99999, passed=True),
    }
    rows = differential_checks(differential, TARGETS)
    by = {(r["light"], r["check"].split(",")[0]): r for r in rows}
    assert len(rows) == 12
    for check in ("error beyond render noise", "correlation with the renders"):
        assert by[("noisy", check)]["result"] == NOT_TESTABLE
        assert by[("clean", check)]["result"] == "FAIL"
        assert by[("good", check)]["result"] == "pass"
    noisy = by[("noisy", "error beyond render noise")]
    assert noisy["measured"] == "13.00 %" and noisy["noise_floor"] == "11.00 %"
    # the frequency and phase checks passed: a pass, whatever the floor
    assert {r["result"] for r in rows if r["check"].startswith(("frequency", "cos-sin"))} == {
        "pass"
    }
    table = checks_table(rows)
    noisy_lines = [ln for ln in table if ln.startswith("| noisy |")]
    assert len(noisy_lines) == 4 and not any("FAIL" in ln for ln in noisy_lines)
    assert sum(NOT_TESTABLE in ln for ln in noisy_lines) == 2
    assert sum("**FAIL**" in ln for ln in table) == 2  # the clean light's two


def _record(ident, env, ate, drift, flow=None):
    m = {"ate_aligned_m": ate, "ate_unaligned_m": ate, "drift_percent": drift}
    rec = {
        "id": ident,
        "environment": env,
        "methods": {"encoders": m, "encoders_imu": m, "ours_15hz": m},
        "flow": {},
    }
    if flow:
        rec["flow"] = {
            "segment_s": [0.0, 2.0],
            "8": {**m, "measurements_per_s": 1920},
            "ours": {**m, "rate_hz": 15},
        }
    return rec


def test_table4_leaves_out_rows_not_run_and_a_single_run_has_no_spread():
    recs = [_record("indoor_00", "indoor", 0.0018, 3.06, flow=True)]
    t4 = ev.table4_markdown(recs, (8,), omit_not_run=True)
    rows = [ln for ln in t4.splitlines() if ln.startswith("| ") and "Resolution" not in ln]
    assert [r.split("|")[1].strip() for r in rows] == ["8×8", "**4-Pixel + IMU (ours)**"]
    assert "not run |" not in t4
    assert "Not run in this suite: 256×256, 128×128, 64×64, 32×32, 16×16, 4×4 and 2×2" in t4
    for r in rows:
        assert "±" not in r and "(1 run)" in r
        assert "0.0018 (1 run)" in r  # more digits than a 0.00 that reads as a zero
    assert "mean ± std" not in t4 and "one trajectory: single values" in t4
    # the evaluation's own table keeps the paper's every row
    assert "| 256×256 | 1,966,080 | not run | not run |" in ev.table4_markdown(recs, (8,))


def test_table3_spread_only_over_two_or_more_runs_and_no_empty_environment():
    one = [_record("indoor_00", "indoor", 0.0018, 3.06)]
    t3 = ev.table3_markdown(one, (15,))
    assert "±" not in t3 and "Outdoor" not in t3 and "none outdoor" in t3
    assert "| 4-Pixel + IMU (15 Hz) | 0.0018 (1 run) | 3.06 (1 run) |" in t3
    two = one + [_record("indoor_01", "indoor", 0.05, 1.0), _record("outdoor_00", "outdoor", 1, 2)]
    t3 = ev.table3_markdown(two, (15,))
    assert "Outdoor ATE (m)" in t3
    assert "mean ± std where there are two or more trajectories" in t3
    assert (
        "| 4-Pixel + IMU (15 Hz) | 0.03 ± 0.03 | 2.03 ± 1.46 | 1.00 (1 run) | 2.00 (1 run) |" in t3
    )
    assert ev._mean_std([0.0]) == "0.00 (1 run)"
    assert ev._mean_std([0.0031, 0.0041]) == "0.0036 ± 0.0007"
