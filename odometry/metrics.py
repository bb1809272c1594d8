"""Trajectory metrics: ATE (with or without SE(2) alignment), endpoint drift, TUM files.

* Association (:func:`on_reference`, the one join between an estimate and its reference):
  the estimate's poses linearly interpolated at the reference timestamps that lie within the
  estimate's own time span. Reference samples outside that span are dropped, never filled by
  holding the estimate's first or last pose.
* ATE: root-mean-square of the position errors ||p_est(t_i) - p_ref(t_i)|| over the
  associated timestamps. With ``align=True`` the estimate is first moved by the rigid
  motion (no scale) that minimises that RMSE: evo's SE(3) Umeyama fit (``evo_ape -a``),
  which for planar points is a rotation about z or a half turn about an in-plane axis (a
  mirror image of the plane), plus a translation (:func:`align_planar`). The default is
  **aligned** (``ATE_ALIGN_DEFAULT``). A mirrored estimate (wrong sign of the yaw rate)
  thus has a small aligned ATE, as in evo; its unaligned ATE and drift show the error.
* Agreement with evo: :func:`write_estimate_tum` writes exactly the associated poses, so
  ``evo_ape tum reference.tum estimate.tum [-a]`` pairs identical timestamps and gives the
  same number (docs/odometry.md).
* Endpoint drift: ||p_est(T) - p_ref(T)|| / L_ref * 100 %, with T the last associated time
  and L_ref the reference's path length up to it, on the trajectories as given (no alignment:
  both start at the same pose, so the endpoint error is the accumulated odometry error).
* TUM: ``t x y z qx qy qz qw`` per line, z = 0, the quaternion a rotation by yaw about z.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.io import atomic_write_text
from optics.trajectory import Trajectory

ATE_ALIGN_DEFAULT = True


class MetricsError(ValueError):
    """Trajectories that cannot be compared (no overlap, too few samples, bad file)."""


def path_length(traj: Trajectory) -> float:
    """Length of the polyline through the trajectory's positions, m."""
    return float(np.sum(np.hypot(np.diff(traj.x_m), np.diff(traj.y_m))))


TIME_TOL_S = 1e-6
"""Reference timestamps this close outside the estimate's span still count as inside it."""


def _common_span(est: Trajectory, ref: Trajectory) -> np.ndarray:
    sel = (ref.t_s >= est.t_s[0] - TIME_TOL_S) & (ref.t_s <= est.t_s[-1] + TIME_TOL_S)
    if sel.sum() < 2:
        raise MetricsError(
            f"{est.source} and {ref.source} share fewer than 2 timestamps "
            f"(est {est.t_s[0]:.3f}..{est.t_s[-1]:.3f} s, ref {ref.t_s[0]:.3f}..{ref.t_s[-1]:.3f})"
        )
    return sel


def on_reference(est: Trajectory, ref: Trajectory) -> tuple[Trajectory, Trajectory]:
    """The association: ``(est at the common reference timestamps, ref at those timestamps)``.

    The estimate is interpolated linearly (yaw unwrapped) at every reference timestamp inside
    its own span; reference samples outside it are left out of both.
    """
    sel = _common_span(est, ref)
    t = ref.t_s[sel]
    yaw = np.unwrap(est.yaw_rad)
    f = lambda a: np.interp(t, est.t_s, a)  # noqa: E731
    e = Trajectory(t, f(est.x_m), f(est.y_m), f(yaw), f(est.h_m), source=est.source)
    r = Trajectory(t, ref.x_m[sel], ref.y_m[sel], ref.yaw_rad[sel], ref.h_m[sel], source=ref.source)
    return e, r


def associate(est: Trajectory, ref: Trajectory):
    """Associated positions: ``(t (M,), p_est (M, 2), p_ref (M, 2))`` (see :func:`on_reference`)."""
    e, r = on_reference(est, ref)
    return e.t_s, np.stack([e.x_m, e.y_m], 1), np.stack([r.x_m, r.y_m], 1)


def align_se2(p_est, p_ref):
    """Proper rigid 2-D motion (R in SO(2), t) minimising sum ||R p_est + t - p_ref||^2."""
    a = np.asarray(p_est, dtype=np.float64)
    b = np.asarray(p_ref, dtype=np.float64)
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    cov = (b - mb).T @ (a - ma) / a.shape[0]
    u, _, vt = np.linalg.svd(cov)
    s = np.diag([1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0])
    r = u @ s @ vt
    return r, mb - r @ ma


