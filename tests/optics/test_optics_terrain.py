"""Terrain and chassis attitude in the optics simulator: closed forms, fast vs reference."""

import math

import numpy as np
import pytest
import torch

from optics.geometry import SensorGeometry
from optics.masks import Mask, MaskParams
from optics.simulator import (
    Electronics,
    Illumination,
    OpticsSettings,
    SettingsError,
    finish,
    prepare,
    signals_from_prepared,
    simulate,
)
from optics.terrain import GroundShape, HeightField, cast_view, rotation
from optics.textures import Texture, builtin_texture

NO_EL = Electronics(enabled=False, gain_v=1.0)
GEO = SensorGeometry()
REF = OpticsSettings(view_resolution=64)
LED = Illumination(ambient=0.3, led_irradiance=1.0, led_xy_m=(0.0, 0.0), led_size_m=0.004)


def run(n=40, h=0.06, v=0.3, yaw=0.2):
    t = np.arange(n) / 1000.0
    return np.stack([t, v * t * math.cos(yaw), v * t * math.sin(yaw), yaw + 0 * t, h + 0 * t], 1)


def sim(poses, tex, path, **kw):
    opt = REF if path == "reference" else OpticsSettings()
    with torch.no_grad():
        return simulate(poses, tex, Mask(), GEO, electronics=NO_EL, optics=opt, path=path, **kw)


def rel_rms(a, b):
    return float(((a - b).pow(2).mean() / b.pow(2).mean()).sqrt())


def stripes(axis: str, seed=0) -> Texture:
    """Albedo varying along one world axis only (smooth random profile, 0.5 mm pixels)."""
    rng = np.random.default_rng(seed)
    prof = np.convolve(rng.uniform(0.1, 0.9, 1024), np.ones(5) / 5, mode="same")
    img = np.tile(prof[:, None], (1, 16)) if axis == "y" else np.tile(prof[None, :], (16, 1))
    return Texture(img.astype(np.float32), 0.5e-3, f"stripes-{axis}")


def plane(slope_x: float, slope_y: float, offset_m: float) -> HeightField:
    """z = slope_x x + slope_y y + offset (bilinear interpolation of a plane is exact)."""
    xs = np.linspace(-0.5, 0.5, 11)
    xx, yy = np.meshgrid(xs, xs)
    return HeightField.from_array(slope_x * xx + slope_y * yy + offset_m, (-0.5, -0.5), 0.1)


@pytest.mark.parametrize("path", ["fast", "reference"])
def test_flat_terrain_and_level_chassis_are_the_planar_model_bitwise(path):
    tex = builtin_texture("gravel")
    poses = run()
    planar = sim(poses, tex, path).optical
    flat = sim(
        poses,
        tex,
        path,
        terrain=HeightField.gaussian(0.0, 0.05, seed=4),
        attitude=np.zeros((len(poses), 2)),
    ).optical
    assert torch.equal(planar, flat)


@pytest.mark.parametrize("path,model", [("fast", "plane"), ("fast", "rays"), ("reference", "rays")])
def test_constant_ground_height_is_a_change_of_h(path, model):
    """Ground raised by c under a sensor at h + c: the planar signals at h (the terrain
    path, rays cast onto z = c, against the planar model's code)."""
    tex = builtin_texture("gravel")
    poses = run()
    c = 3e-3
    raised = poses.copy()
    raised[:, 4] += c
    planar = sim(poses, tex, path, illumination=LED).optical
    shaped = sim(
        raised, tex, path, illumination=LED, terrain=plane(0, 0, c), terrain_model=model
    ).optical
    assert rel_rms(shaped, planar) < 1e-6


