"""The error budget of the speed estimate: which bias of the decoder makes the odometry drift.

Per-window speed errors that are zero-mean average out over a drive; the drift comes from
the parts that do not. ``mvio diagnose`` (docs/diagnose.md) splits the decoder's error
``e = v_hat - v`` into terms with one linear model and gives, for each term, the drift that
term alone produces along the odometry suite's trajectories.

**The model** (:func:`fit_error_model`, one least-squares fit over a set of estimates)::

    v_hat = a + g_tex v + sum_j c_j (x_j - mean x_j) + rest

with ``g_tex`` the scale of the texture under the sensor, ``b`` their mean weighted by the
textures' ``sum v^2`` (the common scale), and the regressors ``x_j`` of
:func:`series_regressors` (height deviation, attitude, signed and absolute acceleration,
absolute yaw rate) centred on the fitted set's mean, so their average effect is in ``a``.
Then ``e`` is the sum of the terms

* ``offset``: ``a`` and ``scale``: ``(b - 1) v``, together the speed-dependent bias
  ``a + (b - 1) v`` (regression to the mean shows as b < 1 with a > 0 on mostly forward
  driving; a plain scale error as b != 1 with a near 0),
* ``texture``: ``(k_tex - b) v``, ``k_tex = g_tex``, the textures' spread about the common scale,
* one term per regressor, ``c_j (x_j - mean x_j)``,
* ``rest``: what the model leaves (zero-mean over the fitted set).

Each texture's raw scale ``sum(v_hat v) / sum(v^2)`` is reported beside ``k_tex`` (they agree
when ``a`` is 0 and the other terms are small).

**Drift** (:func:`endpoint_displacement`): the fused position is linear in the speed
sequence for a given heading (the gyro's), so a term's error ``e_term(t_k)``, held at the
estimate times as the fusion holds speeds, moves the endpoint by
``P(e_term) = sum_i e_term(t_k(i)) dt_i (cos, sin)(yaw_i + w_i dt_i / 2) sinc(w_i dt_i / 2)``
exactly; the vectors of all terms add up to the endpoint error. The endpoint error of the
pipeline's trajectory splits exactly into

* the decoder's terms, ``P(e_term)`` with ``e = v_raw - target`` at every stride (the
  decoder's speed before the gate, against its target: the mean true speed over the window's
  last 0.1 s);
* ``pipeline``: ``P(gated and median-filtered, held) - P(raw at every stride)``;
* ``sampling``: ``P(targets held at the update rate) - P(true speed at 1 kHz)``;
* ``heading``: the true speed fused with the gyro against the reference (gyro noise and the
  residual of its bias, lateral slip, the integration's steps).

Per term: "drift alone" = ``|P(term)| / L`` (the endpoint drift with this error and no
other), its signed share along the total endpoint error (the shares add up to the total
drift), and its odometer error ``integral e_term dt / L``.

The core (:func:`fit_error_model`, :func:`series_regressors`, :func:`endpoint_displacement`,
:func:`term_drifts`, :func:`budget_markdown`) is pure functions over arrays;
:func:`test_window_data` and :func:`trajectory_data` simulate and decode; :func:`run_diagnose`
writes the folder.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from common.io import atomic_write_text, locks_output_dir

REGRESSORS: tuple[str, ...] = ("height", "attitude", "accel", "abs_accel", "abs_yaw_rate")
"""The model's regressors (:func:`series_regressors`), in the order of the tables."""
TERM_LABELS: dict[str, str] = {
    "offset": "offset a",
    "scale": "common scale (b - 1) v",
    "texture": "texture scale (k_tex - b) v",
    "height": "height deviation",
    "attitude": "terrain attitude (pitch, roll)",
    "accel": "acceleration (signed: lag)",
    "abs_accel": "|acceleration|",
    "abs_yaw_rate": "|yaw rate| (turning)",
    "rest": "zero-mean rest",
    "pipeline": "pipeline: gate, median, hold",
    "sampling": "update-rate hold of the true speed",
    "heading": "heading: gyro, slip, integration",
}
DECODER_TERMS: tuple[str, ...] = ("offset", "scale", "texture", *REGRESSORS, "rest")
SPEED_BIAS = ("offset", "scale")
"""Together the speed-dependent bias a + (b - 1) v."""
TRAJECTORY_TERMS: tuple[str, ...] = (*DECODER_TERMS, "pipeline", "sampling", "heading")
UNITS = {
    "height": "per unit of h / h_nom - 1",
    "attitude": "m/s per rad",
    "accel": "s (m/s per m/s^2)",
    "abs_accel": "s",
    "abs_yaw_rate": "m/s per rad/s",
}
MIN_EXTRA_ROWS = 5
"""A regressor enters the fit only when the estimates outnumber the model's columns by this."""


class DiagnoseError(ValueError):
    """A budget that cannot be computed (bad input; the message names it)."""


# =============================================================================== core
def span_majority(labels, end_idx, span: int, n_labels: int) -> np.ndarray:
    """(K,) the most frequent label over the ``span`` samples ending at each ``end_idx``
    (labels in [0, n_labels); ties: the lower label)."""
    lab = np.asarray(labels, dtype=np.int64)
    end = np.asarray(end_idx, dtype=np.int64)
    if n_labels < 1:
        raise DiagnoseError("no textures to label with")
    onehot = np.zeros((lab.size + 1, n_labels))
    onehot[np.arange(1, lab.size + 1), lab] = 1.0
    c = np.cumsum(onehot, axis=0)
    counts = c[end + 1] - c[end + 1 - span]
    return np.argmax(counts, axis=1)


def _window_sum(x: np.ndarray, end: np.ndarray, n: int) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(x, dtype=np.float64)])
    return c[end + 1] - c[end + 1 - n]


