import numpy as np
import pytest
import torch

from codesign import data as D
from codesign.config import load_config
from optics.masks import FIXED_GABOR, Mask
from optics.simulator import signals_from_prepared


@pytest.fixture(scope="module")
def cfg():
    return load_config("tiny")


@pytest.fixture(scope="module")
def ds(cfg):
    return D.build_dataset(cfg)


def test_windows_shapes_and_targets(cfg, ds):
    trajs, _ = D.load_trajectories(cfg)
    w = ds.windows["train"]
    assert w.poses.shape == (cfg.data.n_train_windows, 1000, 5)
    assert torch.allclose(w.poses[:, 1, 0] - w.poses[:, 0, 0], torch.tensor(1e-3).double())
    for j in range(3):
        tr = trajs[int(w.traj[j])]
        v = tr.extra["v_fwd"][w.start[j] : w.start[j] + 1000]
        assert w.target[j].item() == pytest.approx(v[-100:].mean())
        assert w.target_rev[j].item() == pytest.approx(-v[:100].mean())
        assert np.allclose(w.poses[j, :, 1].numpy(), tr.x_m[w.start[j] : w.start[j] + 1000])


def test_targets_inside_the_window_are_span_means_of_the_trajectory_speed(cfg, ds):
    trajs, _ = D.load_trajectories(cfg)
    w = ds.windows["train"]
    idx = torch.arange(6)
    flip = torch.tensor([False, True, False, True, True, False])
    ends = [99, 250, 640, 999]
    got = D.targets_at(w, idx, ends, 100, flip).double()
    for r, j in enumerate(idx.tolist()):
        v = trajs[int(w.traj[j])].extra["v_fwd"][w.start[j] : w.start[j] + 1000]
        if flip[r]:  # the window played backwards: time reversed, speed negated
            v = -v[::-1]
        for c, e in enumerate(ends):
            assert got[r, c].item() == pytest.approx(v[e - 99 : e + 1].mean(), abs=1e-6)
    # at the last sample they are the windows' own targets
    last = D.targets_at(w, idx, [999], 100, flip)[:, 0]
    assert torch.allclose(last, D.targets(w, idx, flip), atol=1e-6)
    for bad in ([98], [1000], []):
        with pytest.raises(D.DataError, match="target samples must lie in"):
            D.targets_at(w, idx, bad, 100)
    with pytest.raises(D.DataError, match="per-sample speed"):
        D.targets_at(
            D.Windows(*[getattr(w, f) for f in D.Windows.__dataclass_fields__][:-1]), idx, ends, 100
        )


def test_split_by_texture_and_trajectory_is_disjoint_and_recorded(ds):
    tex = ds.split["textures"]
    trj = ds.split["trajectories"]
    for a, b in (("train", "val"), ("train", "test"), ("val", "test")):
        assert not set(tex[a]) & set(tex[b])
        assert not set(trj[a]) & set(trj[b])
    for s in D.SPLITS:
        names = {t.name for g in ds.windows[s].grounds for t in g.textures}
        assert names == set(tex[s])
        ids = set(ds.windows[s].traj.tolist())
        assert ids <= {int(n.rsplit("-", 1)[1]) for n in trj[s]}
    js = ds.split_json()
    assert '"windows"' in js and '"textures"' in js


def test_same_seed_same_data(cfg, ds):
    again = D.build_dataset(cfg)
    assert torch.equal(again.windows["test"].poses, ds.windows["test"].poses)
    other = D.build_dataset(cfg.replace(seed=1))
    assert not torch.equal(other.windows["test"].poses, ds.windows["test"].poses)


def test_height_randomisation_keeps_windows_and_scales_heights(cfg):
    a = D.build_dataset(cfg, height_range=0.0, test_height_range=0.0)
    b = D.build_dataset(cfg, height_range=0.25, test_height_range=0.5)
    wa, wb = a.windows["train"], b.windows["train"]
    assert torch.equal(wa.poses[..., :4], wb.poses[..., :4])
    ratio = wb.h_scale - 1.0
    assert np.abs(ratio).max() <= 0.25 and np.abs(ratio).max() > 0.1
    tb = b.windows["test"].h_scale - 1.0
    assert np.abs(tb).max() <= 0.5
    assert torch.allclose(wb.poses[..., 4], wa.poses[..., 4] * torch.tensor(wb.h_scale)[:, None])


def test_reversal_augmentation_equals_simulating_reversed_poses(cfg, ds):
    w = ds.windows["val"]
    mask = Mask(FIXED_GABOR)
    sub = D.Windows(
        w.poses[:2],
        w.target[:2],
        w.target_rev[:2],
        w.grounds[:2],
        w.traj[:2],
        w.start[:2],
        w.h_scale[:2],
        w.mosaic_seed[:2],
    )
    rev_poses = sub.poses.flip(1).clone()
    rev_poses[..., 0] = sub.poses[..., 0]
    rev = D.Windows(
        rev_poses,
        *[
            getattr(sub, k)
            for k in ("target", "target_rev", "grounds", "traj", "start", "h_scale", "mosaic_seed")
        ],
    )
    fwd = D.optical_signals(D.prepare_windows(sub, mask, cfg), mask, cfg)
    bwd = D.optical_signals(D.prepare_windows(rev, mask, cfg), mask, cfg)
    assert torch.allclose(fwd.flip(1), bwd, rtol=1e-4, atol=1e-9)
    el = cfg.electronics.__class__(read_noise=False, quantisation=False)
    flipped = D.to_windows(fwd, el, flip=torch.tensor([True, False]))
    direct = D.to_windows(bwd, el)
    assert torch.allclose(flipped[0], direct[0], atol=1e-5)
    # reversed target: minus the mean forward speed over the first 0.1 s
    t = D.targets(sub, [0, 1], torch.tensor([True, False]))
    assert t[0] == pytest.approx(sub.target_rev[0].item())
    assert t[1] == pytest.approx(sub.target[1].item())


