"""The evaluation suite: the paper's Tables III and IV on synthetic indoor/outdoor runs.

For every trajectory of the suite (seeded synthetic differential-drive motion from
:mod:`codesign.synth`, a static start for the gyro bias, ground textures from the held-out
split laid as a mosaic):

1. the four detector signals are simulated (:func:`optics.simulator.simulate`) with the
   scenario's lighting (indoor: LED + room light with mains flicker; outdoor: daylight with
   slow lighting changes) and ground (indoor: flat; outdoor: an undulating seeded height
   field per trajectory with the chassis resting on it, so pitch and roll follow the ground
   under the wheels: ``EvalConfig.outdoor_terrain_*``) and electronics, then pre-processed
   as a recording would be (notch, 450 Hz low-pass, 1 kHz; the synthetic DAQ runs at
   1 kHz to keep the cost down);
2. the decoder runs on 1 s windows at each update rate's stride, the uncertainty gate and the
   median filter clean the estimates, and the speed is fused with the bias-corrected gyro;
3. the same run gives the wheel-encoder baselines (same gyro) and, on indoor runs, the
   optical-flow baseline from a simulated downward camera at 30 fps (on a segment at the
   start of the run: rendering and matching 256 x 256 frames is slow), with ours at 30 Hz
   re-integrated on the same segment for Table IV;
4. ATE (aligned and unaligned) and endpoint drift against the generator's ground truth.

Results are cached per trajectory (``cache/<id>.json`` written last, atomically), so an
interrupted evaluation resumes where it stopped. The cache key is made of content: the
decoder's checkpoint hash, the masks' hash, the geometry and the evaluation settings, so a
run retrained in the same folder is evaluated afresh. Every estimate is written as a TUM file.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from codesign.analytic import AnalyticalDecoder
from codesign.synth import RATE_COLUMNS, chassis_attitude
from common.io import atomic_write_text, locks_output_dir, save_npz_atomic
from odometry import baselines as bl
from odometry.decoder import SpeedDecoder
from odometry.fusion import GyroModel, estimate_gyro_bias, pose_at, simulate_gyro
from odometry.metrics import ATE_ALIGN_DEFAULT, evaluate_pair, write_estimate_tum, write_tum
from odometry.pipeline import Decoded, decode_signals, odometry_from_decoded
from odometry.signal_proc import (
    STRIDE_MS,
    UPDATE_RATES_HZ,
    GateSettings,
    PreprocessSettings,
    estimate_times,
)
from odometry.simlog import mains_flicker
from optics.geometry import SensorGeometry
from optics.trajectory import Trajectory

FLOW_RESOLUTIONS: tuple[int, ...] = (256, 128, 64, 32, 16, 8, 4, 2)
OURS_MEAS_PER_S = 4 * 1000
"""Four detectors at the decoder's 1 kHz."""
FLOW_RATE_OURS_HZ = 30
"""Table IV compares with our 30 Hz configuration (the paper integrates flow at 30 Hz)."""


class EvaluationError(ValueError):
    """An evaluation that cannot run (bad run folder, options or inputs)."""


# ------------------------------------------------------------------------------ decoders
@dataclass(frozen=True)
class ResolvedRun:
    """A decoder plus the sensor it was trained for (what the suite simulates and decodes).

    Attributes:
        decoder: the speed decoder.
        mask: the optics Mask the signals are simulated with (built from ``masks``).
        geometry: the sensor geometry.
        name: the run folder or shipped model, or ``analytic``.
        masks: the mask parameters of ``mask``.
        decoder_sha256: content hash of the decoder (the checkpoint file's sha256 for a
            trained run; of the decoder's settings for ``analytic``).
        masks_sha256: :func:`codesign.run.mask_params_sha256` of ``masks``.
        test_textures: the run's held-out textures (from its config); None: the built-in
            set's test split.
        decoder_label: what captions call the decoder (``TCN``, ``streaming decoder``,
            ``analytical decoder``).
    """

    decoder: SpeedDecoder
    mask: object  # optics.masks.Mask
    geometry: SensorGeometry
    name: str
    masks: object  # optics.masks.MaskParams
    decoder_sha256: str
    masks_sha256: str
    decoder_label: str
    test_textures: tuple | None = None


ANALYTIC_RUN = "analytic"
"""The ``--run`` value of the analytical phase decoder (the variant name of ``mvio ablate``)."""
OLD_RUN_SPELLINGS = {"analytical": ANALYTIC_RUN}
"""Spellings ``--run`` accepted before, and what they mean now."""


def resolve_run(run: str | Path, device: str = "cpu") -> ResolvedRun:
    """A trained run folder or shipped model (:func:`codesign.run.load_run`: its TCN, masks
    and geometry), or ``analytic``: the phase decoder with the Fixed Gabor masks and the
    default geometry (the name ``ablate`` and ``export-mask`` give it; the older spelling
    ``analytical`` means the same, :data:`OLD_RUN_SPELLINGS`).

    Raises:
        EvaluationError: the folder cannot be loaded (the message names the file).
    """
    from codesign.run import RunLoadError, load_run, mask_params_sha256
    from optics.masks import FIXED_GABOR, Mask

    if OLD_RUN_SPELLINGS.get(str(run), str(run)) == ANALYTIC_RUN:
        dec = AnalyticalDecoder()
        return ResolvedRun(
            dec,
            Mask(FIXED_GABOR, learnable=False),
            dec.geometry,
            ANALYTIC_RUN,
            masks=FIXED_GABOR,
            decoder_sha256=hashlib.sha256(repr(dec).encode()).hexdigest(),
            masks_sha256=mask_params_sha256(FIXED_GABOR),
            decoder_label="analytical decoder",
        )
    try:
        tr = load_run(run, device=device)
    except RunLoadError as e:
        hint = f" (or pass {ANALYTIC_RUN!r})" if not Path(run).is_dir() else ""
        raise EvaluationError(f"{e}{hint}") from e
    return ResolvedRun(
        tr.decoder,
        tr.mask(),
        tr.geometry,
        tr.name,
        masks=tr.masks,
        decoder_sha256=tr.checkpoint_sha256,
        masks_sha256=tr.masks_sha256,
        test_textures=_run_test_textures(tr.config),
        decoder_label=tr.decoder.label,
    )