@pytest.mark.parametrize("path", ["fast", "reference"])
@pytest.mark.parametrize("kind", ["pitch", "roll"])
def test_tilted_plane_equals_oppositely_tilted_sensor(path, kind):
    """Turning the whole scene rigidly about the mask plane's centre o = (0, 0, h) leaves
    the signals under uniform light unchanged. A sensor pitched by theta over z = 0 turned
    by -theta about y is level over z = tan(theta) x + h (1 - 1 / cos theta); rolled by phi
    turned by -phi about x: level over z = -tan(phi) y + h (1 - 1 / cos phi). The turn
    keeps y (pitch) or x (roll), so an albedo varying along that axis only is carried
    along exactly."""
    th, h = 0.12, 0.06
    poses = run(yaw=0.0, v=0.0 if kind == "pitch" else 0.3)
    if kind == "pitch":
        poses[:, 2] = 0.3 * poses[:, 0]  # sideways, across the y-only stripes
    tex = stripes("y" if kind == "pitch" else "x")
    att = np.zeros((len(poses), 2))
    att[:, 0 if kind == "pitch" else 1] = th
    off = h * (1 - 1 / math.cos(th))
    ground = plane(math.tan(th), 0, off) if kind == "pitch" else plane(0, -math.tan(th), off)
    tilted_sensor = sim(poses, tex, path, attitude=att).optical
    tilted_ground = sim(poses, tex, path, terrain=ground).optical
    level = sim(poses, tex, path).optical
    assert rel_rms(tilted_sensor, level) > 3e-4  # the tilt changes the signals (7e-4)
    assert rel_rms(tilted_ground, tilted_sensor) < 1e-6  # float32 lookups: ~3e-8


def test_pitched_footprint_stretch_closed_form():
    """Ray from (q, f) through mask point q + u, chassis pitched by theta at height h over
    z = 0: g_x(u) = c q + s f + A (c u - s f) / (s u + c f), A = h - s q + c f, so the
    footprint's stretch at its centre is dg_x/du = A / (c^2 f) (level: (f + h) / f), and a
    ground grating of wavenumber k passes the mask at c^2 f / A times the level rate."""
    f, h, th = GEO.mask_distance_m, 0.06, 0.2
    c, s = math.cos(th), math.sin(th)
    poses = torch.tensor([[[0.0, 0.0, 0.0, 0.0, h]]], dtype=torch.float64)
    shape = GroundShape(None, torch.tensor([[[th, 0.0]]], dtype=torch.float64))
    rot = shape.rotation(poses, slice(0, 1))
    o = (torch.zeros(1, 1, dtype=torch.float64),) * 2 + (poses[..., 4],)
    eps = 1e-6
    for q in (-GEO.pitch_m / 2, GEO.pitch_m / 2):
        u = torch.tensor([-eps, 0.0, eps], dtype=torch.float64).view(1, 1, 3)
        x, _, _, _ = cast_view(shape, rot, o, (q, 0.0), f, u, torch.zeros_like(u), False)
        a = h - s * q + c * f
        assert float(x[0, 0, 1]) == pytest.approx(c * q + s * f - a * s / c, abs=1e-12)
        assert float((x[0, 0, 2] - x[0, 0, 0]) / (2 * eps)) == pytest.approx(
            a / (c * c * f), rel=1e-7
        )


def test_pitched_sensor_over_a_grating_keeps_its_frequency():
    """A sensor moving at v over albedo 0.5 + 0.3 cos(k x) sees the frequency v k / 2 pi
    whatever its pitch (the flat ground is translation invariant); the pitch changes the
    amplitude (the footprint stretch). The FFT peak, interpolated, within 0.2 %."""
    lam = 14e-3  # near the mask's tuned ground wavelength at 6 cm
    x = (np.arange(4096) + 0.5) * 0.25e-3
    img = (0.5 + 0.3 * np.cos(2 * math.pi * x / lam)).astype(np.float32)
    tex = Texture(np.tile(img[None, :], (16, 1)), 0.25e-3, "grating")
    n, v = 400, 0.5
    poses = run(n=n, v=v, yaw=0.0)
    amps = []
    for th in (0.0, 0.15):
        att = np.tile([th, 0.0], (n, 1))
        s = sim(poses, tex, "fast", attitude=att).s_cos[0].numpy()
        spec = np.abs(np.fft.rfft((s - s.mean()) * np.hanning(n)))
        i = int(np.argmax(spec))
        a, b, c = np.log(spec[i - 1 : i + 2])
        peak = (i + 0.5 * (a - c) / (a - 2 * b + c)) * 1000.0 / n
        assert peak == pytest.approx(v / lam, rel=2e-3)
        amps.append(spec[i])
    assert abs(amps[1] / amps[0] - 1) > 0.01


