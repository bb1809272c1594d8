"""The shipped models (codesign/models/, codesign.shipped): each loads by name, matches its
card byte for byte, refuses an edited file, decodes fresh windows at its card's accuracy,
and its card's figures are the ones their commands give."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from codesign.cells import cell_hash
from codesign.checkpoint import CHECKPOINT_KEYS, load_checkpoint
from codesign.run import RunLoadError, heldout_errors, load_run, mask_summary
from codesign.shipped import (
    CARD_FILE,
    MODEL_FILES,
    file_hashes,
    read_card,
    shipped_model_dir,
    shipped_model_names,
)
from codesign.stats import bootstrap_rmse_ci

ROOT = Path(__file__).resolve().parents[2]
NAMES = shipped_model_names()

PUBLISHED_CELLS = {
    # model: the committed ablation cells of its candidates (mvio ablate's own output)
    "paper-tcn": "docs/results/paper-study/cells/learned_gabor-s{seed}.json",
}


def test_the_paper_conditions_model_is_shipped():
    assert "paper-tcn" in NAMES


@pytest.mark.parametrize("name", NAMES)
def test_every_shipped_model_loads_and_agrees_with_its_card(name):
    run = load_run(name)
    card = run.card
    assert run.name == name and run.run_dir == shipped_model_dir(name)
    assert card["files"] == file_hashes(run.run_dir)
    assert card["name"] == name
    ms = mask_summary(run.masks)
    assert {k: card["masks"][k] for k in ms} == ms
    assert card["masks"]["sha256"] == run.masks_sha256
    assert card["decoder"]["kind"] == run.config.decoder
    assert card["decoder"]["parameters"] == run.decoder.tcn.num_parameters()
    assert card["config"]["hash"] == cell_hash(run.config)
    assert card["config"]["name"] == run.config.name
    ckpt = load_checkpoint(run.run_dir / "checkpoint.pt")
    assert set(CHECKPOINT_KEYS) <= set(ckpt) and not {"optimizer", "rng"} & set(ckpt)
    # weights and masks only: float32 parameters and buffers plus a few kB of config
    n_values = sum(v.numel() for v in ckpt["model"].values())
    assert (run.run_dir / "checkpoint.pt").stat().st_size < 4 * n_values + 100_000
    sel = card["selection"]["candidates"]
    chosen = [c for c in sel if c["selected"]]
    assert len(chosen) == 1
    assert chosen[0]["val_rmse_m_s"] == min(c["val_rmse_m_s"] for c in sel)
    assert chosen[0]["val_rmse_m_s"] == card["val"]["rmse_m_s"]


def test_an_unknown_name_lists_the_shipped_models(tmp_path):
    with pytest.raises(RunLoadError, match="shipped models: .*paper-tcn"):
        load_run("no-such-model")
    with pytest.raises(RunLoadError, match="run folder not found"):
        load_run(tmp_path / "nothing")


@pytest.fixture()
def copy(tmp_path):
    dst = tmp_path / "paper-tcn"
    shutil.copytree(shipped_model_dir("paper-tcn"), dst)
    return dst


@pytest.mark.parametrize("file", MODEL_FILES)
def test_one_edited_byte_is_an_error_naming_the_file(copy, file):
    p = copy / file
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x01
    p.write_bytes(bytes(data))
    with pytest.raises(RunLoadError, match=rf"{file}.*does not match its card"):
        load_run(copy)


def test_a_missing_or_extra_file_is_an_error_naming_it(copy):
    (copy / "notes.txt").write_text("x")
    with pytest.raises(RunLoadError, match="notes.txt"):
        load_run(copy)
    (copy / "notes.txt").unlink()
    (copy / "split.json").unlink()
    with pytest.raises(RunLoadError, match="split.json"):
        load_run(copy)


def test_a_copied_model_folder_loads_as_a_path(copy):
    run = load_run(copy)
    assert run.run_dir == copy and run.model_name is None and run.card["name"] == "paper-tcn"


@pytest.mark.parametrize("name", [n for n in NAMES if n in PUBLISHED_CELLS])
def test_the_cards_figures_are_those_of_the_committed_cells(name):
    """Validation and test figures, the interval and the selection: what mvio ablate wrote
    (docs/results/.../cells), re-derived here with codesign.stats."""
    card = read_card(shipped_model_dir(name))
    cells = {
        c["seed"]: json.loads((ROOT / PUBLISHED_CELLS[name].format(seed=c["seed"])).read_text())
        for c in card["selection"]["candidates"]
    }
    for c in card["selection"]["candidates"]:
        assert c["val_rmse_m_s"] == pytest.approx(cells[c["seed"]]["val"]["rmse_m_s"], abs=1e-12)
    cell = cells[card["config"]["seed"]]
    assert cell["config_hash"] == card["config"]["hash"]
    err = np.asarray(card["test"]["per_window_errors_m_s"])
    np.testing.assert_allclose(err, cell["test_err_m_s"], atol=1e-7)
    assert card["test"]["rmse_m_s"] == pytest.approx(cell["test"]["rmse_m_s"], abs=1e-9)
    ci = bootstrap_rmse_ci(cell["test_err_m_s"], level=0.95, n_boot=4000, seed=0)
    assert card["test"]["ci95"] == pytest.approx([ci.lo, ci.hi], abs=1e-12)
    assert card["val"] == cell["val"]
    assert card["masks"]["xi0"] == pytest.approx(cell["mask"]["xi0"], rel=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_re_evaluating_the_documented_subset_gives_the_cards_errors(name):
    """The first N test windows, simulated again and decoded by the shipped files: the
    errors the card stores for them (the tool computed them the same way; float32
    decoding on another CPU may differ in the last bits)."""
    card = read_card(shipped_model_dir(name))
    sub = card["reproduce"]
    err = heldout_errors(name, "test", n=sub["n"])
    np.testing.assert_allclose(err, sub["per_window_errors_m_s"], atol=2e-4)
    # and the full evaluation (other noise draws for these windows) agreed to the same order
    assert sub["max_abs_difference_to_full_evaluation_m_s"] < 0.05


N_FRESH = 8  # fresh windows: 2 new trajectories over the held-out textures


def _fresh_windows(run, n, seed):
    """n windows the model never saw: new synthetic trajectories at its config's motion,
    over mosaics of its held-out test textures (card's data), seen through its masks."""
    from codesign import data as D
    from codesign.synth import synth_trajectory
    from optics.textures import resolve_texture

    cfg = run.config.resolved()
    d = cfg.data
    tex = tuple(resolve_texture(t, d.texture_pixel_size_m) for t in run.split["textures"]["test"])
    trajs = [synth_trajectory(cfg.synth_settings(), 10_000_019 + k) for k in range(2)]
    w = D.make_windows(
        trajs,
        [0, 1],
        tex,
        n,
        window=d.window_samples,
        span=d.target_span_samples,
        height_range=d.test_height_range_frac,
        tile_m=d.tile_m,
        seed=seed,
    )
    model = run.model()
    prep = D.prepare_windows(w, model.mask, cfg, progress=False)
    opt = D.optical_signals(prep, model.mask, cfg)
    g = torch.Generator().manual_seed(seed)
    return D.to_windows(opt, cfg.electronics, generator=g).numpy(), w.target.numpy()


@pytest.mark.slow
def test_paper_tcn_decodes_fresh_windows_at_its_cards_accuracy():
    """RMSE over N_FRESH new windows against the card's test RMSE. The tolerance is the
    spread of an N_FRESH-window RMSE itself: the 0.5 and 99.5 % quantiles of the RMSE of
    N_FRESH windows drawn from the card's own per-window test errors. A broken decoder
    (constant speed, wrong masks, swapped channels) lands far above: the speeds spread over
    +-5 m/s."""
    run = load_run("paper-tcn")
    x, target = _fresh_windows(run, N_FRESH, seed=3)
    speed, logvar = run.decoder.predict(x)
    rmse = float(np.sqrt(np.mean((speed - target) ** 2)))
    err = np.asarray(run.card["test"]["per_window_errors_m_s"])
    draws = np.random.default_rng(0).choice(err, size=(20_000, N_FRESH))
    lo, hi = np.quantile(np.sqrt(np.mean(draws**2, axis=1)), [0.005, 0.995])
    assert lo <= rmse <= hi, (rmse, lo, hi, run.card["test"]["rmse_m_s"])
    assert np.all(np.isfinite(logvar))


def test_card_json_names_every_other_file():
    for name in NAMES:
        d = shipped_model_dir(name)
        assert sorted(p.name for p in d.iterdir()) == sorted((*MODEL_FILES, CARD_FILE))
