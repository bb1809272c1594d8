import csv
import json
import math
import shutil

import numpy as np
import pytest

from codesign import curves as C
from codesign import data as D
from codesign.cells import cell_hash
from codesign.config import load_config
from codesign.run_folder import TrainError, read_log
from codesign.train import resume_training, train

# ------------------------------------------------------------------ the verdict, pure
W4 = (375, 750, 1500, 3000)
HALVING = (0.08, 0.04, 0.02, 0.01)  # RMSE halves per doubling: gain 50 %
FLAT = (0.050, 0.049, 0.0485, 0.048)  # gain about 1 %


@pytest.mark.parametrize(
    "windows, val, train, low_noise, limits",
    [
        (W4, HALVING, 0.003, None, ("data",)),  # fits training far better, data still helps
        (W4, FLAT, 0.046, 0.047, ("capacity",)),  # fits no better, data and noise do not help
        (W4, FLAT, 0.046, 0.020, ("signal-to-noise",)),  # less noise: -58 %
        (W4, HALVING, 0.003, 0.005, ("data", "signal-to-noise")),
        (W4, FLAT, 0.010, 0.047, ()),  # fits better, yet neither data nor noise helps
        ((3000,), (0.02,), 0.005, None, ("data",)),  # one size: the fit alone
        (W4, FLAT, 0.046, None, ("capacity",)),  # noise not measured: capacity, said so
        (W4, HALVING, 0.007, 0.0095, ("data",)),  # fit exactly 0.7: "clearly better"
    ],
)
def test_limit_verdict_on_constructed_curves(windows, val, train, low_noise, limits):
    v = C.limit_verdict(windows, val, train, low_noise)
    assert not v.reached
    assert v.limits == limits
    assert v.label == (" + ".join(limits) if limits else "undetermined")
    assert v.fit_ratio == pytest.approx(train / val[-1])
    if low_noise is None:
        assert v.noise_gain is None and any("not measured" in r for r in v.reasons)


def test_limit_verdict_numbers_are_the_closed_forms():
    # two doublings from 1000 to 4000 windows cut the RMSE 4x: 50 % per doubling
    v = C.limit_verdict((1000, 4000), (0.04, 0.01), 0.002, 0.008)
    assert v.gain_per_doubling == pytest.approx(0.5)
    assert v.noise_gain == pytest.approx(0.2)
    assert v.fit_ratio == pytest.approx(0.2)
    assert v.limits == ("data",)  # noise gain 20 % < 30 %
    reached = C.limit_verdict(W4, (0.02, 0.01, 0.005, 0.004), 0.001)
    assert reached.reached and reached.limits == () and reached.label == "target reached"
    # a stricter rule changes the answer where the numbers lie between the thresholds
    strict = C.LimitRule(noise_gain=0.1)
    assert C.limit_verdict((1000, 4000), (0.04, 0.01), 0.002, 0.008, rule=strict).limits == (
        "data",
        "signal-to-noise",
    )
    assert "30%" in C.LimitRule().text() and "0.7" in C.LimitRule().text()


def test_limit_verdict_refuses_malformed_inputs():
    with pytest.raises(ValueError, match="strictly increasing"):
        C.limit_verdict((750, 375), (0.1, 0.1), 0.1)
    with pytest.raises(ValueError, match="equal-length"):
        C.limit_verdict((375, 750), (0.1,), 0.1)
    with pytest.raises(ValueError, match=r"LimitRule.fit_ratio must be in \(0, 1\), got 1.5"):
        C.LimitRule(fit_ratio=1.5)


# ------------------------------------------------------------------ plans and overrides
@pytest.fixture(scope="module")
def tiny():
    # 0.25 s windows: a quarter of the simulation and TCN time of the test config
    return load_config("tiny").with_section("data", window_samples=250)


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"windows": (0, 8)}, "got 0"),
        (
            {"windows": (8, 17)},
            "17 training windows asked for, but the data set of config 'tiny' has 16",
        ),
        ({"windows": (8, 8)}, "distinct"),
        ({"windows": ()}, "at least one"),
        ({"windows": (8,), "schedules": ("base", "nope")}, "unknown schedule 'nope'"),
        ({"windows": (8,), "noise_scales": (1.0,)}, "got 1.0"),
        ({"windows": (8,), "noise_scales": (-0.5,)}, "got -0.5"),
        (
            {"windows": (8,), "schedules": ("x",), "override_sets": {"x": {"train": {"lrr": 1}}}},
            "lrr",
        ),
        (
            {"windows": (8,), "schedules": ("x",), "override_sets": {"x": {"train": {"lr": -1.0}}}},
            "lr must be >= 0, got -1.0",
        ),
        (
            {"windows": (8,), "schedules": ("x",), "override_sets": {"x": {"data": {"seed": 3}}}},
            "changes 'data'",
        ),
    ],
)
def test_plan_refuses_bad_requests_naming_the_value(tiny, tmp_path, kw, needle):
    with pytest.raises(C.CurveError) as e:
        C.plan_curve(tiny, tmp_path / "c", **kw)
    assert needle in str(e.value)
    assert not (tmp_path / "c").exists()


