"""The direct differential estimator (scenes.differential) against the independent renders,
its standard errors against the scatter over seeds, and a closed form."""

from __future__ import annotations

import numpy as np
import pytest

from optics.geometry import SensorGeometry
from optics.masks import Mask
from optics.textures import Texture, builtin_texture

# slow: renders with Mitsuba
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", autouse=True)
def variant():
    from scenes.variant import set_variant

    return set_variant("llvm_ad_mono")


def _scene(light: str, texture=None, mask=None, **kw):
    from scenes.calibrate.renders import light_config
    from scenes.scene import SensorScene

    cfg = light_config(light, **kw)
    tex = texture if texture is not None else builtin_texture("gravel", pixel_size_m=0.5e-3)
    return SensorScene(SensorGeometry(), Mask() if mask is None else mask, tex, cfg)


def _z_scores(d, m):
    """|new - independent| / combined standard error: four detectors, s_cos, s_sin."""
    e, se = m.irradiance, m.stderr
    ind = np.r_[e, e[0] - e[1], e[2] - e[3]]
    ind_se = np.r_[se, np.hypot(se[0], se[1]), np.hypot(se[2], se[3])]
    new = np.r_[d.irradiance, d.s_cos, d.s_sin]
    new_se = np.r_[d.stderr, d.s_cos_stderr, d.s_sin_stderr]
    return np.abs(new - ind) / np.hypot(new_se, ind_se)


@pytest.mark.parametrize(
    "light, kw, pose",
    [
        ("ambient", {}, (0.004, -0.003, 0.4, 0.058)),
        ("led", {}, (-0.02, 0.01, -1.1, 0.066)),
        ("daylight", {}, (0.01, 0.02, 2.0, 0.055)),
        ("daylight", {"roll_rad": 0.05}, (0.004, -0.003, 0.4, 0.058)),
    ],
)
def test_differential_estimator_agrees_with_independent_renders(light, kw, pose):
    """Mean of the direct estimator = the independent renders' (4x the paths) within 4.5
    combined standard errors, for the four detectors and both differentials. The rolled
    rig is not mirror-symmetric: the mirrored paths are then merely correlated, and the
    estimator must stay unbiased."""
    from scenes.differential import measure_differential
    from scenes.render import measure
    from scenes.scene import Pose

    sc = _scene(light, **kw)
    d = measure_differential(sc, Pose(*pose), spp=1 << 13, seed=10)
    m = measure(sc, Pose(*pose), spp=1 << 15, seed=20)
    z = _z_scores(d, m)
    assert np.all(z < 4.5), z


def test_reported_stderr_matches_scatter_over_seeds():
    """Variance over 16 seeds / mean reported SE^2 ~ chi^2_15 / 15: within [0.25, 3] for
    s_cos, s_sin and the four detectors (daylight under the shield, the noisiest case)."""
    from scenes.differential import measure_differential
    from scenes.scene import Pose

    sc = _scene("daylight")
    pose = Pose(0.01, 0.002, 0.2, 0.06)
    rows, ses = [], []
    for s in range(16):
        d = measure_differential(sc, pose, spp=1 << 12, seed=100 + s)
        rows.append(np.r_[d.s_cos, d.s_sin, d.irradiance])
        ses.append(np.r_[d.s_cos_stderr, d.s_sin_stderr, d.stderr])
        assert d.batches == 16 and d.spp == 1 << 12
    rows, ses = np.array(rows), np.array(ses)
    ratio = rows.var(0, ddof=1) / np.mean(ses**2, 0)
    assert np.all((ratio > 0.25) & (ratio < 3.0)), ratio


def test_antisymmetric_pair_on_uniform_ground_gives_zero():
    """Uniform albedo, uniform unshadowed light, the - films the mirror images of the +
    films: E(+) = E(-) by symmetry. The independent renders agree with 0 within their
    error; the direct estimator's mirrored paths see identical radiance, so s = 0 to
    float32 rounding and its standard error is more than 1000x below the independent
    one at the same spp (about 1e5x measured)."""
    from scenes.differential import measure_differential
    from scenes.render import measure
    from scenes.scene import Pose

    img = Mask().image(SensorGeometry(), 256).detach().numpy().astype(np.float64)
    img[1], img[3] = img[0][::-1], img[2][::-1]  # image row 0 at +y: the mirror flips rows
    tex = Texture(np.full((64, 64), 0.4, dtype=np.float32), 1e-3, name="uniform")
    sc = _scene("ambient", texture=tex, mask=img)
    pose = Pose(0.003, -0.002, 0.7, 0.061)
    spp = 1 << 14
    d = measure_differential(sc, pose, spp=spp, seed=3)
    m = measure(sc, pose, spp=spp, seed=3)
    se_ind = np.array([np.hypot(*m.stderr[:2]), np.hypot(*m.stderr[2:])])
    s_ind = np.array([m.irradiance[0] - m.irradiance[1], m.irradiance[2] - m.irradiance[3]])
    assert np.all(np.abs(s_ind) < 4.5 * se_ind)
    level = d.irradiance.mean()
    s = np.array([d.s_cos, d.s_sin])
    se = np.array([d.s_cos_stderr, d.s_sin_stderr])
    assert np.all(np.abs(s) <= 4.5 * se + 1e-6 * level), (s, se)
    assert np.all(se_ind / np.maximum(se, 1e-300) > 1000), se_ind / se
    # the two detectors of a pair are still each estimated correctly
    assert np.all(np.abs(d.irradiance - m.irradiance) < 4.5 * np.hypot(d.stderr, m.stderr))


