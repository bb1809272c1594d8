"""The default gain is the authors' published one, converted to volts per (albedo x sr)."""

import math

import pytest
from scipy.integrate import dblquad

from optics.geometry import SensorGeometry
from optics.masks import FIXED_GABOR, Mask
from optics.simulator import (
    PUBLISHED_GAIN_V,
    Electronics,
    SettingsError,
    centre_pixel_solid_angle_sr,
    uniform_ground_signal,
)


def test_a_cube_face_subtends_a_sixth_of_the_sphere():
    # one pixel over a 90 deg view is a cube face seen from the cube's centre
    assert centre_pixel_solid_angle_sr(1, 90.0) == pytest.approx(4 * math.pi / 6, rel=1e-12)


def test_centre_pixel_solid_angle_of_the_published_view_by_integration():
    p = 2 * math.tan(math.radians(35.0)) / 128  # pitch at unit focal distance
    # d Omega = dx dy / (1 + x^2 + y^2)^(3/2) over the pixel square
    num, _ = dblquad(
        lambda y, x: (1 + x * x + y * y) ** -1.5, -p / 2, p / 2, -p / 2, p / 2, epsabs=1e-16
    )
    omega = centre_pixel_solid_angle_sr(128, 70.0)
    assert omega == pytest.approx(num, rel=1e-10)
    assert omega == pytest.approx(1.197e-4, rel=1e-3) and omega < p * p


def test_default_gain_is_the_published_gain_per_unit_solid_angle():
    assert PUBLISHED_GAIN_V == pytest.approx(1.2243e-3 / centre_pixel_solid_angle_sr(128, 70.0))
    assert PUBLISHED_GAIN_V == pytest.approx(10.23, abs=0.005)
    assert Electronics().gain_v == PUBLISHED_GAIN_V


def test_uniform_albedo_half_ground_is_about_half_a_volt_at_the_robot_height():
    """The figure docs/optics.md quotes: 0.56 V per Fixed Gabor detector at h = 6 cm."""
    s = uniform_ground_signal(Mask(FIXED_GABOR), SensorGeometry(h_nom_m=0.06), albedo=0.5)
    v = s.detach() * Electronics().gain_v
    assert v.min() > 0.55 and v.max() < 0.57


def test_bad_views_are_rejected():
    with pytest.raises(SettingsError, match="fov_deg"):
        centre_pixel_solid_angle_sr(128, 180.0)
