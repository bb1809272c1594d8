"""The co-design model: the film masks, the speed decoder, and the two joined through the
simulator and the electronics (:class:`CodesignModel`), built from a run's config."""

from __future__ import annotations

import torch
from torch import nn

from optics.masks import Mask
from optics.simulator import PreparedViews, signals_from_prepared

from . import data as D
from .config import Config
from .streaming import StreamingDecoder
from .streaming import describe as describe_streaming
from .tcn import TCN, describe


def build_mask(cfg: Config) -> Mask:
    """The run's film masks as ``cfg.mask`` describes them (Gabor or freeform, learned or
    fixed), at their initial values."""
    m = cfg.mask
    if m.kind == "freeform":
        mask = Mask.freeform(m.freeform_pixels, seed=cfg.seed, t_min=m.t_min, t_max=m.t_max)
        if not m.learnable:
            mask.raw_pixels.requires_grad_(False)
        return mask
    return Mask(m.params(), learnable=m.learnable)


def build_decoder(
    cfg: Config, *, input_scale: float = 1.0, speed_scale: float = 1.0
) -> TCN | StreamingDecoder:
    """The speed decoder ``cfg.decoder`` names: the paper's TCN (``[tcn]``) or the causal
    streaming GRU (``[streaming]``). Both map (B, 2, T) windows to (speed, logvar) (B,)."""
    if cfg.decoder == "streaming":
        return StreamingDecoder(cfg.streaming, input_scale=input_scale, speed_scale=speed_scale)
    return TCN(
        cfg.tcn,
        input_scale=input_scale,
        speed_scale=speed_scale,
        precision=cfg.resolved().train.precision,
    )


def describe_decoder(model: TCN | StreamingDecoder) -> str:
    """One line on the decoder (its kind, size and receptive field), as training prints it."""
    if isinstance(model, StreamingDecoder):
        return describe_streaming(model)
    return describe(model)


def mask_is_learned(mask: Mask) -> bool:
    """Whether training optimises any of the mask's parameters."""
    return any(p.requires_grad for p in mask.parameters())


def mask_values(mask: Mask) -> dict:
    """The mask's ``xi0``, ``sigma`` and ``alpha`` as the training log and ``metrics.json``
    record them (a freeform mask: NaN, NaN and its mean pixel)."""
    if mask.kind == "freeform":
        px = mask.pixels.detach()
        return {"xi0": float("nan"), "sigma": float("nan"), "alpha": float(px.mean())}
    return {
        "xi0": float(mask.xi0.detach()),
        "sigma": float(mask.sigma.detach()),
        "alpha": float(mask.alpha.detach()),
    }


class CodesignModel(nn.Module):
    """Simulator (mask) + electronics + decoder: ``forward(source, flip, gen) -> speed, logvar``.

    ``tcn`` is the run's speed decoder (the paper's TCN or the streaming GRU, see
    :func:`build_decoder`); the attribute keeps its historical name.

    ``source`` is either prepared views (the mask is applied, gradients reach it) or cached
    optical signals (B, T, 4) of a fixed mask. The mask and the TCN live on the training
    device; the prepared views are cached on the CPU and each batch moves to the mask's
    device, where the simulator's mask part runs. The electronics noise is drawn from a CPU
    generator, so a seed gives the same noise on any device.
    """

    def __init__(self, tcn: TCN | StreamingDecoder, mask: Mask, cfg: Config):
        super().__init__()
        self.tcn = tcn
        self.mask = mask
        self.optics = cfg.optics
        self.electronics = cfg.electronics
        self.decoder: nn.Module = tcn  # the DistributedDataParallel wrapper under torchrun

    def optical(self, source) -> torch.Tensor:
        if isinstance(source, PreparedViews):
            if source.profiles.device != self.mask.device:
                source = source.select(slice(None), device=self.mask.device)
            return signals_from_prepared(source, self.mask, self.optics)
        return source

    def forward(self, source, flip=None, generator=None, ends=None):
        """(speed, logvar) at each window's last sample (B,), or, for a streaming decoder, at
        the samples ``ends`` (B, K)."""
        x = D.to_windows(self.optical(source), self.electronics, generator=generator, flip=flip)
        x = x.to(self.tcn.input_scale.device)
        return self.decoder(x) if ends is None else self.decoder(x, ends)