def test_override_file_errors_name_the_file_and_set(tmp_path):
    f = tmp_path / "sets.toml"
    f.write_text("[slow.train]\nlr = 1e-5\n[wide.tcn]\nhead_hidden = 32\n")
    assert C.load_override_sets(f) == {
        "slow": {"train": {"lr": 1e-5}},
        "wide": {"tcn": {"head_hidden": 32}},
    }
    f.write_text("[fast.train]\nlr = 1e-5\n")
    with pytest.raises(C.CurveError, match="'fast' is a built-in"):
        C.load_override_sets(f)
    f.write_text("[slow.geometry]\nh_nom_m = 0.1\n")
    with pytest.raises(C.CurveError, match="sets.toml.*'slow' changes 'geometry'"):
        C.load_override_sets(f)
    with pytest.raises(C.CurveError, match="not found.*missing.toml"):
        C.load_override_sets(tmp_path / "missing.toml")


def test_overrides_and_noise_variants_change_only_what_they_name(tiny, tmp_path):
    base = tiny.resolved()
    same = C.apply_overrides(base, "base", {})
    assert same == base and cell_hash(same) == cell_hash(base)
    fast = C.apply_overrides(base, "fast", C.BUILTIN_SCHEDULES["fast"](base))
    assert fast.train.lr == pytest.approx(10 * base.train.lr) and fast.train.lr_decay == 0.01
    assert fast.replace(train=base.train) == base
    q = C.noise_scaled(base, 0.1)
    assert q.electronics.read_noise_v == pytest.approx(0.1 * base.electronics.read_noise_v)
    # uniform quantisation noise LSB / sqrt(12): 3 more bits scale it by 1/8, about 0.1
    assert q.electronics.adc_bits == base.electronics.adc_bits + 3
    z = C.noise_scaled(base, 0.0).electronics
    assert not z.read_noise and not z.quantisation and z.gain_v == base.electronics.gain_v
    plan = C.plan_curve(tiny, tmp_path, windows=(4, 8, 16), schedules=("base", "fast"))
    again = C.plan_curve(tiny, tmp_path, windows=(16, 8, 4), schedules=("base", "fast"))
    assert [r.run_dir for r in plan.runs] == [r.run_dir for r in again.runs]
    assert len({r.run_dir for r in plan.runs}) == 6
    b = tiny.train.batch_size
    assert [r.steps for r in plan.runs[:3]] == [
        tiny.train.epochs * math.ceil(n / b) for n in (4, 8, 16)
    ]
    eq = C.plan_curve(tiny, tmp_path, windows=(4, 8, 16), equal_steps=True)
    assert {r.steps for r in eq.runs} == {tiny.train.epochs * math.ceil(16 / b)}
    assert eq.runs[-1].run_dir == plan.runs[2].run_dir  # the largest size is the same run


# ------------------------------------------------------------------ a curve on tiny
WINDOWS = (8, 16)


@pytest.fixture(scope="module")
def done(tiny, tmp_path_factory):
    """A curve (8 and 16 windows, and the noise-free 16), its first run interrupted after
    one step beforehand; then the same curve again."""
    out = tmp_path_factory.mktemp("curve")
    plan = C.plan_curve(tiny, out, windows=WINDOWS, noise_scales=(0.0,))
    r8 = plan.runs[0]
    full = D.build_dataset(plan.base)
    train(
        r8.config, r8.run_dir, dataset=C.subset_dataset(full, 8), stop_after_steps=1, progress=False
    )
    spare = out.parent / (out.name + "-partial")
    shutil.copytree(r8.run_dir, spare)
    first = C.curve(plan, out, progress=False, log=lambda s: None)
    files = {p: p.read_bytes() for p in (out / "runs").rglob("*") if p.suffix in (".json", ".pt")}
    plan2 = C.plan_curve(tiny, out, windows=WINDOWS, noise_scales=(0.0,))
    second = C.curve(plan2, out, progress=False, log=lambda s: None)
    return out, plan, full, spare, first, second, files


