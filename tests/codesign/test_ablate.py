import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from codesign.ablate import ablate, ablation_run
from codesign.ablation_tables import ablation_markdown
from codesign.cells import AblationError, JobError, cell_dir, cell_hash
from codesign.config import load_config
from codesign.stats import (
    UNRESOLVED,
    WITHIN,
    WORSE,
    mean_std,
    paired_bootstrap_rmse_ci,
    paired_bootstrap_rmse_ratio_ci,
    paired_t_ci,
    ratio_verdict,
    t_ci,
)
from codesign.train import train
from codesign.variants import VARIANTS, seeded_config
from optics.masks import MaskParams

# slow: every test but a few reads the module's ablation (the `result` fixture trains its cells)
pytestmark = pytest.mark.slow

SEEDS = (0, 1)


def _cfg():
    return load_config("tiny").with_section("train", epochs=1)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("ablate")
    res = ablate(_cfg(), out, height_ranges=(0.0, 0.5), seeds=SEEDS, progress=False)
    return out, res


def test_ablation_table_shows_mean_and_std_over_seeds(result):
    out, res = result
    md = (out / "ablation.md").read_text()
    assert "| Configuration | RMSE (m/s) | MAE (m/s) |" in md
    assert (
        "Config `tiny`" in md and "scale 1" in md and "CPU cores" in md and "2 seeds (0, 1)" in md
    )
    for key, v in VARIANTS.items():
        per_seed = res["ablation"][key]["seeds"]
        assert set(per_seed) == {"0", "1"}
        for c in per_seed.values():
            t = c["test"]
            # the stored per-window errors are the cell's test errors, and both summaries
            # are computed from them
            e = np.array(c["test_err_m_s"])
            assert t["n"] == e.size == 4
            assert t["rmse_m_s"] == pytest.approx(np.sqrt(np.mean(e**2)))
            assert t["mae_m_s"] == pytest.approx(np.mean(np.abs(e)))
        ms = mean_std([c["test"]["rmse_m_s"] for c in per_seed.values()])
        row = next(line for line in md.splitlines() if line.startswith(f"| {v['label']} |"))
        assert f"{ms.mean:.4f} ± {ms.std:.4f}" in row


def test_every_seed_trains_on_the_same_data_and_the_seed_changes_the_model(result):
    out, res = result
    split = json.loads((out / "split.json").read_text())
    for key in ("learned_gabor", "fixed_gabor", "no_sine", "no_envelope", "freeform"):
        for c in res["ablation"][key]["seeds"].values():
            assert json.loads((out / c["run"] / "split.json").read_text()) == split
    lg = res["ablation"]["learned_gabor"]["seeds"]
    assert lg["0"]["test_err_m_s"] != lg["1"]["test_err_m_s"]
    fixed = MaskParams.load(
        out / res["ablation"]["fixed_gabor"]["seeds"]["1"]["run"] / "mask_params.toml"
    )
    assert (fixed.xi0, fixed.sigma, fixed.alpha) == pytest.approx((6.0, 1.0, 1.0))
    ff = res["ablation"]["freeform"]["seeds"]["0"]["run"]
    assert MaskParams.load(out / ff / "mask_params.toml").kind == "freeform"


def test_cell_errors_reproduce_the_trainings_own_test_evaluation(result):
    out, res = result
    for key in ("learned_gabor", "fixed_gabor"):
        for c in res["ablation"][key]["seeds"].values():
            m = json.loads((out / c["run"] / "metrics.json").read_text())
            assert c["test"]["rmse_m_s"] == pytest.approx(m["test"]["rmse_m_s"], rel=1e-6)


