"""argparse ``type=`` checks for the numeric flags of ``mvio``: a bad value is refused at the
edge.

argparse reports the failure as ``argument --flag: ...`` with exit code 2.
"""

from __future__ import annotations

import argparse
import math


def _number(text: str, kind=float, *, expected: str = "", within: str = ""):
    """``text`` as a finite ``kind``; the error says what was ``expected`` (default: an
    integer / a number) and, for a token of a list, the list it came from (``within``)."""
    ctx = f" in {within!r}" if within else ""
    try:
        v = kind(text)
    except ValueError:
        what = expected or ("an integer" if kind is int else "a number")
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}{ctx}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}{ctx}")
    return v


def finite_float(text: str) -> float:
    return _number(text)


def positive_float(text: str) -> float:
    v = _number(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def nonnegative_float(text: str) -> float:
    v = _number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def positive_int(text: str) -> int:
    v = _number(text, int)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def nonnegative_int(text: str) -> int:
    v = _number(text, int)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def comma_list(kind=float, *, allow_empty: bool = False):
    """An argparse ``type=`` for a comma-separated list of ``kind`` (int or float): a tuple,
    the token that does not parse named in the error; an empty list is refused unless
    ``allow_empty``."""
    what = "integers" if kind is int else "numbers"

    def parse(text: str) -> tuple:
        toks = [t.strip() for t in text.split(",")]
        if toks == [""]:
            if allow_empty:
                return ()
            raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got nothing")
        expected = f"comma-separated {what}"
        return tuple(_number(t, kind, expected=expected, within=text) for t in toks)

    return parse
