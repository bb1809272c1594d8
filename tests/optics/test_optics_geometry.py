import math

import numpy as np
import pytest

from optics.geometry import GeometryError, SensorGeometry


def test_defaults_match_paper():
    g = SensorGeometry()
    # 16 mm mask at 11.4 mm gives the paper's 70 deg field of view
    assert math.degrees(g.fov_rad) == pytest.approx(70.1, abs=0.1)
    # pattern offset -p_k f / (f + h_nom): about 1.5 mm at 6 cm
    assert np.abs(g.pattern_offset_m).max() == pytest.approx(0.0095 * 11.4 / 71.4, rel=1e-12)


def test_alignment_at_nominal_height_and_parallax_elsewhere():
    g = SensorGeometry()
    # at h_nom, the rays through the four pattern centres meet below the array centre
    for k in range(4):
        hit = g.mask_to_ground(g.pattern_centre_xy_m[k], k, g.h_nom_m)
        np.testing.assert_allclose(hit, [0.0, 0.0], atol=1e-15)
    # elsewhere they separate by p_k (h_nom - h) / (f + h_nom)
    h = 0.08
    c = g.pattern_centre_on_ground_m(h)
    for k in range(4):
        np.testing.assert_allclose(
            c[k], g.mask_to_ground(g.pattern_centre_xy_m[k], k, h), atol=1e-15
        )
    assert g.parallax_x_m(h) == pytest.approx(0.019 * (0.06 - 0.08) / (0.0114 + 0.06))


def test_projection_round_trip_and_magnification():
    g = SensorGeometry()
    m = np.array([[0.003, -0.002], [0.0, 0.007]])
    for k in range(4):
        back = g.ground_to_mask(g.mask_to_ground(m, k, 0.1), k, 0.1)
        np.testing.assert_allclose(back, m, atol=1e-15)
    assert g.magnification(0.06) == pytest.approx(71.4 / 11.4)
    # ground frequency of xi0 cycles per mask width: xi0 f / (W (f + h))
    assert g.ground_frequency_cpm(6, 0.06) == pytest.approx(6 * 0.0114 / (0.016 * 0.0714))


def test_shared_region_and_gate():
    g = SensorGeometry()
    r = g.footprint_half_width_m(g.h_nom_m)
    assert g.shared_half_width_m(g.h_nom_m) == pytest.approx(r - 0.0095)
    # the gate, projected from each detector, is exactly the shared ground square at h_nom
    for k in range(4):
        c = g.pattern_centre_xy_m[k]
        edge = c + g.gate_half_width_m()
        hit = g.mask_to_ground(edge, k, g.h_nom_m)
        np.testing.assert_allclose(np.abs(hit), g.shared_half_width_m(g.h_nom_m), rtol=1e-12)


@pytest.mark.parametrize(
    "field,value",
    [
        ("pitch_m", 0.0),
        ("mask_side_m", -1.0),
        ("mask_distance_m", float("nan")),
        ("h_nom_m", 0.0),
        ("photodiode_side_m", -0.001),
    ],
)
def test_invalid_fields_named(field, value):
    with pytest.raises(GeometryError, match=field):
        SensorGeometry(**{field: value})


def test_no_shared_ground_rejected():
    with pytest.raises(GeometryError, match="share no ground"):
        SensorGeometry(pitch_m=0.2, photodiode_side_m=0.001, h_nom_m=0.01)


def test_bad_height_rejected():
    g = SensorGeometry()
    with pytest.raises(GeometryError, match="height"):
        g.magnification(-0.01)
