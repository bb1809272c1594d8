"""Pure-NumPy reference of the streaming decoder's update: the loop C firmware would run.

No torch here. The constants are a dict of float32 arrays (``StreamingDecoder.weights()``,
or ``quantized`` of it) and a :class:`StreamConstants`; ``step`` is one update, written the
way a C loop would be (matrix-vector products, the GRU gates, the head), vectorised only
over independent streams (the leading axis). The equations are in ``codesign.streaming``.

int8 weights: ``quantize_per_channel`` is the project's one scheme (symmetric, one scale per
output row, zero point 0, q in [-127, 127]); ``codesign.onnx_export.quantize_onnx`` calls it
for the int8 ONNX graph, and ``quantized`` for this reference, so both hold the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MATRICES = ("w_ih", "w_hh", "w1", "w2")  # (out, in) matrices; the rest are biases
PHASOR_EPS = 1e-4
POWER_EPS = 1e-6
LOG_POWER_GAIN = 0.1


@dataclass(frozen=True)
class StreamConstants:
    """Scalars of the update.

    Attributes:
        frontend: ``quadrature_bank``, ``quadrature`` or ``raw``.
        hidden: GRU units.
        input_scale: volts -> normalised input, 1/V.
        speed_scale: normalised output -> m/s.
        dc_alpha: DC tracker coefficient a = 1 - exp(-1 / (tau rate)), in (0, 1).
        bank_alphas: ((2 L + 1) K,) coefficients of the bank's leaky sums (per lag Re P,
            Im P; then E; empty without a bank).
        bank_lags: the bank's product lags l (z_t conj(z_{t-l})), samples, the first 1.
    """

    frontend: str
    hidden: int
    input_scale: float
    speed_scale: float
    dc_alpha: float
    bank_alphas: tuple[float, ...] = ()
    bank_lags: tuple[int, ...] = (1,)

    @property
    def n_history(self) -> int:
        """Past samples of z in the state (the largest lag)."""
        return self.bank_lags[-1] if self.frontend == "quadrature_bank" else 1

    @property
    def state_size(self) -> int:
        return 2 + 2 * self.n_history + len(self.bank_alphas) + self.hidden


def quantize_per_channel(w: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric per-channel int8: (q int8 like w, scale float32 (w.shape[axis],)) with
    w ~ q * scale along ``axis``; scale = max |w| / 127 per channel (1 for an all-zero one)."""
    w = np.asarray(w, dtype=np.float32)
    red = tuple(i for i in range(w.ndim) if i != axis % w.ndim)
    amax = np.max(np.abs(w), axis=red)
    scale = np.where(amax > 0, amax / 127.0, 1.0).astype(np.float32)
    shape = [1] * w.ndim
    shape[axis] = -1
    q = np.clip(np.rint(w / scale.reshape(shape)), -127, 127).astype(np.int8)
    return q, scale


def quantized(weights: dict) -> dict:
    """The weights with every matrix replaced by its int8 dequantised value (float32)."""
    out = dict(weights)
    for k in MATRICES:
        q, s = quantize_per_channel(weights[k], axis=0)
        out[k] = q.astype(np.float32) * s[:, None]
    return out


def _sigmoid(v: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-v))


