"""The evaluation suite: the paper's Tables III and IV on synthetic indoor/outdoor runs.

For every trajectory of the suite (seeded synthetic differential-drive motion from
:mod:`codesign.synth`, a static start for the gyro bias, ground textures from the held-out
split laid as a mosaic):

1. the four detector signals are simulated (:func:`optics.simulator.simulate`) with the
   scenario's lighting (indoor: LED + room light with mains flicker; outdoor: daylight with
   slow lighting changes) and electronics, then pre-processed as a recording would be
   (notch, 450 Hz low-pass, 1 kHz; the synthetic DAQ runs at 1 kHz to keep the cost down);
2. the decoder runs on 1 s windows at each update rate's stride, the uncertainty gate and the
   median filter clean the estimates, and the speed is fused with the bias-corrected gyro;
3. the same run gives the wheel-encoder baselines (same gyro) and, on indoor runs, the
   optical-flow baseline from a simulated downward camera at 30 fps (on a segment at the
   start of the run: rendering and matching 256 x 256 frames is slow), with ours at 30 Hz
   re-integrated on the same segment for Table IV;
4. ATE (aligned and unaligned) and endpoint drift against the generator's ground truth.

Results are cached per trajectory (``cache/<id>.json`` written last, atomically), so an
interrupted evaluation resumes where it stopped. Every estimate is written as a TUM file.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from optics.geometry import SensorGeometry
from optics.io import atomic_write_text, save_npz_atomic
from optics.trajectory import Trajectory

from . import baselines as bl
from .analytic import AnalyticalDecoder
from .metrics import ATE_ALIGN_DEFAULT, evaluate_pair, write_tum
from .odometry import GyroModel, estimate_gyro_bias, fuse_speed_gyro, pose_at, simulate_gyro
from .signal_proc import (
    STRIDE_MS,
    UPDATE_RATES_HZ,
    WINDOW_SAMPLES,
    GateSettings,
    PreprocessSettings,
    estimate_times,
    extract_windows,
    gate_and_median,
    preprocess,
    window_end_indices,
)

FLOW_RESOLUTIONS: tuple[int, ...] = (256, 128, 64, 32, 16, 8, 4, 2)
OURS_MEAS_PER_S = 4 * 1000
"""Four detectors at the decoder's 1 kHz."""
FLOW_RATE_OURS_HZ = 30
"""Table IV compares with our 30 Hz configuration (the paper integrates flow at 30 Hz)."""


class EvaluationError(ValueError):
    """An evaluation that cannot run (bad run folder, options or inputs)."""


# ------------------------------------------------------------------------------ decoders
class SpeedDecoder(Protocol):
    """What the evaluation needs from a trained run."""

    def predict(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, 2, 1000) zero-mean windows -> (speed (B,) m/s, log-variance (B,))."""
        ...


@dataclass
class ResolvedRun:
    """A decoder plus the sensor it was trained for."""

    decoder: SpeedDecoder
    mask: object  # optics.masks.Mask
    geometry: SensorGeometry
    name: str
    test_textures: tuple | None = None
    """The run's held-out textures (from its config); None: the built-in set's test split."""


def resolve_run(run: str | Path, device: str = "cpu") -> ResolvedRun:
    """A trained run folder, or ``analytical`` (the phase decoder with the Fixed Gabor mask).

    For a run folder the training side's ``load_run_decoder(run_dir)`` (looked up in
    ``codesign.inference`` then ``codesign.train``) gives the decoder; the mask comes from
    the decoder's ``.mask`` attribute or ``RUN/mask.toml``, the geometry from ``.geometry``
    or the default geometry.
    """
    from optics.masks import Mask, load_mask

    if str(run) == "analytical":
        return ResolvedRun(
            AnalyticalDecoder(), Mask(learnable=False), SensorGeometry(), "analytical"
        )
    run_dir = Path(run)
    if not run_dir.is_dir():
        raise EvaluationError(f"run folder not found: {str(run_dir)!r} (or pass 'analytical')")
    loader = None
    import importlib

    for mod in ("codesign.inference", "codesign.train"):
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        loader = getattr(m, "load_run_decoder", None)
        if loader is not None:
            break
    if loader is None:
        raise EvaluationError(
            "no load_run_decoder(run_dir) found in codesign.inference or codesign.train: "
            "the trained-run loader is not available in this checkout"
        )
    try:
        decoder = loader(run_dir, device=device)
    except TypeError:
        decoder = loader(run_dir)
    mask = getattr(decoder, "mask", None)
    if mask is None:
        mask_file = run_dir / "mask.toml"
        mask = (
            load_mask(mask_file, learnable=False) if mask_file.exists() else Mask(learnable=False)
        )
    geometry = getattr(decoder, "geometry", None) or SensorGeometry()
    return ResolvedRun(decoder, mask, geometry, str(run_dir), _run_test_textures(run_dir))


def _run_test_textures(run_dir: Path) -> tuple | None:
    """The test split of the textures the run was trained with (``RUN/config.toml``)."""
    cfg_file = run_dir / "config.toml"
    if not cfg_file.exists():
        return None
    from optics.textures import split_textures

    from .config import load_config
    from .data import load_textures

    cfg = load_config(cfg_file).resolved()
    return tuple(split_textures(load_textures(cfg), cfg.data.split, seed=cfg.data_seed).test)


# ----------------------------------------------------------------------------- scenarios
@dataclass(frozen=True)
class Scenario:
    """One environment of the suite.

    Attributes:
        environment: ``indoor`` or ``outdoor`` (the table columns).
        synth: overrides of :class:`codesign.synth.SynthSettings` (motion, vibration, height).
        robot: the skid-steer robot on this ground (scrub, slip, slope).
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

    @classmethod
    def from_scale(cls, scale: str, **overrides) -> EvalConfig:
        if scale not in SCALES:
            raise EvaluationError(f"scale must be one of {sorted(SCALES)}, got {scale!r}")
        kw = dict(SCALES[scale])
        kw.update({k: v for k, v in overrides.items() if v is not None})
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

    extra = {k: pre(v, 0.0) for k, v in traj.extra.items()}
    return Trajectory(
        t, pre(traj.x_m), pre(traj.y_m), pre(traj.yaw_rad), pre(traj.h_m), extra, traj.source
    )


