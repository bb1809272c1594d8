"""Undulating ground and chassis attitude in the synthetic data: [synth] settings, the
generator's attitude, the data path reproducing optics' own call, flat defaults unchanged."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from codesign import data as D
from codesign import synth as S
from codesign.config import ConfigError, load_config, loads_config
from common.io import derive_seed
from optics.masks import FIXED_GABOR, Mask
from optics.simulator import Electronics, prepare, simulate
from optics.terrain import HeightField, chassis_on_terrain, clearance_m, ground_shape

AMP, WAVE = 1e-3, 0.05


@pytest.fixture(scope="module")
def cfg():
    c = load_config("tiny")
    return c.with_section("data", window_samples=48, n_val_windows=3, target_span_s=0.01)


def _terrain_cfg(cfg, **kw):
    return cfg.with_section("synth", terrain_amplitude_m=AMP, terrain_wavelength_m=WAVE, **kw)


def test_flat_defaults_are_the_planar_data_bit_for_bit(cfg):
    """Defaults: no attitude columns, no terrain, windows prepared by the planar call; and
    the motion itself does not depend on the terrain settings."""
    s = cfg.synth_settings()
    assert s.terrain_amplitude_m == 0 and not s.shaped
    trajs, _ = D.load_trajectories(cfg)
    assert all(set(t.extra) == {"v_fwd", "yaw_rate", "v_lat"} for t in trajs)
    assert D.trajectory_terrains(cfg, len(trajs)) is None
    w = D.build_dataset(cfg, splits=("val",)).windows["val"]
    assert w.terrain is None and w.attitude is None
    mask = Mask(FIXED_GABOR)
    got = D.prepare_windows(w, mask, cfg).all.profiles
    planar = prepare(w.poses, w.grounds, mask, cfg.geometry, cfg.optics, cfg.illumination)
    assert torch.equal(got, planar.profiles)
    # on terrain the motion (t, x, y, yaw, speeds) is bit for bit the flat one's
    shaped, _ = D.load_trajectories(_terrain_cfg(cfg, pitch_vibration_rad=0.01))
    for a, b in zip(trajs, shaped):
        assert np.array_equal(a.poses[:, :4], b.poses[:, :4])
        for k in a.extra:
            assert np.array_equal(a.extra[k], b.extra[k])
        assert not np.array_equal(a.h_m, b.h_m)


def _plane_field(traj, slope):
    """z = slope (x - x0) as an array field covering the trajectory (bilinear: exact on a
    plane; x0 below the trajectory, so the heights above the datum stay positive)."""
    x0, y0 = traj.x_m.min() - 1.0, traj.y_m.min() - 1.0
    nx = int((traj.x_m.max() + 1.0 - x0) / 0.1) + 2
    ny = int((traj.y_m.max() + 1.0 - y0) / 0.1) + 2
    xs = x0 + 0.1 * np.arange(nx)
    return HeightField.from_array(np.tile(slope * (xs - x0), (ny, 1)), (x0, y0), 0.1)


def test_chassis_on_a_rising_plane_pitches_nose_up_with_the_generated_clearance(monkeypatch):
    """Ground z = s x: the wheel plane's slope ahead is b = s cos(yaw), to the left
    c = -s sin(yaw), so pitch = -atan(s cos yaw) (rising ahead: pitch < 0, nose up) and
    roll = asin(-s sin yaw / sqrt(1 + s^2)); the simulator's clearance under the tilted
    chassis is the generator's height profile."""
    slope = 0.1
    s = S.SynthSettings(duration_s=1.0, terrain_amplitude_m=AMP, terrain_wavelength_m=WAVE)
    flat = S.synth_trajectory(dataclasses.replace(s, terrain_amplitude_m=0.0), 4)
    field = _plane_field(flat, slope)
    monkeypatch.setattr(S, "trajectory_terrain", lambda settings, seed: field)
    tr = S.synth_trajectory(s, 4, mount_offset_m=0.05)
    att = S.chassis_attitude(tr)
    yaw = tr.yaw_rad
    np.testing.assert_allclose(att[:, 0], -np.arctan(slope * np.cos(yaw)), atol=1e-12)
    np.testing.assert_allclose(
        att[:, 1], np.arcsin(-slope * np.sin(yaw) / math.hypot(1, slope)), atol=1e-12
    )
    rise = slope * np.cos(yaw)  # the ground's rise ahead
    up, down = rise > 0.01, rise < -0.01
    assert (att[up, 0] < 0).all() and (att[down, 0] > 0).all()  # up: nose up (pitch < 0)
    assert up.any() or down.any()
    from optics.geometry import SensorGeometry
    from optics.sampling import sensor_origin_world

    geo = dataclasses.replace(SensorGeometry(), mount_offset_m=0.05)
    poses = torch.from_numpy(tr.poses[None])
    centres = sensor_origin_world(poses, geo)
    shape = ground_shape(field, att, poses, centres, 0.05)
    c = clearance_m(shape, poses, centres)[0].numpy()
    np.testing.assert_allclose(c, flat.h_m, atol=1e-9)