@pytest.mark.slow
def test_an_interrupted_run_resumes_and_a_rerun_trains_nothing(done):
    out, plan, _, _, first, second, files = done
    assert [r["action"] for r in first["runs"]] == ["resumed", "trained", "trained"]
    assert [r["steps"] for r in first["runs"]] == [r.steps for r in plan.runs]
    # the resumed run logged every step once, as an uninterrupted one does (log_every 1)
    assert list(read_log(plan.runs[0].run_dir).steps) == [1, 2]
    assert [r["action"] for r in second["runs"]] == ["reused"] * 3
    after = {p: p.read_bytes() for p in (out / "runs").rglob("*") if p.suffix in (".json", ".pt")}
    assert after == files  # metrics.json, checkpoints and curve cells untouched
    strip = [{k: v for k, v in r.items() if k != "action"} for r in first["runs"]]
    assert [{k: v for k, v in r.items() if k != "action"} for r in second["runs"]] == strip
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(
        r.run_dir.name for r in plan.runs
    )


@pytest.mark.slow
def test_smaller_training_sets_are_subsets_of_the_larger(done):
    _, plan, full, _, _, _, _ = done
    split = {r.key: json.loads((r.run_dir / "split.json").read_text()) for r in plan.runs}
    small, big = split["base-n8"], split["base-n16"]
    for k in ("traj", "start", "h_scale", "mosaic_seed"):
        assert small["windows"]["train"][k] == big["windows"]["train"][k][:8]
    for s in ("val", "test"):
        assert small["windows"][s] == big["windows"][s] == full.split["windows"][s]
    assert small["train_subset"] == {"first": 8, "of": 16}
    assert big == json.loads(full.split_json())  # all 16: the config's own data set
    sub = C.subset_dataset(full, 8)
    assert np.array_equal(sub.windows["train"].poses, full.windows["train"].poses[:8])
    assert sub.windows["train"].grounds == full.windows["train"].grounds[:8]
    assert sub.windows["val"] is full.windows["val"]


@pytest.mark.slow
def test_the_validation_reader_returns_what_log_csv_holds(done):
    _, plan, _, _, first, _, _ = done
    for r, row in zip(plan.runs, first["runs"]):
        with open(r.run_dir / "log.csv", newline="") as fh:
            rows = [x for x in csv.DictReader(fh) if x["val_rmse"] != ""]
        steps, val = read_log(r.run_dir).validation()
        assert steps.tolist() == [int(x["step"]) for x in rows]
        assert val.tolist() == [float(x["val_rmse"]) for x in rows]  # exactly, no rounding
        assert row["val_curve"] == {"steps": steps.tolist(), "val_rmse_m_s": val.tolist()}
        m = json.loads((r.run_dir / "metrics.json").read_text())
        assert row["last_val_rmse_m_s"] == m["val"]["rmse_m_s"]  # the final model, both ways
        assert row["best_val"]["rmse_m_s"] == min(val)


