"""Writing a :class:`~mask_fab.layout.Layout` as an artwork file: SVG, PDF or GDSII.

The one place a format name picks its writer (:mod:`mask_fab.svg`, :mod:`mask_fab.pdf`,
:mod:`mask_fab.gds`); the export (:mod:`mask_fab.export`) writes through it and the
artwork check (:mod:`mask_fab.artwork`) renders the expected sheet through it.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from common.io import atomic_write_bytes, atomic_write_text

from .layout import Layout

FORMATS = ("svg", "pdf", "gds")


def write_artwork(layout: Layout, out: str | Path, fmt: str) -> Path:
    out = Path(out)
    if fmt == "svg":
        from .svg import render_svg

        return atomic_write_text(out, render_svg(layout))
    if fmt == "pdf":
        from .pdf import render_pdf

        return atomic_write_bytes(out, render_pdf(layout))
    if fmt == "gds":
        from .gds import build_library

        lib = build_library(layout)
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".gds", dir=out.parent)
        os.close(fd)
        try:
            lib.write_gds(tmp)
            data = Path(tmp).read_bytes()
        finally:
            os.unlink(tmp)
        return atomic_write_bytes(out, data)
    raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
