"""Training data: trajectories, textures, 1 s windows, splits, cached simulation, augmentation.

The pipeline (all seeded by the config's data seed, ``Config.data_seed``):

1. **Trajectories**: synthetic differential-drive runs (:mod:`codesign.synth`) or
   TartanGround folders (:mod:`codesign.tartanground`), at 1 kHz, each with its true forward
   speed ``v_fwd``. Split *by trajectory* into train/val/test (``[data] split``); ``[data]
   extra_test_trajectories`` more synthetic ones go to test only (:func:`trajectory_split`).
2. **Textures**: built-in or a folder, split *by texture* (stratified by label,
   :func:`optics.textures.split_textures`). Every window of a split looks at a
   :class:`~optics.textures.TileMosaic` of that split's textures with its own seed: tiles of
   ``tile_m`` as the paper's panoramas.
3. **Windows**: ``window_samples`` poses (1 s at 1 kHz) cut from a random place of a random
   trajectory of the split; the height column is multiplied by 1 + U(-r, r) (height
   randomisation). Target: the mean forward speed over the last ``target_span_s`` (0.1 s);
   ``target_rev``: the target of the time-reversed window (minus the mean over the first
   span), used by the random reversal augmentation. On undulating ground (``[synth]
   terrain_amplitude_m`` > 0, or attitude vibration) each window also carries its
   trajectory's :class:`~optics.terrain.HeightField` (:func:`trajectory_terrains`) and the
   chassis attitude of its samples, and the height randomisation scales the clearance above
   the wheel plane (h - ground_m), not the height above the datum.
4. **Cache**: the mask-independent part of the simulation
   (:func:`optics.simulator.prepare`) is computed once per window and kept; each training step
   turns it into signals for the current mask (:func:`optics.simulator.signals_from_prepared`),
   so gradients reach the mask parameters. For a fixed mask the optical signals themselves
   are cached. Electronics noise is drawn fresh every step.
5. **Augmentation** (training only): with probability ``reverse_prob`` a window is time
   reversed. The optical signals of reversed poses are the reversed signals (the view at a
   pose does not depend on time), so this flips the simulated window and uses
   ``target_rev``; no new simulation is needed (with terrain too: the view at a pose and
   attitude does not depend on time).

The decoder input is (2, T) = (s_cos, s_sin) in volts, each made zero-mean per window.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from common.io import derive_seed
from optics.masks import Mask
from optics.simulator import (
    PreparedViews,
    apply_electronics,
    prepare,
    signals_from_prepared,
)
from optics.terrain import HeightField
from optics.textures import (
    Ground,
    Texture,
    TextureSplit,
    TileMosaic,
    builtin_texture_set,
    resolve_texture,
    split_textures,
)
from optics.trajectory import Trajectory

from .config import Config
from .synth import chassis_attitude, synth_seeds, synth_set, trajectory_terrain
from .tartanground import find_sequences, load_tartanground

SPLITS = ("train", "val", "test")


class DataError(ValueError):
    """Unusable data (names what and why)."""


# ------------------------------------------------------------------------ trajectories
def forward_speed(traj: Trajectory) -> np.ndarray:
    """True forward speed: the ``v_fwd`` column if present, else by differentiation."""
    if "v_fwd" in traj.extra:
        return np.asarray(traj.extra["v_fwd"], dtype=np.float64)
    return traj.body_speed()[0]


def load_trajectories(cfg: Config) -> tuple[list[Trajectory], list[str]]:
    """The config's trajectories at 1 kHz and a name for each (recorded in the split): for
    ``synth``, the ``n_trajectories`` then the ``extra_test_trajectories``."""
    d = cfg.data
    if d.source == "synth":
        trajs = synth_set(
            cfg.synth_settings(),
            d.n_trajectories + d.extra_test_trajectories,
            seed=cfg.data_seed,
            mount_offset_m=cfg.geometry.mount_offset_m,
        )
        names = [f"synth-{cfg.data_seed}-{i}" for i in range(len(trajs))]
    else:
        paths = find_sequences(d.tartanground_root)
        trajs = [load_tartanground(p, cfg.tartanground_settings()) for p in paths]
        names = [str(p) for p in paths]
    for tr, name in zip(trajs, names):
        if len(tr) < d.window_samples:
            raise DataError(
                f"trajectory {name} has {len(tr)} samples, shorter than one window "
                f"({d.window_samples})"
            )
    return trajs, names


def trajectory_terrains(cfg: Config, n: int) -> list[HeightField] | None:
    """The ground of each of the config's ``n`` trajectories, or None when all are flat
    (recorded trajectories: flat). The same fields the synthetic generator put the chassis
    on (:func:`codesign.synth.trajectory_terrain` of each trajectory's seed)."""
    s = cfg.synth_settings()
    if cfg.data.source != "synth" or s.terrain_amplitude_m == 0:
        return None
    return [trajectory_terrain(s, seed) for seed in synth_seeds(n, cfg.data_seed)]


def split_indices(n: int, fractions, seed: int) -> dict[str, list[int]]:
    """Deterministic split of n items into train/val/test (each non-empty when n >= 3)."""
    if n < 3:
        raise DataError(f"need at least 3 trajectories to split, got {n}")
    perm = np.random.default_rng([seed, 7]).permutation(n)
    n_val = max(1, round(fractions[1] * n))
    n_test = max(1, round(fractions[2] * n))
    n_train = n - n_val - n_test
    if n_train < 1:
        raise DataError(f"too few trajectories ({n}) for split {tuple(fractions)}")
    return {
        "train": sorted(int(i) for i in perm[:n_train]),
        "val": sorted(int(i) for i in perm[n_train : n_train + n_val]),
        "test": sorted(int(i) for i in perm[n_train + n_val :]),
    }


def trajectory_split(cfg: Config, n: int) -> dict[str, list[int]]:
    """Indices into the ``n`` trajectories of :func:`load_trajectories` per split: the first
    ``n - extra_test_trajectories`` split by ``[data] split`` (:func:`split_indices`, the
    config's data seed), the extra ones after them all test. The one place a trajectory's
    split is decided (training data and every held-out reader go through it)."""
    extra = cfg.data.extra_test_trajectories
    if n <= extra:
        raise DataError(f"{n} trajectories, but {extra} of them are meant as extra test ones")
    idx = split_indices(n - extra, cfg.data.split, cfg.data_seed)
    idx["test"] = idx["test"] + list(range(n - extra, n))
    return idx


def texture_split(cfg: Config, textures: list[Texture]) -> TextureSplit:
    """The config's split of ``textures`` by texture (``[data] split``, the data seed)."""
    return split_textures(textures, cfg.data.split, seed=cfg.data_seed)


def load_textures(cfg: Config) -> list[Texture]:
    d = cfg.data
    if d.textures == "builtin":
        return builtin_texture_set(d.builtin_seeds_per_family, d.texture_pixel_size_m)
    t = resolve_texture(d.textures, d.texture_pixel_size_m)
    return list(t) if isinstance(t, list) else [t]


# ----------------------------------------------------------------------------- windows
@dataclass
class Windows:
    """Mask-independent description of the windows of one split.

    Attributes:
        poses: (N, T, 5) float64 poses t, x, y, yaw, h (t from 0).
        target: (N,) mean forward speed over the last span, m/s.
        target_rev: (N,) target of the time-reversed window, m/s.
        grounds: N grounds (TileMosaic of the split's textures).
        traj: (N,) trajectory index; start: (N,) first sample; h_scale: (N,) height factor;
        mosaic_seed: (N,) seed of each window's mosaic.
        terrain: N height fields (the window's trajectory's), or None: flat ground.
        attitude: (N, T, 2) float64 chassis (pitch_rad, roll_rad), or None: level.
        speed: (N, T) float64 true forward speed at every sample, m/s (what ``target`` and
            ``target_rev`` average; :func:`targets_at` reads it), or None: not kept.
    """

    poses: torch.Tensor
    target: torch.Tensor
    target_rev: torch.Tensor
    grounds: list[Ground]
    traj: np.ndarray
    start: np.ndarray
    h_scale: np.ndarray
    mosaic_seed: np.ndarray
    terrain: list[HeightField] | None = None
    attitude: torch.Tensor | None = None
    speed: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    def select(self, idx) -> Windows:
        """The windows at ``idx`` (a slice, or integer indices), in that order."""
        if isinstance(idx, slice):
            idx = np.arange(len(self))[idx]
        idx = np.asarray(idx, dtype=np.int64)
        t = torch.as_tensor(idx)
        return Windows(
            self.poses[t],
            self.target[t],
            self.target_rev[t],
            [self.grounds[i] for i in idx],
            self.traj[idx],
            self.start[idx],
            self.h_scale[idx],
            self.mosaic_seed[idx],
            None if self.terrain is None else [self.terrain[i] for i in idx],
            None if self.attitude is None else self.attitude[t],
            None if self.speed is None else self.speed[t],
        )

    def record(self) -> dict:
        return {
            "traj": self.traj.tolist(),
            "start": self.start.tolist(),
            "h_scale": [round(float(h), 9) for h in self.h_scale],
            "mosaic_seed": self.mosaic_seed.tolist(),
        }


def make_windows(
    trajs: list[Trajectory],
    traj_ids: list[int],
    textures: tuple[Texture, ...],
    n: int,
    *,
    window: int,
    span: int,
    height_range: float,
    tile_m: float,
    seed,
    terrains: list[HeightField] | None = None,
) -> Windows:
    """n windows from the given trajectories, seen over mosaics of the given textures.

    ``terrains``: the ground of every trajectory of ``trajs`` (index-aligned), or None: flat.
    A trajectory's chassis attitude (:func:`codesign.synth.chassis_attitude`) goes with its
    windows either way."""
    if not traj_ids:
        raise DataError("no trajectories in this split")
    if not textures:
        raise DataError("no textures in this split")
    rng = np.random.default_rng(seed)
    room = np.array([len(trajs[i]) - window + 1 for i in traj_ids], dtype=np.float64)
    which = rng.choice(len(traj_ids), size=n, p=room / room.sum())
    starts = np.array([rng.integers(0, int(room[w])) for w in which], dtype=np.int64)
    mseed = rng.integers(0, 2**31 - 1, n)
    # A separate stream for the heights: the same windows at any height range, with height
    # deviations proportional to the range (the height table compares like with like).
    u = np.random.default_rng([seed % 2**63, 1]).uniform(-1.0, 1.0, n)
    h_scale = 1.0 + height_range * u
    poses = np.empty((n, window, 5))
    target = np.empty(n)
    target_rev = np.empty(n)
    speed = np.empty((n, window))
    atts = [chassis_attitude(trajs[i]) for i in traj_ids]
    shaped = any(a is not None for a in atts)
    attitude = np.zeros((n, window, 2)) if shaped else None
    speeds = {}
    for j, (w, s0) in enumerate(zip(which, starts)):
        tr = trajs[traj_ids[w]]
        if w not in speeds:
            speeds[w] = forward_speed(tr)
        sl = slice(int(s0), int(s0) + window)
        p = tr.poses[sl].copy()
        p[:, 0] -= p[0, 0]
        if "ground_m" in tr.extra:  # scale the clearance above the wheel plane
            g = tr.extra["ground_m"][sl]
            p[:, 4] = g + h_scale[j] * (p[:, 4] - g)
        else:
            p[:, 4] *= h_scale[j]
        poses[j] = p
        if shaped and atts[w] is not None:
            attitude[j] = atts[w][sl]
        v = speeds[w][sl]
        speed[j] = v
        target[j] = v[-span:].mean()
        target_rev[j] = -v[:span].mean()
    grounds = [TileMosaic(tuple(textures), tile_m, int(s)) for s in mseed]
    return Windows(
        torch.from_numpy(poses),
        torch.from_numpy(target),
        torch.from_numpy(target_rev),
        grounds,
        np.asarray([traj_ids[w] for w in which], dtype=np.int64),
        starts,
        h_scale,
        mseed.astype(np.int64),
        None if terrains is None else [terrains[traj_ids[w]] for w in which],
        None if attitude is None else torch.from_numpy(attitude),
        torch.from_numpy(speed),
    )


@dataclass
class Dataset:
    """Windows of the three splits plus the record of how they were split."""

    windows: dict[str, Windows]
    split: dict = field(default_factory=dict)

    def split_json(self) -> str:
        return json.dumps(self.split, indent=1, sort_keys=True)


def build_dataset(
    cfg: Config,
    *,
    trajs: tuple[list[Trajectory], list[str]] | None = None,
    textures: list[Texture] | None = None,
    height_range: float | None = None,
    test_height_range: float | None = None,
    splits: tuple[str, ...] = SPLITS,
) -> Dataset:
    """Split trajectories and textures, cut the windows of each split (deterministic)."""
    cfg = cfg.resolved()
    d = cfg.data
    trajs_, names = trajs if trajs is not None else load_trajectories(cfg)
    terrains = trajectory_terrains(cfg, len(trajs_))
    textures = textures if textures is not None else load_textures(cfg)
    tsplit = texture_split(cfg, textures)
    tidx = trajectory_split(cfg, len(trajs_))
    hr = d.height_range_frac if height_range is None else height_range
    thr = d.test_height_range_frac if test_height_range is None else test_height_range
    counts = {"train": d.n_train_windows, "val": d.n_val_windows, "test": d.n_test_windows}
    span = d.target_span_samples
    out = {}
    for s in splits:
        out[s] = make_windows(
            trajs_,
            tidx[s],
            getattr(tsplit, s),
            counts[s],
            window=d.window_samples,
            span=span,
            height_range=thr if s == "test" else hr,
            tile_m=d.tile_m,
            seed=derive_seed(cfg.data_seed, s, "windows"),
            terrains=terrains,
        )
    record = {
        "seed": cfg.data_seed,
        "textures": tsplit.names(),
        "trajectories": {s: [names[i] for i in tidx[s]] for s in SPLITS},
        "height_range_frac": {"train": hr, "val": hr, "test": thr},
        "windows": {s: out[s].record() for s in splits},
    }
    if terrains is not None:
        record["terrain"] = {
            "amplitude_m": cfg.synth.terrain_amplitude_m,
            "wavelength_m": cfg.synth.terrain_wavelength_m,
            "seeds": {s: [terrains[i].seed for i in tidx[s]] for s in SPLITS},
        }
    return Dataset(out, record)


# ------------------------------------------------------------------------------- cache
@dataclass
class PreparedSet:
    """The mask-independent simulation of a split's windows, kept for reuse across steps.

    A thin wrapper of one :class:`optics.simulator.PreparedViews` holding every window of the
    split (prepared in chunks, concatenated). Chunks whose ground grids differ (very low
    heights widen the grid) are zero-padded to the widest grid: the grids are nested (same
    pitch, centred) and the padded columns lie outside every window's mask footprint, where
    the mask is zero, so the padding changes nothing (a test checks it).
    """

    all: PreparedViews

    def __len__(self) -> int:
        return int(self.all.profiles.shape[0])

    @property
    def mask_kind(self) -> str:
        return self.all.mask_kind

    def views(self, idx) -> PreparedViews:
        return self.all.select(torch.as_tensor(idx, dtype=torch.long))

    def nbytes(self) -> int:
        return int(self.all.profiles.numel() * self.all.profiles.element_size())


def concat_views(views: list[PreparedViews]) -> PreparedViews:
    """Concatenate prepared views, padding narrower (nested) ground grids with zeros."""
    try:
        return PreparedViews.concat(views)
    except ValueError as e:
        raise DataError(f"cannot concatenate prepared chunks: {e}") from e


def prepare_windows(
    windows: Windows,
    mask: Mask,
    cfg: Config,
    *,
    chunk: int = 32,
    terrain_chunk: int = 4,
    desc: str = "prepare",
    progress: bool = True,
) -> PreparedSet:
    """Run :func:`optics.simulator.prepare` over all windows, in chunks (a progress bar
    named ``desc`` unless ``progress`` is False or there is only one chunk).

    Windows on terrain or with an attitude go in chunks of ``terrain_chunk``: their height
    rasters (0.25 mm nodes over each window's path, float64) would be too large at 32."""
    n = len(windows)
    shaped = windows.terrain is not None or windows.attitude is not None
    if shaped:
        chunk = min(chunk, terrain_chunk)
    parts = []
    for i0 in tqdm(range(0, n, chunk), desc=desc, leave=False, disable=not progress or n <= chunk):
        sl = slice(i0, min(n, i0 + chunk))
        kw = {}
        if shaped:  # else exactly the planar call
            kw["terrain"] = None if windows.terrain is None else windows.terrain[sl]
            kw["attitude"] = None if windows.attitude is None else windows.attitude[sl]
        parts.append(
            prepare(
                windows.poses[sl],
                windows.grounds[sl],
                mask,
                cfg.geometry,
                cfg.optics,
                cfg.illumination,
                **kw,
            )
        )
    return PreparedSet(concat_views(parts))


def optical_signals(prep: PreparedSet, mask: Mask, cfg: Config, *, chunk: int = 16):
    """(N, T, 4) optical signals of every prepared window for the mask (no gradient)."""
    out = []
    with torch.no_grad():
        for i0 in range(0, len(prep), chunk):
            idx = torch.arange(i0, min(len(prep), i0 + chunk))
            out.append(signals_from_prepared(prep.views(idx), mask, cfg.optics))
    return torch.cat(out)


def to_windows(
    optical: torch.Tensor,
    electronics,
    *,
    generator: torch.Generator | None = None,
    flip: torch.Tensor | None = None,
) -> torch.Tensor:
    """(B, 2, T) float32 zero-mean (s_cos, s_sin) volts from (B, T, 4) optical signals.

    Electronics (gain, noise, quantisation, saturation) are applied here, per call, with the
    given generator; ``flip`` (B,) bool reverses those windows in time (augmentation).
    """
    v = apply_electronics(optical, electronics, generator)
    x = torch.stack([v[..., 0] - v[..., 1], v[..., 2] - v[..., 3]], dim=1)  # (B, 2, T)
    if flip is not None and bool(flip.any()):
        x = torch.where(flip[:, None, None].to(x.device), x.flip(-1), x)
    x = x - x.mean(dim=-1, keepdim=True)
    return x.float()


def targets(windows: Windows, idx, flip: torch.Tensor | None = None) -> torch.Tensor:
    idx = torch.as_tensor(idx, dtype=torch.long)
    t = windows.target[idx]
    if flip is not None:
        t = torch.where(flip, windows.target_rev[idx], t)
    return t.float()


def targets_at(
    windows: Windows, idx, ends, span: int, flip: torch.Tensor | None = None
) -> torch.Tensor:
    """(B, K) float32 targets of windows ``idx`` at the samples ``ends`` (K indices into the
    window): the mean forward speed over the ``span`` samples ending at each, as
    :func:`targets` is at the last sample. A reversed window (``flip``) runs backwards, so its
    target at sample e is minus the mean over original samples T-1-e .. T-1-e+span-1."""
    if windows.speed is None:
        raise DataError("these windows keep no per-sample speed: targets inside the window need it")
    v = windows.speed[torch.as_tensor(idx, dtype=torch.long)]  # (B, T)
    T = v.shape[1]
    e = torch.as_tensor(ends, dtype=torch.long)
    if e.ndim != 1 or len(e) == 0 or int(e.min()) < span - 1 or int(e.max()) > T - 1:
        raise DataError(
            f"target samples must lie in [{span - 1}, {T - 1}] (span {span}, window {T}), "
            f"got {e.tolist()}"
        )
    c = torch.nn.functional.pad(v.cumsum(dim=1), (1, 0))  # c[:, i] = sum of v[:, :i]
    fwd = (c[:, e + 1] - c[:, e + 1 - span]) / span
    r0 = T - 1 - e  # first original sample of the mirrored span
    rev = -(c[:, r0 + span] - c[:, r0]) / span
    if flip is None:
        return fwd.float()
    return torch.where(flip[:, None], rev, fwd).float()


def reversal_flags(n: int, prob: float, generator: torch.Generator) -> torch.Tensor:
    """(n,) bool: which windows of a batch are time-reversed."""
    return torch.rand(n, generator=generator) < prob