def _run_test_textures(cfg) -> tuple:
    """The test split of the textures the run was trained with (its resolved config)."""
    from codesign.data import load_textures, texture_split

    cfg = cfg.resolved()
    return tuple(texture_split(cfg, load_textures(cfg)).test)


def masks_line(run: ResolvedRun) -> str:
    """One line naming the simulated sensor: decoder and masks (for tables and reports)."""
    m = run.masks
    dec = run.decoder_label if run.name == ANALYTIC_RUN else f"{run.decoder_label} of `{run.name}`"
    return (
        f"Sensor: {dec}; masks simulated: {m.kind}, xi0 = {m.xi0:.4f} cycles per mask width, "
        f"sigma = {m.sigma:.4f}, alpha = {m.alpha:.4f} (decoder sha256 "
        f"{run.decoder_sha256[:12]}, masks sha256 {run.masks_sha256[:12]})"
    )


# ----------------------------------------------------------------------------- scenarios
@dataclass(frozen=True)
class Scenario:
    """One environment of the suite.

    Attributes:
        environment: ``indoor`` or ``outdoor`` (the table columns).
        synth: overrides of :class:`codesign.synth.SynthSettings` (motion, vibration, height).
        robot: the skid-steer robot on this ground (scrub, slip, slope): the *ideal*
            wheels, whose slip averages out over a run.
        realistic_run_slip_std: the *realistic* wheels' per-run slip offset (standard
            deviation, a slip ratio), fitted to the paper's Leo Rover's Encoders + IMU drift
            by ``python tools/fit_wheel_slip.py`` (:mod:`mvio.wheels`).
        gyro: the gyro model.
        illumination: keyword arguments of :class:`optics.simulator.Illumination`.
        lighting_change: relative standard deviation of a slow lighting gain (clouds,
            shadows), applied to the optical signal.
        lighting_corr_s: correlation time of that gain.
        flicker: relative amplitude of mains flicker of the light (removed by the notch).
        mains_hz: the mains frequency (the notch follows it).
        static_s: seconds at rest at the start (gyro bias estimation).
    """

    environment: str
    synth: dict
    robot: bl.SkidSteerRobot
    realistic_run_slip_std: float = 0.0
    gyro: GyroModel = GyroModel()
    illumination: dict = field(default_factory=dict)
    lighting_change: float = 0.0
    lighting_corr_s: float = 5.0
    flicker: float = 0.0
    mains_hz: float = 60.0
    static_s: float = 2.0


INDOOR = Scenario(
    "indoor",
    synth={
        "max_speed_m_s": 0.4,
        "max_accel_m_s2": 0.6,
        "vibration_m": 2e-4,
        "height_change_frac": 0.03,
        "slip_std_m_s": 0.003,
        "p_reverse": 0.1,
    },
    robot=bl.SkidSteerRobot(scrub_factor=1.45, slip_mean=0.01, slip_std=0.01),
    # the paper's 1.62 % mean drift on 24 other 60 s indoor runs (ideal wheels: 0.73 %)
    realistic_run_slip_std=0.0394,
    illumination={"ambient": 0.4, "led_irradiance": 0.8, "led_xy_m": (0.0, 0.06)},
    lighting_change=0.03,
    flicker=0.05,
)
OUTDOOR = Scenario(
    "outdoor",
    synth={
        "max_speed_m_s": 0.4,
        "max_accel_m_s2": 1.0,
        "vibration_m": 1.2e-3,
        "height_change_frac": 0.15,
        "slip_std_m_s": 0.01,
        "p_reverse": 0.1,
    },
    robot=bl.SkidSteerRobot(
        scrub_factor=1.8,
        slip_mean=0.03,
        slip_std=0.03,
        slip_per_accel_s2_m=0.08,
        slope_rms_rad=0.08,
    ),
    # the ideal wheels already drift 1.77 % on 24 other 60 s outdoor runs, more than the
    # paper's 1.37 %: no offset
    realistic_run_slip_std=0.0,
    illumination={"ambient": 1.0},
    lighting_change=0.3,
    lighting_corr_s=8.0,
)
SCENARIOS = {"indoor": INDOOR, "outdoor": OUTDOOR}

SCALES: dict[str, dict] = {
    "tiny": dict(
        n_indoor=1,
        n_outdoor=1,
        duration_s=20.0,
        rates=(100, 30, 15),
        flow_resolutions=(64, 16, 4, 2),
        flow_segment_s=5.0,
        n_flow=1,
    ),
    "small": dict(
        n_indoor=2,
        n_outdoor=2,
        duration_s=60.0,
        rates=UPDATE_RATES_HZ,
        flow_resolutions=FLOW_RESOLUTIONS,
        flow_segment_s=15.0,
        n_flow=2,
    ),
    "full": dict(
        n_indoor=7,
        n_outdoor=5,
        duration_s=180.0,
        rates=UPDATE_RATES_HZ,
        flow_resolutions=FLOW_RESOLUTIONS,
        flow_segment_s=60.0,
        n_flow=6,
    ),
}