@pytest.mark.slow
def test_outputs_hold_the_table_the_verdict_and_the_figures(done):
    out, plan, _, _, first, _, _ = done
    res = json.loads((out / "curves.json").read_text())
    assert res["complete"] and [r["key"] for r in res["runs"]] == [r.key for r in plan.runs]
    rows = {r["key"]: r for r in res["runs"]}
    cells = {r.key: json.loads((r.run_dir / C.CELL_FILE).read_text()) for r in plan.runs}
    assert rows["base-n16"]["train_rmse_m_s"] == cells["base-n16"]["train"]["rmse_m_s"]
    assert cells["base-n16"]["train"]["n"] == 16 and cells["base-n8"]["train"]["n"] == 8
    want = C.limit_verdict(
        WINDOWS,
        [rows["base-n8"]["val_rmse_m_s"], rows["base-n16"]["val_rmse_m_s"]],
        rows["base-n16"]["train_rmse_m_s"],
        rows["base-n16-noise0"]["val_rmse_m_s"],
    )
    assert res["verdict"]["label"] == want.label and res["verdict"]["reasons"] == list(want.reasons)
    for r in res["runs"]:  # the cell's per-window test errors are metrics.json's test set
        m = json.loads((out / r["run"] / "metrics.json").read_text())
        e = np.asarray(cells[r["key"]][C.TEST_ERR])
        assert e.size == m["test"]["n"]
        assert r["test_rmse_ci"]["estimate"] == pytest.approx(m["test"]["rmse_m_s"], rel=1e-5)
        assert r["test_rmse_ci"]["lo"] <= r["test_rmse_ci"]["estimate"] <= r["test_rmse_ci"]["hi"]
    # every run but the primary ones against the primary run at its size: here only the
    # noise-free run; the estimate is the difference of the two test RMSEs
    (d,) = res["differences"]
    assert (d["a"], d["b"]) == ("base-n16-noise0", "base-n16")
    want_d = rows["base-n16-noise0"]["test_rmse_m_s"] - rows["base-n16"]["test_rmse_m_s"]
    assert d["estimate"] == pytest.approx(want_d, rel=1e-4, abs=1e-7)
    assert d["lo"] <= d["estimate"] <= d["hi"]
    md = (out / "curves.md").read_text()
    assert f"| base-n16-noise0 | base-n16 | {d['estimate']:+.4f} [" in md
    assert md.startswith("### Learning curve of `tiny`\n") and "incomplete" not in md
    assert f"**Limit: {want.label}.**" in md and C.LimitRule().text() in md
    for r in res["runs"]:
        assert (
            f"| {r['key']} | {r['windows']} | {r['steps']} | {r['best_val']['rmse_m_s']:.4f}" in md
        )
    # where the runs trained: each run folder's own record, counted
    machines = {
        json.loads((out / r["run"] / "metrics.json").read_text())["machine"] for r in res["runs"]
    }
    assert {r["computed_on"] for r in res["runs"]} == machines
    assert len(machines) == 1  # one process trained them all here
    assert f"Runs trained on: {machines.pop()} ({len(res['runs'])} runs). " in md
    for png in ("curve_steps.png", "curve_windows.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_a_cell_without_test_errors_is_completed_from_its_checkpoint(done, tiny, tmp_path):
    out0, plan0 = done[0], done[1]
    out = tmp_path / "curve"
    shutil.copytree(out0, out)
    plan = C.plan_curve(tiny, out, windows=WINDOWS, noise_scales=(0.0,))
    r16 = plan.runs[1]
    cell_path = r16.run_dir / C.CELL_FILE
    full = json.loads(cell_path.read_text())
    cell_path.write_text(json.dumps({k: v for k, v in full.items() if k != C.TEST_ERR}))
    ck = (r16.run_dir / "checkpoint.pt").read_bytes()
    res = C.curve(plan, out, progress=False, log=lambda s: None)
    assert [r["action"] for r in res["runs"]] == ["reused", "evaluated", "reused"]
    assert (r16.run_dir / "checkpoint.pt").read_bytes() == ck  # nothing retrained
    assert json.loads(cell_path.read_text()) == full  # the same errors, recomputed
    assert plan0.runs[1].run_dir.name == r16.run_dir.name


@pytest.mark.slow
def test_mvio_train_resume_refuses_a_subset_run(done):
    spare = done[3]  # base-n8 after 1 of 2 steps: its config alone rebuilds other windows
    with pytest.raises(TrainError, match="not the ones this run was trained on"):
        resume_training(spare, progress=False)


def test_an_unfinished_curve_does_not_look_complete(tiny, tmp_path, monkeypatch):
    plan = C.plan_curve(tiny, tmp_path / "c", windows=(8,))

    def interrupted(self, n):
        raise KeyboardInterrupt

    monkeypatch.setattr(C._Data, "subset", interrupted)
    with pytest.raises(KeyboardInterrupt):
        C.curve(plan, tmp_path / "c", progress=False, log=lambda s: None)
    res = json.loads((tmp_path / "c" / "curves.json").read_text())
    assert res["complete"] is False and res["runs"] == [] and res["verdict"] is None
    md = (tmp_path / "c" / "curves.md").read_text()
    assert "(incomplete: 0 of 1 runs done)" in md.splitlines()[0]
    assert not (tmp_path / "c" / "curve_steps.png").exists()
