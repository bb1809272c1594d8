"""The shipped configs are part of the study's definition: lock the values that define them.

Changing one of these is a change of the experiment; update the test (and the README
figures measured with it) on purpose.
"""

from pathlib import Path

import pytest

from codesign.config import load_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_quick_config_is_locked():
    c = load_config(CONFIGS / "quick.toml")
    assert c.geometry.h_nom_m == 0.06
    assert (c.mask.kind, c.mask.xi0, c.mask.sigma, c.mask.alpha) == ("gabor", 6.0, 1.0, 1.0)
    assert (c.data.n_train_windows, c.data.n_val_windows, c.data.n_test_windows) == (192, 32, 96)
    assert c.data.height_range_frac == 0.0 and c.synth.max_speed_m_s == 0.4
    assert c.synth.p_stop == 0.3
    assert (c.train.epochs, c.train.batch_size, c.train.lr) == (24, 16, 1e-3)
    assert c.seed == 0 and c.scale == 1.0


def test_training_step_defaults_are_locked():
    """The fast training path is the default (docs/codesign.md, "Training throughput")."""
    for name in ("quick", "robot", "paper-sim", "study"):
        t = load_config(CONFIGS / f"{name}.toml").train
        assert (t.precision, t.compile, t.threads) == ("auto", False, 0), name
    # the test suite's config pins one thread: results (and bit-identical resumes) must not
    # depend on the load of the machine the tests run on
    t = load_config(CONFIGS / "tiny.toml").train
    assert (t.precision, t.compile, t.threads) == ("auto", False, 1)


@pytest.mark.parametrize(
    "name,h_nom,top_speed,height_range",
    [("robot", 0.06, 0.4, 0.25), ("paper-sim", 0.20, 5.0, 0.0)],
)
def test_paper_configs_match_the_paper(name, h_nom, top_speed, height_range):
    c = load_config(CONFIGS / f"{name}.toml")
    assert c.geometry.h_nom_m == h_nom
    assert c.synth.max_speed_m_s == top_speed
    assert c.data.height_range_frac == height_range
    # the paper's training recipe: Adam 1e-4, batch 32, 100 epochs, Gaussian NLL
    assert (c.train.lr, c.train.batch_size, c.train.epochs, c.train.loss) == (1e-4, 32, 100, "nll")
    assert c.data.window_samples == 1000 and c.data.target_span_s == 0.1


def test_study_config_is_locked():
    """The study's size was set with benchmarks/study_cost.py for 3 seeds in 3 hours."""
    c = load_config(CONFIGS / "study.toml")
    assert c.name == "study" and c.seed == 0 and c.scale == 1.0 and c.device == "cpu"
    assert c.geometry.h_nom_m == 0.06 and c.synth.max_speed_m_s == 0.4
    assert (c.mask.kind, c.mask.xi0, c.mask.sigma, c.mask.alpha) == ("gabor", 6.0, 1.0, 1.0)
    assert (c.data.n_train_windows, c.data.n_val_windows, c.data.n_test_windows) == (512, 64, 256)
    # Table II's h_nom row is Table I's Learned Gabor run only at a base range of 0
    assert c.data.height_range_frac == 0.0 and c.data.test_height_range_frac == 0.0
    assert (c.train.epochs, c.train.batch_size, c.train.lr, c.train.loss) == (24, 16, 1e-3, "nll")
    assert c.data.window_samples == 1000 and c.data.target_span_s == 0.1
    assert c.data.seed == -1 and c.data_seed == 0
    # the streaming decoder's own recipe (docs/decoder.md); the 64-unit bank GRU otherwise
    st = c.streaming
    assert (st.lr, st.supervise_every_s, st.supervise_from_s) == (3e-3, 0.1, 0.3)
    assert (st.frontend, st.bank_taus_s, st.hidden) == ("quadrature_bank", (0.01, 0.03, 0.1), 64)


def test_every_shipped_config_uses_the_published_gain():
    from optics.simulator import PUBLISHED_GAIN_V

    for path in sorted(CONFIGS.glob("*.toml")):
        assert load_config(path).electronics.gain_v == PUBLISHED_GAIN_V, path.name


def test_decoder_config_is_study_with_more_test_trajectories():
    """Issue 16's comparison config trains on study's data with study's recipe (both
    decoders'); the held-out set is larger (20 extra test trajectories, 1024 windows) and
    the streaming decoder's bank also has lags 8 and 32 (docs/decoder.md)."""
    import dataclasses

    study, dec = load_config(CONFIGS / "study.toml"), load_config(CONFIGS / "decoder.toml")
    assert dec.name == "decoder"
    assert (dec.data.extra_test_trajectories, dec.data.n_test_windows) == (20, 1024)
    same_data = dataclasses.replace(dec.data, extra_test_trajectories=0, n_test_windows=256)
    assert same_data == study.data
    for section in ("geometry", "mask", "optics", "electronics", "illumination", "synth"):
        assert getattr(dec, section) == getattr(study, section), section
    assert (dec.tcn, dec.train) == (study.tcn, study.train)
    assert dec.streaming == dataclasses.replace(study.streaming, bank_lags=(1, 8, 32))
    assert (dec.seed, dec.scale, dec.device, dec.decoder) == (study.seed, 1.0, "cpu", "tcn")
