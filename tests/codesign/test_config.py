import math

import pytest

from codesign.config import (
    Config,
    ConfigError,
    config_from_dict,
    load_config,
    loads_config,
    recorded_source,
    shipped_configs,
)


def test_every_shipped_config_loads_and_round_trips():
    paths = shipped_configs()
    names = {p.stem for p in paths}
    assert {"paper-sim", "robot", "quick", "tiny", "study"} <= names
    for p in paths:
        cfg = load_config(p)
        again = loads_config(cfg.dumps(), "roundtrip")
        assert again == cfg, p
        assert cfg.resolved().scale == 1.0


def test_results_record_a_shipped_config_by_its_repository_path(tmp_path):
    """A shipped config found by name is recorded as configs/NAME.toml (no machine's
    absolute path in a results file); a user's file is recorded as it was given."""
    cfg = load_config("quick")
    assert cfg.source.endswith("quick.toml") and cfg.source != "configs/quick.toml"
    assert recorded_source(cfg.source) == "configs/quick.toml"
    mine = tmp_path / "configs" / "quick.toml"  # a folder of the same name elsewhere
    mine.parent.mkdir()
    mine.write_text(cfg.dumps())
    assert recorded_source(load_config(mine).source) == str(mine)
    assert recorded_source("rel/x.toml") == "rel/x.toml"


def test_shipped_configs_match_the_paper_settings():
    sim = load_config("paper-sim")
    assert sim.geometry.h_nom_m == pytest.approx(0.20)
    assert sim.synth.max_speed_m_s == pytest.approx(5.0)
    robot = load_config("robot")
    assert robot.geometry.h_nom_m == pytest.approx(0.06)
    assert robot.synth.max_speed_m_s == pytest.approx(0.4)
    assert robot.data.height_range_frac == pytest.approx(0.25)
    for c in (sim, robot):
        assert c.train.lr == pytest.approx(1e-4) and c.train.batch_size == 32


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match=r"\[train\].*unknown key\(s\) \['epoch'\]"):
        loads_config("[train]\nepoch = 3\n", "bad.toml")


def test_unknown_table_and_top_level_key_are_named():
    with pytest.raises(ConfigError, match="trainer"):
        loads_config("[trainer]\nepochs = 3\n")
    with pytest.raises(ConfigError, match="sed"):
        loads_config("sed = 3\n")


def test_geometry_keys_are_validated():
    with pytest.raises(ConfigError, match="h_nom"):
        loads_config("[geometry]\nh_nom = 0.06\n")
    with pytest.raises(ConfigError, match="h_nom_m"):
        loads_config("[geometry]\nh_nom_m = -1.0\n")


def test_wrong_types_are_named():
    with pytest.raises(ConfigError, match=r"\[train\] epochs must be an integer"):
        loads_config('[train]\nepochs = "ten"\n')
    with pytest.raises(ConfigError, match=r"\[mask\] learnable must be true or false"):
        loads_config("[mask]\nlearnable = 1\n")
    with pytest.raises(ConfigError, match=r"\[data\] split"):
        loads_config("[data]\nsplit = [0.5, 0.5]\n")
    with pytest.raises(ConfigError, match="kind"):
        loads_config('[mask]\nkind = "zebra"\n')
    with pytest.raises(ConfigError, match=r"\[mask\].*xi0"):
        loads_config("[mask]\nxi0 = 40.0\n")