@dataclass(frozen=True)
class EvalConfig:
    """Everything that decides the results (hashed into the per-trajectory cache key).

    Attributes:
        n_indoor, n_outdoor: trajectories per environment.
        duration_s: moving part of each trajectory (a static start is added).
        rates: decoder update rates (Hz) among 1000, 100, 30, 15.
        flow_resolutions: camera resolutions for Table IV (empty: no flow baseline).
        flow_segment_s: length of the flow segment at the start of each flow run.
        n_flow: how many indoor runs get the flow baseline (the paper: 6 indoor runs).
        seed: base seed (trajectories, textures, noise).
        gate: uncertainty gate and median filter.
        preprocess: the pre-processing chain applied to the (1 kHz) synthetic DAQ.
        signals: ``simulator`` (optics) or ``toy`` (ideal quadrature signals, for tests).
        outdoor_terrain_amplitude_m: r.m.s. height of the outdoor runs' undulating ground,
            m (``[synth] terrain_amplitude_m``: [0, 0.01], 0: flat); indoor runs are flat.
        outdoor_terrain_wavelength_m: its correlation wavelength, m (> 0).
        outdoor_pitch_vibration_rad, outdoor_roll_vibration_rad: extra chassis vibration
            r.m.s. at top speed, rad, in [0, 0.1] (:class:`codesign.synth.SynthSettings`).
        mosaic_tile_m: tile size of the held-out texture mosaic.
        batch: decoder batch size.
    """

    n_indoor: int = 1
    n_outdoor: int = 1
    duration_s: float = 20.0
    rates: tuple[int, ...] = (100, 30, 15)
    flow_resolutions: tuple[int, ...] = (64, 16, 4, 2)
    flow_segment_s: float = 5.0
    n_flow: int = 1
    seed: int = 0
    gate: GateSettings = GateSettings()
    preprocess: PreprocessSettings = PreprocessSettings()
    signals: str = "simulator"
    mosaic_tile_m: float = 1.0
    batch: int = 256
    outdoor_terrain_amplitude_m: float = 1e-3
    outdoor_terrain_wavelength_m: float = 0.05
    outdoor_pitch_vibration_rad: float = 0.0
    outdoor_roll_vibration_rad: float = 0.0

    def __post_init__(self) -> None:
        bad = [r for r in self.rates if r not in STRIDE_MS]
        if bad or not self.rates:
            raise EvaluationError(f"rates must be among {sorted(STRIDE_MS)}, got {self.rates}")
        if self.n_indoor < 0 or self.n_outdoor < 0 or self.n_indoor + self.n_outdoor < 1:
            raise EvaluationError("need at least one trajectory")
        if not self.duration_s > 1.0:
            raise EvaluationError(f"duration_s must exceed the 1 s window, got {self.duration_s}")
        if any(int(r) < 2 for r in self.flow_resolutions):
            raise EvaluationError("flow resolutions must be >= 2")
        if self.signals not in ("simulator", "toy"):
            raise EvaluationError(f"signals must be 'simulator' or 'toy', got {self.signals!r}")
        try:
            self.synth_terrain("outdoor")
        except ValueError as e:
            raise EvaluationError(f"outdoor terrain: {e}") from e

    def synth_terrain(self, environment: str) -> dict:
        """The :class:`codesign.synth.SynthSettings` fields of an environment's ground and
        attitude (indoor: flat, level; outdoor: the ``outdoor_*`` settings), checked."""
        from codesign.synth import SynthSettings

        if environment != "outdoor":
            return {}
        kw = {
            "terrain_amplitude_m": self.outdoor_terrain_amplitude_m,
            "terrain_wavelength_m": self.outdoor_terrain_wavelength_m,
            "pitch_vibration_rad": self.outdoor_pitch_vibration_rad,
            "roll_vibration_rad": self.outdoor_roll_vibration_rad,
        }
        SynthSettings(**kw)  # validates (units, ranges, slope)
        return kw

    @classmethod
    def from_scale(
        cls,
        scale: str,
        n_trajectories: int | None = None,
        max_sigma_m_s: float | None = None,
        median_kernel: int | None = None,
        **overrides,
    ) -> EvalConfig:
        """The preset ``scale`` with ``overrides`` (fields; None keeps the preset's).

        ``n_trajectories`` (>= 1) replaces n_indoor and n_outdoor, split about 7:5 as in the
        paper; ``max_sigma_m_s`` and ``median_kernel`` replace those of the gate.
        """
        if scale not in SCALES:
            raise EvaluationError(f"scale must be one of {sorted(SCALES)}, got {scale!r}")
        kw = dict(SCALES[scale])
        kw.update({k: v for k, v in overrides.items() if v is not None})
        if n_trajectories is not None:
            n = int(n_trajectories)
            if n < 1:
                raise EvaluationError(f"--n-trajectories must be >= 1, got {n}")
            n_in = max(1, round(n * 7 / 12)) if n > 1 else 1
            kw.update(n_indoor=n_in, n_outdoor=n - n_in)
        gate = kw.get("gate", GateSettings())
        if max_sigma_m_s is not None:
            gate = replace(gate, max_sigma_m_s=max_sigma_m_s)
        if median_kernel is not None:
            gate = replace(gate, median_kernel=median_kernel)
        kw["gate"] = gate
        kw["rates"] = tuple(int(r) for r in kw["rates"])
        kw["flow_resolutions"] = tuple(int(r) for r in kw["flow_resolutions"])
        return cls(**kw)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self), default=list))


@dataclass(frozen=True)
class TrajectorySpec:
    ident: str
    scenario: Scenario
    seed: int
    with_flow: bool


