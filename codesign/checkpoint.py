"""Training checkpoints (``checkpoint.pt`` of a run folder, see :mod:`codesign.run_folder`):
their writer and their one reader.

A checkpoint holds only tensors and plain values (config and split as TOML / JSON strings)
and is read with ``torch.load(weights_only=True)``: weights, Adam moments, step and RNG
states, so that a resumed run continues bit-identically.
"""

from __future__ import annotations

from pathlib import Path

import torch

from common.io import atomic_write_bytes

from .run_folder import TrainError


def save_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` to ``path`` atomically (never a partial checkpoint)."""
    import io

    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


class CheckpointError(TrainError, ValueError):
    """A checkpoint file that is missing, truncated, not a torch file or not one of ours."""


CHECKPOINT_KEYS = ("model", "mask", "step", "config")
"""Entries every training checkpoint holds (:func:`codesign.train.train` writes more)."""


def checkpoint_from_bytes(data: bytes, source: str | Path) -> dict:
    """A training checkpoint from a file's bytes (``weights_only=True``: tensors and plain
    values only, nothing executed); ``source`` names the file in errors."""
    import io

    try:
        ckpt = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, ... here
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise CheckpointError(
            f"{str(source)!r} is not a readable checkpoint ({len(data)} bytes; truncated, "
            f"corrupted or not a torch file): {type(e).__name__}: {first[:200]}"
        ) from e
    if not isinstance(ckpt, dict) or any(k not in ckpt for k in CHECKPOINT_KEYS):
        keys = sorted(ckpt)[:8] if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(
            f"{str(source)!r} is not a training checkpoint: expected the entries "
            f"{list(CHECKPOINT_KEYS)}, got {keys}"
        )
    return ckpt


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint written by :func:`codesign.train.train`; :class:`CheckpointError`
    names the file when it is missing or not a readable training checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {str(path)!r}")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {str(path)!r}: {e}") from e
    return checkpoint_from_bytes(data, path)


def rng_state(device: torch.device) -> dict:
    """The RNG states a checkpoint stores: torch's CPU generator, and the device's on CUDA."""
    st = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        st["cuda"] = torch.cuda.get_rng_state(device)
    return st