def series_regressors(
    speed_m_s,
    yaw_rad,
    clearance_m,
    attitude_rad,
    end_idx,
    *,
    window: int,
    span: int,
    h_nom_m: float,
    fs_hz: float = 1000.0,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The decoder's target and the model's regressors for windows of a 1-D series.

    The series (N,) are sampled at ``fs_hz``: true forward speed, yaw, the mask plane's
    clearance above the ground under it, and (N, 2) (pitch, roll) or None (level). Each
    window is the ``window`` samples ending at ``end_idx`` (K,); a set of separate windows is
    one series of their concatenation with ``end_idx`` at each one's last sample (the
    differences at the joins are never used). Returns ``(target (K,), regressors)``:

    * target: the mean speed over the last ``span`` samples (what the decoder is trained on);
    * ``height``: the window's mean clearance / h_nom - 1;
    * ``attitude``: the window's r.m.s. of sqrt(pitch^2 + roll^2), rad (zeros when level);
    * ``accel``: least-squares slope of the speed over the window, m/s^2 (signed: a decoder
      that lags shows a slope here); ``abs_accel``: mean |dv/dt| over the window;
    * ``abs_yaw_rate``: mean |d yaw / dt| over the window, rad/s.
    """
    v = np.asarray(speed_m_s, dtype=np.float64)
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    h = np.asarray(clearance_m, dtype=np.float64)
    end = np.asarray(end_idx, dtype=np.int64)
    n = v.size
    if not (yaw.shape == h.shape == v.shape) or v.ndim != 1:
        raise DiagnoseError(f"speed, yaw and clearance must be equal 1-D series: {v.shape}")
    if end.size and (end.min() < window - 1 or end.max() > n - 1):
        raise DiagnoseError(f"window ends must lie in [{window - 1}, {n - 1}]")
    if not 1 <= span <= window:
        raise DiagnoseError(f"span must be in [1, window], got {span}")
    w = float(window)
    target = _window_sum(v, end, span) / span
    height = _window_sum(h, end, window) / w / h_nom_m - 1.0
    if attitude_rad is None:
        att = np.zeros(end.size)
    else:
        a = np.asarray(attitude_rad, dtype=np.float64)
        att = np.sqrt(_window_sum(a[:, 0] ** 2 + a[:, 1] ** 2, end, window) / w)
    # slope: sum (i - i_mean) v / sum (i - i_mean)^2, local index i = 0 .. window-1
    idx = np.arange(n, dtype=np.float64)
    s_v = _window_sum(v, end, window)
    s_iv = _window_sum(idx * v, end, window)
    i_mean = end - (window - 1) / 2.0
    slope = (s_iv - i_mean * s_v) / (w * (w * w - 1.0) / 12.0) * fs_hz
    dv = np.abs(np.diff(v, prepend=v[:1]))  # dv[i] = |v[i] - v[i-1]|
    abs_acc = _window_sum(dv, end, window - 1) / (w - 1.0) * fs_hz
    dyaw = np.abs(np.angle(np.exp(1j * np.diff(yaw, prepend=yaw[:1]))))
    abs_w = _window_sum(dyaw, end, window - 1) / (w - 1.0) * fs_hz
    regs = {
        "height": height,
        "attitude": att,
        "accel": slope,
        "abs_accel": abs_acc,
        "abs_yaw_rate": abs_w,
    }
    return target, regs


@dataclass(frozen=True)
class ErrorModel:
    """The fitted model of the decoder's error (see the module docstring).

    Attributes:
        a, b: offset (m/s) and common scale of ``v_hat = a + b v + ...``.
        texture_names: the textures, in label order.
        k_tex: each texture's scale g_tex in the joint fit (NaN: no moving estimate on it).
        k_tex_raw: each texture's ``sum(v_hat v) / sum(v^2)`` (NaN: none).
        n_tex: estimates per texture.
        slopes, centres: each regressor's coefficient and the fitted set's mean of it
            (regressors left out of the fit are absent).
        se: standard errors (``a``, ``b``, ``k:<texture>``, regressor names).
        n: estimates fitted; rest_rms, rest_mean: the residual's r.m.s. and mean (m/s).
        plain_a, plain_b: ``v_hat = a + b v`` fitted alone (no texture or regressor term).
        dropped: regressors left out, each with why.
    """

    a: float
    b: float
    texture_names: tuple[str, ...]
    k_tex: tuple[float, ...]
    k_tex_raw: tuple[float, ...]
    n_tex: tuple[int, ...]
    slopes: dict[str, float]
    centres: dict[str, float]
    se: dict[str, float]
    n: int
    rest_rms: float
    rest_mean: float
    plain_a: float
    plain_b: float
    dropped: dict[str, str] = field(default_factory=dict)

    @property
    def k_tex_spread(self) -> float:
        """Standard deviation of k_tex over the textures that have estimates (0 for one)."""
        k = np.asarray([x for x in self.k_tex if np.isfinite(x)])
        return float(k.std(ddof=1)) if k.size > 1 else 0.0

    def terms(self, v, tex, regressors: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The model's terms of ``e`` (every name of :data:`DECODER_TERMS` but ``rest``) at
        true speeds ``v``, texture labels ``tex`` (a texture the fit had no moving estimate
        on, or a label outside the model's textures: no texture term) and regressors."""
        v = np.asarray(v, dtype=np.float64)
        tex = np.asarray(tex, dtype=np.int64)
        k = np.asarray(self.k_tex, dtype=np.float64)
        ok = (tex >= 0) & (tex < k.size)
        kt = np.where(ok, k[np.clip(tex, 0, k.size - 1)], np.nan)
        dk = np.where(np.isfinite(kt), kt - self.b, 0.0)
        out = {
            "offset": np.full(v.shape, self.a),
            "scale": (self.b - 1.0) * v,
            "texture": dk * v,
        }
        for name in REGRESSORS:
            if name in self.slopes:
                x = np.asarray(regressors[name], dtype=np.float64)
                out[name] = self.slopes[name] * (x - self.centres[name])
            else:
                out[name] = np.zeros_like(v)
        return out

    def to_dict(self) -> dict:
        return {
            "a_m_s": self.a,
            "b": self.b,
            "plain_fit": {"a_m_s": self.plain_a, "b": self.plain_b},
            "textures": [
                {"name": nm, "n": int(n), "k_tex": _num(k), "k_tex_raw": _num(kr)}
                for nm, n, k, kr in zip(self.texture_names, self.n_tex, self.k_tex, self.k_tex_raw)
            ],
            "k_tex_spread": self.k_tex_spread,
            "slopes": {k: {"value": v, "centre": self.centres[k]} for k, v in self.slopes.items()},
            "se": {k: _num(v) for k, v in self.se.items()},
            "dropped": dict(self.dropped),
            "n": self.n,
            "rest_rms_m_s": self.rest_rms,
            "rest_mean_m_s": self.rest_mean,
        }


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def decompose(v_hat, v, tex, regressors, model: ErrorModel) -> dict[str, np.ndarray]:
    """``e = v_hat - v`` split into the model's terms plus ``rest`` (they add up to e)."""
    e = np.asarray(v_hat, dtype=np.float64) - np.asarray(v, dtype=np.float64)
    terms = model.terms(v, tex, regressors)
    terms["rest"] = e - sum(terms.values())
    return terms


