"""Rendered irradiance against closed forms (each within 1 %), the shield, and symmetry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optics.geometry import SensorGeometry
from optics.textures import Texture

# slow: renders with Mitsuba
pytestmark = pytest.mark.slow

F = 0.0114


@pytest.fixture(scope="module", autouse=True)
def variant():
    from scenes.variant import set_variant

    return set_variant("llvm_ad_mono")


def uniform_texture(albedo: float = 1.0) -> Texture:
    return Texture(np.full((64, 64), albedo, dtype=np.float32), 1e-3, name="uniform")


def scene_with(image, geometry=None, texture=None, **cfg):
    from scenes.config import Daylight, Housing, SceneConfig
    from scenes.scene import SensorScene

    housing = cfg.pop("housing", Housing(baffles=True))
    daylight = cfg.pop("daylight", Daylight(on=False))
    config = SceneConfig(housing=housing, daylight=daylight, **cfg)
    return SensorScene(
        geometry or SensorGeometry(), np.asarray(image), texture or uniform_texture(), config
    )


def gauss_legendre_square(side: float, n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = x * side / 2, w * side / 2
    xx, yy = np.meshgrid(x, x, indexing="ij")
    return xx.ravel(), yy.ravel(), np.outer(w, w).ravel()


def open_aperture_integral(a: float, w: float, f: float) -> float:
    """(1/A) int_detector int_aperture cos(theta) cos(theta') / r^2 (aperture centred above)."""
    qx, qy, qw = gauss_legendre_square(a, 6)
    mx, my, mw = gauss_legendre_square(w, 96)
    r2 = (mx[None, :] - qx[:, None]) ** 2 + (my[None, :] - qy[:, None]) ** 2 + f * f
    val = (f * f / r2**2 * mw[None, :]).sum(1)
    return float((val * qw).sum() / (a * a))


def test_open_aperture_matches_numerical_integral():
    """Open square films over an infinite Lambertian ground of radiance L: E = L * G."""
    from scenes.render import measure
    from scenes.scene import Pose

    e_amb = 50.0  # ground irradiance; albedo 1 -> radiance L = E / pi
    sc = scene_with(np.ones((4, 32, 32)), ambient_irradiance_w_m2=e_amb)
    m = measure(sc, Pose(0.1, -0.2, 0.3, 0.06), spp=1 << 17, seed=3)
    g = SensorGeometry()
    expected = e_amb / math.pi * open_aperture_integral(g.photodiode_side_m, g.mask_side_m, F)
    assert np.all(np.abs(m.irradiance / expected - 1) < 0.01), (m.irradiance, expected)
    assert np.all(np.abs(m.irradiance - expected) < 4 * m.stderr + 1e-3 * expected)
    # baffled cells: everything came through the detector's own film
    assert np.all(m.crosstalk == 0)


def test_uniform_mask_scales_by_tau_and_detectors_agree():
    from scenes.config import Daylight, Housing
    from scenes.render import measure
    from scenes.scene import Pose

    pose = Pose(0.0, 0.0, 0.0, 0.06)
    kw = dict(housing=Housing(), daylight=Daylight(on=True, irradiance_w_m2=100.0))
    open_ = measure(
        scene_with(np.ones((4, 16, 16)), texture=uniform_texture(0.5), **kw),
        pose,
        spp=1 << 17,
        seed=5,
    )
    tau = 0.37
    dim = measure(
        scene_with(np.full((4, 16, 16), tau), texture=uniform_texture(0.5), **kw),
        pose,
        spp=1 << 17,
        seed=5,
    )
    ratio = dim.irradiance / open_.irradiance
    # daylight passes the films twice (down to the ground, up to the photodiode); with the
    # housing's top plate over the films, light reaches the ground only through the gap
    # under the shield, so the only film crossing is the way up: a factor tau.
    assert np.all(np.abs(ratio / tau - 1) < 0.01), ratio
    # symmetric rig, uniform masks and ground, daylight only: the four detectors agree
    e = open_.irradiance
    assert np.all(np.abs(e / e.mean() - 1) < 0.01), e
    assert np.all(np.abs(e - e.mean()) < 4 * open_.stderr.max()), (e, open_.stderr)


def test_small_aperture_falls_off_as_cos4():
    """A tiny photodiode behind a small square hole: E(offset) / E(0) = cos^4(theta)."""
    from scenes.render import measure
    from scenes.scene import Pose

    geom = SensorGeometry(photodiode_side_m=0.05e-3)
    n = 256  # 62.5 um pixels; the hole is 8 x 8 pixels = 0.5 mm
    offsets_px = [0, 64, 112]  # hole centre 0, 4 and 7 mm off-axis along x
    images = []
    for o in offsets_px:
        img = np.zeros((4, n, n))
        c = n // 2 + o
        img[:, n // 2 - 4 : n // 2 + 4, c - 4 : c + 4] = 1.0
        images.append(img)
    vals = []
    for img in images:
        sc = scene_with(img, geometry=geom, ambient_irradiance_w_m2=10.0, importance_floor=1e-4)
        vals.append(measure(sc, Pose(0, 0, 0, 0.06), spp=1 << 16, seed=7))
    w = geom.mask_side_m / n
    for o, m in zip(offsets_px[1:], vals[1:]):
        x = o * w
        expect = (F / math.hypot(x, F)) ** 4
        ratio = m.irradiance / vals[0].irradiance
        assert np.all(np.abs(ratio / expect - 1) < 0.01), (o, ratio, expect)
    # and the on-axis value is L A_hole / f^2
    area = (8 * w) ** 2
    e0 = 10.0 / math.pi * area / F**2
    assert np.all(np.abs(vals[0].irradiance / e0 - 1) < 0.01), (vals[0].irradiance, e0)


def test_led_inverse_square_with_height():
    """A downward LED at the array centre over uniform ground: E proportional to 1 / d^2."""
    from scenes.config import Housing, Led
    from scenes.render import measure
    from scenes.scene import Pose

    dz = 0.002  # LED 2 mm below the mask plane, between the films
    led = Led(on=True, position_m=(0.0, 0.0, -F - dz), size_m=1e-3, tilt_rad=0.0, power_w=0.1)
    img = np.full((4, 16, 16), 0.5)
    sc = scene_with(img, housing=Housing(shield=False, baffles=True), led=led)
    heights = [1.0, 2.0]  # far field: h >> f and the array's size
    ms = [measure(sc, Pose(0, 0, 0, h), spp=1 << 17, seed=11) for h in heights]
    d = [h - dz for h in heights]
    ratio = ms[1].irradiance / ms[0].irradiance
    expect = (d[0] / d[1]) ** 2
    assert np.all(np.abs(ratio / expect - 1) < 0.01), (ratio, expect)


def test_shield_blocks_led_aimed_at_photodiodes():
    from scenes.config import Housing, Led
    from scenes.render import measure
    from scenes.scene import Pose

    # 6 cm ahead, 3.5 cm below the photodiodes, aimed at the array centre
    pos = (0.06, 0.0, -0.035)
    tilt = math.pi / 2 + math.atan2(0.035, 0.06)
    led = Led(on=True, position_m=pos, size_m=3e-3, tilt_rad=tilt, power_w=0.5)
    img = np.full((4, 16, 16), 0.6)
    black = uniform_texture(0.0)
    bare = measure(
        scene_with(img, texture=black, housing=Housing(shield=False, mask_plate=False), led=led),
        Pose(0, 0, 0, 0.06),
        spp=1 << 15,
        seed=2,
    )
    shielded = measure(
        scene_with(img, texture=black, housing=Housing(shield=True), led=led),
        Pose(0, 0, 0, 0.06),
        spp=1 << 15,
        seed=2,
    )
    assert np.all(bare.irradiance > 20 * bare.stderr)  # it does shine at them unshielded
    assert np.all(shielded.irradiance == 0.0)


def test_render_matches_analytic_simulator_in_its_idealisation():
    """Unshadowed uniform light E, cos^1 response, baffles (no crosstalk): E_k = (E/pi) s_k."""
    import torch

    from optics.masks import Mask
    from optics.simulator import Electronics, simulate
    from optics.textures import builtin_texture
    from scenes.config import Daylight, Housing, SceneConfig
    from scenes.render import measure
    from scenes.scene import Pose, SensorScene

    g, tex, mask = SensorGeometry(), builtin_texture("gravel"), Mask(learnable=False)
    e = 100.0
    cfg = SceneConfig(
        housing=Housing(shield=False, baffles=True),
        daylight=Daylight(on=False),
        ambient_irradiance_w_m2=e,
    )
    sc = SensorScene(g, mask, tex, cfg)
    poses = np.array([[0.0, 0.0, 0.0, 0.0, 0.06], [0.001, 0.01, -0.004, 0.3, 0.07]])
    el = Electronics(gain_v=1.0, read_noise=False, quantisation=False, saturation=False)
    with torch.no_grad():
        s = simulate(poses, tex, mask, g, electronics=el, path="fast").numpy(0)["detectors"]
    for i, p in enumerate(poses):
        m = measure(sc, Pose(*p[1:]), spp=1 << 17, seed=i)
        rendered = m.irradiance / (e / math.pi)
        assert np.all(np.abs(rendered / s[i] - 1) < 0.015), (rendered, s[i])