def test_decoder_windows_are_zero_mean_volts(cfg, ds):
    mask = Mask(FIXED_GABOR)
    prep = D.prepare_windows(ds.windows["test"], mask, cfg)
    opt = signals_from_prepared(prep.views([0, 1]), mask, cfg.optics)
    x = D.to_windows(opt.detach(), cfg.electronics, generator=torch.Generator().manual_seed(0))
    assert x.shape == (2, 2, 1000) and x.dtype == torch.float32
    assert torch.allclose(x.mean(-1), torch.zeros(2, 2), atol=1e-6)
    assert x.std() > 1e-4  # the Gabor pairs see texture: a real signal, not just noise


def test_cached_views_padded_to_a_common_grid_give_the_same_signals(cfg, ds):
    import dataclasses

    from optics.simulator import prepare

    # float64 views: padding must add exact zeros, and float32 sums of different lengths
    # round differently on different CPUs (2e-7 on an AVX2 EPYC), which is not the question
    opt = dataclasses.replace(cfg.optics, precision="float64")
    w = ds.windows["val"]
    mask = Mask(FIXED_GABOR)
    low = w.poses[:1].clone()
    low[..., 4] *= 0.15  # far below h_nom: a wider ground grid
    parts = [
        prepare(p, g, mask, cfg.geometry, opt, cfg.illumination)
        for p, g in ((low, w.grounds[:1]), (w.poses[1:2], w.grounds[1:2]))
    ]
    assert parts[0].grid_x.numel() != parts[1].grid_x.numel()
    both = D.concat_views(parts)
    a = signals_from_prepared(both, mask, opt)
    for i, part in enumerate(parts):
        b = signals_from_prepared(part, mask, opt)[0]
        assert torch.allclose(a[i], b, rtol=1e-9, atol=1e-12)
    sel = D.PreparedSet(both).views([1])
    assert torch.allclose(signals_from_prepared(sel, mask, opt)[0], a[1])


@pytest.mark.slow
def test_preparation_shows_its_bar_only_when_asked(cfg, ds, capsys):
    """Several chunks of windows show a progress bar named by desc, unless progress=False
    (what --no-progress passes down); the prepared views are the same either way."""
    w = ds.windows["train"]
    mask = Mask(FIXED_GABOR)
    assert len(w) > 2
    shown = D.prepare_windows(w, mask, cfg, chunk=2, desc="prepare-bar-test")
    assert "prepare-bar-test" in capsys.readouterr().err
    quiet = D.prepare_windows(w, mask, cfg, chunk=2, desc="prepare-bar-test", progress=False)
    assert capsys.readouterr().err == ""
    assert torch.equal(shown.all.profiles, quiet.all.profiles)


def test_extra_test_trajectories_add_held_out_runs_and_leave_train_and_val_alone(cfg, ds):
    from codesign.config import ConfigError, loads_config

    extra = cfg.with_section("data", extra_test_trajectories=4)
    more = D.build_dataset(extra)
    n = cfg.resolved().data.n_trajectories
    for s in ("train", "val"):  # window for window the same training data
        assert torch.equal(more.windows[s].poses, ds.windows[s].poses)
        assert more.split["trajectories"][s] == ds.split["trajectories"][s]
    # the test split gains the 4 trajectories generated after the n (the same seed sequence)
    old, new = ds.split["trajectories"]["test"], more.split["trajectories"]["test"]
    assert new == old + [f"synth-{cfg.data_seed}-{i}" for i in range(n, n + 4)]
    assert set(more.windows["test"].traj.tolist()) & set(range(n, n + 4))
    trajs, _ = D.load_trajectories(extra)
    base, _ = D.load_trajectories(cfg)
    assert len(trajs) == n + 4
    assert all(np.array_equal(a.poses, b.poses) for a, b in zip(trajs, base))
    # at 0 the field is not part of a run's identity (existing content hashes stand)
    assert "extra_test_trajectories" not in cfg.identity()
    assert "extra_test_trajectories = 4" in extra.identity()
    with pytest.raises(ConfigError, match=r"extra_test_trajectories must be >= 0, got -1"):
        loads_config("[data]\nextra_test_trajectories = -1\n")
    with pytest.raises(ConfigError, match=r"extra_test_trajectories = 2 needs source 'synth'"):
        loads_config(
            "[data]\nsource = 'tartanground'\ntartanground_root = '/x'\n"
            "extra_test_trajectories = 2\n"
        )
    with pytest.raises(D.DataError, match="3 trajectories, but 3 of them"):
        D.trajectory_split(loads_config("[data]\nextra_test_trajectories = 3\n"), 3)
