"""Real-recording logs: the four detector channels, the gyro, optional encoders and reference.

A log is either one NPZ file or a folder of CSV files (docs/odometry.md has the full
description). SI units throughout; every stream has its own timestamps (s, one clock).

NPZ keys (``allow_pickle`` is never needed):

=================  ==========  ======================================================
key                shape       meaning
=================  ==========  ======================================================
``t``              (N,)        DAQ sample times (s), strictly increasing
``detectors``      (N, 4)      detector voltages (V), order cos+, cos-, sin+, sin-
``gyro_t``         (M,)        gyro sample times (s)
``gyro_z``         (M,)        gyro yaw rate about the robot's z (up) axis (rad/s)
``encoder_t``      (K,)        optional: encoder sample times (s)
``wheel_speeds``   (K, 4)      optional: wheel surface speeds (m/s), order FL, FR, RL, RR
``ref_t``          (R,)        optional: reference pose times (s)
``ref_x/ref_y``    (R,)        optional: reference positions (m), world frame
``ref_yaw``        (R,)        optional: reference heading (rad, CCW from +x)
``meta``           ()          optional: TOML text (name, environment, mains_hz, h_nom_m...)
=================  ==========  ======================================================

Folder layout: ``detectors.csv`` (header ``t,cos+,cos-,sin+,sin-``), ``gyro.csv``
(``t,gyro_z``), optional ``encoders.csv`` (``t,fl,fr,rl,rr``), optional ``reference.csv``
(``t,x,y,yaw``) or ``reference.tum``, optional ``meta.toml``.

Loading rejects a missing channel, non-finite values and time that does not strictly
increase, naming the stream, the row and the value.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomllib

from common.io import atomic_write_text, dumps_toml, load_toml, save_npz_atomic
from optics.trajectory import Trajectory

WHEEL_ORDER = ("fl", "fr", "rl", "rr")
DETECTOR_COLUMNS = ("cos+", "cos-", "sin+", "sin-")


class LogError(ValueError):
    """A malformed recording log (names the file, stream, row and value)."""


def _check_stream(src: str, name: str, t, values, width: int | None) -> tuple[np.ndarray, ...]:
    t = np.asarray(t, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise LogError(f"{src}: {name} timestamps must be 1-D with >= 2 samples, got {t.shape}")
    if width is None:
        if v.shape != t.shape:
            raise LogError(f"{src}: {name} has shape {v.shape}, expected {t.shape}")
    elif v.ndim != 2 or v.shape != (t.size, width):
        raise LogError(f"{src}: {name} has shape {v.shape}, expected ({t.size}, {width})")
    for label, a in ((f"{name} time", t), (name, v)):
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            raise LogError(f"{src}: {label} has a non-finite value (NaN/inf) at row {i}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 1
        raise LogError(
            f"{src}: {name} time is not strictly increasing at row {i} "
            f"(t={t[i - 1]!r} then {t[i]!r})"
        )
    return t, v


@dataclass(frozen=True)
class RecordingLog:
    """One recorded run (validated on construction; see the module docstring)."""

    t_s: np.ndarray
    detectors_v: np.ndarray
    gyro_t_s: np.ndarray
    gyro_z_rad_s: np.ndarray
    encoder_t_s: np.ndarray | None = None
    wheel_speeds_m_s: np.ndarray | None = None
    ref_t_s: np.ndarray | None = None
    ref_xy_yaw: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    source: str = "<memory>"

    def __post_init__(self) -> None:
        src = self.source
        t, d = _check_stream(src, "detectors", self.t_s, self.detectors_v, 4)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "detectors_v", d)
        t, g = _check_stream(src, "gyro_z", self.gyro_t_s, self.gyro_z_rad_s, None)
        object.__setattr__(self, "gyro_t_s", t)
        object.__setattr__(self, "gyro_z_rad_s", g)
        if (self.encoder_t_s is None) != (self.wheel_speeds_m_s is None):
            raise LogError(f"{src}: encoder_t and wheel_speeds must be given together")
        if self.encoder_t_s is not None:
            t, w = _check_stream(src, "wheel_speeds", self.encoder_t_s, self.wheel_speeds_m_s, 4)
            object.__setattr__(self, "encoder_t_s", t)
            object.__setattr__(self, "wheel_speeds_m_s", w)
        if (self.ref_t_s is None) != (self.ref_xy_yaw is None):
            raise LogError(f"{src}: reference times and poses must be given together")
        if self.ref_t_s is not None:
            t, r = _check_stream(src, "reference", self.ref_t_s, self.ref_xy_yaw, 3)
            object.__setattr__(self, "ref_t_s", t)
            object.__setattr__(self, "ref_xy_yaw", r)

    @property
    def daq_rate_hz(self) -> float:
        return float((self.t_s.size - 1) / (self.t_s[-1] - self.t_s[0]))

    @property
    def has_encoders(self) -> bool:
        return self.encoder_t_s is not None

    def reference(self, h_m: float | None = None) -> Trajectory | None:
        """The reference poses as a Trajectory (height from meta ``h_nom_m`` or 0.06 m)."""
        if self.ref_t_s is None:
            return None
        h = h_m if h_m is not None else float(self.meta.get("h_nom_m", 0.06))
        r = self.ref_xy_yaw
        return Trajectory(
            self.ref_t_s, r[:, 0], r[:, 1], r[:, 2], np.full(r.shape[0], h), source=self.source
        )


# ------------------------------------------------------------------------------- writing
def save_log(log: RecordingLog, path: str | Path) -> Path:
    """Write ``log`` as NPZ (``.npz``) or as a folder of CSV files (any other path)."""
    path = Path(path)
    if path.suffix.lower() == ".npz":
        arrays = {
            "t": log.t_s,
            "detectors": log.detectors_v,
            "gyro_t": log.gyro_t_s,
            "gyro_z": log.gyro_z_rad_s,
            "meta": np.array(dumps_toml(log.meta)),
        }
        if log.has_encoders:
            arrays.update(encoder_t=log.encoder_t_s, wheel_speeds=log.wheel_speeds_m_s)
        if log.ref_t_s is not None:
            arrays.update(
                ref_t=log.ref_t_s,
                ref_x=log.ref_xy_yaw[:, 0],
                ref_y=log.ref_xy_yaw[:, 1],
                ref_yaw=log.ref_xy_yaw[:, 2],
            )
        return save_npz_atomic(path, **arrays)

    def csv(name, header, t, v):
        a = np.column_stack([t, v])
        lines = [",".join(header)] + [",".join(repr(float(x)) for x in row) for row in a]
        atomic_write_text(path / name, "\n".join(lines) + "\n")

    path.mkdir(parents=True, exist_ok=True)
    csv("detectors.csv", ("t", *DETECTOR_COLUMNS), log.t_s, log.detectors_v)
    csv("gyro.csv", ("t", "gyro_z"), log.gyro_t_s, log.gyro_z_rad_s)
    if log.has_encoders:
        csv("encoders.csv", ("t", *WHEEL_ORDER), log.encoder_t_s, log.wheel_speeds_m_s)
    if log.ref_t_s is not None:
        csv("reference.csv", ("t", "x", "y", "yaw"), log.ref_t_s, log.ref_xy_yaw)
    atomic_write_text(path / "meta.toml", dumps_toml(log.meta))
    return path


# ------------------------------------------------------------------------------- loading
def _read_csv(path: Path, columns: tuple[str, ...]) -> np.ndarray:
    try:
        with open(path) as fh:
            header = [h.strip() for h in fh.readline().split(",")]
        a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as e:
        raise LogError(f"{path}: not a readable CSV file: {e}") from e
    missing = [c for c in columns if c not in header]
    if missing:
        raise LogError(f"{path}: missing column(s) {missing}; expected header {list(columns)}")
    if a.shape[1] != len(header):
        raise LogError(f"{path}: rows have {a.shape[1]} fields, header has {len(header)}")
    return a[:, [header.index(c) for c in columns]]


def load_log(path: str | Path) -> RecordingLog:
    """Read and validate a log (NPZ file or CSV folder)."""
    path = Path(path)
    src = str(path)
    if not path.exists():
        raise LogError(f"recording log not found: {src!r}")
    if path.is_dir():
        need = {"detectors.csv": "the four detector channels", "gyro.csv": "gyro z"}
        for name, what in need.items():
            if not (path / name).exists():
                raise LogError(f"{src}: missing {name} ({what})")
        d = _read_csv(path / "detectors.csv", ("t", *DETECTOR_COLUMNS))
        g = _read_csv(path / "gyro.csv", ("t", "gyro_z"))
        kw = {}
        if (path / "encoders.csv").exists():
            e = _read_csv(path / "encoders.csv", ("t", *WHEEL_ORDER))
            kw.update(encoder_t_s=e[:, 0], wheel_speeds_m_s=e[:, 1:])
        if (path / "reference.csv").exists():
            r = _read_csv(path / "reference.csv", ("t", "x", "y", "yaw"))
            kw.update(ref_t_s=r[:, 0], ref_xy_yaw=r[:, 1:])
        elif (path / "reference.tum").exists():
            from .metrics import read_tum

            tr = read_tum(path / "reference.tum")
            kw.update(ref_t_s=tr.t_s, ref_xy_yaw=np.stack([tr.x_m, tr.y_m, tr.yaw_rad], 1))
        meta = {}
        if (path / "meta.toml").exists():
            meta = load_toml(path / "meta.toml", "log metadata", LogError)
        return RecordingLog(d[:, 0], d[:, 1:], g[:, 0], g[:, 1], meta=meta, source=src, **kw)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        # an empty or truncated file: numpy raises EOFError / BadZipFile, not OSError
        raise LogError(f"{src}: not a readable NPZ log: {e or type(e).__name__}") from e
    for key, what in (
        ("t", "DAQ timestamps"),
        ("detectors", "the four detector channels"),
        ("gyro_t", "gyro timestamps"),
        ("gyro_z", "gyro z"),
    ):
        if key not in data:
            raise LogError(f"{src}: missing channel {key!r} ({what})")
    kw = {}
    if "encoder_t" in data or "wheel_speeds" in data:
        if not ("encoder_t" in data and "wheel_speeds" in data):
            raise LogError(f"{src}: encoder_t and wheel_speeds must be given together")
        kw.update(encoder_t_s=data["encoder_t"], wheel_speeds_m_s=data["wheel_speeds"])
    ref_keys = ("ref_t", "ref_x", "ref_y", "ref_yaw")
    present = [k for k in ref_keys if k in data]
    if present:
        if len(present) != 4:
            missing = [k for k in ref_keys if k not in data]
            raise LogError(f"{src}: reference poses incomplete: missing {missing}")
        kw.update(
            ref_t_s=data["ref_t"],
            ref_xy_yaw=np.stack([data["ref_x"], data["ref_y"], data["ref_yaw"]], axis=1),
        )
    meta = {}
    if "meta" in data:
        try:
            meta = tomllib.loads(str(data["meta"]))
        except tomllib.TOMLDecodeError as e:
            raise LogError(f"{src}: meta is not TOML: {e}") from e
    return RecordingLog(
        data["t"], data["detectors"], data["gyro_t"], data["gyro_z"], meta=meta, source=src, **kw
    )