def make_trajectory(spec: TrajectorySpec, cfg: EvalConfig, h_nom_m: float) -> Trajectory:
    from .synth import SynthSettings, synth_trajectory

    s = SynthSettings(**{**spec.scenario.synth, "duration_s": cfg.duration_s, "h_nom_m": h_nom_m})
    return with_static_start(synth_trajectory(s, seed=spec.seed), spec.scenario.static_s)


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


def simulator_signals(traj, scenario, mask, geometry, seed, ground=None) -> np.ndarray:
    """(N, 4) detector volts along ``traj`` from the analytic simulator (scenario lighting)."""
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
        )
        t = traj.t_s
        gain = _slow_gain(t, scenario.lighting_change, scenario.lighting_corr_s, rng)
        if scenario.flicker > 0:
            ph = rng.uniform(0, 2 * np.pi)
            gain = gain * (1 + scenario.flicker * np.sin(2 * np.pi * scenario.mains_hz * t + ph))
        optical = res.optical * torch.as_tensor(gain, dtype=res.optical.dtype)[None, :, None]
        out = finish(optical, res.t_s, Electronics(), gen)
    return out.detectors_v[0].double().numpy()


def toy_signals(traj, scenario, mask, geometry, seed, amplitude=0.05, noise_v=175e-6):
    """(N, 4) ideal quadrature detector volts: phase -2 pi xi_g (distance along the body axis).

    A texture with one spatial frequency at the mask's: exactly what the analytical decoder
    inverts. For fast tests of the pipeline; no optics involved.
    """
    rng = np.random.default_rng(seed)
    xi0 = float(mask.xi0.detach()) if hasattr(mask, "xi0") else 6.0
    xi_g = AnalyticalDecoder(xi0, geometry).ground_frequency_per_m
    v = traj.body_speed()[0]
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(traj.t_s))])
    ph = -2 * np.pi * xi_g * dist
    a = 0.5 * amplitude
    det = np.stack([1 + a * np.cos(ph), 1 - a * np.cos(ph), 1 + a * np.sin(ph), 1 - a * np.sin(ph)])
    return det.T + rng.normal(0, noise_v, (traj.t_s.size, 4))


# --------------------------------------------------------------------------- per-run work
def predict_all(decoder, s_cos, s_sin, end_idx, batch: int = 256, progress=None):
    """Decoder outputs for windows ending at ``end_idx`` (in batches)."""
    speed = np.empty(end_idx.size)
    logvar = np.empty(end_idx.size)
    for i in range(0, end_idx.size, batch):
        sl = slice(i, i + batch)
        w = extract_windows(s_cos, s_sin, end_idx[sl])
        sp, lv = decoder.predict(w)
        speed[sl] = np.asarray(sp, dtype=np.float64).reshape(-1)
        logvar[sl] = np.asarray(lv, dtype=np.float64).reshape(-1)
        if progress is not None:
            progress(min(i + batch, end_idx.size), end_idx.size)
    return speed, logvar


