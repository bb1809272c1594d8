"""Minimum line and space of binary artwork, measured on the rectangles that are written.

The dark rectangles of each mask (``Layout.mask_rects``, the same ones the SVG, PDF and GDSII
writers emit) are rasterised onto the grid of their own distinct edges (exact: the art is
rectilinear), inside a ring of clear film (the film around the square is clear). Then:

* every horizontal and vertical scanline is cut into dark and clear runs: the narrowest dark
  run is the narrowest dark line along that axis, the narrowest clear run (not touching the
  clear film outside) the narrowest space;
* at every convex corner of a dark (clear) region, the Euclidean distance to the nearest dark
  (clear) area in the diagonal quadrant beyond the corner: features that only meet at a
  corner (distance 0) or come close diagonally, which no scanline sees. Dark corners measure
  spaces, clear corners measure lines (the dark neck between two clear corners).

Distances are in metres; ``inf`` where a mask has no such feature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .layout import Layout


@dataclass
class Features:
    dark_x_m: float = math.inf  # narrowest dark run along x
    dark_y_m: float = math.inf
    clear_x_m: float = math.inf
    clear_y_m: float = math.inf
    dark_corner_m: float = math.inf  # narrowest dark neck between clear corners
    clear_corner_m: float = math.inf  # narrowest diagonal space between dark corners
    rects: int = 0

    @property
    def dark_m(self) -> float:
        return min(self.dark_x_m, self.dark_y_m, self.dark_corner_m)

    @property
    def clear_m(self) -> float:
        return min(self.clear_x_m, self.clear_y_m, self.clear_corner_m)


def _runs(g: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Narrowest dark run and narrowest clear run not touching the ends, along axis 1 of the
    boolean raster ``g`` (True dark) with cell widths ``w``; the end cells are the clear
    ring."""
    r_, c_ = g.shape
    change = np.ones((r_, c_ + 1), dtype=bool)
    change[:, 1:-1] = g[:, 1:] != g[:, :-1]
    cw = np.concatenate([[0], np.cumsum(w)])
    r, c = np.nonzero(change)
    same = r[1:] == r[:-1]
    st, en, rows = c[:-1][same], c[1:][same], r[:-1][same]
    length = cw[en] - cw[st]
    val = g[rows, st]
    inner = (st > 0) & (en < c_)
    dk = length[val]
    cl = length[~val & inner]
    return (float(dk.min()) if dk.size else math.inf, float(cl.min()) if cl.size else math.inf)


def _corner_min(g: np.ndarray, xs: np.ndarray, ys: np.ndarray, rule: float) -> float:
    """Smallest distance (< rule, else inf) from a convex corner of the True set pointing
    up-right to True cells in the quadrant beyond it. ``xs``/``ys`` are the cell edges."""
    bl, br, tl = g[:-1, :-1], g[:-1, 1:], g[1:, :-1]
    jj, ii = np.nonzero(bl & ~br & ~tl)
    jj, ii = jj + 1, ii + 1  # vertex index (edges xs[ii], ys[jj]); cell (jj, ii) is TR
    best = math.inf
    if ii.size == 0:
        return best
    ny, nx = g.shape
    for dj in range(ny):
        rows = jj + dj
        ok_j = rows < ny
        if not ok_j.any():
            break
        dy = np.where(ok_j, ys[np.minimum(rows, ny)] - ys[jj], np.inf)
        if np.all(dy >= rule):
            break
        for di in range(nx):
            cols = ii + di
            ok = ok_j & (cols < nx)
            if not ok.any():
                break
            dxv = np.where(ok, xs[np.minimum(cols, nx)] - xs[ii], np.inf)
            d = np.hypot(dxv, dy)
            near = d < rule
            if not near.any():
                if np.all(dxv >= rule):
                    break
                continue
            sel = near & ok
            hit = np.zeros_like(sel)
            hit[sel] = g[rows[sel], cols[sel]]
            if hit.any():
                best = min(best, float(d[hit].min()))
    return best


def measure_features(layout: Layout) -> Features:
    """Narrowest dark and clear features of the written mask rectangles (module docstring)."""
    groups = []
    for ma in layout.masks:
        rects = [r for r in layout.mask_rects() if r.detector == ma.detector and r.grey <= 0.5]
        groups.append(np.array([[r.x0, r.y0, r.x1, r.y1] for r in rects]).reshape(-1, 4))
    return measure_rects(groups, [ma.square_mm for ma in layout.masks], layout.process)


def measure_rects(groups_mm, squares_mm, process, unit_m: float = 1e-9) -> Features:
    """:func:`measure_features` of dark rectangles (sheet mm, (n, 4) per mask) read from any
    source, e.g. an artwork file; coordinates are taken on a lattice of ``unit_m`` (the
    printer's grid for the layout, 1 nm for a file), which the raster of distinct edges
    then represents exactly."""
    out = Features()
    u_mm = unit_m * 1e3
    rule = max(process.min_line_m, process.min_space_m)
    pad = max(1.0, 2 * rule / unit_m)  # clear ring, in lattice units
    for q, sq in zip(groups_mm, squares_mm):
        q = np.asarray(q, dtype=float).reshape(-1, 4)
        out.rects += len(q)
        if not len(q):
            continue
        qi = np.round(q / u_mm).astype(np.int64)
        sx = np.array(sq) / u_mm
        xs = np.unique(np.concatenate([qi[:, 0], qi[:, 2], np.round(sx[[0, 2]])]))
        ys = np.unique(np.concatenate([qi[:, 1], qi[:, 3], np.round(sx[[1, 3]])]))
        xs = np.concatenate([[xs[0] - pad], xs, [xs[-1] + pad]]).astype(float)
        ys = np.concatenate([[ys[0] - pad], ys, [ys[-1] + pad]]).astype(float)
        g = np.zeros((ys.size - 1, xs.size - 1), dtype=bool)
        ix0, ix1 = np.searchsorted(xs, qi[:, 0]), np.searchsorted(xs, qi[:, 2])
        iy0, iy1 = np.searchsorted(ys, qi[:, 1]), np.searchsorted(ys, qi[:, 3])
        for a, b, c, d in zip(iy0, iy1, ix0, ix1):
            g[a:b, c:d] = True
        wx, wy = np.diff(xs) * unit_m, np.diff(ys) * unit_m
        dk, cl = _runs(g, wx)
        out.dark_x_m, out.clear_x_m = min(out.dark_x_m, dk), min(out.clear_x_m, cl)
        dk, cl = _runs(g.T, wy)
        out.dark_y_m, out.clear_y_m = min(out.dark_y_m, dk), min(out.clear_y_m, cl)
        xm, ym = xs * unit_m, ys * unit_m
        for gg, xx, yy in (
            (g, xm, ym),
            (g[:, ::-1], -xm[::-1], ym),
            (g[::-1, :], xm, -ym[::-1]),
            (g[::-1, ::-1], -xm[::-1], -ym[::-1]),
        ):
            out.clear_corner_m = min(out.clear_corner_m, _corner_min(gg, xx, yy, rule * 1.5))
            out.dark_corner_m = min(out.dark_corner_m, _corner_min(~gg, xx, yy, rule * 1.5))
    return out
