"""The calibration's model and fits: one source of truth with optics, and recovery of known
parameters from data the model itself makes (with noise)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from optics.geometry import SensorGeometry
from optics.masks import Mask, MaskParams
from optics.simulator import Electronics, Illumination, simulate
from optics.textures import builtin_texture
from scenes.calibrate.fit import KernelFitter, KernelObs, fit_optics_light
from scenes.calibrate.model import (
    WeightModel,
    housing_sky_fraction,
    optics_field,
    tent,
    texel_mean,
    texel_window,
    window_radius,
)
from scenes.calibrate.renders import RenderCache
from scenes.config import Housing

G = SensorGeometry()


def test_weight_map_equals_optics_simulate():
    """sum(w A) over texels reproduces optics.simulate (fast path), LED light, yaw, height."""
    tex = builtin_texture("gravel")
    mask = Mask(MaskParams(xi0=5.0, sigma=1.3, alpha=0.9), learnable=False)
    ill = Illumination(
        ambient=0.2,
        led_irradiance=1.0,
        led_xy_m=(0.05, 0.01),
        led_height_above_mask_m=-0.02,
        led_exponent=2.0,
    )
    hs = Housing(shield=False, baffles=True)
    wm = WeightModel(G, mask, hs)
    el = Electronics(gain_v=1.0, enabled=False)
    for pose in [(0.0, 0.0, 0.0, 0.06), (0.01, -0.02, 0.7, 0.072)]:
        win = texel_window(tex.shape, tex.pixel_size_m, pose, G, window_radius(G, hs, pose[3]))
        with torch.no_grad():
            own, xt = wm.weights(
                win.gx,
                win.gy,
                pose[3],
                exponent=1.4,
                blur_scale=1.2,
                texel_area_m2=tex.pixel_size_m**2,
            )
            fld = torch.as_tensor(optics_field(ill, G, win.gx, win.gy, pose[3]))
            e = (tent(own * fld) * torch.as_tensor(win.take(tex.image.astype(float)))).sum((1, 2))
        assert torch.all(xt == 0)  # baffles: no crosstalk
        from optics.simulator import OpticsSettings

        g2 = G.replace(photodiode_side_m=1.2 * G.photodiode_side_m)
        s = simulate(
            np.array([[0.0, *pose]]),
            tex,
            mask,
            g2,
            optics=OpticsSettings(directional_exponent=1.4),
            electronics=el,
            illumination=ill,
        ).optical[0, 0]
        assert np.all(np.abs(e.numpy() / s.detach().numpy() - 1) < 2e-3), (e, s)


@pytest.mark.parametrize("light", ["daylight", "led"])
def test_weight_map_with_crosstalk_equals_optics_simulate(light):
    """The two implementations of the terms the idealised simulator lacks agree: the weight
    map (neighbours' films sampled from film images, per texel) against optics' fast path
    (neighbours' band profiles on its ground grid), with the shield's visibility, under the
    shadowed sky and the scene's tilted square LED."""
    from optics.simulator import OpticsSettings
    from scenes.calibrate.model import daylight_optics, optics_led_nominal, shield_optics
    from scenes.config import Led

    tex = builtin_texture("gravel")
    mask = Mask(MaskParams(xi0=5.0, sigma=1.3, alpha=0.9), learnable=False)
    hs = Housing()  # the default: 9 cm shield, no baffles
    wm = WeightModel(G, mask, hs)
    ill = daylight_optics(G, hs) if light == "daylight" else optics_led_nominal(G, Led(on=True))[0]
    opt = replace(shield_optics(G, hs), crosstalk=0.8)
    el = Electronics(gain_v=1.0, enabled=False)
    for pose in [(0.0, 0.0, 0.0, 0.06), (0.01, -0.02, 0.7, 0.05)]:
        win = texel_window(tex.shape, tex.pixel_size_m, pose, G, window_radius(G, hs, pose[3]))
        with torch.no_grad():
            own, xt = wm.weights(
                win.gx, win.gy, pose[3], texel_area_m2=tex.pixel_size_m**2, crosstalk=True
            )
            fld = torch.as_tensor(optics_field(ill, G, win.gx, win.gy, pose[3]))
            alb = torch.as_tensor(win.take(tex.image.astype(float)))
            e_own = (tent(own * fld) * alb).sum((1, 2))
            e_xt = (tent(xt * fld) * alb).sum((1, 2))
            s0, s1 = (
                simulate(
                    np.array([[0.0, *pose]]),
                    tex,
                    mask,
                    G,
                    optics=o,
                    electronics=el,
                    illumination=ill,
                ).optical[0, 0]
                for o in (OpticsSettings(), opt)
            )
        # crosstalk is a real share of the light (renders: up to 20 %), not a rounding error
        assert float((e_xt / e_own).max()) > 0.05, e_xt / e_own
        assert np.all(np.abs(e_own.numpy() / s0.numpy() - 1) < 3e-3), (e_own, s0)
        e = e_own + 0.8 * e_xt
        assert np.all(np.abs(e.numpy() / s1.numpy() - 1) < 3e-3), (e, s1)


def _scene_led_reference(led, gx, gy, h):
    """Independent of optics: the renderer's emitter (scenes.scene.led_frame, the Mitsuba
    LED's centre, normal and face axes), a Lambertian square of radiance P / (pi A) summed
    over 3 x 3 sub-squares: E = (P / pi) cos(beta) cos(theta_g) / r^2 per unit of face."""
    from scenes.config import SceneConfig
    from scenes.scene import led_frame

    c, n, e1, e2 = led_frame(SceneConfig(led=led))
    out = 0.0
    for a in (-2 / 3, 0.0, 2 / 3):
        for b in (-2 / 3, 0.0, 2 / 3):
            p = c + a * e1 + b * e2
            vx, vy = p[0] - gx, p[1] - gy
            vz = np.full_like(vx, p[2] + G.mask_distance_m + h)  # LED height above ground
            r2 = vx * vx + vy * vy + vz * vz
            r = np.sqrt(r2)
            cos_l = np.clip(-(n[0] * vx + n[1] * vy + n[2] * vz) / r, 0.0, None)
            out = out + (led.power_w / math.pi) * cos_l * np.clip(vz / r, 0, None) / r2 / 9
    return out


def test_one_led_field_for_optics_the_scene_and_the_calibration_model():
    """The LED field the calibration uses is optics' Illumination.led_field (one function,
    one azimuth convention) and equals the rendered emitter's closed form, for the default LED
    (tilted 60 deg towards -x), a tilted square at azimuth 1 rad, and a negative tilt."""
    from scenes.calibrate.model import led_ground_irradiance, optics_led_nominal
    from scenes.config import Led

    gx, gy = np.meshgrid(np.linspace(-0.08, 0.12, 41), np.linspace(-0.1, 0.1, 37))
    leds = (
        Led(on=True),
        Led(on=True, tilt_rad=0.3, azimuth_rad=1.0, size_m=5e-3),
        Led(on=True, tilt_rad=-0.4, azimuth_rad=0.5),
    )
    for led in leds:
        ill, e_ref = optics_led_nominal(G, led)
        # one convention: optics' axis is the scene's normal, its emitting points the scene's
        np.testing.assert_allclose(ill.led_points()[1], led.normal(), atol=1e-15)
        for h in (0.045, 0.06, 0.075):
            want = _scene_led_reference(led, gx, gy, h)
            got = led_ground_irradiance(G, led, gx, gy, h)
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * want.max())
            np.testing.assert_allclose(e_ref * optics_field(ill, G, gx, gy, h), got, rtol=1e-12)
    # the default LED sits ahead (+x) and leans towards -x: azimuth pi in optics' terms
    ill, _ = optics_led_nominal(G, Led(on=True))
    assert ill.led_azimuth_rad == pytest.approx(math.pi)
    assert ill.led_tilt_rad == pytest.approx(math.radians(60))


def test_led_field_closed_forms():
    """Point LED, closed forms: untilted Lambertian E = E0 cos^4(theta) (E0 = I0 / z^2 below
    it; cos(emit) = cos(incidence) = z / r); a cos^m lobe adds cos^m; tilted by t towards
    azimuth az, directly below it E = E0 cos(t), and the lobe's side (towards az) is the
    brighter at equal distance."""
    from optics.illumination import Illumination

    h, z_led = 0.06, 0.01  # LED 1 cm above the mask plane: z = h + 1 cm above the ground
    z = h + z_led
    g = SensorGeometry(h_nom_m=h)
    r = torch.linspace(0.0, 0.15, 31, dtype=torch.float64)
    for m in (1.0, 3.0):
        ill = Illumination(
            ambient=0.0, led_irradiance=2.0, led_height_above_mask_m=z_led, led_exponent=m
        )
        e = ill.led_field(r, torch.zeros_like(r), torch.tensor(h, dtype=torch.float64), h)
        cos_t = z / torch.sqrt(z * z + r * r)
        torch.testing.assert_close(e, 2.0 * cos_t ** (3 + m), rtol=1e-12, atol=0)
    for az in (0.0, 2.0):
        t = 0.5
        ill = Illumination(
            ambient=0.0,
            led_irradiance=1.0,
            led_height_above_mask_m=z_led,
            led_tilt_rad=t,
            led_azimuth_rad=az,
        )
        zero = torch.zeros(1, dtype=torch.float64)
        e0 = ill.led_field(zero, zero, torch.tensor(h, dtype=torch.float64), h)
        assert float(e0) == pytest.approx(math.cos(t), rel=1e-12)
        d = 0.05 * torch.tensor([math.cos(az), math.sin(az)], dtype=torch.float64)
        e_near = ill.led_field(d[:1], d[1:], torch.tensor(h, dtype=torch.float64), h)
        e_far = ill.led_field(-d[:1], -d[1:], torch.tensor(h, dtype=torch.float64), h)
        assert float(e_near) > 1.5 * float(e_far)
    # the simulator's path sees the same function: relative_irradiance adds it to ambient
    ill = Illumination(ambient=0.3, led_irradiance=1.0, led_tilt_rad=0.5, led_azimuth_rad=2.0)
    gx = torch.linspace(-0.05, 0.05, 7, dtype=torch.float64)
    gy = torch.zeros_like(gx)
    hh = torch.tensor(h, dtype=torch.float64)
    torch.testing.assert_close(
        ill.relative_irradiance(gx, gy, hh, g), 0.3 + ill.led_field(gx, gy, hh, g.h_nom_m)
    )


def test_housing_sky_fraction_limits_and_a_numerical_integral():
    hs = Housing()
    far = housing_sky_fraction(G, hs, np.array([2.0]), np.array([0.0]), 0.06)
    assert far[0] > 0.999
    # under the shield's centre: the blocked cone, by direct integration over directions
    f, h = G.mask_distance_m, 0.06
    zb, a = f + h - hs.shield_depth_m, hs.shield_side_m / 2
    zt = f + h + hs.top_clearance_m
    rng = np.random.default_rng(0)
    u1, u2 = rng.random(400_000), rng.random(400_000)
    ct, phi = np.sqrt(u1), 2 * np.pi * u2  # cosine-weighted directions
    st = np.sqrt(1 - ct**2)
    dx, dy = st * np.cos(phi), st * np.sin(phi)
    px, py = 0.02, -0.01
    blocked = np.zeros_like(ct, dtype=bool)
    # ray hits the bottom face square, or crosses a wall between zb and zt
    tb = zb / ct
    xb, yb = px + dx * tb, py + dy * tb
    blocked |= (np.abs(xb) < a) & (np.abs(yb) < a)
    tt = zt / ct
    xt, yt = px + dx * tt, py + dy * tt
    blocked |= ~((np.abs(xb) < a) & (np.abs(yb) < a)) & ((np.abs(xt) < a) & (np.abs(yt) < a))
    expect = 1 - blocked.mean()
    got = housing_sky_fraction(G, hs, np.array([px]), np.array([py]), h)[0]
    assert abs(got - expect) < 0.01, (got, expect)


def _synthetic_obs(light, housing, poses, true, field_fn, noise, rng):
    mask = Mask(learnable=False)
    wm = WeightModel(G, mask, housing)
    obs = []
    for pose in poses:
        win = texel_window((512, 512), 2e-3, pose, G, window_radius(G, housing, pose[3]))
        fld = field_fn(win, pose)
        with torch.no_grad():
            own, xt = wm.weights(
                win.gx,
                win.gy,
                pose[3],
                exponent=true["n"],
                blur_scale=true["b"],
                texel_area_m2=4e-6,
            )
        f = torch.as_tensor(fld)
        k = (true["gamma"] * tent(own * f) + true["delta"] * tent(xt * f)).numpy() / math.pi
        k = k + noise * np.sqrt(np.mean(k**2)) * rng.standard_normal(k.shape)
        obs.append(KernelObs(light, pose, win, k, fld))
    return wm, obs


@pytest.mark.slow
def test_fit_recovers_known_parameters_from_noisy_synthetic_kernels():
    rng = np.random.default_rng(1)
    hs = Housing()  # shield, no baffles: a crosstalk term
    true = {"n": 1.6, "b": 1.35, "gamma": 0.8, "delta": 0.8 * 0.6}
    poses = [(0.0, 0.0, 0.0, 0.05), (0.01, 0.02, 1.1, 0.07)]
    wm, obs = _synthetic_obs(
        "led", hs, poses, true, lambda w, p: np.full(w.gx.shape, 50.0), 0.05, rng
    )
    fit = KernelFitter(G, {"led": wm}, obs).fit()
    for got, want in ((fit.exponent, true["n"]), (fit.blur_scale, true["b"])):
        assert abs(got[0] - want) < max(4 * got[1], 0.02 * want), (got, want)
        assert 0 < got[1] < 0.05 * want
    g, gse = fit.gamma["led"]
    assert abs(g - true["gamma"]) < max(4 * gse, 0.01)
    x, xse = fit.crosstalk["led"]
    assert abs(x - 0.6) < max(4 * xse, 0.02)
    assert fit.kernel_rel_rms["led"] == pytest.approx(fit.kernel_noise_rel["led"], rel=0.2)


def test_optics_led_fit_recovers_a_known_led():
    rng = np.random.default_rng(2)
    hs = Housing(shield=False, baffles=True)
    ill = Illumination(
        ambient=0.0,
        led_irradiance=1.0,
        led_xy_m=(0.045, -0.01),
        led_height_above_mask_m=-0.025,
        led_exponent=2.5,
    )
    true = {"n": 1.0, "b": 1.0, "gamma": 30.0, "delta": 0.0}
    poses = [(0.0, 0.0, 0.0, 0.05), (0.0, 0.01, 0.4, 0.07)]
    wm, obs = _synthetic_obs(
        "led",
        hs,
        poses,
        true,
        lambda w, p: texel_mean(lambda x, y: optics_field(ill, G, x, y, p[3]), w.gx, w.gy),
        0.02,
        rng,
    )
    fitter = KernelFitter(G, {"led": wm}, obs)
    start = Illumination(
        ambient=0.0,
        led_irradiance=1.0,
        led_xy_m=(0.06, 0.0),
        led_height_above_mask_m=-0.0386,
        led_exponent=1.0,
    )
    r = fit_optics_light(fitter, "led", 1.0, 1.0, start, 10.0, fit_exponent=True)
    assert r.illumination.led_xy_m == pytest.approx((0.045, -0.01), abs=1e-3)
    assert r.illumination.led_height_above_mask_m == pytest.approx(-0.025, abs=1e-3)
    assert r.illumination.led_exponent == pytest.approx(2.5, abs=0.1)
    assert r.e_ref == pytest.approx(30.0, rel=0.01)


def test_render_cache_is_content_addressed(tmp_path):
    cache = RenderCache(tmp_path)
    calls = []

    def compute():
        calls.append(1)
        return {"x": np.arange(3.0)}

    a = cache.get({"kind": "t", "pose": [0, 0, 0, 0.06]}, compute)
    b = cache.get({"pose": [0, 0, 0, 0.06], "kind": "t"}, compute)  # same content, any order
    c = cache.get({"kind": "t", "pose": [0, 0, 0, 0.07]}, compute)
    assert len(calls) == 2 and cache.hits == 1 and cache.misses == 2
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["x"], c["x"])
    assert not list(tmp_path.rglob("*.part"))  # written atomically, nothing left behind


