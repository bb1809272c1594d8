"""Small I/O helpers shared by every package: atomic writes (files, figures), TOML, seeds,
output-folder locks."""

from __future__ import annotations

import contextlib
import errno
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
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "output is a folder, not a file", str(path))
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


class InputFileError(ValueError):
    """An input file that cannot be read or parsed (the message names the file)."""


def load_toml(path: str | Path, what: str = "TOML file", error: type[Exception] = InputFileError):
    """The table of the TOML file ``path``, or ``error`` naming ``what``, the file and the line.

    Missing files, folders, unreadable bytes (not UTF-8) and syntax errors all raise ``error``
    (default :class:`InputFileError`; packages pass their own ``ValueError`` subclass).
    """
    import tomllib

    path = Path(path)
    name = str(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError as e:
        raise error(f"{what} not found: {name!r}") from e
    except IsADirectoryError as e:
        raise error(f"{what} {name!r} is a folder, not a file") from e
    except UnicodeDecodeError as e:
        raise error(f"{what} {name!r} is not a text file (not UTF-8 at byte {e.start})") from e
    except OSError as e:
        raise error(f"cannot read {what} {name!r}: {e.strerror or e}") from e
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        # the message ends "(at line L, column C)"
        raise error(f"{what} {name!r} is not valid TOML: {e}") from e


class OutputInUseError(RuntimeError):
    """The output folder is locked by another process (the message names it and the pid)."""


LOCK_NAME = ".lock"
_HELD: dict[str, list] = {}  # resolved folder -> [open lock file, depth] held by this process


@contextlib.contextmanager
def lock_output_dir(path: str | Path):
    """Hold an exclusive, non-blocking ``flock`` on ``PATH/.lock`` while the block runs.

    A second process (another ``mvio`` job writing the same folder) gets
    :class:`OutputInUseError` at once instead of mixing its files with the first's. The lock
    is re-entrant within one process (``demo`` locks its folder and calls ``train`` on
    sub-folders, which lock their own), is released by the kernel when the process dies
    (no stale locks after SIGKILL), and under ``torchrun`` only rank 0 takes it (every rank
    writes the same run). The ``.lock`` file (holding the owner's pid) stays in the folder.
    """
    import fcntl

    if os.environ.get("RANK", "0") != "0":
        yield Path(path)
        return
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "output folder is a file", str(path))
    path.mkdir(parents=True, exist_ok=True)
    key = str(path.resolve())
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield path
        finally:
            _HELD[key][1] -= 1
        return
    fh = open(path / LOCK_NAME, "a+")  # noqa: SIM115 (held for the block's duration)
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        pid = fh.read().strip() or "unknown"
        fh.close()
        raise OutputInUseError(
            f"{str(path)!r} is in use by another mvio process (pid {pid}); wait for it to "
            "finish or choose another output folder"
        ) from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"{os.getpid()}\n")
    fh.flush()
    _HELD[key] = [fh, 1]
    try:
        yield path
    finally:
        _HELD[key][1] -= 1
        if _HELD[key][1] == 0:
            del _HELD[key]
            fh.close()  # releases the flock


def locks_output_dir(param: str = "out_dir"):
    """Decorator: run the function under :func:`lock_output_dir` of its argument ``param``."""
    import functools
    import inspect

    def deco(fn):
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            out = sig.bind(*args, **kwargs).arguments[param]
            with lock_output_dir(out):
                return fn(*args, **kwargs)

        return wrapper

    return deco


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