@pytest.mark.slow
@pytest.mark.parametrize(
    "model,amp,lam,light",
    [("rays", 1e-3, 0.05, Illumination()), ("rays", 2e-3, 0.05, LED), ("plane", 3e-3, 1.5, LED)],
)
def test_fast_matches_reference_on_undulating_ground_and_tilted_chassis(model, amp, lam, light):
    """The fast path (rays: the same casts on its coarser grid; plane: tangent planes of a
    long-wavelength field) against the reference path at 256 px, with pitch and roll
    varying. (The reference at 128 px is itself 1.8 % from 256 px on the differential
    signals at 1 mm: benchmarks/terrain_fidelity.py.)"""
    tex = builtin_texture("gravel")
    n = 16
    poses = run(n=n, v=2.0)  # 2.3 ground cycles: the mean-removed signals are not tiny
    t = poses[:, 0]
    att = np.stack([0.05 * np.sin(2 * math.pi * 20 * t), 0.03 + 0 * t], 1)
    terr = HeightField.gaussian(amp, lam, seed=2)
    kw = dict(terrain=terr, attitude=att, illumination=light)
    fast = sim(poses, tex, "fast", terrain_model=model, **kw)
    ref = simulate(
        poses,
        tex,
        Mask(),
        GEO,
        electronics=NO_EL,
        optics=OpticsSettings(view_resolution=256),
        path="reference",
        **kw,
    )
    planar = sim(poses, tex, "fast", illumination=light)
    ref_opt = ref.optical.detach()
    assert rel_rms(planar.optical, ref_opt) > 0.005  # terrain and tilt matter here (0.7-2 %)
    assert rel_rms(fast.optical, ref_opt) <= 0.01  # measured 0.05-0.5 %
    for a, b in ((fast.s_cos, ref.s_cos.detach()), (fast.s_sin, ref.s_sin.detach())):
        a, b = a - a.mean(), b - b.mean()
        assert rel_rms(a, b) <= 0.03  # measured 1.1-1.8 %
        assert float(torch.corrcoef(torch.stack([a[0], b[0]]))[0, 1]) >= 0.999


@pytest.mark.slow
@pytest.mark.parametrize(
    "amp,light", [(1e-3, Illumination()), (2e-3, LED), (8e-3, Illumination(ambient=0.7))]
)
def test_interpolated_grid_casts_match_every_ray_cast_exactly(amp, light):
    """Terrain model ``rays`` on the fast path (every GRID_STRIDE-th row and column of rays
    cast, the hits' heights in between by cubic spline: ``optics.terrain.cast_grid``)
    against ``rays_exact`` (every ray cast), over 5 cm fields of 1, 2 (LED) and 8 mm r.m.s.
    with pitch and roll varying (8 mm is steeper than ``GRID_MAX_SLOPE``: every ray cast,
    where interpolation was 1.5e-3 off in the optical signal). Tolerances: optical signals
    1e-4 relative (measured 1e-6 at 1 mm), mean-removed differential signals 3e-3
    (measured 1.4e-4 and 2.9e-4 at 1 mm on the evaluation's outdoor run), an order below
    the fast path's distance from the reference path (the test above: 1.1-1.8 %)."""
    tex = builtin_texture("gravel")
    poses = run(n=24, v=2.0)
    t = poses[:, 0]
    att = np.stack([0.05 * np.sin(2 * math.pi * 20 * t), 0.03 + 0 * t], 1)
    kw = dict(terrain=HeightField.gaussian(amp, 0.05, seed=4), attitude=att, illumination=light)
    grid = sim(poses, tex, "fast", terrain_model="rays", **kw)
    exact = sim(poses, tex, "fast", terrain_model="rays_exact", **kw)
    planar = sim(poses, tex, "fast", illumination=light)
    assert rel_rms(grid.optical, exact.optical) <= 1e-4
    for a, b, c in (
        (grid.s_cos, exact.s_cos, planar.s_cos),
        (grid.s_sin, exact.s_sin, planar.s_sin),
    ):
        a, b, c = a - a.mean(), b - b.mean(), c - c.mean()
        assert rel_rms(a, b) <= 3e-3
        assert rel_rms(c, b) > 0.03  # the terrain matters to these signals


