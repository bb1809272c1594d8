"""The causal streaming speed decoder (issue 16): one update per 1 kHz sample, state carried.

The paper's TCN recomputes a whole 1 s window per update (non-causal, GroupNorm over time,
attention pooling over the window). This decoder is causal: its update for sample t reads
only (s_cos[t], s_sin[t]) and a small state, so firmware runs it as the samples arrive.

Update for sample t, x_t = input_scale (s_cos[t], s_sin[t]) (volts -> order one):

    m_t = m_{t-1} + a (x_t - m_{t-1}),  a = 1 - exp(-1 / (tau rate))   one-pole DC tracker
    z_t = x_t - m_t                                                     (high-passed pair)
    front end "quadrature" (the per-sample phase step of optics.quadrature):
        q_t = z_t conj(z_{t-1}) / sqrt(|z_t|^2 |z_{t-1}|^2 + eps^2)   unit phasor of the phase
        u_t = [z_t, Re q_t, Im q_t, 0.1 log(|z_t|^2 + eps_p)]          step, plus log power
    front end "quadrature_bank" (the analytical decoder's Kay sum, made causal at K horizons,
    at the lags l of ``bank_lags``, l_1 = 1):
        p_l,t = z_t conj(z_{t-l}),  e_t = |z_t|^2
        P_lk,t = P_lk,t-1 + a_k (p_l,t - P_lk,t-1),  E_k,t likewise (a_k from tau_k, K = 3)
        u_t = [z_t, per k: Re P_1k / |P_1k|, Im P_1k / |P_1k|, c_1k = |P_1k| / E_k, 0.1 log E_k,
               per further lag l, per k: Re P_lk / |P_lk|, Im P_lk / |P_lk|, c_lk, 0.1 log c_lk]
        (the coherence at lag l is the envelope's correlation over l samples: the texture
        takes sigma_g / v to cross the mask's Gaussian envelope, so -log c_l grows as
        (v l)^2 whatever the texture's carrier frequency, a second speed cue beside the phase)
    front end "raw": u_t = z_t
    v_t = (u_t - shift) * gain          per-feature standardisation, fixed at the start of
                                        training from the first training windows
    h_t = GRU(v_t, h_{t-1})                                             (PyTorch's gate order)
    (y0, y1) = W2 relu(W1 [h_t, v_t] + b1) + b2                     (the features skip the GRU)
    speed = speed_scale y0 (m/s),  logvar = y1 + 2 log speed_scale (log (m/s)^2)

State (B, S): [m (2), z_{t-1} .. z_{t-L} (2 L, L the largest lag), (bank: per lag Re P (K),
Im P (K); then E (K)), h (hidden)], zeros
at the start of a window or a stream. Training runs the same recurrence over a 1000-sample
window (the DC tracker and the bank as exact blocked linear recurrences, the GRU through
``nn.GRU``) and takes the output at the window's last sample, which is what the TCN's
target (mean speed over the last 0.1 s) is compared with; with ``supervise_every_s`` > 0
also at earlier samples (``forward(x, ends)``), each against the mean speed over the span
ending there. ``step`` is the single update
(what the ONNX graph holds); tests check that running ``step`` sample by sample equals
``run`` over the window.

Training windows are zero-mean (as for the TCN); the DC tracker removes a stream's offset,
so ``stream`` on raw signals reaches the windowed behaviour once the offset has decayed
(time constant ``highpass_tau_s``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

# eps in input-scaled units (RMS ~ 1; below it the phasor fades to zero); the log power
# (about -14 .. 2) times LOG_POWER_GAIN is of order one for the GRU
from .stream_ref import LOG_POWER_GAIN, PHASOR_EPS, POWER_EPS, StreamConstants

FRONTENDS = ("quadrature_bank", "quadrature", "raw")


@dataclass(frozen=True)
class StreamingSettings:
    """Architecture of the streaming decoder (``[streaming]`` table of a config).

    Attributes:
        frontend: ``quadrature_bank`` (z and, at each of ``bank_taus_s``, the direction,
            coherence and power of the smoothed phase-step product; 2 + 4 K inputs),
            ``quadrature`` (z, the per-sample unit phase-step phasor, log power; 5 inputs)
            or ``raw`` (the high-passed pair only; 2 inputs).
        bank_taus_s: time constants of the bank's leaky sums, s, each in [1e-3, 10].
        bank_lags: lags l of the bank's products z_t conj(z_{t-l}), samples: ascending, the
            first 1 (the phase step), each <= 256. Each further lag adds the direction,
            coherence and log coherence at every time constant (4 K inputs) and keeps the
            last l samples of z in the state. (1,): the phase step only.
        hidden: GRU units, 4..256. 64 gives ~16 K MAC and ~16 KiB int8 weights per update.
        head_hidden: units of the head's hidden layer, 2..256.
        highpass_tau_s: time constant of the DC tracker, s, in [0.01, 10] (cut-off
            1 / (2 pi tau): 0.8 Hz at 0.2 s, i.e. 13 mm/s at the robot's 60 cycles/m).
        rate_hz: sample rate of the update, Hz (the decoder rate, 1 kHz).
        supervise_every_s: training only. 0 (default): the loss is taken at the window's
            last sample, as the TCN's. > 0: also every ``supervise_every_s`` before it, back
            to ``supervise_from_s`` after the window's start, each against the mean speed
            over the span ending there (the same windows, more targets per window), equally
            weighted. In (0, 10] s.
        supervise_from_s: the first supervised sample's time after the window's start, s, in
            [0, 10] (a burn-in for the DC tracker, the bank and the GRU state).
        lr: Adam learning rate of the streaming decoder's weights, >= 0 (0: ``[train] lr``,
            the TCN's).
        mask_lr: Adam learning rate of the masks when they are trained with this decoder,
            >= 0 (0: ``[train] mask_lr``, the TCN's).
    """

    frontend: str = "quadrature_bank"
    bank_taus_s: tuple[float, ...] = (0.01, 0.03, 0.1)
    bank_lags: tuple[int, ...] = (1,)
    hidden: int = 64
    head_hidden: int = 32
    highpass_tau_s: float = 0.2
    rate_hz: float = 1000.0
    supervise_every_s: float = 0.0
    supervise_from_s: float = 0.3
    lr: float = 0.0
    mask_lr: float = 0.0

    def __post_init__(self) -> None:
        if self.frontend not in FRONTENDS:
            raise ValueError(
                f"streaming frontend must be one of {FRONTENDS}, got {self.frontend!r}"
            )
        if not 1 <= len(self.bank_taus_s) <= 8 or not all(
            1e-3 <= t <= 10.0 for t in self.bank_taus_s
        ):
            raise ValueError(
                f"streaming bank_taus_s must be 1..8 time constants in [1e-3, 10] s, got "
                f"{self.bank_taus_s!r}"
            )
        object.__setattr__(self, "bank_taus_s", tuple(float(t) for t in self.bank_taus_s))
        lags = tuple(self.bank_lags)
        if (
            not 1 <= len(lags) <= 8
            or lags[0] != 1
            or any(not isinstance(v, int) or isinstance(v, bool) for v in lags)
            or any(b <= a for a, b in zip(lags, lags[1:]))
            or lags[-1] > 256
        ):
            raise ValueError(
                "streaming bank_lags must be 1..8 ascending integer lags starting at 1, each "
                f"<= 256 samples, got {self.bank_lags!r}"
            )
        object.__setattr__(self, "bank_lags", lags)
        if not 4 <= self.hidden <= 256:
            raise ValueError(f"streaming hidden must be in [4, 256], got {self.hidden!r}")
        if not 2 <= self.head_hidden <= 256:
            raise ValueError(f"streaming head_hidden must be in [2, 256], got {self.head_hidden!r}")
        if not 0.01 <= self.highpass_tau_s <= 10.0:
            raise ValueError(
                f"streaming highpass_tau_s must be in [0.01, 10] s, got {self.highpass_tau_s!r}"
            )
        if not 1.0 <= self.rate_hz <= 1e6:
            raise ValueError(f"streaming rate_hz must be in [1, 1e6], got {self.rate_hz!r}")
        if not (self.supervise_every_s == 0 or 0 < self.supervise_every_s <= 10.0):
            raise ValueError(
                "streaming supervise_every_s must be 0 (last sample only) or in (0, 10] s, got "
                f"{self.supervise_every_s!r}"
            )
        if not 0 <= self.supervise_from_s <= 10.0:
            raise ValueError(
                f"streaming supervise_from_s must be in [0, 10] s, got {self.supervise_from_s!r}"
            )
        if not (self.lr >= 0 and math.isfinite(self.lr)):
            raise ValueError(f"streaming lr must be >= 0 (0: [train] lr), got {self.lr!r}")
        if not (self.mask_lr >= 0 and math.isfinite(self.mask_lr)):
            raise ValueError(
                f"streaming mask_lr must be >= 0 (0: [train] mask_lr), got {self.mask_lr!r}"
            )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["bank_taus_s"] = list(self.bank_taus_s)
        d["bank_lags"] = list(self.bank_lags)
        return d

    def inert_fields(self) -> tuple[str, ...]:
        """Training settings that leave the trained decoder as it was before they existed:
        ``lr = 0`` and ``mask_lr = 0`` (they are ``[train]``'s, which the config holds),
        the supervision pair when only the last sample is supervised, and ``bank_lags`` at
        (1,) (the bank before lags existed).
        :meth:`codesign.config.Config.identity` leaves them out, so cells trained before
        them keep their content hashes."""
        out = tuple(k for k in ("lr", "mask_lr") if getattr(self, k) == 0)
        if self.supervise_every_s == 0:
            out += ("supervise_every_s", "supervise_from_s")
        if self.bank_lags == (1,):
            out += ("bank_lags",)
        return out

    @property
    def n_bank(self) -> int:
        """Values of the bank state: Re P, Im P per lag and time constant, E per time
        constant (0 without a bank)."""
        if self.frontend != "quadrature_bank":
            return 0
        return (2 * len(self.bank_lags) + 1) * len(self.bank_taus_s)

    @property
    def n_history(self) -> int:
        """Past samples of z the state keeps: the largest lag (1 without a bank)."""
        return self.bank_lags[-1] if self.frontend == "quadrature_bank" else 1

    @property
    def n_features(self) -> int:
        if self.frontend == "quadrature_bank":
            return 2 + 4 * len(self.bank_taus_s) * len(self.bank_lags)
        return 5 if self.frontend == "quadrature" else 2

    @property
    def state_size(self) -> int:
        return 2 + 2 * self.n_history + self.n_bank + self.hidden

    def supervision_ends(self, window: int, span: int) -> tuple[int, ...]:
        """Samples of a ``window``-sample training window where the loss is taken, ascending
        and ending at the last; none before ``supervise_from_s`` or before a full target
        ``span`` (the last sample always)."""
        last = window - 1
        if self.supervise_every_s == 0:
            return (last,)
        every = max(1, round(self.supervise_every_s * self.rate_hz))
        first = max(round(self.supervise_from_s * self.rate_hz), span - 1)
        return tuple(range(last, first - 1, -every))[::-1] or (last,)

    @property
    def bank_alphas(self) -> tuple[float, ...]:
        """((2 L + 1) K,) coefficients of the bank state, in its order (per lag Re P, Im P),
        E."""
        a = tuple(1.0 - math.exp(-1.0 / (t * self.rate_hz)) for t in self.bank_taus_s)
        return a * (2 * len(self.bank_lags) + 1)

    @property
    def dc_alpha(self) -> float:
        return 1.0 - math.exp(-1.0 / (self.highpass_tau_s * self.rate_hz))


def features(settings: StreamingSettings, z: torch.Tensor, z_prev: torch.Tensor) -> torch.Tensor:
    """GRU inputs (..., F) from the high-passed pair z and its previous sample, (..., 2)."""
    if settings.frontend == "raw":
        return z
    c, s = z[..., 0], z[..., 1]
    cp, sp = z_prev[..., 0], z_prev[..., 1]
    p, pp = c * c + s * s, cp * cp + sp * sp
    norm = torch.sqrt(p * pp + PHASOR_EPS**2)
    re = (c * cp + s * sp) / norm  # z_t conj(z_{t-1}) = (c cp + s sp) + i (s cp - c sp)
    im = (s * cp - c * sp) / norm
    logp = LOG_POWER_GAIN * torch.log(p + POWER_EPS)
    return torch.stack([c, s, re, im, logp], dim=-1)


def bank_products(z: torch.Tensor, z_lagged, n_taus: int) -> torch.Tensor:
    """(..., (2 L + 1) K) inputs of the bank's leaky sums: per lag l, Re p_l and Im p_l (K
    copies each), then e (K copies); p_l = z conj(z_{t-l}), e = |z|^2, from z (..., 2) and
    ``z_lagged``, a sequence of one (..., 2) tensor per lag."""
    c, s = z[..., 0], z[..., 1]
    v = []
    for zl in z_lagged:
        cp, sp = zl[..., 0], zl[..., 1]
        v += [c * cp + s * sp, s * cp - c * sp]
    v.append(c * c + s * s)
    return torch.stack([q for q in v for _ in range(n_taus)], dim=-1)


def bank_features(
    z: torch.Tensor, bank: torch.Tensor, n_taus: int, n_lags: int = 1
) -> torch.Tensor:
    """GRU inputs (..., 2 + 4 K L) from z (..., 2) and the bank state (..., (2 L + 1) K):
    lag 1's direction, coherence and log power, then each further lag's direction, coherence
    and log coherence."""
    K = n_taus
    e = bank[..., 2 * K * n_lags :]
    logp = LOG_POWER_GAIN * torch.log(e + POWER_EPS)
    out = [z]
    for j in range(n_lags):
        re, im = bank[..., 2 * K * j : 2 * K * j + K], bank[..., 2 * K * j + K : 2 * K * (j + 1)]
        mag = torch.sqrt(re * re + im * im + PHASOR_EPS**2)
        coh = mag / (e + PHASOR_EPS)
        out += [re / mag, im / mag, coh, logp if j == 0 else LOG_POWER_GAIN * torch.log(coh)]
    return torch.cat(out, dim=-1)


def dc_track(x: torch.Tensor, a, m0: torch.Tensor, block: int = 128) -> torch.Tensor:
    """m (B, C, T) of m_t = m_{t-1} + a (x_t - m_{t-1}) from m_{-1} = m0 (B, C), exactly, with
    one coefficient a for all channels or one per channel (C,); in blocks: inside one,
    m = x L^T + (1 - a)^(k+1) m_prev with L[k, j] = a (1 - a)^(k - j)."""
    T = x.shape[-1]
    n = min(block, T)
    k = torch.arange(n, device=x.device, dtype=torch.float64)
    av = torch.as_tensor(a, dtype=torch.float64, device=x.device).reshape(-1, 1, 1)  # (C|1,1,1)
    lag = (k[:, None] - k[None, :])[None]
    L = torch.where(lag >= 0, av * (1.0 - av) ** lag.clamp(min=0), torch.zeros_like(lag))
    carry = (1.0 - av[:, :, 0]) ** (k + 1.0)  # (C|1, n)
    L, carry = L.to(x.dtype), carry.to(x.dtype)
    out = []
    m = m0
    for i0 in range(0, T, n):
        xb = x[..., i0 : i0 + n]
        nb = xb.shape[-1]
        mb = torch.einsum("bcj,ckj->bck", xb, L[:, :nb, :nb].expand(x.shape[1], nb, nb))
        mb = mb + carry[:, :nb] * m[..., None]
        out.append(mb)
        m = mb[..., -1]
    return torch.cat(out, dim=-1)


class StreamingDecoder(nn.Module):
    """Causal GRU speed decoder with the TCN's interface: ``forward(x (B, 2, T)) -> (speed
    (B,), logvar (B,))`` at the window's last sample; ``run`` gives every sample's output and
    ``step`` is one update."""

    def __init__(
        self,
        settings: StreamingSettings | None = None,
        *,
        input_scale: float = 1.0,
        speed_scale: float = 1.0,
    ):
        super().__init__()
        s = settings or StreamingSettings()
        self.settings = s
        self.gru = nn.GRU(s.n_features, s.hidden, batch_first=True)
        self.head1 = nn.Linear(s.hidden + s.n_features, s.head_hidden)
        self.head2 = nn.Linear(s.head_hidden, 2)
        self.register_buffer("input_scale", torch.tensor(float(input_scale)))
        # Adam moves a weight ~lr per step: features of very different sizes (a phase step of
        # 0.15 rad next to a coherence of 1) would need hundreds of steps to be read out
        self.register_buffer("feature_shift", torch.zeros(s.n_features))
        self.register_buffer("feature_gain", torch.ones(s.n_features))
        self.register_buffer("speed_scale", torch.tensor(float(speed_scale)))
        with torch.no_grad():  # unit predicted variance in normalised units at the start
            self.head2.weight.mul_(0.1)
            self.head2.bias.zero_()

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def initial_state(self, batch: int = 1) -> torch.Tensor:
        return torch.zeros(
            batch,
            self.settings.state_size,
            dtype=self.input_scale.dtype,
            device=self.input_scale.device,
        )

    def _outputs(self, h: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        y = self.head2(F.relu(self.head1(torch.cat([h, v], dim=-1))))
        speed = y[..., 0] * self.speed_scale
        logvar = y[..., 1] + 2.0 * torch.log(self.speed_scale)
        return speed, logvar

    def _front_end(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The front end over a window: features u (B, T, F) of input-scaled signals x
        (B, 2, T) from ``state`` (B, S), and the state's front part after the last sample
        [m, z history, bank] (B, S - hidden)."""
        s = self.settings
        nh, nb = s.n_history, s.n_bank
        m0 = state[:, :2]
        hist0 = state[:, 2 : 2 + 2 * nh].reshape(-1, nh, 2)  # z_{-1}, z_{-2}, ..
        b0 = state[:, 2 + 2 * nh : 2 + 2 * nh + nb]
        z = x - dc_track(x, s.dc_alpha, m0)  # (B, 2, T)
        z = z.transpose(1, 2)  # (B, T, 2)
        T = z.shape[1]
        ext = torch.cat([hist0.flip(1), z], dim=1)  # ext[:, nh + t] = z_t
        if nb:
            K = len(s.bank_taus_s)
            lagged = [ext[:, nh - lag : nh - lag + T] for lag in s.bank_lags]
            prods = bank_products(z, lagged, K).transpose(1, 2)  # (B, (2L+1)K, T)
            bank = dc_track(prods, s.bank_alphas, b0).transpose(1, 2)  # (B, T, (2L+1)K)
            u = bank_features(z, bank, K, len(s.bank_lags))
            b_last = bank[:, -1]
        else:
            u = features(s, z, ext[:, nh - 1 : nh - 1 + T])
            b_last = b0
        hist = ext[:, -nh:].flip(1).reshape(-1, 2 * nh)  # z_{T-1}, z_{T-2}, ..
        m_last = x[:, :, -1] - z[:, -1]  # m_T = x_T - z_T
        return u, torch.cat([m_last, hist, b_last], dim=1)

    def run(
        self, x: torch.Tensor, state: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every sample's (speed (B, T), logvar (B, T)) of signals x (B, 2, T) in volts, and
        the state after the last sample (B, S); from ``state`` (zeros when None)."""
        if x.ndim != 3 or x.shape[1] != 2:
            raise ValueError(f"streaming decoder input must be (B, 2, T), got {tuple(x.shape)}")
        x = x.to(self.input_scale.dtype) * self.input_scale
        if state is None:
            state = self.initial_state(x.shape[0])
        u, front = self._front_end(x, state)
        h0 = state[:, front.shape[1] :]
        v = (u - self.feature_shift) * self.feature_gain
        hs, hn = self.gru(v, h0[None].contiguous())
        speed, logvar = self._outputs(hs, v)
        return speed, logvar, torch.cat([front, hn[0]], dim=1)

    @torch.no_grad()
    def fit_feature_norm(self, x: torch.Tensor) -> None:
        """Set the standardisation from windows x (B, 2, T) in volts: the front end's
        features over every sample get mean 0 and std 1 (std floored at 1e-3)."""
        self.feature_shift.zero_()
        self.feature_gain.fill_(1.0)
        xs = x.to(self.input_scale.dtype) * self.input_scale
        u, _ = self._front_end(xs, self.initial_state(x.shape[0]))
        u = u.reshape(-1, u.shape[-1]).double()
        self.feature_shift.copy_(u.mean(0))
        self.feature_gain.copy_(1.0 / u.std(0).clamp(min=1e-3))

    def forward(self, x: torch.Tensor, ends=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(speed, logvar) at the window's last sample, (B,); or at the samples ``ends``
        (K indices), (B, K)."""
        speed, logvar, _ = self.run(x)
        if ends is None:
            return speed[:, -1], logvar[:, -1]
        e = torch.as_tensor(ends, dtype=torch.long, device=speed.device)
        return speed[:, e], logvar[:, e]

    def step(
        self, x: torch.Tensor, state: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One update: x (B, 2) volts, state (B, S) -> speed (B,), logvar (B,), new state."""
        s = self.settings
        a = s.dc_alpha
        x = x * self.input_scale
        nh, nb = s.n_history, s.n_bank
        m_prev = state[:, :2]
        hist = state[:, 2 : 2 + 2 * nh]  # z_{t-1}, z_{t-2}, .. (2 values each)
        bank, h = state[:, 2 + 2 * nh : 2 + 2 * nh + nb], state[:, 2 + 2 * nh + nb :]
        m = m_prev + a * (x - m_prev)
        z = x - m
        if nb:
            K = len(s.bank_taus_s)
            ab = torch.tensor(s.bank_alphas, dtype=x.dtype)
            lagged = [hist[:, 2 * (lag - 1) : 2 * lag] for lag in s.bank_lags]
            bank = bank + ab * (bank_products(z, lagged, K) - bank)
            u = bank_features(z, bank, K, len(s.bank_lags))
        else:
            u = features(s, z, hist[:, :2])
        v = (u - self.feature_shift) * self.feature_gain
        g = self.gru
        gi = F.linear(v, g.weight_ih_l0, g.bias_ih_l0)
        gh = F.linear(h, g.weight_hh_l0, g.bias_hh_l0)
        H = s.hidden
        r = torch.sigmoid(gi[:, :H] + gh[:, :H])
        zg = torch.sigmoid(gi[:, H : 2 * H] + gh[:, H : 2 * H])
        n = torch.tanh(gi[:, 2 * H :] + r * gh[:, 2 * H :])
        h = (1.0 - zg) * n + zg * h
        speed, logvar = self._outputs(h, v)
        hist = torch.cat([z, hist[:, : 2 * (nh - 1)]], dim=1)
        return speed, logvar, torch.cat([m, hist, bank, h], dim=1)

    def weights(self) -> dict:
        """The update's constants as float32 NumPy arrays (what firmware compiles in)."""
        g = self.gru
        w = {
            "feature_shift": self.feature_shift,
            "feature_gain": self.feature_gain,
            "w_ih": g.weight_ih_l0,
            "b_ih": g.bias_ih_l0,
            "w_hh": g.weight_hh_l0,
            "b_hh": g.bias_hh_l0,
            "w1": self.head1.weight,
            "b1": self.head1.bias,
            "w2": self.head2.weight,
            "b2": self.head2.bias,
        }
        return {k: v.detach().cpu().float().numpy().copy() for k, v in w.items()}

    def constants(self) -> StreamConstants:
        s = self.settings
        return StreamConstants(
            frontend=s.frontend,
            hidden=s.hidden,
            bank_alphas=s.bank_alphas if s.n_bank else (),
            bank_lags=s.bank_lags if s.n_bank else (1,),
            input_scale=float(self.input_scale),
            speed_scale=float(self.speed_scale),
            dc_alpha=s.dc_alpha,
        )


class StreamStep(nn.Module):
    """``(x (B, 2), state (B, S)) -> (speed (B,), logvar (B,), new_state)``: the ONNX graph."""

    def __init__(self, decoder: StreamingDecoder):
        super().__init__()
        self.decoder = decoder

    def forward(self, x: torch.Tensor, state: torch.Tensor):
        return self.decoder.step(x, state)


def describe(model: StreamingDecoder) -> str:
    s = model.settings
    return (
        f"streaming GRU decoder: {model.num_parameters():,} parameters, {s.frontend} front end "
        + (f"at lags {list(s.bank_lags)} " if s.n_bank and len(s.bank_lags) > 1 else "")
        + f"({s.n_features} inputs), {s.hidden} GRU units, head {s.head_hidden}, DC tracker "
        f"tau {s.highpass_tau_s:g} s, state {s.state_size} values, one update per sample at "
        f"{s.rate_hz:g} Hz"
    )