def test_paired_intervals_are_computed_from_the_stored_values(result):
    out, res = result
    comp = {(c["a"], c["b"]): c for c in res["comparisons"]}
    c = comp[("learned_gabor", "fixed_gabor")]
    a, b = res["ablation"]["learned_gabor"]["seeds"], res["ablation"]["fixed_gabor"]["seeds"]
    t = paired_t_ci([a[s]["test"]["rmse_m_s"] for s in a], [b[s]["test"]["rmse_m_s"] for s in a])
    assert c["seeds_ci"]["lo"] == pytest.approx(t.lo) and c["seeds_ci"]["hi"] == pytest.approx(t.hi)
    w = paired_bootstrap_rmse_ci(
        [a[s]["test_err_m_s"] for s in a], [b[s]["test_err_m_s"] for s in a], n_boot=4000
    )
    assert c["windows_ci"]["lo"] == pytest.approx(w.lo) and c["windows_ci"]["hi"] == pytest.approx(
        w.hi
    )
    assert ("fixed_gabor", "analytic") in comp
    assert ("streaming", "learned_gabor") in comp
    md = (out / "ablation.md").read_text()
    assert "95 % CI over seeds" in md and "paired bootstrap" in md and "n − 1 degrees" in md
    # the report is rebuilt from results.json alone
    assert ablation_markdown(json.loads((out / "results.json").read_text())) == md


def test_height_table_rows_by_columns_and_the_base_row_is_table_one_run(result):
    out, res = result
    md = (out / "height.md").read_text()
    assert "Train height range" in md and "$h_{nom} \\pm 50\\%$" in md
    rows = res["height"]["rows"]
    assert set(rows) == {"0", "0.5"}
    for r in rows.values():
        assert set(r["rmse_m_s"]) == {"0", "0.5"} and set(r["seeds"]) == {"0", "1"}
        assert r["rmse_m_s"]["0.5"]["n"] == 2
    for s in ("0", "1"):
        assert rows["0"]["seeds"][s]["run"] == res["ablation"]["learned_gabor"]["seeds"][s]["run"]
        assert rows["0.5"]["seeds"][s]["run"] != rows["0"]["seeds"][s]["run"]


def test_rerun_reuses_finished_cells(result):
    out, res = result
    cell = out / res["ablation"]["learned_gabor"]["seeds"]["0"]["run"] / "checkpoint.pt"
    before = cell.stat().st_mtime_ns
    again = ablate(
        _cfg(), out, tables=("ablation",), variants=("learned_gabor",), seeds=SEEDS, progress=False
    )
    assert again["ablation"]["learned_gabor"] == res["ablation"]["learned_gabor"]
    assert cell.stat().st_mtime_ns == before


def test_a_changed_config_gets_its_own_cells(result):
    cfg = _cfg().resolved()
    a = seeded_config(cfg, "learned_gabor", 0)
    b = seeded_config(cfg.with_section("train", lr=2e-3), "learned_gabor", 0)
    c = seeded_config(cfg.with_section("electronics", gain_v=5.0), "learned_gabor", 0)
    assert len({cell_hash(a), cell_hash(b), cell_hash(c), cell_hash(a.replace(seed=1))}) == 4
    assert cell_hash(a) == cell_hash(seeded_config(cfg, "learned_gabor", 0))
    assert a.data_seed == 0 and seeded_config(cfg, "learned_gabor", 3).data_seed == 0


def test_an_interrupted_cell_resumes_to_the_uninterrupted_result(result, tmp_path):
    """A kill in the middle of a cell's training: the same command finishes it."""
    out0, res0 = result
    out = tmp_path / "ablate"
    shutil.copytree(out0, out)
    vcfg = seeded_config(_cfg().resolved(), "learned_gabor", 1)
    d = cell_dir(out, "learned_gabor", vcfg)
    shutil.rmtree(d)
    train(vcfg, d, stop_after_steps=1, progress=False)
    assert not (d / "metrics.json").exists() and not (d / "cell.json").exists()
    again = ablate(
        _cfg(), out, tables=("ablation",), variants=("learned_gabor",), seeds=SEEDS, progress=False
    )
    want = res0["ablation"]["learned_gabor"]["seeds"]["1"]
    got = again["ablation"]["learned_gabor"]["seeds"]["1"]
    assert got["test_err_m_s"] == want["test_err_m_s"]


