"""GDSII writer (gdstk) for photomask houses: binary processes only.

Units: 1 um user unit, 1 nm database precision; coordinates in um, origin at the sheet's
bottom-left corner, as the SVG/PDF sheet. Layers:

* ``LAYER_MASK`` (1): the dark (opaque) areas of the four masks, one rectangle each, exactly
  the rectangles of the SVG's ``<g id="masks">``;
* ``LAYER_MARKS`` (2): registration and crop marks, orientation arrow, scale bar, and the
  labels and text block as polygon text (printed on the film);
* ``LAYER_OUTLINE`` (3): the sheet outline;
* ``LAYER_META`` (63): labels (no geometry) holding the design as JSON, in chunks
  ``MASKFAB:<i>:<text>``, so that ``check-mask`` can rebuild and compare the artwork.

A grey (inkjet) process has no binary geometry: asking for GDSII raises a ValueError.
"""

from __future__ import annotations

import json

import gdstk

from .layout import Layout

LAYER_MASK = 1
LAYER_MARKS = 2
LAYER_OUTLINE = 3
LAYER_META = 63
META_PREFIX = "MASKFAB:"
_META_CHUNK = 400  # characters per label (GDSII strings are at most 512 bytes)
UM_PER_MM = 1000.0


def build_library(layout: Layout, cell_name: str = "MVIO_MASKS") -> gdstk.Library:
    if layout.process.method != "binary":
        raise ValueError(
            f"GDSII needs a binary process (film-10k, film-20k, ...), not the "
            f"{layout.process.method!r} process {layout.process.name!r}"
        )
    lib = gdstk.Library(unit=1e-6, precision=1e-9)
    cell = lib.new_cell(cell_name)
    s = UM_PER_MM
    for r in layout.rects:
        layer = LAYER_MASK if r.layer == "mask" else LAYER_MARKS
        if r.layer == "mask" and r.grey > 0.5:
            continue  # clear: nothing to plot
        cell.add(gdstk.rectangle((r.x0 * s, r.y0 * s), (r.x1 * s, r.y1 * s), layer=layer))
    for p in layout.polys:
        pts = [(x * s, y * s) for x, y in p.points]
        if p.fill:
            cell.add(gdstk.Polygon(pts, layer=LAYER_MARKS))
        else:
            if p.closed:
                pts = pts + [pts[0]]
            fp = gdstk.FlexPath(pts, p.width_mm * s, layer=LAYER_MARKS)
            cell.add(*fp.to_polygons())
    for t in layout.texts:
        size = t.size_mm * s
        text = t.text.encode("ascii", "replace").decode()
        polys = gdstk.text(text, size, (0, 0), layer=LAYER_MARKS)
        if not polys:
            continue
        xmin = min(p.bounding_box()[0][0] for p in polys)
        xmax = max(p.bounding_box()[1][0] for p in polys)
        dx = t.x * s - (
            xmin if t.anchor == "start" else (xmin + xmax) / 2 if t.anchor == "middle" else xmax
        )
        for p in polys:
            p.translate(dx, t.y * s)
        cell.add(*polys)
    cell.add(
        gdstk.rectangle((0, 0), (layout.width_mm * s, layout.height_mm * s), layer=LAYER_OUTLINE)
    )
    meta = json.dumps({"mask_fab": layout.metadata}, sort_keys=True, default=str)
    for i in range(0, len(meta), _META_CHUNK):
        text = f"{META_PREFIX}{i // _META_CHUNK}:{meta[i : i + _META_CHUNK]}"
        cell.add(gdstk.Label(text, (0, -(i // _META_CHUNK) * 10.0), layer=LAYER_META))
    return lib


def render_gds(layout: Layout, path) -> None:
    build_library(layout).write_gds(str(path))
