"""calibration.toml: round trip, validation errors that name keys/values/units, application."""

from __future__ import annotations

import math

import pytest

from optics.calibration import (
    Calibration,
    CalibrationError,
    LightCalibration,
    apply_calibration,
    calibrated_geometry,
    load_calibration,
)
from optics.geometry import SensorGeometry
from optics.simulator import Electronics, Illumination, OpticsSettings


def sample() -> Calibration:
    return Calibration(
        directional_exponent=1.23,
        photodiode_side_m=0.95e-3,
        lights={
            "led": LightCalibration(
                31.5,
                volts_per_w_m2=0.5,
                illumination=Illumination(
                    ambient=0.0,
                    led_irradiance=1.0,
                    led_xy_m=(0.055, 0.001),
                    led_height_above_mask_m=-0.03,
                    led_exponent=1.7,
                    led_tilt_rad=1.047,
                    led_azimuth_rad=3.1416,
                    led_size_m=0.003,
                ),
                stderr={"reference_irradiance_w_m2": 0.1, "led_xy_m": (1e-4, 2e-4)},
            ),
            "daylight": LightCalibration(22.0),
        },
        crosstalk_scale=0.97,
        crosstalk_fraction=(0.17, 0.15, 0.16, 0.17),
        stderr={"directional_exponent": 0.01, "photodiode_side_m": 2e-6, "crosstalk_scale": 0.004},
        metrics={"rel_rms_after_led": 0.012},
        source="test",
    )


def test_round_trip(tmp_path):
    cal = sample()
    path = cal.save(tmp_path / "calibration.toml")
    back = load_calibration(path)
    assert back == cal
    assert back.lights["led"].illumination.led_xy_m == (0.055, 0.001)
    assert back.lights["led"].illumination.led_azimuth_rad == 3.1416
    assert back.stderr["crosstalk_scale"] == pytest.approx(0.004)


def test_apply_sets_exponent_gain_illumination_and_blur():
    cal = sample()
    opt, el, ill = apply_calibration(cal, "led", electronics=Electronics(read_noise_v=1e-4))
    assert (
        opt.directional_exponent == 1.23 and opt.fast_resolution == OpticsSettings().fast_resolution
    )
    assert el.gain_v == pytest.approx(0.5 * 31.5 / math.pi) and el.read_noise_v == 1e-4
    assert ill.led_xy_m == (0.055, 0.001) and ill.led_exponent == 1.7 and not ill.uniform
    g = calibrated_geometry(cal, SensorGeometry(h_nom_m=0.2))
    assert g.photodiode_side_m == 0.95e-3 and g.h_nom_m == 0.2
    # no calibration: the documented defaults
    opt0, el0, ill0 = apply_calibration(None, "led")
    assert opt0 == OpticsSettings() and el0 == Electronics() and ill0.ambient == 1.0
    with pytest.raises(CalibrationError, match="no light 'ambient'"):
        apply_calibration(cal, "ambient")


def test_the_validated_fast_resolution_travels_with_the_file(tmp_path):
    from dataclasses import replace

    cal = replace(sample(), fast_resolution=128)
    back = load_calibration(cal.save(tmp_path / "calibration.toml"))
    assert back.fast_resolution == 128 and back == cal
    opt, _, _ = apply_calibration(back, "led", optics=OpticsSettings(fast_resolution=64))
    assert opt.fast_resolution == 128  # the grid the differential validation used
    # a file without it (written before it was recorded) keeps the settings' own grid
    opt0, _, _ = apply_calibration(sample(), "led", optics=OpticsSettings(fast_resolution=96))
    assert opt0.fast_resolution == 96
    for bad in (4, 1000, 64.0, True):
        with pytest.raises(CalibrationError, match="fast_resolution must be an integer"):
            replace(sample(), fast_resolution=bad)


def _text(tmp_path, body: str):
    p = tmp_path / "c.toml"
    p.write_text(
        "[calibration]\nformat = 1\n\n[optics]\ndirectional_exponent = 1.0\n"
        "photodiode_side_m = 0.00088\n" + body
    )
    return p


def test_unknown_keys_are_named(tmp_path):
    with pytest.raises(CalibrationError, match=r"unknown key\(s\) \['blurr'\]"):
        load_calibration(_text(tmp_path, "blurr = 2\n"))
    p = _text(tmp_path, "\n[lights.led]\nreference_irradiance_w_m2 = 3.0\npower = 1\n")
    with pytest.raises(CalibrationError, match=r"lights.led.*unknown key\(s\) \['power'\]"):
        load_calibration(p)
    with pytest.raises(CalibrationError, match="unknown light 'torch'"):
        load_calibration(_text(tmp_path, "\n[lights.torch]\nreference_irradiance_w_m2 = 3.0\n"))
    with pytest.raises(CalibrationError, match=r"unknown key\(s\) \['extra'\]"):
        load_calibration(_text(tmp_path, "\n[extra]\na = 1\n"))


