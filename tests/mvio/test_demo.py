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
        "## 1. The analytic simulator against Mitsuba renders",
        "## 2. Co-design: masks learned with the TCN",
        "## 3. Planar odometry",
        "## 4. Masks for printing",
        "## What the numbers mean",
    ):
        assert head in md
    html = s.report_html.read_text()
    assert html.count("<table>") >= 5  # parameters, validation, ablation, Tables III and IV
    assert "<h2>" in html and "<img" in html
    # every linked figure and artwork file exists
    for target in re.findall(r"\]\(([^)]+)\)", md):
        assert (out / target).exists(), target
    for ext in ("svg", "pdf"):
        for proc in ("inkjet", "film-20k"):
            assert (out / "masks" / f"masks_{proc}.{ext}").stat().st_size > 1000


def test_report_numbers_come_from_this_run(demo):
    out, s = demo
    md = s.report_md.read_text()
    # calibration parameters: the report's table equals the run's calibration summary
    cal = json.loads((out / "steps" / "calibration.json").read_text())["result"]
    # the differential rows come first, and they are the run's summary.json
    from scenes.calibrate.report import differential_table, load_summary

    table = differential_table(load_summary(cal["summary_path"])["differential"])
    lines = md.splitlines()
    at = [lines.index(x) for x in table]
    assert at == list(range(at[0], at[0] + len(table)))
    assert at[-1] < lines.index("Validation on renders not used in the fit:")
    for name, (value, err) in cal["parameters"].items():
        row = next(line for line in md.splitlines() if line.startswith(f"| {name} |"))
        shown = [float(x) for x in _numbers(row)]
        assert shown[0] == pytest.approx(value, rel=1e-3)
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
    # odometry tables are the evaluation's own files, verbatim
    for name in ("table3.md", "table4.md"):
        for line in (out / "odometry" / name).read_text().strip().splitlines():
            assert line in md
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