def test_spline_matrix_interpolates_cubics_exactly_and_keeps_the_nodes():
    from optics.terrain import spline_matrix

    like = torch.zeros(1, dtype=torch.float64)
    for n, stride in ((80, 2), (81, 2), (41, 4), (7, 1)):
        nodes, mat = spline_matrix(n, stride, like)
        assert int(nodes[0]) == 0 and int(nodes[-1]) == n - 1
        x = torch.arange(n, dtype=torch.float64) / n
        for f in (1 + 0 * x, x, x**2 - 0.3 * x**3):
            torch.testing.assert_close(mat @ f[nodes], f, rtol=0, atol=1e-12)
        torch.testing.assert_close(mat[nodes], torch.eye(nodes.numel(), dtype=torch.float64))


def test_fast_gradient_through_terrain_matches_central_differences():
    """d(sum w s)/d(raw xi0) by autograd against central differences, on undulating ground
    under a tilted chassis. The views are prepared once (they depend on the mask only
    through its band layout, as in training)."""
    tex = builtin_texture("gravel")
    n = 8
    poses = run(n=n)
    att = np.tile([0.04, -0.02], (n, 1))
    terr = HeightField.gaussian(1e-3, 0.05, seed=1)
    opt = OpticsSettings(precision="float64")
    w = torch.linspace(-1, 1, n, dtype=torch.float64)
    params = MaskParams(xi0=6.5, sigma=1.2, alpha=0.8)
    prep = prepare(poses, tex, Mask(params), GEO, opt, Illumination(), terr, att, "rays")

    def loss(raw_xi0):
        m = Mask(params)
        del m.raw_xi0
        m.raw_xi0 = raw_xi0
        r = finish(signals_from_prepared(prep, m, opt), prep.t_s, NO_EL)
        return (r.s_cos[0] * w).sum() + (r.s_sin[0] * w).sum()

    x0 = Mask(params).raw_xi0.detach().clone()
    x = x0.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(loss(x), x)
    eps = 1e-4
    with torch.no_grad():
        fd = (loss(x0 + eps) - loss(x0 - eps)) / (2 * eps)
    assert abs(float(g)) > 0
    assert float(g) == pytest.approx(float(fd), rel=2e-3)


@pytest.mark.slow
def test_reference_gradcheck_through_terrain():
    """The reference path's Jacobian of the optical signals in all three mask parameters,
    on undulating ground under a tilted chassis and the LED (float64 gradcheck, 8 px)."""
    poses = run(n=3)
    att = np.tile([0.04, -0.02], (3, 1))
    terr = HeightField.gaussian(1e-3, 0.05, seed=1)
    opt = OpticsSettings(view_resolution=8, time_chunk=2)
    params = MaskParams(xi0=5.3, sigma=1.4, alpha=0.7)
    base = Mask(params)

    def fn(rx, rs, ra):
        m = Mask(params)
        for name, v in (("raw_xi0", rx), ("raw_sigma", rs), ("raw_alpha", ra)):
            delattr(m, name)
            setattr(m, name, v)
        r = simulate(poses, builtin_texture("fractal"), m, GEO, optics=opt, electronics=NO_EL,
                     path="reference", illumination=LED, terrain=terr, attitude=att)  # fmt: skip
        return r.optical

    inputs = tuple(
        p.detach().clone().requires_grad_(True)
        for p in (base.raw_xi0, base.raw_sigma, base.raw_alpha)
    )
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-8, rtol=1e-4)