def test_trajectory_replays_compiled_kernels_and_matches_single_steps():
    """After the first step nothing compiles; step i equals measure_differential with the
    step's seed; the relative noise is RMS(SE) / RMS(s). (Daylight, as the stock estimator's
    replay test: with the LED on, the stock estimator too compiles a new kernel variant
    for an occasional seed.)"""
    import drjit as dr

    from common.io import derive_seed
    from optics.trajectory import straight_run
    from scenes.differential import measure_differential, render_differential_trajectory
    from scenes.scene import Pose

    sc = _scene("daylight")
    traj = straight_run(0.3, 0.012, 250.0, 0.06, 0.4)
    render_differential_trajectory(sc, traj, spp=1 << 12, seed=0, rate_hz=None)  # compile
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # clear
    ts = render_differential_trajectory(sc, traj, spp=1 << 12, seed=1, rate_hz=None)
    hist = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    launches = [h for h in hist if h.get("type") == dr.KernelType.JIT]
    assert launches and all(h["cache_hit"] for h in launches)
    i = 2
    pose = Pose(traj.x_m[i], traj.y_m[i], traj.yaw_rad[i], traj.h_m[i])
    one = measure_differential(sc, pose, 1 << 12, derive_seed("dtraj", 1, i, bits=64) % (1 << 62))
    assert ts.s_cos[i] == one.s_cos and ts.s_sin_stderr[i] == one.s_sin_stderr
    rc, rs = ts.relative_noise()
    assert rc == pytest.approx(np.sqrt(np.mean(ts.s_cos_stderr**2) / np.mean(ts.s_cos**2)))
    assert rs > 0


def test_bad_sample_counts_are_refused():
    from scenes.differential import plan

    with pytest.raises(ValueError, match="spp must be"):
        plan(16)
    with pytest.raises(ValueError, match="batches must be"):
        plan(1 << 12, batches=1)
    points, n_batch, per_launch = plan(1 << 18)
    assert points * n_batch == 1 << 18 and n_batch >= 16 and n_batch % per_launch == 0


def test_crosstalk_sampling_aims_at_the_films_on_the_leds_side():
    from scenes import render as R

    led = R.crosstalk_sampling(_scene("led"))
    # cos+ / cos- (x = -d/2) aim more at the sin films (x = +d/2, towards the LED at x = 6 cm)
    for k in (0, 1):
        assert led[k, 2] == led[k, 3] == R.CROSSTALK_SAMPLING_LED
        assert led[k, 1 - k] == R.CROSSTALK_SAMPLING
    assert np.all(led[2:, :][led[2:, :] > 0] == R.CROSSTALK_SAMPLING)  # nothing beyond sin
    assert np.all(np.diag(led) == 0)
    day = R.crosstalk_sampling(_scene("daylight"))
    assert np.all(day[~np.eye(4, dtype=bool)] == R.CROSSTALK_SAMPLING_SKY)
    assert np.all(R.crosstalk_sampling(_scene("led", baffles=True)) == 0)


def test_stock_estimator_samples_the_leds_crosstalk_without_bias_and_with_less_noise(
    monkeypatch,
):
    """At 0.8 h_nom the LED sits 9 mm above the ground, where the cos detectors' crosstalk
    through the sin films lands: sampling those films cuts the standard error of cos+ and
    cos- by more than 2x, and both estimates agree within their errors."""
    from scenes import render as R
    from scenes.scene import Pose

    pose = Pose(0.01, -0.02, 0.7, 0.8 * SensorGeometry().h_nom_m)
    new = R.measure(_scene("led"), pose, 1 << 18, seed=5)
    monkeypatch.setattr(R, "CROSSTALK_SAMPLING_LED", 0.0)
    monkeypatch.setattr(R, "CROSSTALK_SAMPLING", 0.0)
    old = R.measure(_scene("led"), pose, 1 << 18, seed=5)
    assert np.all(new.stderr[:2] < old.stderr[:2] / 2), (new.stderr, old.stderr)
    z = np.abs(new.irradiance - old.irradiance) / np.hypot(new.stderr, old.stderr)
    assert np.all(z < 4.5), z