def test_a_cell_from_another_config_is_an_error_not_reused(result, tmp_path):
    out0, res0 = result
    out = tmp_path / "ablate"
    shutil.copytree(out0, out)
    cell = out / res0["ablation"]["analytic"]["seeds"]["0"]["run"] / "cell.json"
    js = json.loads(cell.read_text())
    cell.write_text(json.dumps({**js, "config_hash": "0123456789ab"}))
    with pytest.raises(AblationError, match="stale"):
        ablate(
            _cfg(), out, tables=("ablation",), variants=("analytic",), seeds=SEEDS, progress=False
        )


def test_ablation_run_picks_the_best_validation_seed(result):
    out, res = result
    cells = res["ablation"]["learned_gabor"]["seeds"]
    best = min(cells, key=lambda s: cells[s]["val"]["rmse_m_s"])
    assert ablation_run(out, "learned_gabor") == out / cells[best]["run"]
    assert ablation_run(out, "learned_gabor", seed=1) == out / cells["1"]["run"]
    with pytest.raises(AblationError, match="not 7"):
        ablation_run(out, "learned_gabor", seed=7)


def test_bad_seeds_are_rejected():
    with pytest.raises(ValueError, match="distinct"):
        ablate(_cfg(), "/nonexistent/never", seeds=(0, 0))