@pytest.mark.slow
def test_terrain_windows_reproduce_optics_simulate_and_differ_from_flat(cfg):
    """A window of the data path = optics.simulate of that trajectory's poses over the
    trajectory's own seeded field with chassis_on_terrain's attitude, built here by hand."""
    tcfg = _terrain_cfg(cfg)
    w = D.build_dataset(tcfg, splits=("val",)).windows["val"]
    assert w.terrain is not None and w.attitude is not None
    mask = Mask(FIXED_GABOR)
    got = D.optical_signals(D.prepare_windows(w, mask, tcfg), mask, tcfg)
    seeds = S.synth_seeds(tcfg.data.n_trajectories, tcfg.data_seed)
    settings = tcfg.synth_settings()
    el = Electronics(enabled=False)
    for j in range(2):
        seed = seeds[int(w.traj[j])]
        field = HeightField.gaussian(AMP, WAVE, derive_seed(seed, "terrain", bits=32))
        assert w.terrain[j].seed == field.seed
        tr = S.synth_trajectory(settings, seed, tcfg.geometry.mount_offset_m)
        sl = slice(int(w.start[j]), int(w.start[j]) + tcfg.data.window_samples)
        _, att = chassis_on_terrain(
            field,
            tr.x_m[sl],
            tr.y_m[sl],
            tr.yaw_rad[sl],
            0.06,
            tcfg.geometry.mount_offset_m,
            settings.wheelbase_m,
            settings.track_m,
        )
        np.testing.assert_allclose(w.attitude[j].numpy(), att, atol=1e-12)
        assert np.abs(att).max() > 1e-3
        poses = w.poses[j]
        with torch.no_grad():
            ref, flat = (
                simulate(
                    poses,
                    w.grounds[j],
                    mask,
                    tcfg.geometry,
                    optics=tcfg.optics,
                    illumination=tcfg.illumination,
                    electronics=el,
                    **kw,
                ).optical[0]
                for kw in (dict(terrain=field, attitude=att), {})
            )
        torch.testing.assert_close(got[j], ref.to(got.dtype), rtol=1e-5, atol=1e-9)
        rel = float((flat - ref).norm() / ref.norm())
        assert rel > 1e-3  # the ground's shape and the tilt change what the detectors see


def test_height_randomisation_scales_the_clearance_above_the_wheel_plane(cfg):
    tcfg = _terrain_cfg(cfg).with_section("data", height_range_frac=0.2)
    trajs, _ = D.load_trajectories(tcfg)
    w = D.build_dataset(tcfg, trajs=(trajs, ["a"] * len(trajs)), splits=("val",)).windows["val"]
    for j in range(len(w)):
        tr = trajs[int(w.traj[j])]
        sl = slice(int(w.start[j]), int(w.start[j]) + tcfg.data.window_samples)
        g = tr.extra["ground_m"][sl]
        np.testing.assert_allclose(
            w.poses[j, :, 4].numpy() - g, w.h_scale[j] * (tr.h_m[sl] - g), atol=1e-15
        )
    assert np.abs(w.h_scale - 1).max() > 0.01


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("terrain_amplitude_m", -0.001, r"terrain_amplitude_m must lie in \[0, 0.01\], got -0.001"),
        ("terrain_amplitude_m", 0.05, r"terrain_amplitude_m must lie in \[0, 0.01\], got 0.05"),
        ("terrain_wavelength_m", 0.0, r"terrain_wavelength_m must lie in \(0, 100\], got 0.0"),
        ("wheelbase_m", 0.0, r"wheelbase_m must lie in \(0, 2\], got 0.0"),
        ("track_m", 3.0, r"track_m must lie in \(0, 2\], got 3.0"),
        ("pitch_vibration_rad", 0.2, r"pitch_vibration_rad must lie in \[0, 0.1\], got 0.2"),
        ("roll_vibration_rad", -1.0, r"roll_vibration_rad must lie in \[0, 0.1\], got -1.0"),
    ],
)
def test_terrain_settings_are_validated_at_the_config(key, value, match):
    with pytest.raises(ConfigError, match=r"\[synth\].*" + match):
        loads_config(f"[synth]\n{key} = {value}\n", "bad.toml")


def test_too_steep_terrain_is_refused_with_both_values():
    with pytest.raises(ConfigError, match=r"slope .* = 1.26 .*0.01.*0.05"):
        loads_config("[synth]\nterrain_amplitude_m = 0.01\nterrain_wavelength_m = 0.05\n")


def test_terrain_with_recorded_trajectories_is_refused():
    text = (
        "[data]\nsource = 'tartanground'\ntartanground_root = '/x'\n"
        "[synth]\nterrain_amplitude_m = 0.001\n"
    )
    with pytest.raises(ConfigError, match=r"synthetic trajectories only.*'tartanground'.*0.001"):
        loads_config(text)
