"""``mvio odometry``'s library side: a recording log in, a trajectory folder out.

:func:`odometry_to_folder` reads the log, takes the notch frequency and the static start from
its ``meta`` unless told otherwise, runs :func:`odometry.pipeline.run_odometry` and writes,
each file atomically:

* ``trajectory.tum``: the fused poses on the gyro's timestamps;
* ``speed.csv``: ``t,speed_m_s,sigma_m_s,kept,speed_filtered_m_s`` per estimate (the
  decoder's speed, its predicted standard deviation, whether it passed the gate, the
  median-filtered speed the fusion used or NaN);
* ``plots/trajectory.png`` and ``plots/speed.png``;
* with reference poses in the log: ``reference.tum``, ``trajectory_at_reference.tum`` (the
  estimate at the reference timestamps it covers: the poses the metrics compare, so
  ``evo_ape tum reference.tum trajectory_at_reference.tum -a`` gives the same ATE) and
  ``metrics.json`` (ATE aligned and unaligned, endpoint drift), written last.

Outputs of an earlier run in the same folder are removed first, so no file of another run
is left looking like this one's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

from common.io import atomic_write_text, locks_output_dir, save_figure_atomic

from .decoder import SpeedDecoder
from .fusion import pose_at
from .logs import RecordingLog, load_log
from .metrics import evaluate_pair, write_estimate_tum, write_tum
from .pipeline import OdometryResult, OdometrySettings, run_odometry

OUTPUT_FILES = (
    "trajectory.tum",
    "speed.csv",
    "plots/trajectory.png",
    "plots/speed.png",
    "reference.tum",
    "trajectory_at_reference.tum",
    "metrics.json",
)


@dataclass(frozen=True)
class OdometryOutputs:
    """What :func:`odometry_to_folder` computed and wrote.

    Attributes:
        result: the pipeline's result.
        settings: the settings it ran with (after the log's ``meta``).
        metrics: ATE and drift against the log's reference; None without reference poses.
        files: the files written, by name.
    """

    result: OdometryResult
    settings: OdometrySettings
    metrics: dict | None
    files: dict


def settings_for_log(
    log: RecordingLog,
    settings: OdometrySettings,
    mains_hz: float | None = None,
    static_s: float | None = None,
) -> OdometrySettings:
    """``settings`` with the notch at ``mains_hz``, else the log's ``meta.mains_hz``, else as
    given; and the static start ``static_s``, else ``meta.static_s``, else as given."""
    mains = mains_hz if mains_hz is not None else log.meta.get("mains_hz")
    static = static_s if static_s is not None else log.meta.get("static_s")
    s = settings
    if mains is not None:
        s = replace(s, preprocess=replace(s.preprocess, mains_hz=float(mains)))
    if static is not None and s.gyro_bias_rad_s is None:
        s = replace(s, static_s=float(static))
    return s


def speed_csv(result: OdometryResult) -> str:
    """The speed estimates as CSV text (see the module docstring)."""
    lines = ["t,speed_m_s,sigma_m_s,kept,speed_filtered_m_s"]
    for t, v, sd, k, f in zip(
        result.times_s,
        result.speed_m_s,
        result.sigma_m_s,
        result.kept,
        result.speed_filtered_m_s,
    ):
        lines.append(f"{t:.6f},{v:.9g},{sd:.9g},{int(k)},{f:.9g}")
    return "\n".join(lines) + "\n"


def _write_png(fig, path: Path) -> Path:
    return save_figure_atomic(fig, path, dpi=120)


def plot_trajectory(result: OdometryResult, ref, path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5))
    if ref is not None:
        ax.plot(ref.x_m, ref.y_m, "k--", lw=1.2, label="reference")
    p = result.poses
    ax.plot(p.x_m, p.y_m, "b-", lw=1.2, label=f"4-Pixel + IMU ({result.rate_hz} Hz)")
    ax.plot(p.x_m[0], p.y_m[0], "ko", ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _write_png(fig, path)


def plot_speed(result: OdometryResult, ref, path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, v, sd, k = result.times_s, result.speed_m_s, result.sigma_m_s, result.kept
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.fill_between(t, v - 2 * sd, v + 2 * sd, color="tab:blue", alpha=0.25, lw=0, label="±2σ")
    ax.plot(t, result.speed_filtered_m_s, color="tab:blue", lw=0.8, label="kept, filtered")
    ax.plot(t[~k], v[~k], "x", color="tab:red", ms=3, label="gated out")
    if ref is not None:
        ax.plot(ref.t_s, ref.body_speed()[0], "k--", lw=0.8, label="reference")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("forward speed (m/s)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return _write_png(fig, path)


@locks_output_dir("out_dir")
def odometry_to_folder(
    log_path: str | Path,
    decoder: SpeedDecoder,
    out_dir: str | Path,
    settings: OdometrySettings | None = None,
    mains_hz: float | None = None,
    static_s: float | None = None,
    decoder_name: str = "decoder",
) -> OdometryOutputs:
    """Run the pipeline on the log at ``log_path`` and write the folder (module docstring),
    with ``out_dir`` locked against a second process (:func:`common.io.lock_output_dir`).

    The trajectory starts at the reference pose at the gyro's first timestamp when the log
    has reference poses (so the unaligned ATE is meaningful), else at (0, 0, 0).
    """
    log = load_log(log_path)
    s = settings_for_log(log, settings or OdometrySettings(), mains_hz, static_s)
    ref = log.reference()
    start = pose_at(ref, float(log.gyro_t_s[0])) if ref is not None else (0.0, 0.0, 0.0)
    result = run_odometry(log, decoder, s, start_pose=start)
    out = Path(out_dir)
    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    name = log.meta.get("name", Path(log_path).name)
    files = {
        "speed.csv": atomic_write_text(out / "speed.csv", speed_csv(result)),
        "plots/trajectory.png": plot_trajectory(
            result, ref, out / "plots" / "trajectory.png", f"{name}: {decoder_name}"
        ),
        "plots/speed.png": plot_speed(
            result, ref, out / "plots" / "speed.png", f"{name}: {decoder_name}"
        ),
        "trajectory.tum": write_tum(out / "trajectory.tum", result.poses),
    }
    metrics = None
    if ref is not None:
        files["reference.tum"] = write_tum(out / "reference.tum", ref)
        files["trajectory_at_reference.tum"] = write_estimate_tum(
            out / "trajectory_at_reference.tum", result.poses, ref
        )
        metrics = {
            **evaluate_pair(result.poses, ref),
            "rate_hz": result.rate_hz,
            "kept_fraction": result.kept_fraction,
            "gyro_bias_rad_s": result.gyro_bias_rad_s,
            "decoder": decoder_name,
            "log": str(log_path),
        }
        files["metrics.json"] = atomic_write_text(
            out / "metrics.json", json.dumps(metrics, indent=1) + "\n"
        )
    return OdometryOutputs(result, s, metrics, files)