def align_planar(p_est, p_ref):
    """The rigid motion of space that best maps planar points ``p_est`` onto ``p_ref``.

    This is evo's SE(3) Umeyama fit (``evo_ape -a``) of positions with z = 0: a rotation
    about z, or a half turn about an in-plane axis (which mirrors the plane, as a proper
    3-D rotation), plus a translation. Its 2-D block is the orthogonal Procrustes solution
    R = U V^T of the cross-covariance U S V^T, without Kabsch's determinant correction
    (the third, zero singular direction absorbs it). Returns (R (2, 2) in O(2), t (2,)).
    """
    a = np.asarray(p_est, dtype=np.float64)
    b = np.asarray(p_ref, dtype=np.float64)
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((b - mb).T @ (a - ma) / a.shape[0])
    r = u @ vt
    return r, mb - r @ ma


def ate(est: Trajectory, ref: Trajectory, align: bool = ATE_ALIGN_DEFAULT) -> float:
    """Absolute trajectory error (RMSE of positions, m); see the module docstring."""
    _, pe, pr = associate(est, ref)
    if align:
        r, t = align_planar(pe, pr)
        pe = pe @ r.T + t
    return float(np.sqrt(np.mean(np.sum((pe - pr) ** 2, axis=1))))


def endpoint_drift_percent(est: Trajectory, ref: Trajectory) -> float:
    """Endpoint error as a percentage of the reference path length over the common span."""
    e, r = on_reference(est, ref)
    length = path_length(r)
    if length <= 0:
        raise MetricsError(f"reference {ref.source} does not move: drift is undefined")
    return float(100.0 * np.hypot(e.x_m[-1] - r.x_m[-1], e.y_m[-1] - r.y_m[-1]) / length)


def evaluate_pair(est: Trajectory, ref: Trajectory) -> dict:
    """All metrics of one estimate against its reference."""
    return {
        "ate_aligned_m": ate(est, ref, align=True),
        "ate_unaligned_m": ate(est, ref, align=False),
        "drift_percent": endpoint_drift_percent(est, ref),
        "ref_length_m": path_length(ref),
    }


# ------------------------------------------------------------------------------- TUM I/O
def tum_text(t_s, x_m, y_m, yaw_rad) -> str:
    """TUM lines ``t x y z qx qy qz qw`` (z = 0; yaw about z)."""
    t = np.asarray(t_s, dtype=np.float64)
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    qz, qw = np.sin(yaw / 2), np.cos(yaw / 2)
    rows = np.stack([t, x_m, y_m, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), qz, qw])
    lines = ["# t x y z qx qy qz qw"]
    lines += [" ".join(f"{v:.9f}" for v in row) for row in rows.T]
    return "\n".join(lines) + "\n"


def write_tum(path: str | Path, traj: Trajectory) -> Path:
    """Write ``traj``'s poses as a TUM file, atomically."""
    return atomic_write_text(path, tum_text(traj.t_s, traj.x_m, traj.y_m, traj.yaw_rad))


def write_estimate_tum(path: str | Path, est: Trajectory, ref: Trajectory) -> Path:
    """Write ``est`` at its association with ``ref`` (:func:`on_reference`): the poses the
    metrics compare, so evo run on this file and ``ref``'s gives the same ATE."""
    return write_tum(path, on_reference(est, ref)[0])


def read_tum(path: str | Path, h_m: float = 0.06) -> Trajectory:
    """Read a TUM file into a planar Trajectory (yaw from the quaternion, z dropped)."""
    path = Path(path)
    if not path.exists():
        raise MetricsError(f"TUM file not found: {str(path)!r}")
    try:
        a = np.loadtxt(path, comments="#", ndmin=2)
    except ValueError as e:
        raise MetricsError(f"{path}: not a TUM file: {e}") from e
    if a.shape[1] != 8:
        raise MetricsError(f"{path}: TUM lines need 8 numbers, got {a.shape[1]}")
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    yaw = np.unwrap(np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2)))
    return Trajectory(a[:, 0], a[:, 1], a[:, 2], yaw, np.full(a.shape[0], h_m), source=str(path))
