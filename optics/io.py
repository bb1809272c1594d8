"""Small I/O helpers shared by every package: atomic writes (files, figures), TOML, seeds."""

from __future__ import annotations

import hashlib
import io
import os
import tempfile
from pathlib import Path

import numpy as np
import tomli_w


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file and rename (never a partial file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp creates 0600; give the file the permissions a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def _plain(obj):
    """Convert numpy scalars/arrays and tuples to TOML-serialisable Python values."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps_toml(data: dict) -> str:
    return tomli_w.dumps(_plain(data))


def save_npz_atomic(path: str | Path, **arrays) -> Path:
    """``np.savez`` to ``path`` atomically."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def save_figure_atomic(fig, path: str | Path, *, dpi: int = 100, close: bool = True, **kw) -> Path:
    """Save a matplotlib figure to ``path`` atomically (PNG unless ``format=`` says else).

    The figure is rendered into memory first, so a failed or interrupted save never leaves
    a partial image; ``kw`` goes to ``fig.savefig`` (e.g. ``bbox_inches="tight"``). The figure
    is closed afterwards unless ``close=False``.
    """
    buf = io.BytesIO()
    kw.setdefault("format", "png")
    try:
        fig.savefig(buf, dpi=dpi, **kw)
    finally:
        if close:
            import matplotlib.pyplot as plt

            plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def derive_seed(*parts, bits: int = 63) -> int:
    """A seed in [0, 2**bits) derived from ``parts`` (their ``str``, joined by ':').

    BLAKE2b (8 bytes, little-endian), so the same parts give the same seed on every machine
    and Python run (unlike ``hash``), and seeds of different parts are uncorrelated. ``bits``
    in [1, 64]: 63 fits a signed 64-bit generator seed (``torch.Generator.manual_seed``),
    64 an unsigned one (Dr.Jit's samplers).
    """
    if not (isinstance(bits, int) and 1 <= bits <= 64):
        raise ValueError(f"derive_seed: bits must be an integer in [1, 64], got {bits!r}")
    h = hashlib.blake2b(":".join(str(p) for p in parts).encode(), digest_size=8).digest()
    return int.from_bytes(h, "little") % (1 << bits)
