"""Robot trajectories: poses (t, x, y, yaw, h) in the world frame, read and written.

Files (docs/conventions.md): CSV with header ``t,x,y,yaw,h`` (more columns allowed and kept), or NPZ
with the same keys. Units: s, m, m, rad (counter-clockwise from +x), m (mask plane above the
ground). Time must be strictly increasing and every value finite.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REQUIRED_COLUMNS = ("t", "x", "y", "yaw", "h")


class TrajectoryError(ValueError):
    """A malformed trajectory (names the file, column and offending value)."""


@dataclass(frozen=True)
class Trajectory:
    """A planar robot trajectory sampled at times ``t_s``.

    Attributes:
        t_s: (N,) strictly increasing times, s.
        x_m, y_m: (N,) position of the robot's rotation centre in the world frame, m.
        yaw_rad: (N,) heading, counter-clockwise from world +x, rad (unwrapped or not).
        h_m: (N,) height of the sensor's mask plane above the ground, m (> 0).
        extra: further columns (name -> (N,) array), carried through unchanged.
    """

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    h_m: np.ndarray
    extra: dict = field(default_factory=dict)
    source: str = "<memory>"

    def __post_init__(self) -> None:
        cols = {"t": self.t_s, "x": self.x_m, "y": self.y_m, "yaw": self.yaw_rad, "h": self.h_m}
        n = None
        for name, v in cols.items():
            a = np.asarray(v, dtype=np.float64)
            if a.ndim != 1:
                raise TrajectoryError(f"{self.source}: column {name!r} must be 1-D, got {a.shape}")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise TrajectoryError(
                    f"{self.source}: column {name!r} has {a.shape[0]} rows, expected {n}"
                )
            bad = ~np.isfinite(a)
            if bad.any():
                i = int(np.argmax(bad))
                raise TrajectoryError(
                    f"{self.source}: column {name!r} has a non-finite value {a[i]!r} at row {i}"
                )
            object.__setattr__(
                self, {"t": "t_s", "x": "x_m", "y": "y_m", "yaw": "yaw_rad", "h": "h_m"}[name], a
            )
        if n < 2:
            raise TrajectoryError(f"{self.source}: a trajectory needs at least 2 samples, got {n}")
        dt = np.diff(self.t_s)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0))
            raise TrajectoryError(
                f"{self.source}: time is not strictly increasing at row {i + 1} "
                f"(t={self.t_s[i]!r} then {self.t_s[i + 1]!r})"
            )
        if np.any(self.h_m <= 0):
            i = int(np.argmax(self.h_m <= 0))
            raise TrajectoryError(
                f"{self.source}: height h must be positive, got {self.h_m[i]!r} at row {i}"
            )

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def poses(self) -> np.ndarray:
        """(N, 5) array of (t, x, y, yaw, h)."""
        return np.stack([self.t_s, self.x_m, self.y_m, self.yaw_rad, self.h_m], axis=1)

    @classmethod
    def from_poses(cls, poses, source: str = "<memory>") -> Trajectory:
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 5:
            raise TrajectoryError(f"{source}: poses must be (N, 5) t,x,y,yaw,h; got {p.shape}")
        return cls(p[:, 0], p[:, 1], p[:, 2], p[:, 3], p[:, 4], source=source)

    def resample(self, rate_hz: float) -> Trajectory:
        """Linear interpolation onto a uniform grid at ``rate_hz`` (yaw unwrapped first)."""
        if rate_hz <= 0:
            raise TrajectoryError(f"resampling rate must be positive, got {rate_hz!r}")
        t = np.arange(self.t_s[0], self.t_s[-1] + 0.5 / rate_hz, 1.0 / rate_hz)
        t = t[t <= self.t_s[-1] + 1e-12]
        yaw = np.unwrap(self.yaw_rad)
        f = lambda a: np.interp(t, self.t_s, a)  # noqa: E731
        return Trajectory(
            t,
            f(self.x_m),
            f(self.y_m),
            f(yaw),
            f(self.h_m),
            {k: f(v) for k, v in self.extra.items()},
            self.source,
        )

    def body_speed(self) -> tuple[np.ndarray, np.ndarray]:
        """(forward speed v_x in m/s, yaw rate in rad/s) by central differences."""
        vx_w = np.gradient(self.x_m, self.t_s)
        vy_w = np.gradient(self.y_m, self.t_s)
        yaw = np.unwrap(self.yaw_rad)
        v_fwd = np.cos(yaw) * vx_w + np.sin(yaw) * vy_w
        return v_fwd, np.gradient(yaw, self.t_s)

    # ------------------------------------------------------------------- I/O
    def save(self, path: str | Path) -> Path:
        from common.io import atomic_write_text, save_npz_atomic

        path = Path(path)
        cols = {"t": self.t_s, "x": self.x_m, "y": self.y_m, "yaw": self.yaw_rad, "h": self.h_m}
        cols.update(self.extra)
        if path.suffix.lower() == ".npz":
            return save_npz_atomic(path, **cols)
        names = list(cols)
        lines = [",".join(names)]
        arr = np.stack([np.asarray(cols[k], dtype=np.float64) for k in names], axis=1)
        lines += [",".join(repr(float(v)) for v in row) for row in arr]
        return atomic_write_text(path, "\n".join(lines) + "\n")


def load_trajectory(path: str | Path) -> Trajectory:
    """Read a trajectory CSV (header ``t,x,y,yaw,h``) or NPZ (same keys)."""
    path = Path(path)
    src = str(path)
    if not path.exists():
        raise TrajectoryError(f"trajectory file not found: {src!r}")
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: np.asarray(z[k]) for k in z.files}
        except (OSError, ValueError) as e:
            raise TrajectoryError(f"{src}: not a readable NPZ file: {e}") from e
    else:
        try:
            with open(path, newline="") as fh:
                rows = list(csv.reader(fh))
        except (OSError, UnicodeDecodeError) as e:
            raise TrajectoryError(f"{src}: not a readable CSV file: {e}") from e
        rows = [r for r in rows if r and not r[0].lstrip().startswith("#")]
        if not rows:
            raise TrajectoryError(f"{src}: empty trajectory file")
        header = [h.strip() for h in rows[0]]
        data = {}
        for j, name in enumerate(header):
            vals = []
            for i, r in enumerate(rows[1:], start=2):
                if len(r) != len(header):
                    raise TrajectoryError(
                        f"{src}: line {i} has {len(r)} fields, header has {len(header)}"
                    )
                try:
                    vals.append(float(r[j]))
                except ValueError as e:
                    raise TrajectoryError(
                        f"{src}: line {i}, column {name!r}: not a number: {r[j]!r}"
                    ) from e
            data[name] = np.array(vals)
    missing = [c for c in REQUIRED_COLUMNS if c not in data]
    if missing:
        raise TrajectoryError(
            f"{src}: missing column(s) {missing}; a trajectory needs {list(REQUIRED_COLUMNS)}"
        )
    extra = {k: v for k, v in data.items() if k not in REQUIRED_COLUMNS}
    return Trajectory(data["t"], data["x"], data["y"], data["yaw"], data["h"], extra, src)


def straight_run(
    speed_m_s: float = 0.2,
    duration_s: float = 1.0,
    rate_hz: float = 1000.0,
    h_m: float = 0.06,
    yaw_rad: float = 0.0,
    x0_m: float = 0.0,
    y0_m: float = 0.0,
) -> Trajectory:
    """A straight constant-speed run (the default for ``mvio simulate``)."""
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    s = speed_m_s * t
    return Trajectory(
        t,
        x0_m + s * np.cos(yaw_rad),
        y0_m + s * np.sin(yaw_rad),
        np.full(n, yaw_rad),
        np.full(n, h_m),
        source="straight_run",
    )