def test_out_of_range_values_are_named(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(
        "[calibration]\nformat = 1\n[optics]\ndirectional_exponent = 40.0\n"
        "photodiode_side_m = 0.00088\n"
    )
    with pytest.raises(CalibrationError, match=r"directional_exponent = 40.0 is out of range"):
        load_calibration(p)
    p = _text(tmp_path, "\n[lights.led]\nreference_irradiance_w_m2 = -3.0\n")
    with pytest.raises(CalibrationError, match=r"reference_irradiance_w_m2 = -3.0 is out of range"):
        load_calibration(p)
    p = _text(tmp_path, "\n[lights.led]\nreference_irradiance_w_m2 = 3.0\nled_exponent = 80\n")
    with pytest.raises(CalibrationError, match="led_exponent = 80"):
        load_calibration(p)
    p = _text(tmp_path, "\n[crosstalk]\nfraction = [0.1, 0.2]\n")
    with pytest.raises(CalibrationError, match="4 values"):
        load_calibration(p)
    p = tmp_path / "c.toml"
    p.write_text(
        "[calibration]\nformat = 2\n[optics]\ndirectional_exponent = 1.0\n"
        "photodiode_side_m = 0.00088\n"
    )
    with pytest.raises(CalibrationError, match="format must be 1, got 2"):
        load_calibration(p)
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "missing.toml")


def test_wrong_units_give_clear_errors(tmp_path):
    # a photodiode side in millimetres
    p = tmp_path / "c.toml"
    p.write_text(
        "[calibration]\nformat = 1\n[optics]\ndirectional_exponent = 1.0\n"
        "photodiode_side_m = 0.88\n"
    )
    with pytest.raises(CalibrationError, match="photodiode_side_m = 0.88.*millimetres"):
        load_calibration(p)
    # a non-SI key
    p.write_text(
        "[calibration]\nformat = 1\n[optics]\ndirectional_exponent = 1.0\n"
        "photodiode_side_mm = 0.88\n"
    )
    with pytest.raises(CalibrationError, match="'photodiode_side_mm'.*SI"):
        load_calibration(p)
    # an LED position in millimetres
    p = _text(tmp_path, "\n[lights.led]\nreference_irradiance_w_m2 = 3.0\nled_xy_m = [60.0, 0.0]\n")
    with pytest.raises(CalibrationError, match="led_xy_m = 60.0.*millimetres"):
        load_calibration(p)
    # a string where a number belongs
    p = _text(tmp_path, '\n[lights.led]\nreference_irradiance_w_m2 = "31 W/m^2"\n')
    with pytest.raises(CalibrationError, match="must be a finite number"):
        load_calibration(p)


OLD_FILE = """\
[calibration]
format = 1
source = "mvio calibrate --scale small"
h_nom_m = 0.06

[optics]
directional_exponent = 1.01
directional_exponent_stderr = 0.01
photodiode_side_m = 0.00089

[lights.led]
reference_irradiance_w_m2 = 31.0
reference_irradiance_w_m2_stderr = 0.1
volts_per_w_m2 = 1.0
ambient = 0.0
led_irradiance = 1.0
led_xy_m = [0.06, 0.0]
led_height_above_mask_m = -0.0386
led_exponent = 1.0
led_tilt_rad = 1.047
led_azimuth_rad = 3.1416
led_size_m = 0.003
shadow_half_side_m = 0.0
shadow_depth_m = 0.045
shadow_top_m = 0.0005
crosstalk = 1.0

[lights.daylight]
reference_irradiance_w_m2 = 120.0
shadow_half_side_m = 0.045

[crosstalk]
scale = 1.0
fraction = [0.17, 0.15, 0.16, 0.17]
"""


def test_a_file_written_before_light_calibration_held_an_illumination_still_loads(tmp_path):
    """The file contract: flat Illumination fields in each light's table, as written by the
    earlier LightCalibration, load into LightCalibration.illumination; missing fields take
    Illumination's defaults; the result writes back to the same numbers."""
    p = tmp_path / "old.toml"
    p.write_text(OLD_FILE)
    cal = load_calibration(p)
    led = cal.lights["led"]
    assert led.illumination == Illumination(
        ambient=0.0,
        led_irradiance=1.0,
        led_xy_m=(0.06, 0.0),
        led_height_above_mask_m=-0.0386,
        led_tilt_rad=1.047,
        led_azimuth_rad=3.1416,
        led_size_m=0.003,
    )
    assert led.reference_irradiance_w_m2 == 31.0 and led.crosstalk == 1.0
    assert led.stderr == {"reference_irradiance_w_m2": 0.1}
    day = cal.lights["daylight"].illumination
    assert day.ambient == 1.0 and day.shadow_half_side_m == 0.045  # defaults + the file
    back = load_calibration(cal.save(tmp_path / "again.toml"))
    assert back == cal
    _, _, ill = apply_calibration(cal, "led")
    assert ill is led.illumination


def test_an_invalid_illumination_in_a_file_is_named(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(OLD_FILE.replace("led_irradiance = 1.0", "led_irradiance = 0.0"))
    with pytest.raises(CalibrationError, match=r"\[lights.led\].*both 0 \(no light\)"):
        load_calibration(p)