def suite(cfg: EvalConfig) -> list[TrajectorySpec]:
    """The trajectories of the suite, in evaluation order."""
    out = []
    for env, n in (("indoor", cfg.n_indoor), ("outdoor", cfg.n_outdoor)):
        for k in range(n):
            seed = int(
                np.random.SeedSequence([cfg.seed, 0 if env == "indoor" else 1, k]).generate_state(
                    1
                )[0]
            )
            flow = env == "indoor" and k < cfg.n_flow and bool(cfg.flow_resolutions)
            out.append(TrajectorySpec(f"{env}_{k:02d}", SCENARIOS[env], seed, flow))
    return out


def with_static_start(traj: Trajectory, static_s: float) -> Trajectory:
    """Prepend ``static_s`` seconds at rest at the first pose (times shifted to start at 0)."""
    dt = float(np.median(np.diff(traj.t_s)))
    n0 = int(round(static_s / dt))
    t = np.concatenate([np.arange(n0) * dt, n0 * dt + traj.t_s - traj.t_s[0]])

    def pre(a, fill=None):
        return np.concatenate([np.full(n0, a[0] if fill is None else fill), a])

    # rates are zero at rest; states (attitude, ground height) hold their first value
    extra = {k: pre(v, 0.0 if k in RATE_COLUMNS else None) for k, v in traj.extra.items()}
    return Trajectory(
        t, pre(traj.x_m), pre(traj.y_m), pre(traj.yaw_rad), pre(traj.h_m), extra, traj.source
    )


def synth_settings(spec: TrajectorySpec, cfg: EvalConfig, h_nom_m: float):
    """The :class:`codesign.synth.SynthSettings` of one trajectory of the suite."""
    from codesign.synth import SynthSettings

    env = cfg.synth_terrain(spec.scenario.environment)
    return SynthSettings(
        **{**spec.scenario.synth, **env, "duration_s": cfg.duration_s, "h_nom_m": h_nom_m}
    )


def make_trajectory(
    spec: TrajectorySpec, cfg: EvalConfig, h_nom_m: float, mount_offset_m: float = 0.0
) -> Trajectory:
    from codesign.synth import synth_trajectory

    s = synth_settings(spec, cfg, h_nom_m)
    traj = synth_trajectory(s, seed=spec.seed, mount_offset_m=mount_offset_m)
    return with_static_start(traj, spec.scenario.static_s)


def trajectory_terrain(spec: TrajectorySpec, cfg: EvalConfig, h_nom_m: float):
    """The ground of one trajectory of the suite (a HeightField), or None: flat."""
    from codesign.synth import trajectory_terrain as terrain_of

    return terrain_of(synth_settings(spec, cfg, h_nom_m), spec.seed)


def terrain_record(cfg: EvalConfig, specs: list[TrajectorySpec], h_nom_m: float) -> dict:
    """What summary.json records of the ground: per environment, the settings and each
    trajectory's field seed (None: flat)."""
    out: dict = {}
    for env in ("indoor", "outdoor"):
        kw = cfg.synth_terrain(env)
        seeds = {}
        for spec in specs:
            if spec.scenario.environment == env:
                f = trajectory_terrain(spec, cfg, h_nom_m)
                seeds[spec.ident] = None if f is None else f.seed
        out[env] = {"flat": not kw.get("terrain_amplitude_m"), **kw, "field_seeds": seeds}
    return out


def heldout_ground(seed: int, tile_m: float, textures=None):
    """A mosaic of held-out textures: ``textures``, else the built-in set's test split."""
    from optics.textures import TileMosaic, builtin_texture_set, split_textures

    test = textures if textures else split_textures(builtin_texture_set(), seed=0).test
    return TileMosaic(tuple(test), tile_m=tile_m, seed=seed, name="heldout-mosaic")


# ------------------------------------------------------------------------------- signals
SignalSource = Callable[[Trajectory, Scenario, object, SensorGeometry, int], np.ndarray]


def _slow_gain(t, rel_std, corr_s, rng):
    if rel_std <= 0:
        return np.ones_like(t)
    tc = np.arange(t[0], t[-1] + 0.5, 0.5)
    a = math.exp(-0.5 / corr_s)
    e = rng.normal(0, rel_std * math.sqrt(1 - a * a), tc.size)
    e[0] = rng.normal(0, rel_std)
    from scipy.signal import lfilter

    return np.clip(1.0 + np.interp(t, tc, lfilter([1.0], [1.0, -a], e)), 0.2, 3.0)


def simulator_signals(
    traj, scenario, mask, geometry, seed, ground=None, terrain=None
) -> np.ndarray:
    """(N, 4) detector volts along ``traj`` from the analytic simulator (scenario lighting),
    over ``terrain`` (a HeightField, None: flat) with the trajectory's chassis attitude."""
    import torch

    from optics.simulator import Electronics, Illumination, finish, simulate

    rng = np.random.default_rng(seed)
    ground = ground if ground is not None else heldout_ground(seed, 1.0)
    gen = torch.Generator().manual_seed(int(seed) % 2**31)
    with torch.no_grad():
        res = simulate(
            traj,
            ground,
            mask,
            geometry,
            illumination=Illumination(**scenario.illumination),
            electronics=Electronics(enabled=False),
            terrain=terrain,
            attitude=chassis_attitude(traj),
        )
        t = traj.t_s
        gain = _slow_gain(t, scenario.lighting_change, scenario.lighting_corr_s, rng)
        if scenario.flicker > 0:
            gain = gain * mains_flicker(t, scenario.flicker, scenario.mains_hz, rng)
        optical = res.optical * torch.as_tensor(gain, dtype=res.optical.dtype)[None, :, None]
        out = finish(optical, res.t_s, Electronics(), gen)
    return out.detectors_v[0].double().numpy()