def test_cli_rejects_malformed_seeds_without_a_traceback(tmp_path, capsys):
    from mvio.cli import main

    with pytest.raises(SystemExit) as e:
        main(["ablate", "--config", "tiny", "--out", str(tmp_path / "a"), "--seeds", "0,x"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--seeds: expected comma-separated integers, got 'x' in '0,x'" in err
    assert "Traceback" not in err
    assert not (tmp_path / "a").exists()


def test_streaming_over_tcn_ratio_and_its_verdict_come_from_the_stored_errors(result):
    out, res = result
    (r,) = res["ratios"]
    assert (r["a"], r["b"], r["limit"]) == ("streaming", "learned_gabor", 1.10)
    a, b = res["ablation"]["streaming"]["seeds"], res["ablation"]["learned_gabor"]["seeds"]
    ratios = [a[s]["test"]["rmse_m_s"] / b[s]["test"]["rmse_m_s"] for s in a]
    t = t_ci(ratios)
    w = paired_bootstrap_rmse_ratio_ci(
        [a[s]["test_err_m_s"] for s in a], [b[s]["test_err_m_s"] for s in a], n_boot=4000
    )
    assert (r["seeds_ci"]["lo"], r["seeds_ci"]["hi"]) == pytest.approx((t.lo, t.hi))
    assert (r["windows_ci"]["lo"], r["windows_ci"]["hi"]) == pytest.approx((w.lo, w.hi))
    # one estimate for both intervals: the mean of the per-seed ratios
    assert r["windows_ci"]["estimate"] == pytest.approx(np.mean(ratios))
    assert r["seeds_ci"]["estimate"] == pytest.approx(np.mean(ratios))
    assert r["verdict"] == ratio_verdict([(t.lo, t.hi), (w.lo, w.hi)], 1.10)
    md = ablation_markdown(res)  # (a later test rewrites the fixture's ablation.md)
    text = {WITHIN: "within 10 %", WORSE: "more than 10 % worse", UNRESOLVED: "not resolved"}
    line = next(x for x in md.splitlines() if x.startswith("- Streaming / TCN decoder"))
    assert text[r["verdict"]] in line
    assert f"| {np.mean(ratios):.3f} | [{t.lo:.3f}, {t.hi:.3f}] | [{w.lo:.3f}, {w.hi:.3f}] |" in md


def _files(root):
    return {p: p.stat().st_mtime_ns for p in sorted(root.rglob("*")) if p.is_file()}


def test_jobs_2_computes_the_cells_of_jobs_1_and_a_rerun_reuses_them(result, tmp_path, monkeypatch):
    """Two worker processes give the serial run's cells bit for bit (a partly trained cell
    resumes from its checkpoint), and a second run trains nothing."""
    out0, res0 = result
    assert _cfg().train.threads == 1  # as in each job: the same bits
    out = tmp_path / "jobs"
    vcfg = seeded_config(_cfg().resolved(), "learned_gabor", 1)
    train(vcfg, cell_dir(out, "learned_gabor", vcfg), stop_after_steps=1, progress=False)
    # Table II's h_nom row shares its folders with Table I's Learned Gabor: evaluated once
    # that is trained, by whichever job is free
    kw = dict(variants=("learned_gabor", "analytic"), height_ranges=(0.0,), seeds=SEEDS)
    res = ablate(_cfg(), out, progress=False, jobs=2, **kw)
    for key in kw["variants"]:
        for s in ("0", "1"):
            got, want = res["ablation"][key]["seeds"][s], res0["ablation"][key]["seeds"][s]
            assert got["run"] == want["run"]
            assert got["test_err_m_s"] == want["test_err_m_s"]  # exact
    for s in ("0", "1"):
        got, want = res["height"]["rows"]["0"]["seeds"][s], res0["height"]["rows"]["0"]["seeds"][s]
        assert got["run"] == want["run"] and got["test"] == {"0": want["test"]["0"]}
    # every cell was claimed by a worker process (its pid is in the folder's lock file)
    pids = {int((out / c["run"] / ".lock").read_text()) for c in _cells(res)}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    # the tables say the cells were computed by one-thread processes, whatever the
    # assembling process runs with
    ((where, n),) = res["cells_computed_on"].items()
    assert ", 1 threads, no GPU" in where and n == len(list(_cells(res))) == 6
    assert f"Cells computed on: {where} (6 cells)." in (out / "ablation.md").read_text()
    before = _files(out / "runs")
    again = ablate(_cfg(), out, progress=False, jobs=2, **kw)
    assert _files(out / "runs") == before  # no cell file written, no checkpoint touched
    assert again["ablation"] == res["ablation"] and again["height"] == res["height"]


def _cells(res):
    yield from (c for v in res["ablation"].values() for c in v["seeds"].values())
    yield from (c for row in res["height"]["rows"].values() for c in row["seeds"].values())


def test_a_failing_job_stops_the_run_with_an_error_naming_its_cell(result, tmp_path):
    out0, res0 = result
    out = tmp_path / "jobs"
    vcfg = seeded_config(_cfg().resolved(), "learned_gabor", 0)
    bad = cell_dir(out, "learned_gabor", vcfg)
    bad.mkdir(parents=True)
    fixed = out0 / res0["ablation"]["fixed_gabor"]["seeds"]["0"]["run"] / "checkpoint.pt"
    shutil.copy(fixed, bad / "checkpoint.pt")  # another config's checkpoint in this cell
    with pytest.raises(JobError, match="written by another config") as e:
        ablate(
            _cfg(),
            out,
            tables=("ablation",),
            variants=("learned_gabor",),
            seeds=(0,),
            progress=False,
            jobs=2,
        )
    assert str(bad) in str(e.value) and "Learned Gabors (ours), seed 0" in str(e.value)
    assert not (bad / "cell.json").exists() and "Traceback" not in str(e.value)


def test_bad_jobs_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="jobs must be an integer >= 1, got 0"):
        ablate(_cfg(), tmp_path / "a", jobs=0)
    with pytest.raises(ValueError, match="threads = 2"):
        ablate(_cfg().with_section("train", threads=2), tmp_path / "b", jobs=2)


def test_cli_jobs_must_be_positive_and_fit_the_configs_threads(tmp_path, capsys):
    from mvio.cli import main

    with pytest.raises(SystemExit) as e:
        main(["ablate", "--config", "tiny", "--out", str(tmp_path / "a"), "--jobs", "0"])
    assert e.value.code == 2 and "--jobs: must be >= 1, got '0'" in capsys.readouterr().err
    tiny = (Path(__file__).parents[2] / "configs" / "tiny.toml").read_text()
    assert "\nthreads = 1" in tiny
    cfg = tmp_path / "threads2.toml"
    cfg.write_text(tiny.replace("\nthreads = 1", "\nthreads = 2"))
    rc = main(["ablate", "--config", str(cfg), "--out", str(tmp_path / "b"), "--jobs", "2"])
    err = capsys.readouterr().err
    assert rc == 2 and "[train] threads = 2" in err and "Traceback" not in err


def test_cell_hash_ignores_ground_settings_only_on_flat_still_ground():
    """On flat, still ground the terrain and attitude settings cannot act, so they are not
    part of a cell's identity; once the ground undulates (or the chassis vibrates) they are."""
    flat = seeded_config(load_config("study").resolved(), "learned_gabor", 1)
    ident = flat.identity()
    assert not any(k in ident for k in flat.synth.GROUND_FIELDS)
    assert cell_hash(flat.with_section("synth", wheelbase_m=0.5)) == cell_hash(flat)
    rough = flat.with_section("synth", terrain_amplitude_m=1e-3)
    assert cell_hash(rough) != cell_hash(flat)
    assert cell_hash(rough.with_section("synth", wheelbase_m=0.5)) != cell_hash(rough)
    shaky = flat.with_section("synth", pitch_vibration_rad=0.01)
    assert cell_hash(shaky) != cell_hash(flat)
    assert "wheelbase_m" in shaky.identity() and "wheelbase_m" in flat.dumps()


def test_cell_hash_ignores_the_table_of_the_decoder_not_trained():
    """A TCN cell cannot depend on ``[streaming]`` nor a streaming cell on ``[tcn]``: changing
    the other decoder's architecture keeps the cell's name, changing its own does not."""
    cfg = load_config("study").resolved()
    tcn = seeded_config(cfg, "learned_gabor", 0)
    stream = seeded_config(cfg, "streaming", 0)
    assert "[streaming]" not in tcn.identity() and "[tcn]" in tcn.identity()
    assert "[tcn]" not in stream.identity() and "[streaming]" in stream.identity()
    wide = tcn.with_section("streaming", hidden=128)
    assert cell_hash(wide) == cell_hash(tcn)
    assert cell_hash(stream.with_section("streaming", hidden=128)) != cell_hash(stream)
    assert cell_hash(stream.with_section("tcn", dropout=0.2)) == cell_hash(stream)
    assert cell_hash(tcn.with_section("tcn", dropout=0.2)) != cell_hash(tcn)


def test_the_published_study_cells_keep_their_names():
    """README's study tables come from these cell folders (runs/study/runs/...): the same
    command must find them again, so their content hashes are locked here. (They changed
    once, when the identity dropped the table of the decoder not trained; the cells of
    the 2026-12-15 study were ``learned_gabor-s1-cd7cc615b18f`` etc. The streaming cells
    changed again with the study's own streaming recipe, ``[streaming]`` in study.toml:
    the earlier 5-seed table's were ``streaming-s0-a1d4d90276eb`` etc.)"""
    # computed on the AMX Xeon, where precision "auto" is bf16
    cfg = load_config("study").with_section("train", precision="bf16").resolved()
    names = {
        str(cell_dir(Path("runs/study"), k, seeded_config(cfg, k, s)).name)
        for k, s in (("learned_gabor", 1), ("streaming", 0), ("fixed_gabor", 2))
    }
    assert names == {
        "learned_gabor-s1-b1d0be4ead59",
        "streaming-s0-fe12705dcaeb",
        "fixed_gabor-s2-b9f9062ba5b9",
    }


def test_a_subset_table_has_blank_rows_only_between_groups_it_shows(result):
    _, res = result
    sub = {**res, "ablation": {k: res["ablation"][k] for k in ("learned_gabor", "streaming")}}
    table = [x for x in ablation_markdown(sub).splitlines() if x.startswith("| ")]
    assert "| | | | |" not in table  # one group: no separator
    full = [x for x in ablation_markdown(res).splitlines() if x.startswith("| ")]
    blanks = [i for i, x in enumerate(full) if x == "| | | | |"]  # three groups, all shown
    assert len(blanks) == 2 and all(full[i + 1] != "| | | | |" for i in blanks)


# ----------------------------------------------------------------------------- publishing
def _study_copy(out: Path, res: dict, tmp_path: Path) -> Path:
    """A study folder holding the fixture's own results.json and config.toml."""
    study = tmp_path / "study"
    study.mkdir()
    (study / "results.json").write_text(json.dumps(res, default=float))
    shutil.copy(out / "config.toml", study / "config.toml")
    (study / "runs").symlink_to(out / "runs")
    return study


def test_published_study_rebuilds_its_intervals_from_the_committed_cells(result, tmp_path):
    from codesign import paper
    from codesign.ablation_tables import compare
    from codesign.published import PublishError, publish, rebuild_ablation

    out, res = result
    # the fixture's results (other tests rerun ablate on subsets in its folder)
    study = _study_copy(out, res, tmp_path)
    dest = tmp_path / "docs" / "results" / "tiny"
    written = publish(study, dest, out_name="runs/tiny-ablate")
    assert dest / "ablation.json" in written and dest / "height.json" in written
    summary = json.loads((dest / "ablation.json").read_text())
    assert summary["config_hash"] == res["config_hash"] == cell_hash(_cfg().resolved())
    assert summary["command"] == (
        f"mvio ablate --config {res['config_source']} --tables ablation,height "
        f"--variants {','.join(res['ablation'])} --seeds 0,1 --out runs/tiny-ablate"
    )
    rebuilt = rebuild_ablation(dest / "cells")
    assert set(rebuilt) == set(VARIANTS)
    for key, row in summary["rows"].items():
        # the committed means are those of the per-seed values, and of the cells
        vals = [s["test_rmse_m_s"] for s in row["seeds"].values()]
        assert row["rmse_m_s"]["mean"] == pytest.approx(np.mean(vals), abs=1e-15)
        assert rebuilt[key]["rmse_m_s"] == row["rmse_m_s"]
        assert row["paper_rmse_m_s"] == paper.TABLE_I_RMSE_M_S.get(key)
        if key == "learned_gabor":
            assert row["vs_reference"] is None
            continue
        # every other row is paired against Learned Gabor, and the committed cells alone
        # give the same intervals (a stale or edited JSON would not)
        again = compare(rebuilt, key, "learned_gabor")
        assert row["vs_reference"]["windows_ci"] == again["windows_ci"]
        assert row["vs_reference"]["seeds_ci"] == again["seeds_ci"]
        a = np.array([rebuilt[key]["seeds"][s]["test_err_m_s"] for s in ("0", "1")])
        b = np.array([rebuilt["learned_gabor"]["seeds"][s]["test_err_m_s"] for s in ("0", "1")])
        est = np.mean(np.sqrt((a**2).mean(1)) - np.sqrt((b**2).mean(1)))
        assert again["windows_ci"]["estimate"] == pytest.approx(est)
    # the validation curves are the cells' own logs, one value per epoch
    from codesign.run_folder import read_log

    curves = json.loads((dest / "validation.json").read_text())
    assert "analytic" not in curves and set(curves) == set(VARIANTS) - {"analytic"}
    lg0 = res["ablation"]["learned_gabor"]["seeds"]["0"]
    steps, val = read_log(out / lg0["run"]).validation()
    lg_curve = curves["learned_gabor"]["0"]
    assert lg_curve["steps"] == steps.tolist() and lg_curve["val_rmse_m_s"] == val.tolist()
    log = read_log(out / lg0["run"])
    last = log.columns["rmse"][log.columns["epoch"] == log.columns["epoch"].max()]
    assert lg_curve["train_rmse_m_s"][-1] == pytest.approx(np.sqrt(np.mean(last**2)))
    assert len(lg_curve["train_rmse_m_s"]) == len(lg_curve["val_rmse_m_s"])
    md = (dest / "ablation.md").read_text()
    assert "Beside the paper (arXiv 2605.19990, Table I)" in md
    assert "### Validation RMSE along training" in md
    assert "| Fixed Gabors | 0.076 |" in md
    hs = json.loads((dest / "height.json").read_text())
    assert hs["ranges"] == [0.0, 0.5] and hs["rows"]["0"]["paper_rmse_m_s"]["0.5"] == 1.542
    # Table II rows pair against the h_nom row window for window on each test range
    assert hs["rows"]["0"]["vs_h_nom"] == {"0": None, "0.5": None}
    h = res["height"]["rows"]
    for q in ("0", "0.5"):
        pair = hs["rows"]["0.5"]["vs_h_nom"][q]
        ea = np.array([h["0.5"]["seeds"][s]["test_err_m_s"][q] for s in ("0", "1")])
        eb = np.array([h["0"]["seeds"][s]["test_err_m_s"][q] for s in ("0", "1")])
        # the per-window errors are those the row's RMSE summarises
        assert np.sqrt(np.mean(ea[0] ** 2)) == pytest.approx(
            h["0.5"]["seeds"]["0"]["test"][q]["rmse_m_s"]
        )
        est = np.mean(np.sqrt((ea**2).mean(1)) - np.sqrt((eb**2).mean(1)))
        assert pair["windows_ci"]["estimate"] == pytest.approx(est)
    assert "minus the h_nom row" in (dest / "height.md").read_text()
    # a study without finished_utc (running or interrupted) is refused, and nothing written
    (tmp_path / "running").mkdir()
    unfinished = {k: v for k, v in res.items() if k != "finished_utc"}
    (tmp_path / "running" / "results.json").write_text(json.dumps(unfinished))
    with pytest.raises(PublishError, match="no 'finished_utc'"):
        publish(tmp_path / "running", tmp_path / "nowhere")
    assert not (tmp_path / "nowhere").exists()


# ---------------------------------------------------------------------- Fixed Gabor map
def test_fixed_map_point_6_1_is_table_one_fixed_gabor_cell(result):
    from codesign.fixed_map import fixed_gabor_map, map_cells

    out, res = result
    cfg = _cfg().resolved()
    # the map's (6, 1) cell is Table I's Fixed Gabor cell: same config, same hash, same folder
    (paper_cell,) = map_cells(cfg, (6.0,), (1.0,), (0,))
    assert cell_hash(paper_cell.vcfg) == cell_hash(seeded_config(cfg, "fixed_gabor", 0))
    m = fixed_gabor_map(_cfg(), out, (4.0, 6.0), (1.0,), (0,), progress=False)
    pts = {(p["xi0"], p["sigma"]): p for p in m["points"]}
    fixed0 = res["ablation"]["fixed_gabor"]["seeds"]["0"]
    assert pts[(6.0, 1.0)]["test_rmse_m_s"]["0"] == fixed0["test"]["rmse_m_s"]
    assert pts[(6.0, 1.0)]["config_hashes"]["0"] == fixed0["config_hash"]
    # another point is another trained model (its own folder and errors)
    assert pts[(4.0, 1.0)]["config_hashes"]["0"] != fixed0["config_hash"]
    assert pts[(4.0, 1.0)]["test_rmse_m_s"]["0"] != fixed0["test"]["rmse_m_s"]
    best = min(m["points"], key=lambda p: p["rmse_m_s"]["mean"])
    assert (m["best"]["xi0"], m["best"]["sigma"]) == (best["xi0"], best["sigma"])
    ci = m["best_minus_paper_windows_ci"]
    assert ci["estimate"] <= 0.0 and ci["lo"] <= ci["estimate"] <= ci["hi"]
    assert set(m["learned_masks"]) == {"0", "1"}
    md = (out / "fixed_map.md").read_text()
    assert f"**{best['rmse_m_s']['mean']:.4f}**" in md
    assert (out / "fixed_map.png").stat().st_size > 0
    with pytest.raises(ValueError, match="xi0 = 20 is outside"):
        fixed_gabor_map(_cfg(), out, (20.0,), (1.0,), (0,), progress=False)


# -------------------------------------------------------------- error against motion
def test_breakdown_meets_each_window_error_with_its_own_motion(result, tmp_path):
    from codesign import data as D
    from codesign.breakdown import breakdown, main, regression, window_motion, window_textures

    out, res = result
    ds = D.build_dataset(load_config(out / "config.toml"), splits=("test",))
    w = ds.windows["test"]
    full = D.build_dataset(load_config(out / "config.toml"))
    # the test windows rebuilt alone are the study's (targets and poses, bit for bit)
    assert np.array_equal(w.target.numpy(), full.windows["test"].target.numpy())
    assert np.array_equal(w.poses.numpy(), full.windows["test"].poses.numpy())
    m = window_motion(w)
    # the slope estimator is exact on a ramp; the yaw rate on a constant turn
    t = w.poses[0, :, 0].numpy()
    ramp = D.Windows(
        w.poses[:1].clone(),
        w.target[:1],
        w.target_rev[:1],
        w.grounds[:1],
        w.traj[:1],
        w.start[:1],
        w.h_scale[:1],
        w.mosaic_seed[:1],
        speed=torch.from_numpy(0.3 + 1.7 * t[None, :]),
    )
    ramp.poses[0, :, 3] = torch.from_numpy(-0.8 * t)
    rm = window_motion(ramp)
    assert rm["accel_m_s2"][0] == pytest.approx(1.7, rel=1e-9)
    assert rm["yaw_rate_rad_s"][0] == pytest.approx(0.8, rel=1e-9)
    tex = window_textures(w, load_config(out / "config.toml").geometry, 1)
    # the texture the sensor sees last in each window is the one the mosaic draws there
    from optics.sampling import sensor_origin_world

    xy = sensor_origin_world(w.poses, load_config(out / "config.toml").geometry).numpy()
    for j, g in enumerate(w.grounds):
        assert tex[j] == g.sources[int(g.texture_index(xy[j, -1, 0], xy[j, -1, 1]))].name
    b = breakdown(res["ablation"], w, bins=2, textures=tex)
    for key, row in b["rows"].items():
        errs = np.array([c["test_err_m_s"] for c in res["ablation"][key]["seeds"].values()])
        assert row["rmse_m_s"] == pytest.approx(np.sqrt(np.mean(errs**2)))
        # bin 0 of 2: the half of the windows with the lowest |v| (ties by window order)
        lo = np.argsort(m["speed_m_s"], kind="stable")[: len(m["speed_m_s"]) // 2]
        assert row["speed_m_s"][0] == pytest.approx(np.sqrt(np.mean(errs[:, lo] ** 2)))
        assert b["bins"]["speed_m_s"][0][1] <= b["bins"]["speed_m_s"][1][0]
        pred = errs + w.target.numpy()
        assert row["speed_read_still"][0] == pytest.approx(np.mean(np.abs(pred[:, lo]) < 0.01))
        for name, t in row["texture"].items():
            sel = np.array([x == name for x in tex])
            assert t["n_windows"] == sel.sum()
            assert t["mean_err_m_s"] == pytest.approx(np.mean(errs[:, sel]))
    # a + b v recovers a known line
    v = np.linspace(-1, 1, 50)
    assert regression(v, 0.02 + 0.9 * v) == pytest.approx({"a_m_s": 0.02, "b": 0.9})
    study = _study_copy(out, res, tmp_path)
    assert main([str(study), "--bins", "2"]) == 0
    assert "| Fixed Gabors |" in (study / "breakdown.md").read_text()
    # errors from another data set are refused, naming the mismatch
    short = w.select(slice(0, 2))
    with pytest.raises(ValueError, match="not this study's config"):
        breakdown(res["ablation"], short)
    assert main([str(tmp_path / "nothing")]) == 2