def test_malformed_toml_names_the_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[train\nepochs = 3\n")
    with pytest.raises(ConfigError, match="broken.toml.*not valid TOML"):
        load_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")


def test_scale_multiplies_window_counts():
    cfg = Config().with_section("data", n_train_windows=100, n_val_windows=10, n_test_windows=40)
    r = cfg.replace(scale=0.5).resolved()
    assert (r.data.n_train_windows, r.data.n_val_windows, r.data.n_test_windows) == (50, 5, 20)
    assert r.scale == 1.0
    tiny = cfg.replace(scale=0.001).resolved()
    assert tiny.data.n_val_windows == 4 and tiny.data.n_trajectories == 3


def test_calibration_lands_in_the_config_and_its_file():
    """A calibration applied to a config: every calibrated field lands in the config, the
    run's config.toml keeps it (no need for the calibration file), and bad uses are named."""
    from codesign.config import ConfigError, loads_config, with_calibration
    from optics.calibration import Calibration, LightCalibration
    from optics.illumination import Illumination

    cal = Calibration(
        directional_exponent=1.07,
        photodiode_side_m=0.91e-3,
        lights={
            "daylight": LightCalibration(
                reference_irradiance_w_m2=100.0,
                illumination=Illumination(shadow_half_side_m=0.045, shadow_depth_m=0.045),
                crosstalk=0.97,
            )
        },
        shield_half_side_m=0.045,
        shield_depth_m=0.045,
        h_nom_m=0.06,
    )
    base = load_config("quick")
    c = with_calibration(base, cal, "daylight")
    assert c.geometry.photodiode_side_m == 0.91e-3
    assert (c.optics.directional_exponent, c.optics.crosstalk) == (1.07, 0.97)
    assert c.electronics.gain_v == pytest.approx(100.0 / math.pi)  # 1 V per W/m^2 x E_ref/pi
    assert c.illumination.shadow_half_side_m == 0.045 and not c.illumination.uniform
    # everything else is the config's own
    assert c.data == base.data and c.train == base.train and c.mask == base.mask
    back = loads_config(c.dumps(), "run/config.toml")
    assert back == c
    with pytest.raises(Exception, match="no light 'led'"):
        with_calibration(base, cal, "led")
    with pytest.raises(ConfigError, match="h_nom_m = 0.06.*0.2"):
        with_calibration(load_config("paper-sim"), cal, "daylight")


def test_train_cli_names_a_missing_calibration(tmp_path, capsys):
    from mvio.cli import main

    rc = main(
        ["train", "--config", "quick", "--out", str(tmp_path / "run"), "--calibration", "nope.toml"]
    )
    assert rc == 2
    assert "calibration file not found: 'nope.toml'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_data_seed_defaults_to_the_config_seed_and_is_validated():
    c = loads_config("seed = 4\n", "s.toml")
    assert c.data.seed == -1 and c.data_seed == 4
    assert loads_config("seed = 4\n[data]\nseed = 0\n", "s.toml").data_seed == 0
    with pytest.raises(ConfigError, match=r"\[data\] seed must be >= 0.*-2"):
        loads_config("[data]\nseed = -2\n", "bad.toml")


@pytest.mark.parametrize(
    "key,value,match",
    [("precision", "fp16", "precision must be one of"), ("threads", -1, "threads must be >= 0")],
)
def test_train_speed_fields_are_validated(key, value, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict({"train": {key: value}}, "x.toml")


@pytest.mark.parametrize("native,want", [(True, "bf16"), (False, "fp32")])
def test_auto_precision_is_bf16_only_with_bf16_hardware_and_resolves_to_what_ran(
    monkeypatch, native, want
):
    """Emulated bf16 autocast is ~10x slower than float32 (an AVX2-only CPU), native bf16
    ~1.5x faster (AMX): "auto" picks by the hardware, and the resolved config (what a run
    folder stores and a cell hash covers) names the concrete choice."""
    import codesign.tcn as tcn_mod

    monkeypatch.setattr(tcn_mod, "native_bf16", lambda device_type: native)
    c = config_from_dict({"train": {"precision": "auto"}}, "x.toml")
    r = c.resolved()
    assert r.train.precision == want and r.resolved() == r
    assert f'precision = "{want}"' in c.identity()
    for explicit in ("fp32", "bf16"):  # an explicit choice is kept whatever the hardware
        e = config_from_dict({"train": {"precision": explicit}}, "x.toml")
        assert e.resolved().train.precision == explicit
    # a streaming decoder has no bf16 path: its identity does not depend on the hardware
    s = config_from_dict({"decoder": "streaming", "train": {"precision": "auto"}}, "x.toml")
    assert not any(f'precision = "{p}"' in s.identity() for p in ("auto", "fp32", "bf16"))


def test_auto_precision_follows_the_cpus_bf16_flags():
    """On the CPU, "auto" is bf16 exactly when torch's cpuinfo reports AMX-BF16 or
    AVX512-BF16 (this project's Xeon: bf16; an AVX2-only EPYC: fp32)."""
    import torch

    from codesign.tcn import auto_precision

    caps = torch._C._cpu._get_cpu_capability()
    native = bool(caps["amx_bf16"] or caps["avx512_bf16"])
    assert auto_precision("cpu") == ("bf16" if native else "fp32")