def test_gaussian_field_statistics_slopes_and_the_scene_taper():
    hf = HeightField.gaussian(2e-3, 0.05, seed=7)
    x = np.linspace(-2, 2, 2001)
    z = hf.grid(x, x[::4])[0]
    assert abs(z.std() / 2e-3 - 1) < 0.15  # r.m.s. amplitude_m (a finite sample)
    # analytic slopes against central differences
    e = 1e-7
    pts = (np.array([0.01, -0.3, 0.77]), np.array([0.2, 0.05, -0.4]))
    _, sx, sy = hf.height_slope(*pts)
    dx = (hf.height(pts[0] + e, pts[1]) - hf.height(pts[0] - e, pts[1])) / (2 * e)
    dy = (hf.height(pts[0], pts[1] + e) - hf.height(pts[0], pts[1] - e)) / (2 * e)
    np.testing.assert_allclose(sx, dx, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(sy, dy, rtol=1e-5, atol=1e-9)
    # the taper: the scene mesh's smoothstep over two wavelengths, slope included
    ext = (-0.25, 0.25, -0.2, 0.2)
    ht = HeightField.gaussian(2e-3, 0.05, seed=7, extent_m=ext)
    px, py = np.array([-0.2, 0.0, 0.24, 0.3]), np.array([0.15, 0.0, -0.1, 0.0])

    def smooth(v, a, b):
        d = np.clip(np.minimum(v - a, b - v) / 0.1, 0, 1)
        return d**2 * (3 - 2 * d)

    want = hf.height(px, py) * smooth(px, -0.25, 0.25) * smooth(py, -0.2, 0.2)
    np.testing.assert_array_equal(ht.height(px, py), want)
    _, tx, _ = ht.height_slope(px, py)
    fdx = (ht.height(px + e, py) - ht.height(px - e, py)) / (2 * e)
    np.testing.assert_allclose(tx, fdx, rtol=1e-5, atol=1e-9)


def test_scene_terrain_is_the_optics_height_field():
    from scenes.config import Terrain
    from scenes.scene import height_field

    t = Terrain(kind="undulating", amplitude_m=3e-3, wavelength_m=0.04, seed=5)
    x, y = np.linspace(-0.1, 0.1, 7), np.linspace(0.3, -0.2, 7)
    want = HeightField.gaussian(3e-3, 0.04, seed=5).height(x, y)
    np.testing.assert_array_equal(height_field(t, x, y), want)
    assert t.height_field((-0.1, 0.1, -0.1, 0.1)).extent_m == (-0.1, 0.1, -0.1, 0.1)
    assert Terrain().height_field().flat  # planar


def test_rotation_matches_the_scene_rig():
    from scenes.scene import Pose, world_from_sensor

    rot, _ = world_from_sensor(Pose(0.0, 0.0, 0.7, 0.06), GEO, 0.1, -0.2)
    r = rotation(*(torch.tensor(v, dtype=torch.float64) for v in (0.7, 0.1, -0.2)))
    np.testing.assert_allclose(r.numpy(), rot, atol=1e-15)
    # pitch > 0: nose (+x) down
    assert float(rotation(torch.tensor(0.0), torch.tensor(0.1), torch.tensor(0.0))[2, 0]) < 0


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(attitude=np.zeros((3, 2))), "attitude must be"),
        (dict(attitude=np.full((40, 2), 0.7)), "<= 0.5 rad"),
        (dict(attitude=np.full((40, 2), np.nan)), "non-finite"),
        (dict(terrain="bumpy"), "HeightField"),
        (dict(terrain=HeightField.gaussian(1e-3, 0.05), terrain_model="mesh"), "terrain model"),
        (dict(terrain=plane(0, 0, 0.07)), "above the sensor"),
        (dict(terrain=HeightField.gaussian(8e-3, 0.05), terrain_model="plane"), "too steep"),
    ],
)
def test_bad_terrain_inputs(kw, match):
    with pytest.raises(SettingsError, match=match):
        sim(run(), builtin_texture("gravel"), "fast", **kw)


@pytest.mark.parametrize(
    "args,match",
    [
        (dict(amplitude_m=-1e-3, wavelength_m=0.05), "amplitude_m"),
        (dict(amplitude_m=1e-3, wavelength_m=0.0), "wavelength_m"),
        (dict(amplitude_m=1e-3, wavelength_m=0.05, extent_m=(1, 0, 0, 1)), "extent_m"),
    ],
)
def test_bad_height_fields(args, match):
    with pytest.raises(SettingsError, match=match):
        HeightField.gaussian(**args)
    with pytest.raises(SettingsError, match="non-finite"):
        HeightField.from_array(np.full((3, 3), np.inf))


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, 2.0])
def test_chassis_on_an_inclined_plane(yaw):
    """On z = s x: pitch = -atan(s cos yaw), roll = asin(-s sin yaw / N), and the
    simulator's clearance under the tilted chassis is the requested one."""
    from optics.sampling import sensor_origin_world
    from optics.terrain import as_attitude, chassis_on_terrain, clearance_m, ground_shape

    s = 0.1
    field = plane(s, 0.0, 0.0)
    x, y = np.array([0.01, -0.02]), np.array([0.0, 0.03])
    yaws = np.full(2, yaw)
    h, att = chassis_on_terrain(field, x, y, yaws, 0.06, GEO.mount_offset_m)
    b, c = s * math.cos(yaw), -s * math.sin(yaw)
    np.testing.assert_allclose(att[:, 0], -math.atan(b), atol=1e-12)
    np.testing.assert_allclose(att[:, 1], math.asin(c / math.sqrt(1 + b * b + c * c)), atol=1e-12)
    poses = torch.as_tensor(np.stack([np.arange(2.0), x, y, yaws, h], 1))[None]
    centres = sensor_origin_world(poses, GEO)
    shape = ground_shape(field, att, poses, centres, 0.05)
    assert as_attitude(att, (1, 2), "cpu").shape == (1, 2, 2)
    np.testing.assert_allclose(clearance_m(shape, poses, centres).numpy(), 0.06, atol=1e-9)


