"""Smoke run of ``mvio demo`` at a tiny scale: every section, every number from this run."""

import json
import re

import pytest

from codesign.ablate import ablation_run
from mvio.demo import STEPS, run_demo

# slow: the module's fixture runs the whole demo at its smoke scale
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    first = run_demo(out, "smoke", log=lambda *_: None)
    return out, first


def _numbers(text: str) -> list[str]:
    return re.findall(r"(?<![\w.])-?\d+\.\d+(?:e-?\d+)?", text)


def test_report_has_every_section_and_html(demo):
    out, s = demo
    md = s.report_md.read_text()
    for head in (
        "## Summary",
        "## 1. The analytic simulator against Mitsuba renders",
        "## 2. Co-design: masks learned with the TCN",
        "## 3. Planar odometry",
        "## 4. Masks for printing",
        "## What the numbers mean",
    ):
        assert head in md
    html = s.report_html.read_text()
    assert html.count("<table>") >= 6  # checks, errors, validation, parameters, ablation, III, IV
    assert "<h2>" in html and "<img" in html
    # every linked figure, artwork file and docs page exists
    for target in re.findall(r"\]\(([^)]+)\)", md):
        assert (out / target.partition("#")[0]).exists(), target
    for ext in ("svg", "pdf"):
        for proc in ("inkjet", "film-20k"):
            assert (out / "masks" / f"masks_{proc}.{ext}").stat().st_size > 1000


def test_report_opens_with_its_summary_and_shows_no_internal_keys(demo):
    out, s = demo
    md, html = s.report_md.read_text(), s.report_html.read_text()
    heads = [ln for ln in md.splitlines() if ln.startswith("#")]
    assert heads[0] == "# Minimalist VIO: demo report" and heads[1] == "## Summary"
    before = md.split("## Summary", 1)[0].strip().splitlines()
    assert before == ["# Minimalist VIO: demo report"]  # nothing before the summary
    assert re.findall(r"<h[1-6]>([^<]*)</h", html)[:2] == ["Minimalist VIO: demo report", "Summary"]
    summary = md.split("## Summary", 1)[1].split("\n## ", 1)[0]
    # its key figures are this run's, the paper's come from codesign/paper.py
    from codesign import paper

    res = json.loads((out / "codesign" / "results.json").read_text())
    lg = res["ablation"]["learned_gabor"]["rmse_m_s"]["mean"]
    assert f"{lg:.4f} m/s with learned masks" in summary
    assert f"{paper.TABLE_I_RMSE_M_S['learned_gabor']:.3f}" in summary
    assert f"{paper.TABLE_III_DRIFT_PCT['ours_1000hz']['indoor']:.2f} % indoor" in summary
    assert "What this scale can and cannot show." in summary
    # the odometry bullet gives both wheel baselines, the realistic one fitted to the paper
    assert "Encoders + IMU with ideal wheels and " in summary
    assert "with realistic ones (fitted to the paper's robot)" in summary
    assert summary.count("What this scale can") == 1 and "docs/results/study" in summary
    internal = (
        "rel_rms_detectors",
        "excess_rel_rms_diff",
        "excess_rel_rms",
        "after_optics",
        "after_full",
        "light_level_",
        "reference_irradiance_w_m2",
        "| n |",
        "<td>n</td>",
    )
    for key in internal:
        assert key not in md and key not in html, key
    assert not re.search(r"<tr>(<td[^>]*></td>)+</tr>", html)  # no empty rows
    assert not re.search(r"^\|(\s*\|)+\s*$", md, flags=re.M)


def test_report_numbers_come_from_this_run(demo):
    out, s = demo
    md = s.report_md.read_text()
    cal = json.loads((out / "steps" / "calibration.json").read_text())["result"]
    # the differential checks come first in section 1, and they are the run's summary.json
    from mvio.demo import NOT_TESTABLE, checks_table, differential_checks, param_label
    from mvio.evaluation import table3_markdown, table4_markdown
    from scenes.calibrate.report import load_summary

    summ = load_summary(cal["summary_path"])
    checks = differential_checks(summ["differential"], summ["targets"])
    table = checks_table(checks)
    lines = md.splitlines()
    at = [lines.index(x) for x in table]
    assert at == list(range(at[0], at[0] + len(table)))
    assert at[0] > lines.index("## 1. The analytic simulator against Mitsuba renders")
    # the smoke renders are too noisy for the beyond-noise target: not testable, not FAIL
    row = next(r for r in checks if r["check"].startswith("error beyond render noise"))
    assert row["result"] == NOT_TESTABLE
    for name, (value, err) in cal["parameters"].items():
        label, f = param_label(name)
        row = next(line for line in lines if line.startswith(f"| {label} |"))
        shown = [float(x) for x in _numbers(row.split("|")[2])]
        assert shown[0] == pytest.approx(value * f, rel=1e-3)
    # ablation rows: mean ± std over the seeds of the ablation's results.json
    res = json.loads((out / "codesign" / "results.json").read_text())
    assert res["seeds"] == [0, 1] and "2 seeds (0, 1)" in md and "95 % CI over seeds" in md
    for key in ("learned_gabor", "fixed_gabor"):
        r = res["ablation"][key]
        line = next(x for x in md.splitlines() if x.startswith(f"| {r['label']} |"))
        rmse, rmse_sd, mae = (float(x) for x in _numbers(line)[:3])
        assert rmse == pytest.approx(r["rmse_m_s"]["mean"], abs=6e-5)
        assert rmse_sd == pytest.approx(r["rmse_m_s"]["std"], abs=6e-5)
        assert mae == pytest.approx(r["mae_m_s"]["mean"], abs=6e-5)
    # odometry tables are the evaluation's records through its table functions; Table IV
    # leaves out the resolutions not run and its single-run cells have no spread
    ev = json.loads((out / "odometry" / "summary.json").read_text())
    recs, cfg = ev["trajectories"], ev["config"]
    t3 = table3_markdown(recs, cfg["rates"])
    t4 = table4_markdown(recs, cfg["flow_resolutions"], omit_not_run=True)
    for line in (t3 + t4).strip().splitlines():
        assert line in md
    assert "not run |" not in md and "Not run in this suite: 256×256" in md
    t4_rows = [x for x in t4.splitlines() if x.startswith("| ") and "Resolution" not in x]
    assert len(recs) == 1 and t4_rows and all("±" not in x and "(1 run)" in x for x in t4_rows)
    # learned mask parameters are the run's mask file
    mp = (ablation_run(out / "codesign", "learned_gabor") / "mask_params.toml").read_text()
    xi0 = float(re.search(r"xi0 = ([\d.]+)", mp).group(1))
    assert f"xi0 = {xi0:.4g}" in md


def test_second_run_reuses_everything_and_a_lost_step_is_redone(demo):
    out, s = demo
    again = run_demo(out, "smoke", log=lambda *_: None)
    assert again.reused == STEPS
    assert again.report_md.read_text() == s.report_md.read_text()
    # an interrupted demo: the odometry step never finished
    (out / "steps" / "odometry.json").unlink()
    third = run_demo(out, "smoke", log=lambda *_: None)
    assert set(third.reused) == set(STEPS) - {"odometry"}