def fit_error_model(v_hat, v, tex, regressors: dict[str, np.ndarray], texture_names) -> ErrorModel:
    """Fit the model of the module docstring to estimates ``v_hat`` (K,) of true speeds
    ``v`` (K,) on textures ``tex`` (K,) (labels into ``texture_names``)
    with ``regressors`` (name -> (K,), any of :data:`REGRESSORS`; missing ones are left out).

    A regressor that is constant over the set, or that the estimates are too few for
    (:data:`MIN_EXTRA_ROWS`), is left out and listed in ``dropped``.

    Raises:
        DiagnoseError: shapes differ, non-finite values, or too few moving estimates to fit
            ``a`` and the textures' scales.
    """
    vh = np.asarray(v_hat, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    tex = np.asarray(tex, dtype=np.int64)
    names = tuple(str(t) for t in texture_names)
    if not (vh.shape == v.shape == tex.shape) or vh.ndim != 1:
        raise DiagnoseError(f"v_hat, v and tex must be equal 1-D shapes: {vh.shape} {v.shape}")
    if not (np.all(np.isfinite(vh)) and np.all(np.isfinite(v))):
        raise DiagnoseError("v_hat and v must be finite")
    k = vh.size
    w_tex = np.array([np.sum(v[tex == t] ** 2) for t in range(len(names))])
    n_tex = tuple(int(np.sum(tex == t)) for t in range(len(names)))
    fitted_tex = [t for t in range(len(names)) if w_tex[t] > 1e-12]
    if tex.size and (tex.min() < 0 or tex.max() >= len(names)):
        raise DiagnoseError(f"texture labels must be in [0, {len(names)}), got {tex.min()}")
    cols = [np.ones(k)]
    labels = ["a"]
    for t in fitted_tex:
        cols.append(np.where(tex == t, v, 0.0))
        labels.append(f"k:{names[t]}")
    if len(fitted_tex) == 0:
        raise DiagnoseError("no moving estimate on any texture: the speed scale is undefined")
    if k < len(cols) + 1:
        raise DiagnoseError(
            f"{k} estimates are too few for the model's {len(cols)} speed and texture terms"
        )
    dropped: dict[str, str] = {}
    centres: dict[str, float] = {}
    for name in REGRESSORS:
        if name not in regressors:
            dropped[name] = "not available"
            continue
        x = np.asarray(regressors[name], dtype=np.float64)
        if x.shape != v.shape or not np.all(np.isfinite(x)):
            raise DiagnoseError(f"regressor {name!r} must be finite with shape {v.shape}")
        if np.std(x) <= 1e-12 * max(1.0, np.max(np.abs(x))):
            dropped[name] = "constant over the estimates"
            continue
        if k < len(cols) + 1 + MIN_EXTRA_ROWS:
            dropped[name] = f"too few estimates ({k})"
            continue
        centres[name] = float(x.mean())
        cols.append(x - centres[name])
        labels.append(name)
    X = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(X, vh, rcond=None)
    r = vh - X @ coef
    dof = max(k - X.shape[1], 1)
    s2 = float(r @ r) / dof
    try:
        cov = s2 * np.linalg.pinv(X.T @ X)
    except np.linalg.LinAlgError:  # pragma: no cover (pinv does not raise in practice)
        cov = np.full((X.shape[1], X.shape[1]), np.nan)
    c = dict(zip(labels, coef))
    se = {lab: float(math.sqrt(max(cov[i, i], 0.0))) for i, lab in enumerate(labels)}
    g = np.full(len(names), np.nan)
    for t in fitted_tex:
        g[t] = c[f"k:{names[t]}"]
    # the common scale: the textures' mean weighted by their sum v^2; its SE likewise
    wt = w_tex[fitted_tex] / w_tex[fitted_tex].sum()
    b = float(np.sum(wt * g[fitted_tex]))
    ix = [labels.index(f"k:{names[t]}") for t in fitted_tex]
    se["b"] = float(math.sqrt(max(wt @ cov[np.ix_(ix, ix)] @ wt, 0.0)))
    raw = np.array(
        [
            np.sum(vh[tex == t] * v[tex == t]) / w_tex[t] if w_tex[t] > 1e-12 else np.nan
            for t in range(len(names))
        ]
    )
    A = np.stack([np.ones(k), v], axis=1)
    (pa, pb), *_ = np.linalg.lstsq(A, vh, rcond=None)
    return ErrorModel(
        a=float(c["a"]),
        b=b,
        texture_names=names,
        k_tex=tuple(float(x) for x in g),
        k_tex_raw=tuple(float(x) for x in raw),
        n_tex=n_tex,
        slopes={nm: float(c[nm]) for nm in REGRESSORS if nm in c},
        centres=centres,
        se=se,
        n=int(k),
        rest_rms=float(np.sqrt(np.mean(r**2))),
        rest_mean=float(np.mean(r)),
        plain_a=float(pa),
        plain_b=float(pb),
        dropped=dropped,
    )


@dataclass(frozen=True)
class Fusion:
    """What turns a speed sequence into an endpoint: the bias-corrected gyro, the start
    yaw and the span [t0_s, t1_s] (as :func:`odometry.fusion.fuse_speed_gyro` integrates)."""

    gyro_t_s: np.ndarray
    gyro_rad_s: np.ndarray
    gyro_bias_rad_s: float
    yaw0_rad: float
    t0_s: float
    t1_s: float


def endpoint_displacement(t_s, values, fusion: Fusion, hold: str = "zoh") -> np.ndarray:
    """(2,) endpoint displacement (m) of ``values`` (m/s at times ``t_s``) fused with the
    gyro from (0, 0, yaw0) over [t0, t1]: linear in ``values``, so the displacements of
    the terms of a speed error add up to that of the error."""
    from odometry.fusion import fuse_speed_gyro

    tr = fuse_speed_gyro(
        np.asarray(t_s, dtype=np.float64),
        np.asarray(values, dtype=np.float64),
        fusion.gyro_t_s,
        fusion.gyro_rad_s,
        start_pose=(0.0, 0.0, fusion.yaw0_rad),
        gyro_bias_rad_s=fusion.gyro_bias_rad_s,
        speed_hold=hold,
        t_start_s=fusion.t0_s,
        t_end_s=fusion.t1_s,
    )
    return np.array([tr.x_m[-1], tr.y_m[-1]])


def held_integral(t_s, values, t0_s: float, t1_s: float) -> float:
    """Integral over [t0, t1] of ``values`` held from each time to the next (the first value
    before the first time, as the fusion holds speeds): the odometer's distance."""
    t = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(values, dtype=np.float64)
    if t.size == 0:
        return 0.0
    edges = np.concatenate([[t0_s], np.clip(t[1:], t0_s, t1_s), [t1_s]])
    return float(np.sum(x * np.diff(edges)))


def correlation_time_s(x, dt: float, max_lag_s: float = 10.0) -> float:
    """Integral correlation time of a series sampled every ``dt`` s: ``dt (1 + 2 sum rho(l))``
    over the lags before the autocorrelation rho first drops to 0 (at most ``max_lag_s``).
    The integral of such noise over T grows as ``sigma sqrt(tau T)`` (white noise: tau = dt);
    the decoder's windows overlap by 1 s, so its errors at a 30 Hz stride are far from white.
    """
    x = np.asarray(x, dtype=np.float64)
    x = x - x.mean()
    var = float(x @ x)
    if x.size < 3 or var <= 0 or dt <= 0:
        return float(dt)
    n_lag = min(x.size - 1, max(1, int(max_lag_s / dt)))
    acc = 0.0
    for lag in range(1, n_lag + 1):
        rho = float(x[:-lag] @ x[lag:]) / var
        if rho <= 0:
            break
        acc += rho
    return float(dt * (1.0 + 2.0 * acc))


def term_drifts(
    vectors: dict[str, np.ndarray], odometer_m: dict[str, float], length_m: float
) -> dict[str, dict[str, float]]:
    """Per term: ``drift_alone_pct`` = |vector| / L, ``share_pct`` = its component along the
    sum of all vectors / L (the shares add up to |sum| / L), ``odometer_pct`` = its signed
    distance error / L; plus ``total`` (the sum of the vectors) with the same keys."""
    if not length_m > 0:
        raise DiagnoseError(f"the reference path does not move (length {length_m!r} m)")
    total = np.sum([np.asarray(v, dtype=np.float64) for v in vectors.values()], axis=0)
    norm = float(np.hypot(*total))
    u = total / norm if norm > 0 else np.zeros(2)
    out = {}
    for name, vec in vectors.items():
        vec = np.asarray(vec, dtype=np.float64)
        out[name] = {
            "drift_alone_pct": 100.0 * float(np.hypot(*vec)) / length_m,
            "share_pct": 100.0 * float(vec @ u) / length_m,
            "odometer_pct": 100.0 * float(odometer_m.get(name, 0.0)) / length_m,
        }
    out["total"] = {
        "drift_alone_pct": 100.0 * norm / length_m,
        "share_pct": 100.0 * norm / length_m,
        "odometer_pct": 100.0 * float(sum(odometer_m.values())) / length_m,
    }
    return out


def trajectory_budget(
    t_est,
    v_raw,
    target,
    tex,
    regressors,
    model: ErrorModel,
    t_kept,
    v_kept,
    true_t_s,
    true_v,
    fusion: Fusion,
    ref_displacement,
    length_m: float,
    window_model: ErrorModel | None = None,
) -> dict:
    """The budget of one trajectory (module docstring): the terms' endpoint vectors,
    odometer errors and drifts.

    ``t_est``, ``v_raw``, ``target`` (K,): every estimate's time, the decoder's speed and
    its target; ``tex``, ``regressors``: their labels and regressors; ``t_kept``, ``v_kept``:
    what the fusion used (gated, median-filtered); ``true_t_s``, ``true_v``: the true forward
    speed at 1 kHz; ``ref_displacement`` (2,): the reference's endpoint minus its start over
    the fusion's span; ``length_m``: the reference path length over it. With
    ``window_model`` the decoder's error is split by that model as well (``window_model``).
    """
    t_est = np.asarray(t_est, dtype=np.float64)
    v_raw = np.asarray(v_raw, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    f = fusion

    def disp(t, x, hold="zoh"):
        return endpoint_displacement(t, x, f, hold)

    def odo(t, x):
        return held_integral(t, x, f.t0_s, f.t1_s)

    terms = decompose(v_raw, target, tex, regressors, model)
    p_kept = disp(t_kept, v_kept)
    p_raw = disp(t_est, v_raw)
    p_target = disp(t_est, target)
    p_true = disp(true_t_s, true_v, "linear")
    vectors = {name: disp(t_est, terms[name]) for name in DECODER_TERMS}
    odometer = {name: odo(t_est, terms[name]) for name in DECODER_TERMS}
    vectors["pipeline"] = p_kept - p_raw
    odometer["pipeline"] = odo(t_kept, v_kept) - odo(t_est, v_raw)
    vectors["sampling"] = p_target - p_true
    sel = (true_t_s >= f.t0_s) & (true_t_s <= f.t1_s)
    odometer["sampling"] = odo(t_est, target) - float(np.trapezoid(true_v[sel], true_t_s[sel]))
    vectors["heading"] = p_true - np.asarray(ref_displacement, dtype=np.float64)
    odometer["heading"] = 0.0
    rest = terms["rest"]
    dt = float(np.median(np.diff(t_est))) if t_est.size > 1 else 0.0
    tau = correlation_time_s(rest, dt)
    span_s = f.t1_s - f.t0_s
    sig = _rms(rest)
    drifts = term_drifts(vectors, odometer, length_m)
    both = vectors["offset"] + vectors["scale"]
    out = {
        "terms": drifts,
        "speed_bias": {  # a + (b - 1) v, the two rows together
            "drift_alone_pct": 100.0 * float(np.hypot(*both)) / length_m,
            "share_pct": sum(drifts[n]["share_pct"] for n in SPEED_BIAS),
            "odometer_pct": sum(drifts[n]["odometer_pct"] for n in SPEED_BIAS),
        },
        "rest_noise": {
            "rms_m_s": sig,
            "stride_s": dt,
            "correlation_time_s": tau,
            "white_at_stride_pct": 100.0 * sig * math.sqrt(dt * span_s) / length_m,
            "with_correlation_time_pct": 100.0 * sig * math.sqrt(tau * span_s) / length_m,
        },
        "endpoint_error_m": (p_kept - np.asarray(ref_displacement)).tolist(),
        "decoder_error_sum_check_m": float(
            np.hypot(*(sum(vectors[n] for n in DECODER_TERMS) - (p_raw - p_target)))
        ),
    }
    if window_model is not None:
        wt = decompose(v_raw, target, tex, regressors, window_model)
        wv = {name: disp(t_est, wt[name]) for name in DECODER_TERMS}
        wo = {name: odo(t_est, wt[name]) for name in DECODER_TERMS}
        for name in ("pipeline", "sampling", "heading"):
            wv[name], wo[name] = vectors[name], odometer[name]
        out["window_model"] = term_drifts(wv, wo, length_m)
    return out


def mean_budget(budgets: list[dict], key: str = "terms") -> dict[str, dict[str, float]]:
    """Each term's quantities averaged over trajectories (the shares still add up)."""
    names = list(budgets[0][key])
    return {
        n: {q: float(np.mean([b[key][n][q] for b in budgets])) for q in budgets[0][key][n]}
        for n in names
    }


# ============================================================================ tables
def _f(x, fmt=".4f") -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    return format(x, fmt)


def window_table(model: ErrorModel, data: dict) -> list[str]:
    """Markdown lines of part 1: the fitted terms on the test windows."""
    e = data["v_hat"] - data["v"]
    terms = decompose(data["v_hat"], data["v"], data["tex"], data["regressors"], model)
    lines = [
        f"{model.n} test windows; error RMSE {_f(np.sqrt(np.mean(e**2)))} m/s, mean "
        f"{_f(np.mean(e))} m/s. Alone, v_hat = a + b v gives a = {_f(model.plain_a)} m/s, "
        f"b = {_f(model.plain_b)}.",
        "",
        "| term | coefficient ± SE | RMS over the windows (m/s) | mean (m/s) |",
        "|:--|:-:|--:|--:|",
        f"| {TERM_LABELS['offset']} | a = {_f(model.a)} ± {_f(model.se.get('a'))} m/s | "
        f"{_f(_rms(terms['offset']))} | {_f(np.mean(terms['offset']))} |",
        f"| {TERM_LABELS['scale']} | b = {_f(model.b)} ± {_f(model.se.get('b'))} | "
        f"{_f(_rms(terms['scale']))} | {_f(np.mean(terms['scale']))} |",
        f"| {_md(TERM_LABELS['texture'])} | k_tex spread (std over textures) "
        f"{_f(model.k_tex_spread)} | {_f(_rms(terms['texture']))} | "
        f"{_f(np.mean(terms['texture']))} |",
    ]
    for name in REGRESSORS:
        if name in model.slopes:
            coef = f"{_f(model.slopes[name])} ± {_f(model.se.get(name))} ({UNITS[name]})"
        else:
            coef = f"left out: {model.dropped.get(name, '')}"
        lines.append(
            f"| {_md(TERM_LABELS[name])} | {coef} | {_f(_rms(terms[name]))} | "
            f"{_f(np.mean(terms[name]))} |"
        )
    lines.append(
        f"| {_md(TERM_LABELS['rest'])} | | {_f(_rms(terms['rest']))} | "
        f"{_f(np.mean(terms['rest']))} |"
    )
    lines += [
        "",
        "| texture | windows | k_tex (joint fit) ± SE | sum(v_hat v) / sum(v^2) | "
        "constant-speed drift of k_tex alone, abs(k_tex - 1) (%) |",
        "|:--|--:|:-:|:-:|--:|",
    ]
    for nm, n, k, kr in zip(model.texture_names, model.n_tex, model.k_tex, model.k_tex_raw):
        lines.append(
            f"| {nm} | {n} | {_f(k)} ± {_f(model.se.get('k:' + nm))} | {_f(kr)} | "
            f"{_f(100 * abs(k - 1), '.2f')} |"
        )
    return lines


def _md(text: str) -> str:
    """A table cell's text with its bars escaped (``|v|`` would split the cell)."""
    return text.replace("|", "\\|")


def _rms(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def trajectory_table(mean: dict, window_mean: dict | None, measured_pct: float) -> list[str]:
    """Markdown lines of part 2: the terms sorted by the drift each produces alone."""
    order = sorted(TRAJECTORY_TERMS, key=lambda n: -mean[n]["drift_alone_pct"])
    head = "| term | drift alone (% of path) | signed share of the endpoint drift (%) | "
    head += "odometer error (% of path) |"
    sep = "|:--|--:|--:|--:|"
    if window_mean is not None:
        head += " drift alone, test windows' model (%) |"
        sep += "--:|"
    lines = [head, sep]
    for n in order:
        m = mean[n]
        row = (
            f"| {_md(TERM_LABELS[n])} | {_f(m['drift_alone_pct'], '.3f')} | "
            f"{_f(m['share_pct'], '+.3f')} | {_f(m['odometer_pct'], '+.3f')} |"
        )
        if window_mean is not None:
            row += f" {_f(window_mean[n]['drift_alone_pct'], '.3f')} |"
        lines.append(row)
    tot = mean["total"]
    lines.append(
        f"| **sum of the terms** | | **{_f(tot['share_pct'], '.3f')}** | "
        f"{_f(tot['odometer_pct'], '+.3f')} |" + (" |" if window_mean is not None else "")
    )
    lines += [
        "",
        f"Measured endpoint drift (the suite's metric, `odometry.metrics`): "
        f"**{_f(measured_pct, '.3f')} %**; sum of the terms' signed shares "
        f"{_f(tot['share_pct'], '.3f')} %; residual {_f(measured_pct - tot['share_pct'], '+.2e')} "
        "% (the terms add up exactly as vectors; the residual is the metric's interpolation "
        "at the reference timestamps).",
    ]
    return lines


def verdict(mean: dict) -> str:
    """One sentence: which terms make the drift."""
    order = sorted(TRAJECTORY_TERMS, key=lambda n: -mean[n]["drift_alone_pct"])
    total = mean["total"]["drift_alone_pct"]
    top = order[0]
    s = (
        f"The drift ({total:.2f} % of path) is made by **{TERM_LABELS[top]}** "
        f"({mean[top]['drift_alone_pct']:.2f} % alone)"
    )
    nxt = [
        n for n in order[1:3] if mean[n]["drift_alone_pct"] > 0.25 * mean[top]["drift_alone_pct"]
    ]
    if nxt:
        s += ", then " + ", ".join(
            f"{TERM_LABELS[n]} ({mean[n]['drift_alone_pct']:.2f} %)" for n in nxt
        )
    return s + "."


def budget_markdown(result: dict) -> str:
    """budget.md from the result of :func:`run_diagnose` (its budget.json)."""
    p = result["provenance"]
    lines = [
        "# Error budget of the speed estimate",
        "",
        f"- run: `{p['run']}` ({p['decoder_label']}; decoder sha256 {p['decoder_sha256'][:12]}, "
        f"masks sha256 {p['masks_sha256'][:12]}, config hash {p['config_hash']})",
        f"- command: `{p['command']}`",
        f"- machine: {p['machine']}",
        f"- date: {p['date']}",
        "",
    ]
    w = result.get("test_windows")
    lines.append("## 1. The run's held-out test windows")
    lines.append("")
    if w is None:
        lines.append("Not computed: " + result.get("test_windows_skipped", "") + ".")
    else:
        lines.append(
            f"Test split: textures {', '.join(w['textures'])}; trajectories "
            f"{', '.join(w['trajectories'])}; {w['n']} windows ({w['windows_note']}); "
            f"{100 * w['mixed_fraction']:.0f} % of the windows cross a tile of another texture "
            "(labelled by the texture under the sensor over the target's last 0.1 s)."
        )
        lines.append("")
        lines += w["table"]
    lines.append("")
    t = result.get("trajectories")
    lines.append("## 2. Along the odometry suite's trajectories")
    lines.append("")
    if t is None:
        lines.append("Not computed.")
    else:
        lines.append(
            f"{t['n']} trajector{'y' if t['n'] == 1 else 'ies'} ({', '.join(t['ids'])}; "
            f"scale {t['scale']}, "
            f"{t['duration_s']:g} s each after a {t['static_s']:g} s static start, "
            f"signals: {t['signals']}), {t['rate_hz']} Hz estimates; path "
            f"{t['mean_length_m']:.2f} m on average; {100 * t['kept_fraction']:.0f} % of the "
            "estimates kept by the gate. The decoder's error at every stride (before the "
            "gate) is split with the model refitted on these estimates "
            f"(a = {_f(t['model']['a_m_s'])} m/s, b = {_f(t['model']['b'])}; raw error RMSE "
            f"{_f(t['raw_rmse_m_s'])} m/s)"
            + (
                "; the last column applies the test windows' fit instead."
                if t.get("window_model")
                else "."
            )
        )
        lines.append("")
        lines += trajectory_table(t["mean"], t.get("window_model"), t["measured_drift_pct"])
        sb = t["speed_bias"]
        lines += [
            "",
            f"The speed-dependent bias a + (b - 1) v (offset and common scale together) "
            f"alone: {_f(sb['drift_alone_pct'], '.3f')} % of path (signed share "
            f"{_f(sb['share_pct'], '+.3f')} %, odometer {_f(sb['odometer_pct'], '+.3f')} %).",
            "",
            f"The zero-mean rest (r.m.s. {_f(t['rest_noise']['rms_m_s'])} m/s) would drift "
            f"{_f(t['rest_noise']['white_at_stride_pct'], '.3f')} % if it were white at the "
            f"{1000 * t['rest_noise']['stride_s']:.0f} ms stride (sigma sqrt(dt T) / L); its "
            f"correlation time is {t['rest_noise']['correlation_time_s']:.2f} s (the windows "
            f"overlap), for which sigma sqrt(tau T) / L = "
            f"{_f(t['rest_noise']['with_correlation_time_pct'], '.3f')} %.",
            "",
            "**" + verdict(t["mean"]).replace("**", "") + "**",
        ]
    lines += [
        "",
        "Figures: `v_hat_vs_v.png` (v_hat against v with the fitted line), "
        "`texture_scale.png` (k_tex per texture), `drift_terms.png` (drift per term).",
    ]
    return "\n".join(lines) + "\n"


# ============================================================================ figures
def plot_v_hat(panels: list[tuple[str, dict, ErrorModel]], path: Path) -> Path:
    """v_hat against v per panel (test windows, trajectory estimates), by texture, with the
    fitted a + b v and the identity."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.io import save_figure_atomic

    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.4), squeeze=False)
    for ax, (title, d, m) in zip(axes[0], panels):
        v, vh, tex = d["v"], d["v_hat"], d["tex"]
        for t, nm in enumerate(m.texture_names):
            s = tex == t
            if s.any():
                ax.plot(v[s], vh[s], ".", ms=3, alpha=0.5, label=f"{nm} (k {m.k_tex[t]:.3f})")
        lo = float(min(v.min(), vh.min(), -0.05))
        hi = float(max(v.max(), vh.max(), 0.05))
        xs = np.array([lo, hi])
        ax.plot(xs, xs, "k--", lw=0.8, label="v_hat = v")
        ax.plot(xs, m.a + m.b * xs, "r-", lw=1.2, label=f"a + b v: a {m.a:+.4f}, b {m.b:.3f}")
        ax.set_xlabel("true speed v (m/s)")
        ax.set_ylabel("decoded v_hat (m/s)")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure_atomic(fig, path, dpi=110)


def plot_texture_scale(models: list[tuple[str, ErrorModel]], path: Path) -> Path:
    """k_tex per texture (joint fit, ± SE) and the raw sum(v_hat v)/sum(v^2), per model,
    with each model's common scale b."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.io import save_figure_atomic

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    width = 0.6 / len(models)
    for j, (label, m) in enumerate(models):
        x = np.arange(len(m.texture_names)) + (j - (len(models) - 1) / 2) * width
        se = np.array([m.se.get("k:" + n, np.nan) for n in m.texture_names])
        ax.errorbar(x, m.k_tex, yerr=se, fmt="o", color=f"C{j}", capsize=3, label=f"{label}")
        ax.plot(x, m.k_tex_raw, "x", color=f"C{j}", ms=7)
        ax.axhline(m.b, color=f"C{j}", ls=":", lw=1, label=f"b ({label}) = {m.b:.3f}")
    ax.plot([], [], "kx", label="sum(v_hat v) / sum(v²)")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(np.arange(len(models[0][1].texture_names)))
    ax.set_xticklabels(models[0][1].texture_names)
    ax.set_xlim(-0.6, len(models[0][1].texture_names) - 0.4)
    ax.set_ylabel("scale k_tex (± SE)")
    ax.set_title("per-texture scale of the decoded speed (1: exact)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure_atomic(fig, path, dpi=110)


def plot_drift_terms(mean: dict, measured_pct: float, path: Path) -> Path:
    """Horizontal bars: each term's drift alone, sorted; the measured drift as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.io import save_figure_atomic

    order = sorted(TRAJECTORY_TERMS, key=lambda n: mean[n]["drift_alone_pct"])
    fig, ax = plt.subplots(figsize=(7, 4.2))
    y = np.arange(len(order))
    ax.barh(
        y,
        [mean[n]["drift_alone_pct"] for n in order],
        color="tab:blue",
        alpha=0.7,
        label="drift alone",
    )
    ax.plot([mean[n]["share_pct"] for n in order], y, "k|", ms=10, label="signed share")
    top = max(mean[n]["drift_alone_pct"] for n in order) or 1.0
    for yi, n in zip(y, order):
        ax.text(
            mean[n]["drift_alone_pct"] + 0.01 * top,
            yi,
            f"{mean[n]['drift_alone_pct']:.3g}",
            va="center",
            fontsize=7,
        )
    ax.axvline(measured_pct, color="r", lw=1.2, label=f"measured drift {measured_pct:.2f} %")
    ax.axvline(0, color="k", lw=0.6)
    ax.set_yticks(y)
    ax.set_yticklabels([TERM_LABELS[n] for n in order], fontsize=8)
    ax.set_xlabel("endpoint drift, % of path length")
    ax.set_title("drift per term (mean over trajectories)", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return save_figure_atomic(fig, path, dpi=110)


# ===================================================================== data (simulation)
def test_window_data(run, n_windows: int | None = None, progress: bool = True) -> dict:
    """The run's held-out test windows decoded: ``v_hat``, ``v`` (targets), ``tex`` labels,
    ``regressors``, the textures' and trajectories' names, and how the windows relate to the
    run's own (``n_windows`` None: exactly the run's, with its evaluation's noise draws;
    else that many from the same split).

    ``run`` is a :class:`mvio.evaluation.ResolvedRun` of a trained run folder.
    """
    import torch

    from codesign import data as D
    from codesign.splits import make_split_data
    from common.io import derive_seed
    from optics.sampling import sensor_origin_world

    cfg = run.decoder.config.resolved()
    own = cfg.data.n_test_windows
    if n_windows is not None:
        cfg = cfg.with_section("data", n_test_windows=int(n_windows))
    trajs, names = D.load_trajectories(cfg)
    ds = D.build_dataset(cfg, trajs=(trajs, names), splits=("test",))
    w = ds.windows["test"]
    sd = make_split_data(w, run.mask, cfg, desc="prepare test", progress=progress)
    g = torch.Generator().manual_seed(derive_seed(cfg.seed, 0, "eval"))
    xs = []
    for i0 in range(0, len(sd), 64):  # the batches and draws of codesign.splits.evaluate
        idx = torch.arange(i0, min(len(sd), i0 + 64))
        xs.append(D.to_windows(sd.source(idx), cfg.electronics, generator=g).numpy())
    v_hat, logvar = run.decoder.predict(np.concatenate(xs))
    T = cfg.data.window_samples
    span = cfg.data.target_span_samples
    poses = w.poses.numpy()
    speed = w.speed.numpy()
    clearance = poses[..., 4].copy()
    for j, (ti, s0) in enumerate(zip(w.traj, w.start)):
        tr = trajs[int(ti)]
        if "ground_m" in tr.extra:
            clearance[j] -= tr.extra["ground_m"][int(s0) : int(s0) + T]
    att = None if w.attitude is None else w.attitude.numpy().reshape(-1, 2)
    end = np.arange(1, len(w) + 1) * T - 1
    target, regs = series_regressors(
        speed.reshape(-1),
        poses[..., 3].reshape(-1),
        clearance.reshape(-1),
        att,
        end,
        window=T,
        span=span,
        h_nom_m=cfg.geometry.h_nom_m,
    )
    tex_names = [t.name for t in D.texture_split(cfg, D.load_textures(cfg)).test]
    labels = np.empty(len(w), dtype=np.int64)
    mixed = 0
    for j, ground in enumerate(w.grounds):
        if [t.name for t in ground.textures] != tex_names:  # make_windows' mosaics: the split's
            raise DiagnoseError(f"window {j}'s ground is not a mosaic of the test textures")
        xy = sensor_origin_world(torch.from_numpy(poses[j : j + 1]), cfg.geometry)[0].numpy()
        k = ground.texture_index(xy[:, 0], xy[:, 1])
        labels[j] = np.bincount(k[-span:]).argmax()
        mixed += int(np.unique(k).size > 1)
    return {
        "v_hat": np.asarray(v_hat, dtype=np.float64),
        "logvar": np.asarray(logvar, dtype=np.float64),
        "v": w.target.numpy().astype(np.float64),
        "target_check": target,
        "tex": labels,
        "regressors": regs,
        "textures": tex_names,
        "trajectories": ds.split["trajectories"]["test"],
        "mixed_fraction": mixed / max(len(w), 1),
        "own_windows": n_windows is None or int(n_windows) == own,
        "n_own": own,
        "h_nom_m": cfg.geometry.h_nom_m,
    }


def trajectory_data(spec, cfg, run, rate_hz: int, signal_source=None) -> dict:
    """One trajectory of the evaluation suite, as :func:`mvio.evaluation.evaluate_trajectory`
    simulates it: the decoder's speed at every ``rate_hz`` stride with its target, labels and
    regressors, the gated speed the fusion used, the gyro, the reference and the suite's own
    endpoint drift of that run."""
    from dataclasses import replace as dc_replace

    import torch

    from codesign.data import forward_speed
    from codesign.synth import chassis_attitude
    from odometry.fusion import estimate_gyro_bias, pose_at, simulate_gyro
    from odometry.metrics import evaluate_pair, on_reference, path_length
    from odometry.pipeline import decode_signals, odometry_from_decoded
    from odometry.signal_proc import TARGET_SPAN_S, estimate_times
    from optics.sampling import sensor_origin_world

    from . import evaluation as ev

    geo = run.geometry
    traj = ev.make_trajectory(spec, cfg, geo.h_nom_m, geo.mount_offset_m)
    ref = traj.resample(100.0)
    ground = ev.heldout_ground(spec.seed, cfg.mosaic_tile_m, run.test_textures)
    if signal_source is not None:
        det = signal_source(traj, spec.scenario, run.mask, geo, spec.seed)
    elif cfg.signals == "toy":
        det = ev.toy_signals(traj, spec.scenario, run.mask, geo, spec.seed)
    else:
        terrain = ev.trajectory_terrain(spec, cfg, geo.h_nom_m)
        det = ev.simulator_signals(traj, spec.scenario, run.mask, geo, spec.seed, ground, terrain)
    pre = dc_replace(cfg.preprocess, mains_hz=spec.scenario.mains_hz)
    dec = decode_signals(traj.t_s, det, run.decoder, pre, (rate_hz,), cfg.batch)
    gt, gw = simulate_gyro(traj, spec.scenario.gyro, seed=spec.seed + 1)
    bias = estimate_gyro_bias(gt, gw, static_duration_s=spec.scenario.static_s - 0.1)
    start = pose_at(traj, traj.t_s[0])
    res = odometry_from_decoded(dec, rate_hz, cfg.gate, gt, gw, bias, start_pose=start)
    suite_metrics = evaluate_pair(res.poses, ref)
    # the estimates on the trajectory's 1 kHz samples
    sel = dec.at_rate(rate_hz)
    end_dec = dec.end_idx[sel]
    fs = 1.0 / float(np.median(np.diff(traj.t_s)))
    end = np.rint((dec.t_s[end_dec] - traj.t_s[0]) * fs).astype(np.int64)
    if np.max(np.abs(traj.t_s[end] - dec.t_s[end_dec])) > 0.5 / fs:
        raise DiagnoseError("the decoder's samples are not the trajectory's (rate mismatch)")
    t_est = estimate_times(dec.t_s, end_dec)
    v_true = forward_speed(traj)
    h = traj.h_m - traj.extra["ground_m"] if "ground_m" in traj.extra else traj.h_m
    window = int(dec.window_samples)
    span = int(round(TARGET_SPAN_S * fs))
    target, regs = series_regressors(
        v_true,
        traj.yaw_rad,
        h,
        chassis_attitude(traj),
        end,
        window=window,
        span=span,
        h_nom_m=geo.h_nom_m,
        fs_hz=fs,
    )
    poses = torch.from_numpy(traj.poses[None])
    xy = sensor_origin_world(poses, geo)[0].numpy()
    lab = ground.texture_index(xy[:, 0], xy[:, 1])
    tex = span_majority(lab, end, span, len(ground.textures))
    # the span the metric compares: the reference timestamps the estimate covers
    est_ref, ref_on = on_reference(res.poses, ref)
    t0, t1 = float(res.poses.t_s[0]), float(ref_on.t_s[-1])
    p_ref0 = np.array(pose_at(traj, t0)[:2])
    p_ref1 = np.array([ref_on.x_m[-1], ref_on.y_m[-1]])
    kept = res.kept
    return {
        "id": spec.ident,
        "environment": spec.scenario.environment,
        "t_est": t_est,
        "v_raw": dec.speed_m_s[sel],
        "target": target,
        "tex": tex,
        "regressors": regs,
        "t_kept": res.times_s[kept],
        "v_kept": res.speed_filtered_m_s[kept],
        "kept_fraction": res.kept_fraction,
        "true_t_s": traj.t_s,
        "true_v": v_true,
        "fusion": Fusion(gt, gw, float(bias), float(start[2]), t0, t1),
        "start_xy": np.array(start[:2]),
        "ref_displacement": p_ref1 - p_ref0,
        "length_m": path_length(ref_on),
        "suite_drift_pct": float(suite_metrics["drift_percent"]),
        "texture_names": [t.name for t in ground.textures],
        "end_est_xy": np.array([est_ref.x_m[-1], est_ref.y_m[-1]]),
    }


# ============================================================================== run
def _config_hash(run) -> str:
    cfg = getattr(run.decoder, "config", None)
    if cfg is None:
        return "n/a (analytical decoder)"
    return hashlib.sha256(cfg.identity().encode()).hexdigest()[:12]


def provenance(run, command: str) -> dict:
    """Run, hashes, command, machine and date of a budget."""
    import torch

    from codesign.host import machine_description

    return {
        "run": run.name,
        "decoder_label": run.decoder_label,
        "decoder_sha256": run.decoder_sha256,
        "masks_sha256": run.masks_sha256,
        "config_hash": _config_hash(run),
        "command": command,
        "machine": machine_description(torch.device("cpu")),
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
    }


@dataclass(frozen=True)
class DiagnoseSettings:
    """What ``mvio diagnose`` computes.

    Attributes:
        scale: the evaluation suite's preset (:data:`mvio.evaluation.SCALES`).
        scenarios: environments of the suite to drive (``indoor``, ``outdoor``).
        rate_hz: update rate of the estimates (one of 1000, 100, 30, 15).
        test_windows: windows of the run's test split (None: the run's own).
        duration_s, seed, max_sigma_m_s, median_kernel, signals: as ``mvio evaluate``'s
            (None: the preset's).
    """

    scale: str = "tiny"
    scenarios: tuple[str, ...] = ("indoor", "outdoor")
    rate_hz: int = 30
    test_windows: int | None = None
    duration_s: float | None = None
    seed: int = 0
    max_sigma_m_s: float | None = None
    median_kernel: int | None = None
    signals: str = "simulator"

    def eval_config(self):
        from .evaluation import SCALES, EvalConfig

        bad = [s for s in self.scenarios if s not in ("indoor", "outdoor")]
        if bad or not self.scenarios:
            raise DiagnoseError(f"scenarios must be among indoor, outdoor; got {self.scenarios}")
        pre = SCALES.get(self.scale)
        if pre is None:
            raise DiagnoseError(f"scale must be one of {sorted(SCALES)}, got {self.scale!r}")
        return EvalConfig.from_scale(
            self.scale,
            max_sigma_m_s=self.max_sigma_m_s,
            median_kernel=self.median_kernel,
            n_indoor=pre["n_indoor"] if "indoor" in self.scenarios else 0,
            n_outdoor=pre["n_outdoor"] if "outdoor" in self.scenarios else 0,
            duration_s=self.duration_s,
            rates=(self.rate_hz,),
            flow_resolutions=(),
            n_flow=0,
            seed=self.seed,
            signals=self.signals,
        )


def _pooled(datas: list[dict]) -> dict:
    return {
        "v_hat": np.concatenate([d["v_raw"] for d in datas]),
        "v": np.concatenate([d["target"] for d in datas]),
        "tex": np.concatenate([d["tex"] for d in datas]),
        "regressors": {n: np.concatenate([d["regressors"][n] for d in datas]) for n in REGRESSORS},
    }


@locks_output_dir("out_dir")
def run_diagnose(
    run,
    out_dir: str | Path,
    settings: DiagnoseSettings | None = None,
    command: str = "",
    progress: bool = True,
    signal_source=None,
) -> dict:
    """The error budget of ``run`` (a :class:`mvio.evaluation.ResolvedRun`) into
    ``out_dir``: budget.md, budget.json and the three figures (each written atomically).
    Returns budget.json's content."""
    from tqdm import tqdm

    from .evaluation import suite

    s = settings or DiagnoseSettings()
    cfg = s.eval_config()
    out = Path(out_dir)
    result: dict = {"provenance": provenance(run, command), "settings": _settings_dict(s)}
    # --- 1. the run's test windows
    wmodel = wdata = None
    if getattr(run.decoder, "config", None) is None:
        result["test_windows"] = None
        result["test_windows_skipped"] = (
            f"{run.decoder_label} has no training run, hence no held-out test split"
        )
    else:
        wdata = test_window_data(run, s.test_windows, progress=progress)
        wmodel = fit_error_model(
            wdata["v_hat"], wdata["v"], wdata["tex"], wdata["regressors"], wdata["textures"]
        )
        note = (
            f"the run's own {wdata['n_own']}, with its evaluation's noise draws"
            if wdata["own_windows"]
            else f"drawn from the same split; the run's own evaluation has {wdata['n_own']}"
        )
        result["test_windows"] = {
            "n": wmodel.n,
            "textures": wdata["textures"],
            "trajectories": wdata["trajectories"],
            "windows_note": note,
            "mixed_fraction": wdata["mixed_fraction"],
            "rmse_m_s": _rms(wdata["v_hat"] - wdata["v"]),
            "model": wmodel.to_dict(),
            "table": window_table(wmodel, wdata),
        }
    # --- 2. the suite's trajectories
    specs = suite(cfg)
    datas = []
    bar = tqdm(specs, desc="diagnose", unit="traj", disable=not progress, dynamic_ncols=True)
    for spec in bar:
        datas.append(trajectory_data(spec, cfg, run, s.rate_hz, signal_source))
    bar.close()
    names = datas[0]["texture_names"]
    pooled = _pooled(datas)
    tmodel = fit_error_model(
        pooled["v_hat"], pooled["v"], pooled["tex"], pooled["regressors"], names
    )
    if wmodel is not None and list(wmodel.texture_names) != list(names):
        wmodel_traj = None  # the suite's ground is not the run's test textures
    else:
        wmodel_traj = wmodel
    budgets = []
    for d in datas:
        b = trajectory_budget(
            d["t_est"],
            d["v_raw"],
            d["target"],
            d["tex"],
            d["regressors"],
            tmodel,
            d["t_kept"],
            d["v_kept"],
            d["true_t_s"],
            d["true_v"],
            d["fusion"],
            d["ref_displacement"],
            d["length_m"],
            window_model=wmodel_traj,
        )
        b.update(
            id=d["id"],
            environment=d["environment"],
            length_m=d["length_m"],
            measured_drift_pct=d["suite_drift_pct"],
            kept_fraction=d["kept_fraction"],
        )
        budgets.append(b)
    mean = mean_budget(budgets)
    noise = {
        k: float(np.mean([b["rest_noise"][k] for b in budgets])) for k in budgets[0]["rest_noise"]
    }
    result["trajectories"] = {
        "n": len(datas),
        "ids": [d["id"] for d in datas],
        "scale": s.scale,
        "duration_s": cfg.duration_s,
        "static_s": float(specs[0].scenario.static_s),
        "signals": cfg.signals,
        "rate_hz": s.rate_hz,
        "mean_length_m": float(np.mean([d["length_m"] for d in datas])),
        "kept_fraction": float(np.mean([d["kept_fraction"] for d in datas])),
        "raw_rmse_m_s": _rms(pooled["v_hat"] - pooled["v"]),
        "model": tmodel.to_dict(),
        "mean": mean,
        "window_model": mean_budget(budgets, "window_model") if wmodel_traj else None,
        "measured_drift_pct": float(np.mean([b["measured_drift_pct"] for b in budgets])),
        "rest_noise": noise,
        "speed_bias": {
            k: float(np.mean([b["speed_bias"][k] for b in budgets]))
            for k in budgets[0]["speed_bias"]
        },
        "per_trajectory": budgets,
        "verdict": verdict(mean),
    }
    # --- figures, then the tables
    panels = []
    if wmodel is not None:
        panels.append(("held-out test windows", wdata, wmodel))
    panels.append((f"suite trajectories, every {s.rate_hz} Hz estimate", pooled, tmodel))
    plot_v_hat(panels, out / "v_hat_vs_v.png")
    models = [("trajectory estimates", tmodel)]
    if wmodel is not None and list(wmodel.texture_names) == list(names):
        models.insert(0, ("test windows", wmodel))
    elif wmodel is not None:
        models = [("test windows", wmodel)]
    plot_texture_scale(models, out / "texture_scale.png")
    plot_drift_terms(mean, result["trajectories"]["measured_drift_pct"], out / "drift_terms.png")
    atomic_write_text(out / "budget.json", json.dumps(result, indent=1, default=_json_default))
    atomic_write_text(out / "budget.md", budget_markdown(result))
    return result


def _settings_dict(s: DiagnoseSettings) -> dict:
    return asdict(s)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


__all__ = [
    "DiagnoseError",
    "DiagnoseSettings",
    "ErrorModel",
    "Fusion",
    "budget_markdown",
    "decompose",
    "endpoint_displacement",
    "fit_error_model",
    "held_integral",
    "run_diagnose",
    "series_regressors",
    "span_majority",
    "term_drifts",
    "trajectory_budget",
]
