import json

import pytest

from codesign.ablate import VARIANTS, ablate
from codesign.config import load_config
from optics.masks import MaskParams


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("ablate")
    cfg = load_config("tiny").with_section("train", epochs=1)
    res = ablate(cfg, out, height_ranges=(0.0, 0.5), progress=False)
    return out, res


def test_ablation_table_has_every_variant_in_the_papers_layout(result):
    out, res = result
    md = (out / "ablation.md").read_text()
    for key, v in VARIANTS.items():
        assert v["label"] in md
        t = res["ablation"][key]["test"]
        assert t["rmse_m_s"] > 0 and t["mae_m_s"] > 0 and t["mae_m_s"] <= t["rmse_m_s"] + 1e-12
        assert t["n"] == 4
    assert "| Configuration | RMSE (m/s) | MAE (m/s) |" in md
    assert "Config `tiny`" in md and "scale 1" in md and "CPU cores" in md
    js = json.loads((out / "results.json").read_text())
    assert js["config"] == "tiny" and set(js["ablation"]) == set(VARIANTS)


def test_variants_share_one_data_set_and_fixed_masks_stay_fixed(result):
    out, _ = result
    split = json.loads((out / "split.json").read_text())
    for key in ("learned_gabor", "fixed_gabor", "no_sine", "no_envelope", "freeform"):
        assert json.loads((out / key / "split.json").read_text()) == split
    fixed = MaskParams.load(out / "fixed_gabor" / "mask_params.toml")
    assert (fixed.xi0, fixed.sigma, fixed.alpha) == pytest.approx((6.0, 1.0, 1.0))
    assert MaskParams.load(out / "no_sine" / "mask_params.toml").kind == "gabor_single_pair"
    assert MaskParams.load(out / "freeform" / "mask_params.toml").kind == "freeform"


def test_height_table_rows_by_columns(result):
    out, res = result
    md = (out / "height.md").read_text()
    assert "Train height range" in md
    assert "$h_{nom}$" in md and "$h_{nom} \\pm 50\\%$" in md
    rows = res["height"]["rows"]
    assert set(rows) == {"0", "0.5"}
    for r in rows.values():
        assert set(r["test"]) == {"0", "0.5"}
    # the h_nom row reuses the Learned Gabor run of the ablation
    assert rows["0"]["run"] == "learned_gabor"
    assert (out / "height_50" / "metrics.json").exists()


def test_rerun_reuses_finished_variants(result):
    out, res = result
    cfg = load_config("tiny").with_section("train", epochs=1)
    again = ablate(cfg, out, tables=("ablation",), variants=("learned_gabor",), progress=False)
    assert again["ablation"]["learned_gabor"]["test"] == res["ablation"]["learned_gabor"]["test"]


def test_an_interrupted_variant_resumes_to_the_uninterrupted_result(result, tmp_path):
    """Ctrl-C in the middle of a variant's training: the same command finishes it."""
    out0, res0 = result
    import shutil

    from codesign.train import train

    cfg = load_config("tiny").with_section("train", epochs=1)
    out = tmp_path / "ablate"
    shutil.copytree(out0, out)
    shutil.rmtree(out / "learned_gabor")
    from codesign.ablate import variant_config

    train(
        variant_config(cfg.resolved(), "learned_gabor"),
        out / "learned_gabor",
        stop_after_steps=1,
        progress=False,
    )
    assert not (out / "learned_gabor" / "metrics.json").exists()
    again = ablate(cfg, out, tables=("ablation",), variants=("learned_gabor",), progress=False)
    assert again["ablation"]["learned_gabor"]["test"] == res0["ablation"]["learned_gabor"]["test"]