def test_dominant_frequency_ignores_drift_and_keeps_sign_and_phase():
    """A 19 Hz rotation under a strong drift and a 1.5 Hz swell (what a coarse texture and
    the light do on a short run): the frequency within 0.3 %, the sign of the rotation and
    the cos-sin phase within 2 deg; a naive periodogram would pick the swell."""
    from scenes.calibrate.pipeline import dominant_frequency

    t = np.arange(200) / 250.0
    for sign in (1.0, -1.0):
        ph = 2 * np.pi * 19.0 * t
        drift = 3.0 * t + 2.0 * np.sin(2 * np.pi * 1.5 * t)
        sc = np.cos(ph) + drift
        ss = sign * np.sin(ph) + 0.5 * drift
        r = dominant_frequency(t, sc, ss, min_abs_hz=19.0 / 3)
        assert r["frequency_hz"] == pytest.approx(sign * 19.0, rel=3e-3)
        assert abs(abs(r["phase_deg"]) - 90.0) < 2.0
        naive = dominant_frequency(t, sc, ss)
        assert abs(naive["frequency_hz"]) < 5.0


def test_periodic_sums_over_a_window_wider_than_the_texture():
    """A texture narrower than the sensor's ground window: its repeats are the same ground as
    the texture tiled 2 x 2, so weighted sums agree; per-texel use stays an error."""
    from optics.textures import Texture

    rng = np.random.default_rng(5)
    small = rng.uniform(0.1, 0.9, (40, 40))
    ps = 4e-3  # 0.16 m period, under the ~0.2 m window at 6 cm
    hs = Housing()
    pose = (0.013, -0.007, 0.4, 0.06)
    radius = window_radius(G, hs, pose[3])
    with pytest.raises(ValueError, match="smaller than the sensor's ground window"):
        texel_window(small.shape, ps, pose, G, radius)
    wm = WeightModel(G, Mask(), hs)
    sums = []
    # textures are centred on the world origin: the 2 x 2 tiling shifted by half its size
    for img in (small, np.roll(np.tile(small, (2, 2)), (20, 20), axis=(0, 1))):
        tex = Texture(img, ps, name="t")
        win = texel_window(img.shape, ps, pose, G, radius, periodic_sums=True)
        with torch.no_grad():
            own, xt = wm.weights(win.gx, win.gy, pose[3], texel_area_m2=ps**2)
            alb = torch.as_tensor(win.take(tex.image.astype(float)))
            sums.append(((own + xt) * alb).sum((1, 2)))
    torch.testing.assert_close(sums[0], sums[1], rtol=1e-12, atol=0)