def step(
    w: dict, c: StreamConstants, x: np.ndarray, state: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One update of B streams: x (B, 2) volts, state (B, state_size) -> (speed (B,) m/s,
    logvar (B,), new state)."""
    f32 = np.float32
    x = np.asarray(x, f32) * f32(c.input_scale)
    state = np.asarray(state, f32)
    a = f32(c.dc_alpha)
    m = state[:, 0:2] + a * (x - state[:, 0:2])
    z = x - m
    nh, nb = c.n_history, len(c.bank_alphas)
    hist = state[:, 2 : 2 + 2 * nh]  # z_{t-1}, z_{t-2}, .. (a ring buffer in firmware)
    bank = state[:, 2 + 2 * nh : 2 + 2 * nh + nb]
    if c.frontend == "quadrature_bank":
        L = len(c.bank_lags)
        K = nb // (2 * L + 1)
        cz, sz = z[:, 0], z[:, 1]
        prods = []
        for lag in c.bank_lags:  # p_l = z_t conj(z_{t-l})
            cp, sp = hist[:, 2 * lag - 2], hist[:, 2 * lag - 1]
            prods += [cz * cp + sz * sp, sz * cp - cz * sp]
        prods.append(cz * cz + sz * sz)
        target = np.stack([q for q in prods for _ in range(K)], axis=1)
        bank = bank + np.asarray(c.bank_alphas, f32) * (target - bank)
        e = bank[:, 2 * K * L :]
        logp = f32(LOG_POWER_GAIN) * np.log(e + f32(POWER_EPS))
        parts = [z]
        for j in range(L):
            re, im = bank[:, 2 * K * j : 2 * K * j + K], bank[:, 2 * K * j + K : 2 * K * (j + 1)]
            mag = np.sqrt(re * re + im * im + f32(PHASOR_EPS) ** 2)
            coh = mag / (e + f32(PHASOR_EPS))
            parts += [
                re / mag,
                im / mag,
                coh,
                logp if j == 0 else f32(LOG_POWER_GAIN) * np.log(coh),
            ]
        u = np.concatenate(parts, axis=1)
    elif c.frontend == "quadrature":
        cz, sz = z[:, 0], z[:, 1]
        cp, sp = hist[:, 0], hist[:, 1]
        p, pp = cz * cz + sz * sz, cp * cp + sp * sp
        norm = np.sqrt(p * pp + f32(PHASOR_EPS) ** 2)
        re = (cz * cp + sz * sp) / norm
        im = (sz * cp - cz * sp) / norm
        logp = f32(LOG_POWER_GAIN) * np.log(p + f32(POWER_EPS))
        u = np.stack([cz, sz, re, im, logp], axis=1)
    else:
        u = z
    v = (u - w["feature_shift"]) * w["feature_gain"]
    h = state[:, 2 + 2 * nh + nb :]
    H = c.hidden
    gi = v @ w["w_ih"].T + w["b_ih"]
    gh = h @ w["w_hh"].T + w["b_hh"]
    r = _sigmoid(gi[:, :H] + gh[:, :H])
    zg = _sigmoid(gi[:, H : 2 * H] + gh[:, H : 2 * H])
    n = np.tanh(gi[:, 2 * H :] + r * gh[:, 2 * H :])
    h = (f32(1.0) - zg) * n + zg * h
    hv = np.concatenate([h, v], axis=1)  # the features skip the GRU into the head
    y = np.maximum(hv @ w["w1"].T + w["b1"], f32(0.0)) @ w["w2"].T + w["b2"]
    speed = y[:, 0] * f32(c.speed_scale)
    logvar = y[:, 1] + f32(2.0 * math.log(c.speed_scale))
    hist = np.concatenate([z, hist[:, : 2 * (nh - 1)]], axis=1)
    return speed, logvar, np.concatenate([m, hist, bank, h], axis=1).astype(f32)


def run(w: dict, c: StreamConstants, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(speed (B, T), logvar (B, T)) of signals x (B, 2, T) in volts, each stream from zero
    state, one ``step`` per sample."""
    x = np.asarray(x, np.float32)
    if x.ndim != 3 or x.shape[1] != 2:
        raise ValueError(f"signals must be (B, 2, T), got {x.shape}")
    B, _, T = x.shape
    state = np.zeros((B, c.state_size), np.float32)
    sp = np.empty((B, T), np.float32)
    lv = np.empty((B, T), np.float32)
    for t in range(T):
        sp[:, t], lv[:, t], state = step(w, c, x[:, :, t], state)
    return sp, lv