def ours_odometry(t_sig, end_idx, speed, logvar, rate, gate, gyro, start_pose, t0=None, t1=None):
    """4-Pixel + IMU at ``rate`` from the shared 1 kHz predictions."""
    stride = STRIDE_MS[rate]
    first = WINDOW_SAMPLES - 1
    sel = (end_idx - first) % stride == 0
    tk, vk, keep = gate_and_median(
        estimate_times(t_sig, end_idx[sel]), speed[sel], logvar[sel], gate
    )
    if tk.size == 0:
        raise EvaluationError(f"every {rate} Hz estimate was gated out (threshold too low?)")
    gt, gw, bias = gyro
    est = fuse_speed_gyro(
        tk,
        vk,
        gt,
        gw,
        start_pose=start_pose,
        gyro_bias_rad_s=bias,
        t_start_s=t0,
        t_end_s=t1,
        source=f"ours{rate}",
    )
    return est, float(keep.mean())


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
    traj = make_trajectory(spec, cfg, geo.h_nom_m)
    ref = traj.resample(100.0)
    ground = heldout_ground(spec.seed, cfg.mosaic_tile_m, run.test_textures)
    cache = out_dir / "cache"
    pred_file = cache / f"{spec.ident}_pred.npz"
    # --- signals and decoder predictions at 1 kHz (the union of every rate's windows)
    if pred_file.exists():
        with np.load(pred_file) as z:
            t_sig, end_idx, speed, logvar = z["t"], z["end_idx"], z["speed"], z["logvar"]
    else:
        say("signals")
        if signal_source is None:
            if cfg.signals == "toy":
                det = toy_signals(traj, spec.scenario, run.mask, geo, spec.seed)
            else:
                det = simulator_signals(traj, spec.scenario, run.mask, geo, spec.seed, ground)
        else:
            det = signal_source(traj, spec.scenario, run.mask, geo, spec.seed)
        pre = preprocess(traj.t_s, det, replace(cfg.preprocess, mains_hz=spec.scenario.mains_hz))
        t_sig = pre["t"]
        n = t_sig.size
        end_idx = np.unique(
            np.concatenate([window_end_indices(n, STRIDE_MS[r]) for r in cfg.rates])
        )
        say(f"decoding {end_idx.size} windows")
        speed, logvar = predict_all(run.decoder, pre["s_cos"], pre["s_sin"], end_idx, cfg.batch)
        save_npz_atomic(pred_file, t=t_sig, end_idx=end_idx, speed=speed, logvar=logvar)
    # --- gyro, shared by ours and the baselines
    gt, gw = simulate_gyro(traj, spec.scenario.gyro, seed=spec.seed + 1)
    bias = estimate_gyro_bias(gt, gw, static_duration_s=spec.scenario.static_s - 0.1)
    gyro = (gt, gw, bias)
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
        est, kept = ours_odometry(t_sig, end_idx, speed, logvar, rate, cfg.gate, gyro, start)
        m = evaluate_pair(est, ref)
        m["kept_fraction"] = kept
        rec["methods"][f"ours_{rate}hz"] = m
        write_tum(tum / f"ours_{rate}hz.tum", est, t_s=ref.t_s)
        plots[f"ours_{rate}_x"] = np.interp(ref.t_s, est.t_s, est.x_m)
        plots[f"ours_{rate}_y"] = np.interp(ref.t_s, est.t_s, est.y_m)
    # speed trace for the plot: the highest evaluated rate, thinned to <= 100 Hz
    r_hi = max(cfg.rates)
    sel = (end_idx - (WINDOW_SAMPLES - 1)) % STRIDE_MS[r_hi] == 0
    step = max(1, int(round(r_hi / 100)))
    plots["speed_t"] = estimate_times(t_sig, end_idx[sel])[::step]
    plots["speed_v"] = speed[sel][::step]
    plots["speed_logvar"] = logvar[sel][::step]
    # --- encoders (same run, same gyro)
    te, ws = bl.simulate_wheel_encoders(traj, spec.scenario.robot, seed=spec.seed + 2)
    enc = bl.encoder_odometry(te, ws, spec.scenario.robot.track_width_m, start_pose=start)
    enc_imu = bl.encoder_imu_odometry(te, ws, gt, gw, bias, start_pose=start)
    for name, est in (("encoders", enc), ("encoders_imu", enc_imu)):
        rec["methods"][name] = evaluate_pair(est, ref)
        write_tum(tum / f"{name}.tum", est, t_s=ref.t_s)
    plots["enc_imu_x"] = np.interp(ref.t_s, enc_imu.t_s, enc_imu.x_m)
    plots["enc_imu_y"] = np.interp(ref.t_s, enc_imu.t_s, enc_imu.y_m)
    # --- optical flow on a segment (indoor runs), with ours at 30 Hz on the same segment
    if spec.with_flow:
        t0 = spec.scenario.static_s
        t1 = min(traj.t_s[-1], t0 + cfg.flow_segment_s)
        seg_ref = _crop(ref, t0, t1)
        p0 = pose_at(traj, t0)
        rate = FLOW_RATE_OURS_HZ if FLOW_RATE_OURS_HZ in cfg.rates else min(cfg.rates)
        ours_seg, _ = ours_odometry(
            t_sig, end_idx, speed, logvar, rate, cfg.gate, gyro, p0, t0=t0, t1=t1
        )
        rec["flow"]["segment_s"] = [t0, t1]
        rec["flow"]["ours"] = {**evaluate_pair(ours_seg, seg_ref), "rate_hz": rate}
        write_tum(tum / f"ours_{rate}hz_flowsegment.tum", ours_seg, t_s=seg_ref.t_s)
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
            write_tum(tum / f"flow_{res}.tum", est, t_s=seg_ref.t_s)
    save_npz_atomic(cache / f"{spec.ident}_plot.npz", **plots)
    return rec


