"""Experiment configurations: TOML files, validated strictly, resolved into one object.

A config file has top-level keys ``name``, ``seed``, ``scale``, ``device``, ``decoder`` and the
tables below; every key is optional (defaults in the dataclasses), but an unknown table or key, or a
value of the wrong type, is an error that names it (``ConfigError``).

=================  ==========================================================================
table              contents
=================  ==========================================================================
``[geometry]``     :class:`optics.geometry.SensorGeometry` fields (h_nom_m, pitch_m, ...)
``[mask]``         mask kind and initial parameters (:class:`MaskSection`)
``[optics]``       :class:`optics.simulator.OpticsSettings` fields
``[electronics]``  :class:`optics.simulator.Electronics` fields
``[illumination]`` :class:`optics.simulator.Illumination` fields
``[data]``         trajectories, textures, windows, splits, augmentation (:class:`DataSection`)
``[synth]``        :class:`codesign.synth.SynthSettings` fields (h_nom_m comes from geometry)
``[tartanground]`` :class:`codesign.tartanground.TartanGroundSettings` fields (not h_m)
``[tcn]``          :class:`codesign.tcn.TCNSettings` fields
``[streaming]``    :class:`codesign.streaming.StreamingSettings` fields
``[train]``        optimisation (:class:`TrainSection`)
=================  ==========================================================================

``decoder`` picks the speed decoder trained with the masks: ``"tcn"`` (default, the paper's
window TCN, ``[tcn]``) or ``"streaming"`` (the causal per-sample GRU of issue 16,
``[streaming]``; docs/decoder.md).

``scale`` multiplies the number of trajectories and of train/val/test windows (at least 4
each): one knob to shrink or grow an experiment without editing it. The resolved config
(every field, the scale already applied, ``scale`` reset to 1) is what a run folder stores in
``config.toml``; loading that file gives the same experiment back.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path

import tomllib

from common.io import dumps_toml, load_toml
from optics.geometry import SensorGeometry
from optics.masks import INKJET_T_MAX, INKJET_T_MIN, MASK_KINDS, MaskParams
from optics.simulator import Electronics, Illumination, OpticsSettings

from .streaming import StreamingSettings
from .synth import SynthSettings
from .tartanground import TartanGroundSettings
from .tcn import PRECISIONS, TCNSettings, auto_precision

DECODERS = ("tcn", "streaming")
TRAIN_PRECISIONS = ("auto", *PRECISIONS)


class ConfigError(ValueError):
    """A malformed experiment config (names the file, table and key)."""


@dataclass(frozen=True)
class MaskSection:
    """Initial masks and whether they are learned.

    Attributes:
        kind: ``gabor``, ``gabor_no_envelope``, ``gabor_single_pair`` or ``freeform``.
        learnable: optimise the mask parameters jointly with the TCN (False: fixed masks).
        xi0, sigma, alpha: initial Gabor parameters (the paper's Fixed Gabor: 6, 1, 1).
        t_min, t_max: printable transmittance range (inkjet on transparency by default).
        freeform_pixels: n of the n x n freeform masks.
        init: optional mask-parameters TOML to start from (overrides the values above).
    """

    kind: str = "gabor"
    learnable: bool = True
    xi0: float = 6.0
    sigma: float = 1.0
    alpha: float = 1.0
    t_min: float = INKJET_T_MIN
    t_max: float = INKJET_T_MAX
    freeform_pixels: int = 16
    init: str = ""

    def __post_init__(self) -> None:
        if self.kind not in MASK_KINDS:
            raise ConfigError(f"[mask] kind must be one of {list(MASK_KINDS)}, got {self.kind!r}")
        if self.freeform_pixels < 1:
            raise ConfigError(f"[mask] freeform_pixels must be >= 1, got {self.freeform_pixels}")
        if self.kind != "freeform" and not self.init:
            try:
                self.params()
            except ValueError as e:
                raise ConfigError(f"[mask] {e}") from e

    def params(self) -> MaskParams:
        if self.init:
            return MaskParams.load(self.init)
        return MaskParams(
            kind="gabor" if self.kind == "freeform" else self.kind,
            xi0=self.xi0,
            sigma=self.sigma,
            alpha=self.alpha,
            t_min=self.t_min,
            t_max=self.t_max,
        )


@dataclass(frozen=True)
class DataSection:
    """Where windows come from and how they are split.

    Attributes:
        seed: seed of the data pipeline (synthetic trajectories, texture and trajectory
            split, window positions, mosaics); -1: the config's ``seed``. The ablation fixes
            it so that its seeds change only initialisation, batching and noise.
        source: ``synth`` (seeded differential-drive generator) or ``tartanground``.
        tartanground_root: folder searched for ``imu/pos_global.txt`` (source tartanground).
        textures: ``builtin`` (scikit-image photos + procedural families) or a texture
            folder / image file (``optics.textures.resolve_texture``).
        builtin_seeds_per_family: seeds per procedural family for ``builtin``.
        texture_pixel_size_m: ground size of one texture pixel, m.
        tile_m: side of the mosaic tiles the split's textures are laid in, m.
        split: train/val/test fractions, by texture and by trajectory.
        n_trajectories: synthetic trajectories to generate (split by trajectory).
        extra_test_trajectories: synthetic trajectories generated after those (the same seed
            sequence, :func:`codesign.synth.synth_seeds`) that all go to the test split: more
            held-out trajectories with train and val unchanged, window for window. 0: none
            (and left out of :meth:`Config.identity`, so existing hashes stand). Synth only.
        n_train_windows, n_val_windows, n_test_windows: windows drawn per split.
        window_samples: samples per window at 1 kHz (1000: 1 s).
        target_span_s: the target is the mean forward speed over the window's last span.
        height_range_frac: train/val heights: h_nom (1 + U(-r, r)) per window, times the
            trajectory's own height profile relative to h_nom.
        test_height_range_frac: the same for the test windows.
        reverse_prob: probability that a training window is time-reversed each epoch
            (signals flipped, target = -mean speed over the first span): random reversal.
        train_noise_fresh: draw new electronics noise for every training step (else once).
    """

    seed: int = -1
    source: str = "synth"
    tartanground_root: str = ""
    textures: str = "builtin"
    builtin_seeds_per_family: int = 2
    texture_pixel_size_m: float = 0.5e-3
    tile_m: float = 0.25
    split: tuple[float, float, float] = (0.7, 0.1, 0.2)
    n_trajectories: int = 20
    extra_test_trajectories: int = 0
    n_train_windows: int = 256
    n_val_windows: int = 64
    n_test_windows: int = 128
    window_samples: int = 1000
    target_span_s: float = 0.1
    height_range_frac: float = 0.0
    test_height_range_frac: float = 0.0
    reverse_prob: float = 0.5
    train_noise_fresh: bool = True

    def __post_init__(self) -> None:
        if self.seed < -1:
            raise ConfigError(
                f"[data] seed must be >= 0 (or -1: the config's seed), got {self.seed}"
            )
        if self.source not in ("synth", "tartanground"):
            raise ConfigError(
                f"[data] source must be 'synth' or 'tartanground', got {self.source!r}"
            )
        if self.source == "tartanground" and not self.tartanground_root:
            raise ConfigError("[data] source 'tartanground' needs tartanground_root")
        if len(self.split) != 3 or min(self.split) < 0 or abs(sum(self.split) - 1) > 1e-9:
            raise ConfigError(
                f"[data] split must be 3 fractions >= 0 summing to 1, got {self.split}"
            )
        for name in ("n_trajectories", "n_train_windows", "n_val_windows", "n_test_windows"):
            if getattr(self, name) < 1:
                raise ConfigError(f"[data] {name} must be >= 1, got {getattr(self, name)}")
        if self.n_trajectories < 3:
            raise ConfigError(
                f"[data] n_trajectories must be >= 3 to split, got {self.n_trajectories}"
            )
        if self.extra_test_trajectories < 0:
            raise ConfigError(
                f"[data] extra_test_trajectories must be >= 0, got {self.extra_test_trajectories}"
            )
        if self.extra_test_trajectories and self.source != "synth":
            raise ConfigError(
                f"[data] extra_test_trajectories = {self.extra_test_trajectories} needs source "
                f"'synth' (a {self.source!r} set splits the sequences it finds)"
            )
        if not 16 <= self.window_samples <= 100000:
            raise ConfigError(
                f"[data] window_samples must be in [16, 100000], got {self.window_samples}"
            )
        if not 0 < self.target_span_s * 1000 <= self.window_samples:
            raise ConfigError(
                f"[data] target_span_s must be in (0, window], got {self.target_span_s}"
            )
        for name in ("height_range_frac", "test_height_range_frac"):
            v = getattr(self, name)
            if not 0 <= v < 0.9:
                raise ConfigError(f"[data] {name} must be in [0, 0.9), got {v}")
        if not 0 <= self.reverse_prob <= 1:
            raise ConfigError(f"[data] reverse_prob must be in [0, 1], got {self.reverse_prob}")
        for name in ("texture_pixel_size_m", "tile_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"[data] {name} must be positive, got {getattr(self, name)}")
        if self.builtin_seeds_per_family < 1:
            raise ConfigError("[data] builtin_seeds_per_family must be >= 1")

    def inert_fields(self) -> tuple[str, ...]:
        """Fields at the value that leaves the data as before they existed."""
        return ("extra_test_trajectories",) if self.extra_test_trajectories == 0 else ()

    @property
    def target_span_samples(self) -> int:
        """The target's span in window samples (1 kHz)."""
        return int(round(self.target_span_s * 1000.0))


@dataclass(frozen=True)
class TrainSection:
    """Optimisation.

    Attributes:
        epochs: passes over the training windows.
        batch_size: windows per step (per process under DDP).
        lr: Adam learning rate of the TCN (paper: 1e-4).
        mask_lr: Adam learning rate of the mask parameters (their unbounded raw values).
        weight_decay: Adam weight decay of the TCN.
        loss: ``nll`` (Gaussian negative log-likelihood) or ``mse``.
        mse_warmup_steps: steps of MSE before switching to the NLL.
        grad_clip: global gradient-norm clip (0: off).
        checkpoint_every: write checkpoint.pt every N steps (and always at the end).
        keep_checkpoints: also keep checkpoint_step<N>.pt copies.
        log_every: steps between log.csv / TensorBoard rows.
        input_scale: factor applied to the volts before the TCN (0: 1 / std of the training
            windows through the initial masks, fixed for the run).
        speed_scale: the TCN works in speed / speed_scale (0: the top speed of the data).
        lr_decay: cosine decay of both learning rates to this fraction at the end (1: none).
        precision: ``bf16``: the TCN's residual blocks run under bfloat16 autocast in the
            training step (pooling, head, loss, mask part and evaluation stay float32 /
            float64); ``fp32``: everything in float32; ``auto`` (default): ``bf16`` where
            the device computes bfloat16 in hardware (AMX / AVX512-BF16, CUDA), else
            ``fp32`` (emulated bf16 is ~10x slower). :meth:`Config.resolved` replaces
            ``auto`` by the concrete choice, so run folders and cell hashes record what ran.
            See docs/codesign.md "Training throughput" for the measured speed and accuracy.
        compile: wrap the decoder in ``torch.compile`` (inductor; needs a C++ compiler).
            Off by default: on the 2-core CPU it took 6.5 min to compile and the compiled
            steps were no faster (docs/codesign.md).
        threads: intra-op CPU threads of a single-process CPU run, >= 0 (0: automatic, the
            free cores = cores - round(1-min load average of the other processes), at least
            1, at most OMP_NUM_THREADS where set, with a warning when other processes
            occupy the cores). Not used under torchrun (cores / processes) or on CUDA.
    """

    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-4
    mask_lr: float = 2e-2
    weight_decay: float = 0.0
    loss: str = "nll"
    mse_warmup_steps: int = 0
    grad_clip: float = 1.0
    checkpoint_every: int = 100
    keep_checkpoints: bool = False
    log_every: int = 5
    input_scale: float = 0.0
    speed_scale: float = 0.0
    lr_decay: float = 1.0
    precision: str = "auto"
    compile: bool = False
    threads: int = 0

    def __post_init__(self) -> None:
        if self.precision not in TRAIN_PRECISIONS:
            raise ConfigError(
                f"[train] precision must be one of {list(TRAIN_PRECISIONS)}, got {self.precision!r}"
            )
        if self.threads < 0:
            raise ConfigError(f"[train] threads must be >= 0 (0: automatic), got {self.threads}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ConfigError("[train] epochs and batch_size must be >= 1")
        if self.loss not in ("nll", "mse"):
            raise ConfigError(f"[train] loss must be 'nll' or 'mse', got {self.loss!r}")
        for name in ("lr", "mask_lr"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"[train] {name} must be >= 0, got {getattr(self, name)}")
        for name in ("weight_decay", "grad_clip", "input_scale", "speed_scale", "mse_warmup_steps"):
            if getattr(self, name) < 0:
                raise ConfigError(f"[train] {name} must be >= 0, got {getattr(self, name)}")
        if self.checkpoint_every < 1 or self.log_every < 1:
            raise ConfigError("[train] checkpoint_every and log_every must be >= 1")
        if not 0 < self.lr_decay <= 1:
            raise ConfigError(f"[train] lr_decay must be in (0, 1], got {self.lr_decay}")


@dataclass(frozen=True)
class Config:
    name: str = "experiment"
    seed: int = 0
    scale: float = 1.0
    device: str = "auto"
    decoder: str = "tcn"
    geometry: SensorGeometry = field(default_factory=SensorGeometry)
    mask: MaskSection = field(default_factory=MaskSection)
    optics: OpticsSettings = field(default_factory=OpticsSettings)
    electronics: Electronics = field(default_factory=Electronics)
    illumination: Illumination = field(default_factory=Illumination)
    data: DataSection = field(default_factory=DataSection)
    synth: SynthSettings = field(default_factory=SynthSettings)
    tartanground: TartanGroundSettings = field(default_factory=TartanGroundSettings)
    tcn: TCNSettings = field(default_factory=TCNSettings)
    streaming: StreamingSettings = field(default_factory=StreamingSettings)
    train: TrainSection = field(default_factory=TrainSection)
    source: str = field(default="<memory>", compare=False)

    def __post_init__(self) -> None:
        if self.decoder not in DECODERS:
            raise ConfigError(f"decoder must be one of {list(DECODERS)}, got {self.decoder!r}")
        if self.data.source != "synth" and self.synth.shaped:
            s = self.synth
            raise ConfigError(
                "[synth] terrain_amplitude_m, pitch_vibration_rad and roll_vibration_rad "
                "shape synthetic trajectories only ([data] source = 'synth'); got source "
                f"{self.data.source!r} with terrain_amplitude_m = {s.terrain_amplitude_m!r}, "
                f"pitch_vibration_rad = {s.pitch_vibration_rad!r}, roll_vibration_rad = "
                f"{s.roll_vibration_rad!r}"
            )

    def replace(self, **kw) -> Config:
        return dataclasses.replace(self, **kw)

    def with_section(self, section: str, **kw) -> Config:
        """A copy with fields of one table changed (validated again)."""
        cur = getattr(self, section)
        return dataclasses.replace(self, **{section: dataclasses.replace(cur, **kw)})

    def to_dict(self) -> dict:
        out: dict = {"name": self.name, "seed": self.seed, "scale": self.scale}
        out["device"] = self.device
        out["decoder"] = self.decoder
        for sec in SECTIONS:
            obj = getattr(self, sec)
            out[sec] = {
                f.name: _plain(getattr(obj, f.name)) for f in fields(obj) if sec_field(sec, f.name)
            }
        return out

    def dumps(self) -> str:
        return dumps_toml(self.to_dict())

    def identity(self) -> str:
        """The resolved config as TOML without the settings that cannot change a result:
        ``[synth]``'s ground and attitude settings on flat, still ground (``inert_fields``),
        ``[data] extra_test_trajectories`` at 0,
        the table of the decoder not trained (``[streaming]`` for a TCN, ``[tcn]`` and
        ``[train] precision`` for a streaming decoder), and the streaming decoder's training
        settings at the values that train it as before they existed
        (:meth:`codesign.streaming.StreamingSettings.inert_fields`). Content hashes of runs
        and cells are taken over this text, so a TCN cell keeps its hash when only the
        streaming decoder's settings change, and any setting that does act is part of it."""
        d = self.resolved().to_dict()
        for k in self.synth.inert_fields():
            d["synth"].pop(k, None)
        for k in self.data.inert_fields():
            d["data"].pop(k, None)
        d.pop("tcn" if self.decoder == "streaming" else "streaming", None)
        if self.decoder == "streaming":  # the precision is the TCN's
            d["train"].pop("precision", None)
            for k in self.streaming.inert_fields():
                d["streaming"].pop(k, None)
        return dumps_toml(d)

    def save(self, path: str | Path) -> Path:
        from common.io import atomic_write_text

        return atomic_write_text(path, self.dumps())

    def resolved(self) -> Config:
        """The scale applied to the window and trajectory counts, scale reset to 1, and
        ``[train] precision = "auto"`` replaced by what it means on this machine."""
        if self.train.precision == "auto":
            train = dataclasses.replace(self.train, precision=auto_precision(self.device))
            return dataclasses.replace(self, train=train).resolved()
        if self.scale == 1.0:
            return self
        d = self.data
        s = self.scale

        def sc(n: int, lo: int) -> int:
            return max(lo, int(round(n * s)))

        data = dataclasses.replace(
            d,
            n_trajectories=sc(d.n_trajectories, 3),
            extra_test_trajectories=sc(d.extra_test_trajectories, 0),
            n_train_windows=sc(d.n_train_windows, 4),
            n_val_windows=sc(d.n_val_windows, 4),
            n_test_windows=sc(d.n_test_windows, 4),
        )
        return dataclasses.replace(self, data=data, scale=1.0)

    @property
    def data_seed(self) -> int:
        """The seed of the data pipeline: ``[data] seed``, or the config's seed if it is -1."""
        return self.seed if self.data.seed == -1 else self.data.seed

    def synth_settings(self) -> SynthSettings:
        return dataclasses.replace(self.synth, h_nom_m=self.geometry.h_nom_m)

    def tartanground_settings(self) -> TartanGroundSettings:
        return dataclasses.replace(self.tartanground, h_m=self.geometry.h_nom_m)


SECTIONS = (
    "geometry",
    "mask",
    "optics",
    "electronics",
    "illumination",
    "data",
    "synth",
    "tartanground",
    "tcn",
    "streaming",
    "train",
)
_SECTION_TYPES = {
    "geometry": SensorGeometry,
    "mask": MaskSection,
    "optics": OpticsSettings,
    "electronics": Electronics,
    "illumination": Illumination,
    "data": DataSection,
    "synth": SynthSettings,
    "tartanground": TartanGroundSettings,
    "tcn": TCNSettings,
    "streaming": StreamingSettings,
    "train": TrainSection,
}
_EXCLUDED = {("synth", "h_nom_m"), ("tartanground", "h_m")}
_TOP = {"name": str, "seed": int, "scale": float, "device": str, "decoder": str}


def sec_field(section: str, name: str) -> bool:
    return (section, name) not in _EXCLUDED


def _plain(v):
    if isinstance(v, tuple):
        return list(v)
    if v is None:
        return None
    return v


def _type_hints(cls) -> dict:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # pragma: no cover - forward refs we cannot resolve
        return {f.name: f.type for f in fields(cls)}


def _check_value(where: str, key: str, value, tp, default):
    """Validate one TOML value against a dataclass field type; return the converted value."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        non_none = [a for a in args if a is not type(None)]
        tp = non_none[0]
        origin, args = typing.get_origin(tp), typing.get_args(tp)
    what = f"{where} {key}"
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{what} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{what} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{what} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{what} must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{what} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{what} must be a list, got {value!r}")
        elem = args[0] if args else float
        if len(args) > 1 and args[1] is not Ellipsis and len(value) != len(args):
            raise ConfigError(f"{what} must have {len(args)} entries, got {len(value)}")
        return tuple(_check_value(where, f"{key}[{i}]", v, elem, None) for i, v in enumerate(value))
    return value


def _build_section(name: str, table, source: str):
    cls = _SECTION_TYPES[name]
    where = f"{source}: [{name}]"
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: {name} must be a table [{name}], got {table!r}")
    hints = _type_hints(cls)
    allowed = [f.name for f in fields(cls) if f.init and sec_field(name, f.name)]
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {allowed}")
    kw = {}
    for k, v in table.items():
        default = next(f.default for f in fields(cls) if f.name == k)
        kw[k] = _check_value(where, k, v, hints[k], default)
    try:
        return cls(**kw)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from e
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{where}: {e}") from e


def config_from_dict(data: dict, source: str = "<dict>") -> Config:
    """Validate a parsed TOML document into a :class:`Config`."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a config must be a TOML table")
    unknown = sorted(set(data) - set(_TOP) - set(SECTIONS))
    if unknown:
        raise ConfigError(
            f"{source}: unknown top-level key(s) or table(s) {unknown}; allowed keys: "
            f"{list(_TOP)}, tables: {list(SECTIONS)}"
        )
    kw: dict = {"source": source}
    for k, tp in _TOP.items():
        if k in data:
            kw[k] = _check_value(source + ":", k, data[k], tp, None)
    if "scale" in kw and not kw["scale"] > 0:
        raise ConfigError(f"{source}: scale must be positive, got {kw['scale']!r}")
    if (
        "device" in kw
        and kw["device"] not in ("auto", "cpu", "cuda")
        and not kw["device"].startswith("cuda:")
    ):
        raise ConfigError(f"{source}: device must be auto, cpu or cuda[:N], got {kw['device']!r}")
    if "decoder" in kw and kw["decoder"] not in DECODERS:
        raise ConfigError(
            f"{source}: decoder must be one of {list(DECODERS)}, got {kw['decoder']!r}"
        )
    for sec in SECTIONS:
        if sec in data:
            kw[sec] = _build_section(sec, data[sec], source)
    return Config(**kw)


def with_calibration(cfg: Config, calibration, light: str) -> Config:
    """``cfg`` with a calibration applied for one light: the effective photodiode side
    ([geometry]), the directional exponent and crosstalk ([optics]), the gain
    ([electronics]) and the light ([illumination]). The values land in the config itself, so
    the run folder's ``config.toml`` reproduces the run without the calibration file.

    Args:
        calibration: a :class:`optics.calibration.Calibration` or a path to its TOML.
        light: ``ambient``, ``led`` or ``daylight`` (one the calibration fitted).
    """
    from optics.calibration import (
        Calibration,
        apply_calibration,
        calibrated_geometry,
        load_calibration,
    )

    cal = calibration if isinstance(calibration, Calibration) else load_calibration(calibration)
    h_cfg, h_cal = cfg.geometry.h_nom_m, cal.h_nom_m
    if abs(h_cfg - h_cal) > 1e-9:
        raise ConfigError(
            f"calibration {cal.source!r} was made for h_nom_m = {h_cal!r}, the config "
            f"{cfg.name!r} has [geometry] h_nom_m = {h_cfg!r}: the LED and shield geometry "
            "would not carry over; calibrate at this height"
        )
    optics, electronics, illumination = apply_calibration(
        cal, light, optics=cfg.optics, electronics=cfg.electronics
    )
    return cfg.replace(
        geometry=calibrated_geometry(cal, cfg.geometry),
        optics=optics,
        electronics=electronics,
        illumination=illumination,
    )


def loads_config(text: str, source: str = "<string>") -> Config:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from e
    return config_from_dict(data, source)


def load_config(path: str | Path) -> Config:
    """Read and validate a config TOML file; a bare name is looked up in ``configs/``."""
    p = Path(path)
    if not p.exists() and not p.suffix:
        cand = shipped_config_dir() / f"{p.name}.toml"
        if cand.exists():
            p = cand
    data = load_toml(p, "config file", ConfigError)
    if not data:  # all defaults would silently be a full paper-scale run
        raise ConfigError(f"config file {str(p)!r} is empty (no tables)")
    return config_from_dict(data, str(p))


def recorded_source(source: str) -> str:
    """A config's ``source`` as results files record it: a shipped config relative to the
    repository (``configs/study.toml``, the same on every machine), any other as given."""
    p = Path(source)
    root = shipped_config_dir()
    if p.is_absolute() and p.parent == root:
        return f"{root.name}/{p.name}"
    return source


def shipped_config_dir() -> Path:
    return Path(__file__).resolve().parent.parent / "configs"


def shipped_configs() -> list[Path]:
    return sorted(shipped_config_dir().glob("*.toml"))
