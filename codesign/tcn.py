"""The temporal convolutional network (TCN) speed decoder of the paper (Sec. IV-B).

Input: a window of the two zero-mean differential signals, ``(B, 2, T)`` (T = 1000 at 1 kHz),
multiplied by a fixed input scale (volts -> order one) stored with the model.
Output: forward speed (m/s) and its log-variance (log (m/s)^2), each ``(B,)``.

Exact layout (default ``TCNSettings``, 184,123 parameters):

* 9 residual blocks, kernel 3, dilation 2^i for block i = 0..8 (1 .. 256), non-causal
  ("same") zero padding. Widths: blocks 1-2 at 16 channels, 3-4 at 32, 5-9 at 64.
* Each block: [dilated conv -> GroupNorm -> ReLU -> dropout] x 2, plus the block input
  (through a 1x1 conv where the width changes), then ReLU.
* GroupNorm with 8 groups (channels / 8 per group).
* Dropout: :class:`Dropout`, inverted dropout whose mask comes from 16 random bits per
  element (p rounded to a multiple of 2^-16): the draw is several times cheaper on the CPU
  than ``torch.nn.Dropout``'s float Bernoulli, a 1.04-1.26x faster training step
  (``benchmarks/train.py --levers``).
* Attention pooling over time: a 1x1 conv scores every time step (64 -> 32 -> tanh -> 1),
  softmax over time, weighted mean of the 64 features.
* Residual fully-connected head: Linear(64, 136) -> ReLU, two residual layers
  x + Dropout(ReLU(LayerNorm(Linear(136, 136)(x)))), Linear(136, 2).
  The first output times ``speed_scale`` is the speed; the second plus
  2 log(speed_scale) is the log-variance (so the network works in normalised units).

Receptive field: 1 + 2 (k - 1) sum(dilations) = 1 + 4 * 511 = 2045 samples, covering the
1000-sample window from every output position.

Precision: ``TCN(precision="bf16")`` runs the residual blocks (convolutions, GroupNorm,
dropout) under bfloat16 autocast while training; the attention pooling, the head, the
outputs and the loss stay float32, and evaluation (``model.eval()``) is always float32.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class TCNSettings:
    """Architecture of the decoder (defaults: the paper's 184K-parameter TCN)."""

    channels: tuple[int, ...] = (16, 16, 32, 32, 64, 64, 64, 64, 64)
    kernel_size: int = 3
    groups: int = 8
    dropout: float = 0.1
    attention_hidden: int = 32
    head_hidden: int = 136
    head_layers: int = 2
    in_channels: int = 2
    dilations: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        if len(self.channels) < 1 or any(int(c) < 1 for c in self.channels):
            raise ValueError(f"TCN channels must be positive integers, got {self.channels!r}")
        for c in self.channels:
            if c % self.groups:
                raise ValueError(f"TCN channel width {c} is not divisible by groups={self.groups}")
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"TCN kernel_size must be odd and >= 1, got {self.kernel_size!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"TCN dropout must lie in [0, 1), got {self.dropout!r}")
        if not self.dilations:
            object.__setattr__(self, "dilations", tuple(2**i for i in range(len(self.channels))))
        if len(self.dilations) != len(self.channels):
            raise ValueError(
                f"TCN needs one dilation per block: {len(self.dilations)} dilations for "
                f"{len(self.channels)} blocks"
            )
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        object.__setattr__(self, "dilations", tuple(int(d) for d in self.dilations))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        d["dilations"] = list(self.dilations)
        return d

    @property
    def receptive_field(self) -> int:
        return receptive_field(self)


def receptive_field(settings: TCNSettings) -> int:
    """Receptive field in samples: 1 + 2 (k - 1) sum(dilations) (two convs per block)."""
    return 1 + 2 * (settings.kernel_size - 1) * sum(settings.dilations)


PRECISIONS = ("fp32", "bf16")


def native_bf16(device_type: str) -> bool:
    """Whether ``device_type`` ("cpu" or "cuda") computes bfloat16 in hardware: AMX-BF16 or
    AVX512-BF16 on x86 (torch's cpuinfo), ``torch.cuda.is_bf16_supported()`` on CUDA.

    Without it, bfloat16 autocast is emulated: on an AVX2-only AMD EPYC a training step of
    the paper's TCN ran ~10x slower than in float32 (docs/codesign.md, "Training
    throughput"), where AMX made it 1.5x faster.
    """
    if device_type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device_type != "cpu":
        return False
    caps = torch._C._cpu._get_cpu_capability()  # torch's own cpuinfo: {"amx_bf16": ..., }
    return bool(caps.get("amx_bf16") or caps.get("avx512_bf16"))


def auto_precision(device: str) -> str:
    """The training precision ``"auto"`` stands for on ``device`` (a config's device string:
    cpu, cuda, cuda:N or auto): ``bf16`` where it is native, else ``fp32``."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    return "bf16" if native_bf16(device.split(":")[0]) else "fp32"


_DROP_BITS = 16


class Dropout(nn.Dropout):
    """Inverted dropout: zero each element with probability p_eff, scale the rest by
    1 / (1 - p_eff), where p_eff = round(p 2^16) / 2^16 (|p_eff - p| <= 7.7e-6).

    The keep mask compares 16-bit integers cut from full-range 64-bit draws of the default
    generator (one draw per 4 elements) instead of one float Bernoulli draw per element:
    the same distribution at p_eff, seeded by ``torch.manual_seed`` like ``nn.Dropout``.
    Under ``torch.compile`` it is ``F.dropout``, whose draw inductor fuses into its kernels
    (the bit view would break the graph).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        if torch.compiler.is_compiling():  # inductor fuses its own counter-based draw
            return F.dropout(x, self.p, True)
        levels = 1 << _DROP_BITS
        n_drop = round(self.p * levels)
        if n_drop == 0:
            return x
        n = x.numel()
        words = torch.empty((n + 3) // 4, dtype=torch.int64, device=x.device)
        bits = words.random_(-(2**63), None).view(torch.int16)[:n].view(x.shape)
        keep = bits >= n_drop - levels // 2  # P(keep) = 1 - n_drop / 2^16
        return x * torch.where(keep, levels / (levels - n_drop), 0.0).to(x.dtype)


class ResidualBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, k: int, dilation: int, groups: int, p: float):
        super().__init__()
        pad = dilation * (k - 1) // 2
        self.conv1 = nn.Conv1d(c_in, c_out, k, padding=pad, dilation=dilation)
        self.norm1 = nn.GroupNorm(groups, c_out)
        self.conv2 = nn.Conv1d(c_out, c_out, k, padding=pad, dilation=dilation)
        self.norm2 = nn.GroupNorm(groups, c_out)
        self.drop = Dropout(p)
        self.res = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.drop(F.relu(self.norm1(self.conv1(x))))
        y = self.drop(F.relu(self.norm2(self.conv2(y))))
        return F.relu(y + self.res(x))


class AttentionPool(nn.Module):
    """Softmax-over-time weighted mean of the features, scores from a small 1x1-conv MLP."""

    def __init__(self, c: int, hidden: int):
        super().__init__()
        self.score = nn.Sequential(nn.Conv1d(c, hidden, 1), nn.Tanh(), nn.Conv1d(hidden, 1, 1))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        w = torch.softmax(self.score(x), dim=-1)  # (B, 1, T)
        return (x * w).sum(-1), w[:, 0]


class ResidualHead(nn.Module):
    def __init__(self, c: int, hidden: int, layers: int, p: float, n_out: int = 2):
        super().__init__()
        self.inp = nn.Linear(c, hidden)
        self.layers = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(layers))
        self.norms = nn.ModuleList(nn.LayerNorm(hidden) for _ in range(layers))
        self.drop = Dropout(p)
        self.out = nn.Linear(hidden, n_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.relu(self.inp(x))
        for lin, norm in zip(self.layers, self.norms):
            h = h + self.drop(F.relu(norm(lin(h))))
        return self.out(h)


class TCN(nn.Module):
    """The speed decoder: ``forward(x (B, 2, T)) -> (speed (B,), logvar (B,))``.

    ``precision``: ``fp32``, or ``bf16`` for bfloat16 autocast of the residual blocks in
    training mode (see the module docstring); not part of the state dict.
    """

    def __init__(
        self,
        settings: TCNSettings | None = None,
        *,
        input_scale: float = 1.0,
        speed_scale: float = 1.0,
        precision: str = "fp32",
    ):
        super().__init__()
        if precision not in PRECISIONS:
            raise ValueError(f"TCN precision must be one of {PRECISIONS}, got {precision!r}")
        s = settings or TCNSettings()
        self.settings = s
        self.precision = precision
        blocks = []
        c_prev = s.in_channels
        for c, d in zip(s.channels, s.dilations):
            blocks.append(ResidualBlock(c_prev, c, s.kernel_size, d, s.groups, s.dropout))
            c_prev = c
        self.blocks = nn.Sequential(*blocks)
        self.pool = AttentionPool(c_prev, s.attention_hidden)
        self.head = ResidualHead(c_prev, s.head_hidden, s.head_layers, s.dropout)
        # Fixed (non-learned) scales, saved in the state dict.
        self.register_buffer("input_scale", torch.tensor(float(input_scale)))
        self.register_buffer("speed_scale", torch.tensor(float(speed_scale)))
        with torch.no_grad():  # start with unit predicted variance in normalised units
            self.head.out.weight.mul_(0.1)
            self.head.out.bias.zero_()

    @property
    def receptive_field(self) -> int:
        return receptive_field(self.settings)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def features(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 3 or x.shape[1] != self.settings.in_channels:
            raise ValueError(
                f"TCN input must be (B, {self.settings.in_channels}, T), got {tuple(x.shape)}"
            )
        x = x.to(self.input_scale.dtype) * self.input_scale
        if self.training and self.precision == "bf16":
            with torch.autocast(x.device.type, dtype=torch.bfloat16):
                return self.blocks(x).float()
        return self.blocks(x)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        pooled, _ = self.pool(self.features(x))
        out = self.head(pooled)
        speed = out[:, 0] * self.speed_scale
        logvar = out[:, 1] + 2.0 * torch.log(self.speed_scale)
        return speed, logvar

    def attention(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T) attention weights over time (what the pooling listens to)."""
        return self.pool(self.features(x))[1]


LOGVAR_MIN = -20.0
LOGVAR_MAX = 10.0


def gaussian_nll(
    speed: torch.Tensor, logvar: torch.Tensor, target: torch.Tensor, speed_scale: float = 1.0
) -> torch.Tensor:
    """Mean Gaussian negative log-likelihood, in normalised units (speed / speed_scale).

    0.5 (log var + (y - mu)^2 / var), dropping the constant 0.5 log(2 pi). The log-variance is
    clamped to [-20, 10] (normalised) so one bad window cannot blow up the loss.
    """
    s = float(speed_scale)
    lv = (logvar - 2.0 * math.log(s)).clamp(LOGVAR_MIN, LOGVAR_MAX)
    err2 = ((speed - target) / s) ** 2
    return 0.5 * (lv + err2 * torch.exp(-lv)).mean()


def mse_loss(speed: torch.Tensor, target: torch.Tensor, speed_scale: float = 1.0) -> torch.Tensor:
    """Mean squared error in normalised units (for the warm-up)."""
    return (((speed - target) / float(speed_scale)) ** 2).mean()


def describe(model: TCN) -> str:
    """One line: parameter count and receptive field."""
    s = model.settings
    return (
        f"TCN: {model.num_parameters():,} parameters, {len(s.channels)} residual blocks, "
        f"channels {list(s.channels)}, kernel {s.kernel_size}, dilations "
        f"{s.dilations[0]}..{s.dilations[-1]}, receptive field {model.receptive_field} samples"
    )
