"""Scene plumbing: variant choice, view orientation, no recompilation, terrain, CLI outputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optics.geometry import SensorGeometry
from optics.masks import Mask, MaskParams
from optics.textures import Texture

# slow: renders with Mitsuba
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", autouse=True)
def variant():
    from scenes.variant import set_variant

    return set_variant("llvm_ad_mono")


def test_variant_choice(monkeypatch):
    from scenes.variant import VariantError, check_variant, default_variant

    monkeypatch.setenv("MVIO_MI_VARIANT", "llvm_ad_mono")
    assert default_variant() == "llvm_ad_mono"
    monkeypatch.delenv("MVIO_MI_VARIANT")
    assert default_variant() in ("llvm_ad_mono", "cuda_ad_mono")
    with pytest.raises(VariantError, match="unsupported"):
        check_variant("scalar_rgb")


def test_views_show_the_mask_image_in_its_orientation():
    """Uniform unshadowed ground: view pixel = T(film pixel) * L, pixel for pixel."""
    from scenes.config import Daylight, Housing, SceneConfig
    from scenes.render import render_views
    from scenes.scene import Pose, SensorScene

    n = 32
    mask = Mask(MaskParams(xi0=3.0, sigma=1.5, alpha=0.9))
    cfg = SceneConfig(
        housing=Housing(shield=False),
        daylight=Daylight(on=False),
        ambient_irradiance_w_m2=math.pi,  # albedo 1 -> radiance 1
        mask_resolution=n,
    )
    tex = Texture(np.ones((8, 8), dtype=np.float32), 1e-3)
    sc = SensorScene(SensorGeometry(), mask, tex, cfg)
    views = render_views(sc, Pose(0.3, 0.1, 1.0, 0.06), resolution=n, spp=2, seed=1)
    img = mask.image(SensorGeometry(), n, supersample=cfg.mask_supersample).detach().numpy()
    np.testing.assert_allclose(views, img, rtol=1e-5, atol=1e-6)
    # the gated Gabor masks are not symmetric, so a flipped placement would fail above
    assert not np.allclose(img, img[:, ::-1, :]) and not np.allclose(img, img[:, :, ::-1])


def test_film_pixels_are_pixel_means_that_converge_faster_than_point_samples():
    """What each film passes (its mean transmittance and first moment along x, the
    differential signals' weights) against pixel means at 2048 px: the default pixel means
    at 256 px are an order of magnitude closer than point samples at the pixel centres,
    whose gate edges snap to the centres."""
    from scenes.config import SceneConfig

    geo, mask = SensorGeometry(), Mask(MaskParams(xi0=6.0, sigma=1.0, alpha=1.0))
    fine = mask.image(geo, 2048, supersample=4).detach().numpy()

    def moments(img):
        n = img.shape[-1]
        x = (np.arange(n) + 0.5) / n - 0.5
        return np.concatenate([img.mean((1, 2)), (img * x).mean((1, 2))])

    cfg = SceneConfig()
    assert cfg.mask_resolution == 256 and cfg.mask_supersample == 4
    means = mask.image(geo, 256, supersample=cfg.mask_supersample).detach().numpy()
    points = mask.image(geo, 256).detach().numpy()
    err_means = np.abs(moments(means) - moments(fine)).max()
    err_points = np.abs(moments(points) - moments(fine)).max()
    assert err_means < err_points / 8, (err_means, err_points)


def test_moving_the_sensor_replays_compiled_kernels():
    import drjit as dr

    from optics.textures import builtin_texture
    from scenes.render import measure
    from scenes.scene import Pose, SensorScene

    sc = SensorScene(SensorGeometry(), Mask(), builtin_texture("wood"))
    measure(sc, Pose(0.0, 0.0, 0.0, 0.06), spp=1024, seed=0)  # compile
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # clear
    a = measure(sc, Pose(0.013, -0.004, 0.3, 0.065), spp=1024, seed=1)
    hist = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    launches = [h for h in hist if h.get("type") == dr.KernelType.JIT]
    assert launches and all(h["cache_hit"] for h in launches)
    assert np.all(np.isfinite(a.irradiance)) and np.all(a.irradiance > 0)


def test_undulating_tilted_ground_renders_and_differs():
    from optics.textures import builtin_texture
    from scenes.config import SceneConfig, Terrain
    from scenes.render import measure
    from scenes.scene import Pose, SensorScene, height_field

    terr = Terrain(kind="undulating", amplitude_m=5e-3, wavelength_m=0.04, seed=3)
    z = height_field(terr, np.linspace(-1, 1, 4001), np.zeros(4001))
    assert abs(z.std() / 5e-3 - 1) < 0.25 and abs(z.mean()) < 2e-3
    tex = builtin_texture("pebbles")
    pose = Pose(0.0, 0.0, 0.0, 0.06)
    flat = measure(SensorScene(SensorGeometry(), Mask(), tex), pose, spp=1 << 14, seed=0)
    cfg = SceneConfig(terrain=terr, pitch_rad=0.05, roll_rad=-0.03)
    bumpy = measure(SensorScene(SensorGeometry(), Mask(), tex, cfg), pose, spp=1 << 14, seed=0)
    assert np.all(np.isfinite(bumpy.irradiance)) and np.all(bumpy.irradiance > 0)
    assert np.any(
        np.abs(bumpy.irradiance - flat.irradiance) > 4 * np.hypot(bumpy.stderr, flat.stderr)
    )
    # without baffles some light reaches each photodiode through its neighbours' films
    assert np.all(flat.crosstalk > 0.05)


def test_cli_render_trajectory_writes_signals_views_and_metadata(tmp_path):
    import tomllib

    from mvio.cli import main
    from optics.trajectory import straight_run
    from scenes.outputs import read_exr

    traj = tmp_path / "traj.csv"
    straight_run(0.2, 0.004, 1000.0, 0.06).save(traj)
    out = tmp_path / "out"
    rc = main(
        ["render", "--trajectory", str(traj), "--texture", "tiles", "--spp", "512",
         "--mask-resolution", "32", "--views", "16", "--out", str(out), "--led"]
    )  # fmt: skip
    assert rc == 0
    with np.load(out / "signals.npz") as z:
        assert z["t"].shape == (4,) and z["detectors"].shape == (4, 4)
        assert z["irradiance"].shape == (4, 4) and z["irradiance_stderr"].shape == (4, 4)
        np.testing.assert_allclose(z["s_cos"], z["detectors"][:, 0] - z["detectors"][:, 1])
        np.testing.assert_allclose(z["s_sin"], z["detectors"][:, 2] - z["detectors"][:, 3])
        assert np.all(z["irradiance_stderr"] > 0) and np.all(z["irradiance"] > 0)
    view = read_exr(out / "views" / "view_cosp.exr")
    assert view.shape == (16, 16) and np.all(np.isfinite(view))
    assert (out / "views" / "views.png").stat().st_size > 0
    meta = tomllib.loads((out / "render.toml").read_text())
    assert meta["render"]["steps"] == 4 and meta["scene"]["led"]["on"] is True


def test_render_job_needs_exactly_one_of_pose_and_trajectory(tmp_path):
    from scenes.render_folder import RenderJob, render_to_folder
    from scenes.scene import Pose

    traj = tmp_path / "t.csv"
    traj.write_text("t,x,y,yaw,h\n0,0,0,0,0.06\n0.001,0.0002,0,0,0.06\n")
    for pose, trajectory in ((None, None), (Pose(0.0, 0.0, 0.0, 0.06), traj)):
        job = RenderJob(out=tmp_path / "out", pose=pose, trajectory=trajectory, spp=32)
        with pytest.raises(ValueError, match="exactly one of a pose or a trajectory"):
            render_to_folder(job)
    with pytest.raises(ValueError, match="--spp must be at least 32, got 8"):
        render_to_folder(RenderJob(out=tmp_path / "out", pose=Pose(0, 0, 0, 0.06), spp=8))
    assert not (tmp_path / "out" / "signals.npz").exists()