def toy_signals(traj, scenario, mask, geometry, seed, amplitude=0.05, noise_v=175e-6):
    """(N, 4) ideal quadrature detector volts: phase -2 pi xi_g (distance along the body axis).

    A texture with one spatial frequency at the mask's: exactly what the analytical decoder
    inverts. For fast tests of the pipeline; no optics involved.
    """
    rng = np.random.default_rng(seed)
    xi0 = float(mask.xi0.detach())  # an optics Mask (every kind has a carrier xi0)
    xi_g = AnalyticalDecoder(xi0, geometry).ground_frequency_per_m
    v = traj.body_speed()[0]
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(traj.t_s))])
    ph = -2 * np.pi * xi_g * dist
    a = 0.5 * amplitude
    det = np.stack([1 + a * np.cos(ph), 1 - a * np.cos(ph), 1 + a * np.sin(ph), 1 - a * np.sin(ph)])
    return det.T + rng.normal(0, noise_v, (traj.t_s.size, 4))


# --------------------------------------------------------------------------- per-run work
def _crop(traj: Trajectory, t0: float, t1: float) -> Trajectory:
    sel = (traj.t_s >= t0 - 1e-9) & (traj.t_s <= t1 + 1e-9)
    return Trajectory(
        traj.t_s[sel],
        traj.x_m[sel],
        traj.y_m[sel],
        traj.yaw_rad[sel],
        traj.h_m[sel],
        source=traj.source,
    )


def evaluate_trajectory(
    spec: TrajectorySpec,
    cfg: EvalConfig,
    run: ResolvedRun,
    out_dir: Path,
    signal_source: SignalSource | None = None,
    status: Callable[[str], None] | None = None,
) -> dict:
    """Evaluate one trajectory; writes TUM files and the cached arrays. Returns the record."""
    say = status or (lambda s: None)
    geo = run.geometry
    traj = make_trajectory(spec, cfg, geo.h_nom_m, geo.mount_offset_m)
    ref = traj.resample(100.0)
    ground = heldout_ground(spec.seed, cfg.mosaic_tile_m, run.test_textures)
    cache = out_dir / "cache"
    pred_file = cache / f"{spec.ident}_pred.npz"
    window = int(run.decoder.window_samples)
    # --- signals and decoder predictions at 1 kHz (the union of every rate's windows)
    if pred_file.exists():
        with np.load(pred_file) as z:
            dec = Decoded(z["t"], z["end_idx"], z["speed"], z["logvar"], window)
    else:
        say("signals")
        if signal_source is None:
            if cfg.signals == "toy":
                det = toy_signals(traj, spec.scenario, run.mask, geo, spec.seed)
            else:
                terrain = trajectory_terrain(spec, cfg, geo.h_nom_m)
                det = simulator_signals(
                    traj, spec.scenario, run.mask, geo, spec.seed, ground, terrain
                )
        else:
            det = signal_source(traj, spec.scenario, run.mask, geo, spec.seed)
        say("decoding")
        pre = replace(cfg.preprocess, mains_hz=spec.scenario.mains_hz)
        dec = decode_signals(traj.t_s, det, run.decoder, pre, cfg.rates, cfg.batch)
        save_npz_atomic(
            pred_file, t=dec.t_s, end_idx=dec.end_idx, speed=dec.speed_m_s, logvar=dec.logvar
        )
    # --- gyro, shared by ours and the baselines
    gt, gw = simulate_gyro(traj, spec.scenario.gyro, seed=spec.seed + 1)
    bias = estimate_gyro_bias(gt, gw, static_duration_s=spec.scenario.static_s - 0.1)
    start = pose_at(traj, traj.t_s[0])
    tum = out_dir / "tum" / spec.ident
    write_tum(tum / "reference.tum", ref)
    rec: dict = {
        "id": spec.ident,
        "environment": spec.scenario.environment,
        "seed": spec.seed,
        "duration_s": float(traj.t_s[-1] - traj.t_s[0]),
        "gyro_bias_est_rad_s": bias,
        "methods": {},
        "flow": {},
    }
    plots: dict[str, np.ndarray] = {
        "ref_t": ref.t_s,
        "ref_x": ref.x_m,
        "ref_y": ref.y_m,
        "ref_v": np.interp(ref.t_s, traj.t_s, traj.body_speed()[0]),
    }
    say("odometry")
    for rate in cfg.rates:
        res = odometry_from_decoded(dec, rate, cfg.gate, gt, gw, bias, start_pose=start)
        est = res.poses
        m = evaluate_pair(est, ref)
        m["kept_fraction"] = res.kept_fraction
        rec["methods"][f"ours_{rate}hz"] = m
        write_estimate_tum(tum / f"ours_{rate}hz.tum", est, ref)
        plots[f"ours_{rate}_x"] = np.interp(ref.t_s, est.t_s, est.x_m)
        plots[f"ours_{rate}_y"] = np.interp(ref.t_s, est.t_s, est.y_m)
    # speed trace for the plot: the highest evaluated rate, thinned to <= 100 Hz
    r_hi = max(cfg.rates)
    sel = dec.at_rate(r_hi)
    step = max(1, int(round(r_hi / 100)))
    plots["speed_t"] = estimate_times(dec.t_s, dec.end_idx[sel])[::step]
    plots["speed_v"] = dec.speed_m_s[sel][::step]
    plots["speed_logvar"] = dec.logvar[sel][::step]
    # --- encoders (same run, same gyro)
    te, ws = bl.simulate_wheel_encoders(traj, spec.scenario.robot, seed=spec.seed + 2)
    enc = bl.encoder_odometry(te, ws, spec.scenario.robot.track_width_m, start_pose=start)
    enc_imu = bl.encoder_imu_odometry(te, ws, gt, gw, bias, start_pose=start)
    # the same wheels and seed plus the realistic per-run slip offset (mvio.wheels)
    real = bl.realistic_robot(spec.scenario.robot, spec.scenario.realistic_run_slip_std)
    te_r, ws_r = bl.simulate_wheel_encoders(traj, real, seed=spec.seed + 2)
    enc_imu_real = bl.encoder_imu_odometry(te_r, ws_r, gt, gw, bias, start_pose=start)
    methods = (
        ("encoders", enc),
        ("encoders_imu", enc_imu),
        ("encoders_imu_realistic", enc_imu_real),
    )
    for name, est in methods:
        rec["methods"][name] = evaluate_pair(est, ref)
        write_estimate_tum(tum / f"{name}.tum", est, ref)
    plots["enc_imu_x"] = np.interp(ref.t_s, enc_imu.t_s, enc_imu.x_m)
    plots["enc_imu_y"] = np.interp(ref.t_s, enc_imu.t_s, enc_imu.y_m)
    # --- optical flow on a segment (indoor runs), with ours at 30 Hz on the same segment
    if spec.with_flow:
        t0 = spec.scenario.static_s
        t1 = min(traj.t_s[-1], t0 + cfg.flow_segment_s)
        seg_ref = _crop(ref, t0, t1)
        p0 = pose_at(traj, t0)
        rate = FLOW_RATE_OURS_HZ if FLOW_RATE_OURS_HZ in cfg.rates else min(cfg.rates)
        ours_seg = odometry_from_decoded(
            dec, rate, cfg.gate, gt, gw, bias, start_pose=p0, t_start_s=t0, t_end_s=t1
        ).poses
        rec["flow"]["segment_s"] = [t0, t1]
        rec["flow"]["ours"] = {**evaluate_pair(ours_seg, seg_ref), "rate_hz": rate}
        write_estimate_tum(tum / f"ours_{rate}hz_flowsegment.tum", ours_seg, seg_ref)
        tf = np.arange(t0, t1 + 1e-9, 1.0 / 30.0)
        for res in cfg.flow_resolutions:
            say(f"flow {res}x{res}")
            cam = bl.DownwardCamera(resolution=int(res), read_noise=0.004)
            frames = bl.render_frames(
                ground, traj, cam, geo.mount_offset_m, t_frames=tf, seed=spec.seed + res
            )
            est = bl.flow_odometry(frames, tf, cam, geo.h_nom_m, gt, gw, bias, start_pose=p0)
            rec["flow"][str(res)] = {
                **evaluate_pair(est, seg_ref),
                "measurements_per_s": cam.measurements_per_s,
            }
            write_estimate_tum(tum / f"flow_{res}.tum", est, seg_ref)
    save_npz_atomic(cache / f"{spec.ident}_plot.npz", **plots)
    return rec