# ------------------------------------------------------------------------------- tables
def _mean_std(vals) -> str:
    """Mean ± sample standard deviation over trajectories; one trajectory has no spread to
    show (a "± 0.00" would read as a measured zero), so its cell says so."""
    v = np.asarray([x for x in vals if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return "n/a"
    if v.size == 1:
        return f"{v[0]:.2f} (1 run)"
    return f"{v.mean():.2f} ± {v.std(ddof=1):.2f}"


def _ate_key(aligned: bool) -> str:
    return "ate_aligned_m" if aligned else "ate_unaligned_m"


def table3_markdown(records: list[dict], rates, aligned: bool = ATE_ALIGN_DEFAULT) -> str:
    """Table III (Minimalist Odometry Performance) in the paper's layout."""
    rows = [("Encoders", "encoders"), ("Encoders + IMU", "encoders_imu")]
    rows += [(f"4-Pixel + IMU ({_rate_label(r)})", f"ours_{r}hz") for r in rates]
    envs = ("indoor", "outdoor")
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
    n = {env: sum(r["environment"] == env for r in records) for env in envs}
    kind = "SE(2)-aligned" if aligned else "unaligned"
    lines = [
        "**Table III. Minimalist Odometry Performance** (synthetic suite; "
        f"{n['indoor']} indoor, {n['outdoor']} outdoor trajectories; ATE {kind}, "
        "mean ± std over trajectories)",
        "",
        "| Method | Indoor ATE (m) ↓ | Indoor Drift (%) ↓ | Outdoor ATE (m) ↓ | "
        "Outdoor Drift (%) ↓ |",
        "|:--|:-:|:-:|:-:|:-:|",
    ]
    for label, key in rows:
        out = [label]
        for env in envs:
            for j in (0, 1):
                s = _mean_std(cells[(key, env)][j])
                out.append(f"**{s}**" if best[(env, j)] == key and s != "n/a" else s)
        lines.append("| " + " | ".join(out) + " |")
    return "\n".join(lines) + "\n"


def _rate_label(rate: int) -> str:
    return "1 kHz" if rate == 1000 else f"{rate} Hz"


def table4_markdown(records: list[dict], resolutions, aligned: bool = ATE_ALIGN_DEFAULT) -> str:
    """Table IV (Comparison with Camera-Based Optical Flow) in the paper's layout."""
    flow = [r for r in records if r.get("flow")]
    seg = [r["flow"]["segment_s"][1] - r["flow"]["segment_s"][0] for r in flow]
    rate = flow[0]["flow"]["ours"]["rate_hz"] if flow else FLOW_RATE_OURS_HZ
    kind = "SE(2)-aligned" if aligned else "unaligned"
    lines = [
        "**Table IV. Comparison with Camera-Based Optical Flow** (synthetic indoor suite; "
        f"{len(flow)} trajectories, evaluated on segments of {np.mean(seg) if seg else 0:.0f} s "
        "at the start of each run (rendering and block matching at high resolutions is "
        f"slow); flow at 30 fps with the same gyro; ours at {rate} Hz on the same segments; "
        f"ATE {kind}, mean ± std)",
        "",
        "| Resolution | Meas. / s ↓ | ATE (m) ↓ | Drift (%) ↓ |",
        "|:--|--:|:-:|:-:|",
    ]
    for res in sorted(FLOW_RESOLUTIONS, reverse=True):
        mps = f"{int(res) ** 2 * 30:,}"
        if int(res) in [int(x) for x in resolutions] and flow:
            ms = [r["flow"][str(res)] for r in flow if str(res) in r["flow"]]
            a = _mean_std([m[_ate_key(aligned)] for m in ms])
            d = _mean_std([m["drift_percent"] for m in ms])
        else:
            a = d = "not run"
        lines.append(f"| {res}×{res} | {mps} | {a} | {d} |")
    ours = [r["flow"]["ours"] for r in flow]
    lines.append(
        f"| **4-Pixel + IMU (ours)** | {OURS_MEAS_PER_S:,} | "
        f"{_mean_std([m[_ate_key(aligned)] for m in ours])} | "
        f"{_mean_std([m['drift_percent'] for m in ours])} |"
    )
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------------------- plots
def plot_trajectory(rec: dict, arrays: dict, path: Path, rate: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5))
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
    ax.plot(arrays["ref_x"][0], arrays["ref_y"][0], "ko", ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    m = rec["methods"].get(f"ours_{rate}hz", {})
    ax.set_title(
        f"{rec['id']}: ATE {m.get('ate_aligned_m', float('nan')):.3f} m, "
        f"drift {m.get('drift_percent', float('nan')):.2f} %",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    from io import BytesIO

    from optics.io import atomic_write_bytes

    buf = BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def plot_speed(rec: dict, arrays: dict, path: Path, rate: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, v = arrays["speed_t"], arrays["speed_v"]
    sd = np.exp(0.5 * arrays["speed_logvar"])
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.fill_between(
        t, v - 2 * sd, v + 2 * sd, color="tab:blue", alpha=0.25, lw=0, label="±2σ (predicted)"
    )
    ax.plot(t, v, color="tab:blue", lw=0.8, label=f"4-Pixel ({_rate_label(rate)})")
    ax.plot(arrays["ref_t"], arrays["ref_v"], "k--", lw=0.8, label="reference")
    lim = max(0.1, 1.3 * float(np.max(np.abs(arrays["ref_v"]))))
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("forward speed (m/s)")
    ax.set_title(f"{rec['id']} ({rec['environment']})", fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    from io import BytesIO

    from optics.io import atomic_write_bytes

    buf = BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


# --------------------------------------------------------------------------------- suite
def _cache_key(cfg: EvalConfig, run: ResolvedRun, spec: TrajectorySpec) -> str:
    blob = json.dumps(
        {
            "cfg": cfg.to_dict(),
            "run": run.name,
            "spec": [spec.ident, spec.seed, spec.with_flow],
            "scenario": repr(spec.scenario),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def run_evaluation(
    cfg: EvalConfig,
    run: ResolvedRun,
    out_dir: str | Path,
    signal_source: SignalSource | None = None,
    progress: bool = True,
) -> dict:
    """Evaluate the suite into ``out_dir``: tables, plots, TUM files, summary.json."""
    from tqdm import tqdm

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
        plot_trajectory(rec, arrays, out / "plots" / f"trajectory_{rec['id']}.png", plot_rate)
        plot_speed(rec, arrays, out / "plots" / f"speed_{rec['id']}.png", max(cfg.rates))
    t3 = table3_markdown(records, cfg.rates)
    t3u = table3_markdown(records, cfg.rates, aligned=not ATE_ALIGN_DEFAULT)
    t4 = table4_markdown(records, cfg.flow_resolutions)
    atomic_write_text(out / "table3.md", t3)
    atomic_write_text(out / "table3_unaligned.md", t3u)
    atomic_write_text(out / "table4.md", t4)
    summary = {
        "run": run.name,
        "config": cfg.to_dict(),
        "ate_default": "aligned" if ATE_ALIGN_DEFAULT else "unaligned",
        "trajectories": records,
        "reused_from_cache": reused,
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1, default=str))
    return summary
