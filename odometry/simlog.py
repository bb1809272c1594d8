"""Synthetic recordings: a log in the documented format, simulated with ``optics`` at the DAQ rate.

The analytic simulator gives the optical signal at ``sim_rate_hz`` (1 kHz is ample: the
signal's content lies below about 100 Hz at robot speeds, and the photodiode blur band-limits
the rest); it is upsampled band-limited (polyphase) to the DAQ's ``daq_rate_hz``, multiplied
by the light's mains flicker ``1 + flicker sin(2 pi mains_hz t + phase)`` there, and only then
goes through the electronics (gain, 175 uV read noise, one-LSB 16-bit quantisation noise,
clipping), so the noise and the flicker are those a 41.6 kHz DAQ sees. The gyro follows
:class:`~odometry.fusion.GyroModel`; the reference poses are the trajectory at ``ref_rate_hz``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from optics.electronics import Electronics
from optics.geometry import SensorGeometry
from optics.trajectory import Trajectory

from .fusion import GyroModel, simulate_gyro
from .logs import LogError, RecordingLog

DAQ_RATE_HZ = 41_600.0
"""The paper's DAQ rate."""


def mains_flicker(t_s: np.ndarray, flicker: float, mains_hz: float, rng) -> np.ndarray:
    """The light's relative intensity under mains flicker, ``1 + flicker sin(2 pi mains_hz t
    + phase)`` with the phase drawn from ``rng`` (one uniform draw): the one flicker model of
    the synthetic recordings (these logs and ``mvio evaluate``'s suite)."""
    phase = rng.uniform(0, 2 * np.pi)
    return 1 + flicker * np.sin(2 * np.pi * mains_hz * np.asarray(t_s) + phase)


@dataclass(frozen=True)
class SimLogSettings:
    """How a synthetic recording is made.

    Attributes:
        daq_rate_hz: detector sample rate of the log, Hz (> sim_rate_hz; 41.6 kHz).
        sim_rate_hz: rate the optics are simulated at before upsampling, Hz (>= 500).
        flicker: relative amplitude of the light's mains flicker, in [0, 1).
        mains_hz: mains frequency, Hz (> 0; the flicker is at this frequency).
        gyro: the gyro model.
        ref_rate_hz: rate of the reference poses, Hz (> 0).
        static_s: seconds at rest at the start (written to ``meta``; the trajectory must
            hold still that long for the gyro bias), >= 0.
        illumination: keyword arguments of :class:`optics.simulator.Illumination`.
        electronics: gain, read noise, quantisation and clipping of the detector channels
            (:class:`optics.electronics.Electronics`; default: the published gain).
    """

    daq_rate_hz: float = DAQ_RATE_HZ
    sim_rate_hz: float = 1000.0
    flicker: float = 0.05
    mains_hz: float = 60.0
    gyro: GyroModel = GyroModel()
    ref_rate_hz: float = 100.0
    static_s: float = 1.0
    illumination: dict = field(default_factory=dict)
    electronics: Electronics = Electronics()

    def __post_init__(self) -> None:
        if not self.sim_rate_hz >= 500 or not self.daq_rate_hz > self.sim_rate_hz:
            raise LogError(
                f"need daq_rate_hz > sim_rate_hz >= 500 Hz, got {self.daq_rate_hz!r}, "
                f"{self.sim_rate_hz!r}"
            )
        if not 0 <= self.flicker < 1 or not self.mains_hz > 0 or not self.ref_rate_hz > 0:
            raise LogError(
                f"flicker in [0, 1), mains_hz > 0 and ref_rate_hz > 0 required, got "
                f"{self.flicker!r}, {self.mains_hz!r}, {self.ref_rate_hz!r}"
            )
        if not self.static_s >= 0:
            raise LogError(f"static_s must be >= 0 s, got {self.static_s!r}")


def simulate_log(
    traj: Trajectory,
    ground,
    mask,
    geometry: SensorGeometry | None = None,
    settings: SimLogSettings | None = None,
    seed: int = 0,
    name: str = "simulated",
    terrain=None,
    attitude=None,
) -> RecordingLog:
    """A :class:`RecordingLog` of ``traj`` over ``ground`` seen through ``mask``.

    ``terrain``: the ground's shape (:class:`optics.terrain.HeightField`; None: the plane
    z = 0, and the trajectory's h is then above the datum); ``attitude``: (N, 2) chassis
    (pitch_rad, roll_rad) at the trajectory's N samples (None: level), interpolated to the
    simulation rate. Both go to :func:`optics.simulator.simulate` unchanged."""
    import torch
    from scipy.signal import resample_poly

    from optics.simulator import Illumination, finish, simulate

    s = settings or SimLogSettings()
    geometry = geometry or SensorGeometry()
    rng = np.random.default_rng(seed)
    sim = traj.resample(s.sim_rate_hz)
    att = None
    if attitude is not None:
        a = np.asarray(attitude, dtype=np.float64)
        if a.shape != (len(traj.t_s), 2):
            raise LogError(
                f"attitude must be (N, 2) pitch_rad, roll_rad at the trajectory's {len(traj.t_s)} "
                f"samples, got {a.shape}"
            )
        att = np.stack([np.interp(sim.t_s, traj.t_s, a[:, i]) for i in range(2)], -1)
    frac = Fraction(s.daq_rate_hz / s.sim_rate_hz).limit_denominator(1000)
    if abs(float(frac) * s.sim_rate_hz - s.daq_rate_hz) > 1e-6 * s.daq_rate_hz:
        raise LogError(
            f"daq_rate_hz / sim_rate_hz = {s.daq_rate_hz / s.sim_rate_hz!r} is not a fraction "
            "with a denominator <= 1000"
        )
    with torch.no_grad():
        res = simulate(
            sim,
            ground,
            mask,
            geometry,
            illumination=Illumination(**s.illumination),
            electronics=Electronics(enabled=False),
            terrain=terrain,
            attitude=att,
        )
        optical = res.optical[0].double().numpy()  # (T, 4)
    # band-limited upsampling; the DAQ clock covers the simulated span
    up = resample_poly(optical, frac.numerator, frac.denominator, axis=0, padtype="line")
    t = sim.t_s[0] + np.arange(up.shape[0]) / s.daq_rate_hz
    keep = t <= sim.t_s[-1] + 1e-12
    t, up = t[keep], up[keep]
    if s.flicker > 0:
        up = up * mains_flicker(t, s.flicker, s.mains_hz, rng)[:, None]
    gen = torch.Generator().manual_seed(int(seed) % 2**31)
    with torch.no_grad():
        volts = finish(torch.from_numpy(up)[None], torch.from_numpy(t)[None], s.electronics, gen)
    detectors = volts.detectors_v[0].double().numpy()
    gt, gw = simulate_gyro(traj, s.gyro, seed=int(seed) + 1)
    ref = traj.resample(s.ref_rate_hz)
    return RecordingLog(
        t,
        detectors,
        gt,
        gw,
        ref_t_s=ref.t_s,
        ref_xy_yaw=np.stack([ref.x_m, ref.y_m, ref.yaw_rad], axis=1),
        meta={
            "name": name,
            "mains_hz": float(s.mains_hz),
            "h_nom_m": float(geometry.h_nom_m),
            "static_s": float(s.static_s),
            "simulated": True,
        },
        source=name,
    )