def test_flat_lookup_and_the_straggler_tail_match_grid_sample_and_dense_steps(monkeypatch):
    """The ray caster's flat gathers = grid_sample's border bilinear (inside and beyond the
    raster), and casting with the tail of stragglers iterated alone lands every ray where
    the all-dense caster does, on the surface to the tolerance."""
    import optics.terrain as T

    field = HeightField.gaussian(8e-3, 0.05, seed=3)
    centres = torch.tensor([[[0.0, 0.0], [0.02, 0.01]], [[0.3, -0.2], [0.31, -0.2]]])
    raster = T.rasterise_terrain([field, field], centres.double(), 0.06)
    gen = torch.Generator().manual_seed(0)
    x = centres[:, :1, 0].double() + 0.1 * (
        torch.rand(2, 500, generator=gen, dtype=torch.float64) - 0.5
    )
    y = centres[:, :1, 1].double() + 0.1 * (
        torch.rand(2, 500, generator=gen, dtype=torch.float64) - 0.5
    )
    ref = raster.lookup(x, y, check=False)
    b = torch.arange(2).view(2, 1).expand(2, 500).reshape(-1)
    flat = raster.lookup_flat(b, x.reshape(-1), y.reshape(-1))
    for c in range(3):
        torch.testing.assert_close(flat[c].view(2, 500), ref[c], rtol=0, atol=1e-12)
    # rays from 6 cm up over the 8 mm field, tilted 0.3 rad: a long tail of slow rays
    u = torch.linspace(-0.4, 0.4, 41, dtype=torch.float64)
    dxy = torch.stack(torch.meshgrid(u, u, indexing="ij"), 0).reshape(2, 1, -1)
    origin = [centres[:, :1, 0].double(), centres[:, :1, 1].double(), torch.full((2, 1), 0.06)]
    origin = [o.expand(2, dxy.shape[-1]).double() for o in origin]
    direction = [dxy[0].expand(2, -1) + 0.3, dxy[1].expand(2, -1), torch.full_like(origin[0], -1.0)]
    hits = T.intersect_rays(raster, origin, direction)
    monkeypatch.setattr(T, "TAIL_FRACTION", 0.0)
    dense = T.intersect_rays(raster, origin, direction)
    for a, d in zip(hits, dense):
        torch.testing.assert_close(a, d, rtol=0, atol=1e-8)
    h = raster.lookup(hits[0], hits[1])[0]
    assert float((hits[2] - h).abs().max()) < 1e-9


@pytest.mark.slow
def test_a_long_run_on_terrain_is_simulated_in_chunks_equal_to_one_piece(monkeypatch):
    """Every step's optics is independent, so cutting a run into chunks (each with a raster of
    its own path only) gives the one-piece signals: up to the rasters' node offsets, far
    below the terrain's own effect. A run whose one raster would be too large still works."""
    import optics.simulator as S

    field = HeightField.gaussian(amplitude_m=2e-3, wavelength_m=0.05, seed=3)
    poses = run(n=90, v=2.0)
    att = np.stack([0.02 * np.sin(np.arange(90) / 9.0), 0.01 + 0 * np.arange(90)], 1)
    tex = builtin_texture("gravel")
    whole = sim(poses, tex, "fast", terrain=field, attitude=att).detectors_v
    flat = sim(poses, tex, "fast", attitude=att).detectors_v
    monkeypatch.setattr(S, "TERRAIN_CHUNK_STEPS", 25)  # 4 chunks, the last of 15 steps
    parts = sim(poses, tex, "fast", terrain=field, attitude=att).detectors_v
    assert parts.shape == whole.shape
    assert rel_rms(parts, whole) < 1e-4 < 0.1 * rel_rms(flat, whole)