# ------------------------------------------------------------------------------- tables
def _decimals(x: float) -> int:
    """Two decimals, or as many as two significant digits need for a value that would round
    to 0.00 (an ATE of 3 mm reads 0.0031, not a measured zero)."""
    ax = abs(float(x))
    if ax == 0 or ax >= 0.005:
        return 2
    return max(2, 1 - math.floor(math.log10(ax)))


def _mean_std(vals) -> str:
    """Mean ± sample standard deviation over trajectories; one trajectory has no spread to
    show (a "± 0.00" would read as a measured zero), so its cell says so. A value that would
    round to 0.00 gets two significant digits."""
    v = np.asarray([x for x in vals if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return "n/a"
    if v.size == 1:
        return f"{v[0]:.{_decimals(v[0])}f} (1 run)"
    d = _decimals(v.mean())
    return f"{v.mean():.{d}f} ± {v.std(ddof=1):.{d}f}"


def _spread_note(counts) -> str:
    """What the cells hold, from the number of trajectories behind them."""
    counts = [c for c in counts if c]
    if counts and min(counts) >= 2:
        return "mean ± std over trajectories"
    if counts and max(counts) <= 1:
        return "one trajectory: single values, no spread"
    return "mean ± std where there are two or more trajectories, else the single value"


def _ate_key(aligned: bool) -> str:
    return "ate_aligned_m" if aligned else "ate_unaligned_m"


def table3_markdown(records: list[dict], rates, aligned: bool = ATE_ALIGN_DEFAULT) -> str:
    """Table III (Minimalist Odometry Performance) in the paper's layout; an environment
    without trajectories is left out (the caption says so)."""
    rows = [
        ("Encoders", "encoders"),
        ("Encoders + IMU", "encoders_imu"),
        ("Encoders + IMU, realistic wheels", "encoders_imu_realistic"),
    ]
    rows += [(f"4-Pixel + IMU ({_rate_label(r)})", f"ours_{r}hz") for r in rates]
    n = {env: sum(r["environment"] == env for r in records) for env in ("indoor", "outdoor")}
    envs = tuple(e for e in ("indoor", "outdoor") if n[e]) or ("indoor", "outdoor")
    cells: dict = {}
    for _, key in rows:
        for env in envs:
            recs = [r for r in records if r["environment"] == env and key in r["methods"]]
            ate = [r["methods"][key][_ate_key(aligned)] for r in recs]
            drift = [r["methods"][key]["drift_percent"] for r in recs]
            cells[(key, env)] = (ate, drift)
    best = {}
    for env in envs:
        for j in (0, 1):
            means = {k: np.mean(cells[(k, env)][j]) for _, k in rows if len(cells[(k, env)][j])}
            best[(env, j)] = min(means, key=means.get) if means else None
    kind = "aligned as evo_ape -a" if aligned else "unaligned"
    missing = [e for e in ("indoor", "outdoor") if e not in envs]
    counts = (
        f"{n[envs[0]]} {envs[0]} {'trajectory' if n[envs[0]] == 1 else 'trajectories'}, "
        f"none {missing[0]}"
        if missing
        else f"{n['indoor']} indoor, {n['outdoor']} outdoor trajectories"
    )
    lines = [
        "**Table III. Minimalist Odometry Performance** (synthetic suite; "
        f"{counts}; ATE in m, "
        f"{kind}; drift in % of the path length; {_spread_note(n[e] for e in envs)})",
        "",
        "| Method | "
        + " | ".join(f"{e.capitalize()} ATE (m) ↓ | {e.capitalize()} Drift (%) ↓" for e in envs)
        + " |",
        "|:--|" + ":-:|:-:|" * len(envs),
    ]
    for label, key in rows:
        out = [label]
        for env in envs:
            for j in (0, 1):
                s = _mean_std(cells[(key, env)][j])
                out.append(f"**{s}**" if best[(env, j)] == key and s != "n/a" else s)
        lines.append("| " + " | ".join(out) + " |")
    lines += ["", WHEELS_NOTE]
    return "\n".join(lines) + "\n"


WHEELS_NOTE = (
    "Encoders + IMU: *ideal* wheels slip by a slow process that averages out over a run, the "
    "best case after calibration (about 1 % of distance: Pentzer et al., J. Field Robotics "
    "2014); *realistic* wheels add one uncalibrated slip offset per run, fitted to the "
    "paper's Leo Rover (Encoders + IMU drift 1.62 % indoors, 1.37 % outdoors, arXiv "
    "2605.19990 Table III; `python tools/fit_wheel_slip.py`). The realistic row mimics the "
    "paper's robot; outdoors the ideal wheels already drift more than it, so the two rows "
    "are the same there."
)


def _rate_label(rate: int) -> str:
    return "1 kHz" if rate == 1000 else f"{rate} Hz"


def table4_markdown(
    records: list[dict],
    resolutions,
    aligned: bool = ATE_ALIGN_DEFAULT,
    omit_not_run: bool = False,
) -> str:
    """Table IV (Comparison with Camera-Based Optical Flow) in the paper's layout.

    ``omit_not_run``: leave out the resolutions this suite did not run and name them in one
    line under the table (the demo's report); by default they stay, marked "not run", so
    the table keeps every row of the paper's."""
    flow = [r for r in records if r.get("flow")]
    seg = [r["flow"]["segment_s"][1] - r["flow"]["segment_s"][0] for r in flow]
    rate = flow[0]["flow"]["ours"]["rate_hz"] if flow else FLOW_RATE_OURS_HZ
    kind = "aligned as evo_ape -a" if aligned else "unaligned"
    n = len(flow)
    lines = [
        "**Table IV. Comparison with Camera-Based Optical Flow** (synthetic indoor suite; "
        f"{n} {'trajectory' if n == 1 else 'trajectories'}, evaluated on segments of "
        f"{np.mean(seg) if seg else 0:.0f} s at the start of each run (rendering and block "
        f"matching at high resolutions is slow); flow at 30 fps with the same gyro; ours at "
        f"{rate} Hz on the same segments; ATE in m, {kind}; drift in % of the path length; "
        f"{_spread_note([n])})",
        "",
        "| Resolution | Meas. / s ↓ | ATE (m) ↓ | Drift (%) ↓ |",
        "|:--|--:|:-:|:-:|",
    ]
    ran = {int(x) for x in resolutions} if flow else set()
    not_run = []
    for res in sorted(FLOW_RESOLUTIONS, reverse=True):
        mps = f"{int(res) ** 2 * 30:,}"
        if int(res) in ran:
            ms = [r["flow"][str(res)] for r in flow if str(res) in r["flow"]]
            a = _mean_std([m[_ate_key(aligned)] for m in ms])
            d = _mean_std([m["drift_percent"] for m in ms])
        elif omit_not_run:
            not_run.append(f"{res}×{res}")
            continue
        else:
            a = d = "not run"
        lines.append(f"| {res}×{res} | {mps} | {a} | {d} |")
    ours = [r["flow"]["ours"] for r in flow]
    lines.append(
        f"| **4-Pixel + IMU (ours)** | {OURS_MEAS_PER_S:,} | "
        f"{_mean_std([m[_ate_key(aligned)] for m in ours])} | "
        f"{_mean_std([m['drift_percent'] for m in ours])} |"
    )
    if not_run:
        which = ", ".join(not_run[:-1]) + (" and " if len(not_run) > 1 else "") + not_run[-1]
        lines += [
            "",
            f"Not run in this suite: {which} (the suite renders only the flow resolutions its "
            "settings name, since rendering and block-matching camera frames is slow).",
        ]
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------------------- plots
def plot_suite_trajectory(rec: dict, arrays: dict, path: Path, rate: int) -> Path:
    """One suite trajectory from its cached arrays: the reference, ours at ``rate`` and
    Encoders + IMU (``odometry.outputs.plot_trajectory`` draws one decoded recording)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5.4), layout="constrained")
    ax.plot(arrays["ref_x"], arrays["ref_y"], "k--", lw=1.2, label="reference")
    if f"ours_{rate}_x" in arrays:
        ax.plot(
            arrays[f"ours_{rate}_x"],
            arrays[f"ours_{rate}_y"],
            "b-",
            lw=1.2,
            label=f"4-Pixel + IMU ({_rate_label(rate)})",
        )
    ax.plot(
        arrays["enc_imu_x"], arrays["enc_imu_y"], "--", color="0.55", lw=1.0, label="Encoders + IMU"
    )
    ax.plot(arrays["ref_x"][0], arrays["ref_y"][0], "ko", ms=4, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    m = rec["methods"].get(f"ours_{rate}hz", {})
    ax.set_title(
        f"{rec['id']}: 4-Pixel + IMU ATE {m.get('ate_aligned_m', float('nan')):.3f} m, "
        f"drift {m.get('drift_percent', float('nan')):.2f} %",
        fontsize=9,
    )
    # below the axes, off the traces
    fig.legend(loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    from common.io import save_figure_atomic

    return save_figure_atomic(fig, path, dpi=120)


def plot_suite_speed(rec: dict, arrays: dict, path: Path, rate: int) -> Path:
    """One suite trajectory's decoded speed with its predicted +-2 sigma against the
    reference (``odometry.outputs.plot_speed`` draws one recording's, with the gate)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, v = arrays["speed_t"], arrays["speed_v"]
    sd = np.exp(0.5 * arrays["speed_logvar"])
    fig, ax = plt.subplots(figsize=(8, 3.4), layout="constrained")
    ax.fill_between(
        t,
        v - 2 * sd,
        v + 2 * sd,
        color="tab:blue",
        alpha=0.25,
        lw=0,
        label="±2σ (the decoder's predicted uncertainty)",
    )
    ax.plot(t, v, color="tab:blue", lw=0.8, label=f"4-Pixel decoder ({_rate_label(rate)})")
    ax.plot(arrays["ref_t"], arrays["ref_v"], "k--", lw=0.8, label="reference")
    lim = max(0.1, 1.3 * float(np.max(np.abs(arrays["ref_v"]))))
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("forward speed (m/s)")
    ax.set_title(f"{rec['id']} ({rec['environment']})", fontsize=9)
    # below the axes, off the traces
    fig.legend(loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    from common.io import save_figure_atomic

    return save_figure_atomic(fig, path, dpi=120)


# --------------------------------------------------------------------------------- suite
def _cache_key(cfg: EvalConfig, run: ResolvedRun, spec: TrajectorySpec) -> str:
    """From content only: the decoder's and masks' hashes, the geometry, the held-out
    textures, the evaluation settings and the trajectory (not the run folder's name)."""
    tex = None
    if run.test_textures:
        tex = [[t.name, t.pixel_size_m] for t in run.test_textures]
    blob = json.dumps(
        {
            "cfg": cfg.to_dict(),
            "decoder_sha256": run.decoder_sha256,
            "masks_sha256": run.masks_sha256,
            "geometry": run.geometry.to_dict(),
            "test_textures": tex,
            "spec": [spec.ident, spec.seed, spec.with_flow],
            "scenario": repr(spec.scenario),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


@locks_output_dir("out_dir")
def run_evaluation(
    cfg: EvalConfig,
    run: ResolvedRun,
    out_dir: str | Path,
    signal_source: SignalSource | None = None,
    progress: bool = True,
) -> dict:
    """Evaluate the suite into ``out_dir``: tables, plots, TUM files, summary.json."""
    from tqdm import tqdm

    from codesign.run import mask_summary

    out = Path(out_dir)
    (out / "cache").mkdir(parents=True, exist_ok=True)
    specs = suite(cfg)
    records, reused = [], 0
    bar = tqdm(specs, desc="evaluate", unit="traj", disable=not progress, dynamic_ncols=True)
    for spec in bar:
        key = _cache_key(cfg, run, spec)
        done = out / "cache" / f"{spec.ident}.json"
        pred = out / "cache" / f"{spec.ident}_pred.npz"
        keyfile = out / "cache" / f"{spec.ident}_pred.key"
        if done.exists():
            rec = json.loads(done.read_text())
            if rec.get("cache_key") == key:
                records.append(rec)
                reused += 1
                continue
        if pred.exists() and (not keyfile.exists() or keyfile.read_text() != key):
            pred.unlink()  # predictions of another configuration
        atomic_write_text(keyfile, key)

        def status(s, _id=spec.ident):
            bar.set_postfix_str(f"{_id}: {s}")

        rec = evaluate_trajectory(spec, cfg, run, out, signal_source, status)
        rec["cache_key"] = key
        atomic_write_text(done, json.dumps(rec, indent=1))
        records.append(rec)
    bar.close()
    plot_rate = FLOW_RATE_OURS_HZ if FLOW_RATE_OURS_HZ in cfg.rates else max(cfg.rates)
    for rec in records:
        with np.load(out / "cache" / f"{rec['id']}_plot.npz") as z:
            arrays = {k: z[k] for k in z.files}
        plot_suite_trajectory(rec, arrays, out / "plots" / f"trajectory_{rec['id']}.png", plot_rate)
        plot_suite_speed(rec, arrays, out / "plots" / f"speed_{rec['id']}.png", max(cfg.rates))
    sensor = "\n" + masks_line(run) + "\n"
    t3 = table3_markdown(records, cfg.rates) + sensor
    t3u = table3_markdown(records, cfg.rates, aligned=not ATE_ALIGN_DEFAULT) + sensor
    t4 = table4_markdown(records, cfg.flow_resolutions) + sensor
    atomic_write_text(out / "table3.md", t3)
    atomic_write_text(out / "table3_unaligned.md", t3u)
    atomic_write_text(out / "table4.md", t4)
    summary = {
        "run": run.name,
        "masks": mask_summary(run.masks),
        "decoder_sha256": run.decoder_sha256,
        "masks_sha256": run.masks_sha256,
        "config": cfg.to_dict(),
        "terrain": terrain_record(cfg, specs, run.geometry.h_nom_m),
        "ate_default": "aligned" if ATE_ALIGN_DEFAULT else "unaligned",
        "trajectories": records,
        "reused_from_cache": reused,
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1, default=str))
    return summary
