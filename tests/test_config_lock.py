"""The shipped configs are part of the study's definition: lock the values that define them.

Changing one of these is a change of the experiment; update the test (and the README
figures measured with it) on purpose.
"""

from pathlib import Path

import pytest

from codesign.config import load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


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
    for name in ("quick", "robot", "paper-sim", "tiny"):
        t = load_config(CONFIGS / f"{name}.toml").train
        assert (t.precision, t.compile, t.threads) == ("bf16", False, 0), name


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
