"""The printed geometry: one sheet of rectangles, polygons and text in millimetres.

This is the single representation every writer consumes (SVG, PDF, GDSII) and every check
reads. It is built from the optics mask and geometry objects only (``Mask.band_edges`` and
``Mask.band_profiles``): mask_fab prints what optics simulates.

Sheet coordinates: millimetres, origin at the sheet's bottom-left corner, x to the right,
y up (as PDF; the SVG writer flips y). The sensor origin (the centre of the photodiode array)
sits at ``Layout.origin_mm``. Unmirrored, the sheet shows the masks as seen from the
photodiodes (sensor +x, the direction of motion, to the right; +y up), the orientation of
``Mask.image``. When the process prints with the printed side facing the ground
(``print_side_faces = "ground"``) the mask art is mirrored in x, so that it is right when
seen through the film from the photodiodes.

How grey becomes artwork:

* grey process: each band is cut into strips of ``grey_strip_m``; a strip's target is the
  mean design transmittance over it; its grey is the inverse transfer curve of that target,
  quantised to ``grey_levels``; equal neighbouring strips are merged.
* binary process, ``halftone = "pwm2d"`` (default; :func:`pwm2d_bars`): columns of
  ``halftone_pitch_m`` and rows of ``process.row_m``; clear centred on the cell centres, dark
  on the cell boundaries (a carrier of fixed phase); a column whose fill is below what the
  narrowest clear bar makes gets clear dashes in some rows, a boundary whose darkness is
  below the narrowest line gets dark dashes in some rows, spread evenly along y; the design
  being constant along y, the column's area is what the photodiode integrates.
* binary process, ``halftone = "pwm"`` (1-D; always used for freeform masks, which vary
  along y): each band is cut into pulse-width-modulation cells of (about)
  ``halftone_pitch_m``; the clear bar of a cell has width ``fill * pitch`` with
  ``fill = (T - t_dark) / (t_clear - t_dark)`` for the cell's mean target T. Widths are on the
  printer's addressable grid and must lie in ``{0} U [min_space, pitch - min_line] U {pitch}``;
  a width the rule forbids is set to the nearest allowed one and, with
  ``low_fill_rule = "diffuse"``, the difference is diffused to the next cells or, with
  ``"drop"``, discarded. Bars are centred in their cell, except next to a fully clear cell
  (or the clear film outside the square), where the bar is pushed against it. Freeform masks
  use the rule row by row (each pixel row is one band).

The min line/space of what is written is measured by :mod:`mask_fab.drc`, not assumed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from optics.geometry import DETECTOR_NAMES, SensorGeometry
from optics.masks import Mask, MaskParams

from .process import ProcessProfile

MM_PER_M = 1e3
_EMPTY_M = 1e-9  # bands thinner than this (numerically empty gate edges) are not printed


@dataclass(frozen=True)
class Rect:
    """Axis-aligned filled rectangle, sheet mm; ``grey`` 0 = black (full ink), 1 = white."""

    x0: float
    y0: float
    x1: float
    y1: float
    grey: float = 0.0
    layer: str = "mask"
    detector: int = -1


@dataclass(frozen=True)
class Poly:
    """Polygon (``fill=True``) or stroked polyline of ``width_mm`` (``fill=False``), black."""

    points: tuple[tuple[float, float], ...]
    fill: bool = False
    width_mm: float = 0.1
    closed: bool = False
    layer: str = "mark"


@dataclass(frozen=True)
class Text:
    """A line of text, baseline at (x, y), ``anchor`` start|middle|end, black."""

    x: float
    y: float
    size_mm: float
    text: str
    anchor: str = "start"
    layer: str = "mark"


@dataclass
class BandArt:
    """One printed row: piecewise constant along x over ``edges_m`` (mask-local x), constant
    over mask-local y in [y0_m, y1_m]. ``band`` is the optics band it belongs to (a binary
    process splits a band into several rows of halftone cells)."""

    detector: int
    band: int
    y0_m: float  # mask-local y range of the band
    y1_m: float
    edges_m: np.ndarray  # (n+1,) increasing, spans [-W/2, W/2]
    grey: np.ndarray  # (n,) value written to the artwork
    t_print: np.ndarray  # (n,) transmittance the process makes of it


@dataclass
class HalftoneStats:
    """What the binary min-line rule did (all zero for grey processes)."""

    cells: int = 0
    adjusted: int = 0  # cells whose bar width the min line/space rule changed
    min_clear_m: float = math.inf  # narrowest clear feature (after merging), m
    min_dark_m: float = math.inf  # narrowest dark feature (after merging), m
    min_row_m: float = math.inf  # lowest row of cells (the features' extent along y), m
    dashed: int = 0  # pwm2d: columns made of clear dashes (adjusted: dashed dark lines)
    halftone: str = ""  # the rule used ("pwm2d", or "pwm": 1-D rule, also for freeform)


@dataclass
class MaskArt:
    detector: int
    name: str
    square_mm: tuple[float, float, float, float]  # x0, y0, x1, y1 on the sheet
    bands: list[BandArt]


@dataclass
class Layout:
    width_mm: float
    height_mm: float
    origin_mm: tuple[float, float]
    mirror: bool
    params: MaskParams
    geometry: SensorGeometry
    process: ProcessProfile
    masks: list[MaskArt]
    rects: list[Rect] = field(default_factory=list)
    polys: list[Poly] = field(default_factory=list)
    texts: list[Text] = field(default_factory=list)
    halftone: HalftoneStats = field(default_factory=HalftoneStats)
    metadata: dict = field(default_factory=dict)

    def local_to_sheet_x(self, detector: int, x_local_m) -> np.ndarray:
        """Sheet x (mm) of mask-local x (m) of a detector's square."""
        s = -1.0 if self.mirror else 1.0
        px = self.geometry.photodiode_xy_m[detector, 0]
        return self.origin_mm[0] + s * (px + np.asarray(x_local_m)) * MM_PER_M

    def local_to_sheet_y(self, detector: int, y_local_m) -> np.ndarray:
        py = self.geometry.photodiode_xy_m[detector, 1]
        return self.origin_mm[1] + (py + np.asarray(y_local_m)) * MM_PER_M

    def mask_rects(self) -> list[Rect]:
        return [r for r in self.rects if r.layer == "mask"]


# ----------------------------------------------------------------------------- design
def design_profiles(mask: Mask, geometry: SensorGeometry, x_local_m: np.ndarray) -> np.ndarray:
    """(4, R, N) design transmittance (optics' ``band_profiles``) as numpy."""
    with torch.no_grad():
        x = torch.as_tensor(np.asarray(x_local_m, dtype=np.float64))
        return mask.band_profiles(x, geometry).detach().cpu().numpy()


def _cell_means(mask, geometry, edges_m: np.ndarray, n_sub: int) -> np.ndarray:
    """(4, R, n) mean design transmittance over each interval of ``edges_m``."""
    a, b = edges_m[:-1], edges_m[1:]
    frac = (np.arange(n_sub) + 0.5) / n_sub
    xs = (a[:, None] + (b - a)[:, None] * frac[None, :]).ravel()
    prof = design_profiles(mask, geometry, xs)
    return prof.reshape(prof.shape[0], prof.shape[1], a.size, n_sub).mean(-1)


# ---------------------------------------------------------------------------- halftone
def _place_row(k: np.ndarray, cell_grid: np.ndarray) -> list[tuple[int, int]]:
    """Merged clear intervals (grid units) of one row of cells with bar widths ``k``."""
    widths = np.diff(cell_grid)
    full = k == widths
    n = k.size
    clear: list[tuple[int, int]] = []
    for i in range(n):
        a, p, ki = int(cell_grid[i]), int(widths[i]), int(k[i])
        if ki == 0:
            continue
        if ki == p:
            clear.append((a, a + p))
            continue
        left_full = i == 0 or full[i - 1]
        right_full = i == n - 1 or full[i + 1]
        dark = p - ki
        if left_full and right_full:  # one dark line in the middle
            dl = dark // 2
            clear.append((a, a + dl))
            clear.append((a + dl + dark, a + p))
        elif left_full:
            clear.append((a, a + ki))
        elif right_full:
            clear.append((a + p - ki, a + p))
        else:
            dl = dark // 2
            clear.append((a + dl, a + dl + ki))
    merged: list[tuple[int, int]] = []
    for a, b in clear:
        if b <= a:
            continue
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def pwm_bars(
    t_cells: np.ndarray, cell_grid: np.ndarray, process: ProcessProfile, n_rows: int = 1
) -> tuple[list[list[tuple[int, int]]], int]:
    """Bars of one band split into ``n_rows`` rows of cells: merged clear intervals (grid
    units) per row and the number of cells the min line/space rule changed.

    Each cell's bar width is quantised to ``{0} U [min_space, pitch - min_line] U {pitch}``
    (grid units). With ``low_fill_rule = "diffuse"`` the quantisation error is diffused
    Floyd-Steinberg style (7/16 to the next cell, 3/16, 5/16, 1/16 to the row below, rows
    scanned in alternating directions), so that fills the rule forbids become sparse bars
    spread in both directions, which the photodiode blur averages; ``"drop"`` keeps no error.
    """
    g = process.grid_m
    ms = math.ceil(process.min_space_m / g - 1e-9)
    ml = math.ceil(process.min_line_m / g - 1e-9)
    fill = np.clip(
        (np.asarray(t_cells) - process.t_dark) / (process.t_clear - process.t_dark), 0.0, 1.0
    )
    widths = np.diff(cell_grid).astype(np.int64)
    n = widths.size
    want = np.tile(fill * widths, (n_rows + 1, 1)).astype(float)
    ks = np.zeros((n_rows, n), dtype=np.int64)
    adjusted = 0
    diffuse = process.low_fill_rule == "diffuse"
    for j in range(n_rows):
        order = range(n) if j % 2 == 0 else range(n - 1, -1, -1)
        step = 1 if j % 2 == 0 else -1
        for i in order:
            p = int(widths[i])
            w = want[j, i]
            lo, hi = ms, p - ml
            cands = [0, p] + ([int(min(max(round(w), lo), hi))] if lo <= hi else [])
            ki = min(cands, key=lambda c: (abs(c - w), c))
            ks[j, i] = ki
            if abs(ki - fill[i] * p) > 1.0:
                adjusted += 1
            if not diffuse:
                continue
            e = (w - ki) / p  # error in fill units
            i2 = i + step
            if 0 <= i2 < n:
                want[j, i2] += e * 7 / 16 * widths[i2]
            for di, wt in ((-step, 3 / 16), (0, 5 / 16), (step, 1 / 16)):
                i3 = i + di
                if 0 <= i3 < n:
                    want[j + 1, i3] += e * wt * widths[i3]
    return [_place_row(ks[j], cell_grid) for j in range(n_rows)], adjusted


# ------------------------------------------------------------------ 2-D halftone (pwm2d)
_GOLDEN = 0.6180339887498949


def _spread(total: float, n_rows: int, quantum: int, lo: int, hi: int, phase: float):
    """Per-row integer widths whose mean is ``total / n_rows`` (grid units): ``m`` rows of
    width in ``[lo, hi]`` (``m`` so the widths are near ``quantum``), the others 0, the
    ``m`` rows spread evenly along y from ``phase``; or, when ``lo <= total / n_rows``, every
    row ``floor`` or ``floor + 1`` wide, the wider ones spread alike (dithering of the part
    of a grid step). Returns the widths (n_rows,)."""
    out = np.zeros(n_rows, dtype=np.int64)
    j = np.arange(n_rows)
    mean = total / n_rows
    if mean >= lo:
        mean = min(mean, float(hi))
        base = math.floor(mean + 1e-9)
        m = round((mean - base) * n_rows)
        out[:] = base
    else:
        base = 0
        m = min(n_rows, max(0, round(total / quantum)))
    if m:
        on = np.flatnonzero(
            np.floor((j + 1) * m / n_rows + phase) > np.floor(j * m / n_rows + phase)
        )[:m]
        if base:
            out[on] += 1
        else:
            tot = round(min(max(total, m * lo), m * hi))
            out[on] = np.diff(np.floor(np.arange(m + 1) * tot / m + 1e-9)).astype(np.int64)
    return out


def pwm2d_bars(
    fill: np.ndarray,
    cell_grid: np.ndarray,
    process: ProcessProfile,
    n_rows: int,
    only_rows: np.ndarray | None = None,
) -> tuple[list[list[tuple[int, int]]], int, int]:
    """Clear intervals (grid units) of ``n_rows`` rows of one band (the pwm2d halftone).

    ``fill`` is (n, s), the design fill at ``s`` points inside each of the n cells of
    ``cell_grid``. The design does not vary along y, so each column of cells has one target,
    its mean fill. The halftone keeps the phase of the pulse-width carrier fixed: clear is
    always centred on the cell centres and dark on the cell boundaries (a carrier whose
    phase jumps puts error at low spatial frequency, which the photodiode blur passes).

    * A cell that needs less clear than the narrowest clear space (``A < min_space``, "low")
      is dark with clear *dashes* of that width, centred, in ``m`` of its rows (``m`` so the
      column's clear area is right), spread evenly along y from a golden-ratio phase per
      column so that neighbouring columns interleave.
    * Every other cell is clear between the dark lines on its two boundaries. A boundary
      between two such cells carries half the darkness of each; when that is at least the
      minimum line it is a solid line (its width dithered by one grid step along y to hit
      the mean), otherwise it is a *dashed* line of minimum-width dashes in some rows. A
      boundary next to a low cell gets only the other cell's half, added to the low cell's
      own dark margin; the film outside the square is clear.

    What cannot be made (grid, dash counts) is carried to the next element along x
    (``low_fill_rule = "diffuse"``; ``"drop"`` discards it). Needs ``pitch >= 2 min_line +
    min_space`` (low cells' margins). ``only_rows`` (n_rows,) bool: assemble only those
    rows (the others come back empty). Returns the rows' clear intervals, the number of
    cells/boundaries the min line/space rule turned into dashes, and the dashed columns.
    """
    g = process.grid_m
    ms = math.ceil(process.min_space_m / g - 1e-9)
    ml = math.ceil(process.min_line_m / g - 1e-9)
    p = np.diff(cell_grid).astype(np.int64)
    n = p.size
    f = np.clip(np.asarray(fill, dtype=float), 0.0, 1.0)
    amount = f.mean(1) * p  # clear per row of each cell, grid units
    low = amount < ms
    dark = p - amount  # darkness per row of each cell, grid units
    diffuse = process.low_fill_rule == "diffuse"
    # Each side of a non-low cell may carry at most ``cap`` of dark in any row, so that its
    # clear is >= min_space in every row and between any two rows (diagonally, and across
    # bands, whose rows are unrelated): the clear of every non-low cell always contains its
    # central ``p - 2 cap >= min_space``.
    cap = (p - ms) // 2
    kcl = np.zeros((n, n_rows), dtype=np.int64)  # low cells: clear dash width per row
    a_r = np.zeros((n + 1, n_rows), dtype=np.int64)  # dark of boundary b left of x_b
    c_r = np.zeros((n + 1, n_rows), dtype=np.int64)  # and right of x_b
    carry = 0.0  # darkness still owed (grid units per row)
    dashed = 0
    cols = 0
    for b in range(n + 1):
        # ---- boundary b (between cells b-1 and b)
        lft = b - 1 if b > 0 and not low[b - 1] else None
        rgt = b if b < n and not low[b] else None
        if lft is not None or rgt is not None:
            want = carry + (dark[lft] / 2 if lft is not None else 0.0)
            want += dark[rgt] / 2 if rgt is not None else 0.0
            want = max(want, 0.0)
            phase = (b * _GOLDEN + 0.5) % 1.0
            if lft is not None and rgt is not None or b in (0, n):
                # a line between two clear cells (or the clear film outside): each half
                # within its cell's cap; a line that cannot be min_line wide is not made
                cl = int(cap[lft]) if lft is not None else 0
                cr = int(cap[rgt]) if rgt is not None else 0
                hi = cl + cr
                if hi >= ml:
                    d = _spread(want * n_rows, n_rows, ml, ml, hi, phase)
                else:
                    d = np.zeros(n_rows, dtype=np.int64)
                if want < ml and d.any():
                    dashed += 1
                left = np.clip(d // 2, d - cr, cl)  # d <= cl + cr: both halves fit
                a_r[b] = left
                c_r[b] = d - left
            else:  # next to a low cell: only this side's half, merged with its margin
                side = lft if lft is not None else rgt
                d = np.full(n_rows, min(max(0, round(want)), int(cap[side])), dtype=np.int64)
                if lft is not None:
                    a_r[b] = d
                else:
                    c_r[b] = d
            got = d.mean()
            carry = (want - got) if diffuse else 0.0
        # ---- cell b, if low
        if b < n and low[b]:
            pi = int(p[b])
            want_clear = max(0.0, pi - (dark[b] + carry))
            hi = max(ms, min(pi - 2 * ml, 2 * ms))  # dark margins >= min_line each side
            k = _spread(want_clear * n_rows, n_rows, ms, ms, hi, (b * _GOLDEN) % 1.0)
            kcl[b] = k
            if k.any():
                cols += 1
            got_dark = pi - k.mean()
            carry = (dark[b] + carry - got_dark) if diffuse else 0.0
    rows: list[list[tuple[int, int]]] = []
    for j in range(n_rows):
        if only_rows is not None and not only_rows[j]:
            rows.append([])  # not assembled (a strip): the caller drops this row
            continue
        clear: list[tuple[int, int]] = []
        for i in range(n):
            a0, pi = int(cell_grid[i]), int(p[i])
            if low[i]:
                kj = int(kcl[i, j])
                if kj:
                    x = a0 + (pi - kj) // 2
                    clear.append((x, x + kj))
            else:
                lo_x, hi_x = a0 + int(c_r[i, j]), a0 + pi - int(a_r[i + 1, j])
                if hi_x > lo_x:
                    clear.append((lo_x, hi_x))
        merged: list[tuple[int, int]] = []
        for x0, x1 in clear:
            if merged and x0 <= merged[-1][1]:
                merged[-1] = (merged[-1][0], max(merged[-1][1], x1))
            else:
                merged.append((x0, x1))
        rows.append(merged)
    return rows, dashed, cols


def _intervals_to_profile(
    clear: list[tuple[int, int]], total: int, g: float, x0: float, process: ProcessProfile
):
    """Piecewise-constant profile (edges_m, grey, t_print) from merged clear intervals."""
    edges = [0]
    vals = []
    pos = 0
    for a, b in clear:
        if a > pos:
            edges.append(a)
            vals.append(0.0)
        edges.append(b)
        vals.append(1.0)
        pos = b
    if pos < total:
        edges.append(total)
        vals.append(0.0)
    edges_m = x0 + np.asarray(edges, dtype=np.float64) * g
    grey = np.asarray(vals)
    return edges_m, grey, process.printed_transmittance(grey)


def _feature_widths(edges_m: np.ndarray, grey: np.ndarray, inner: bool = True):
    """Widths of clear and dark runs (``inner``: runs touching the square's edge that are
    clear continue into the clear film outside, so only dark edge runs are kept)."""
    w = np.diff(edges_m)
    clear = [wi for wi, gi in zip(w, grey) if gi > 0.5]
    dark = [wi for wi, gi in zip(w, grey) if gi <= 0.5]
    if inner and len(w) and grey[0] > 0.5:
        clear = clear[1:]
    if inner and len(w) > 1 and grey[-1] > 0.5 and clear:
        clear = clear[:-1]
    return clear, dark


# ------------------------------------------------------------------------------ build
def _grey_diffuse(t: np.ndarray, process: ProcessProfile) -> np.ndarray:
    """Quantised grey levels for target transmittances, 1-D error diffusion along x.

    The error of each strip (in transmittance) is carried into the next one, so the 8-bit
    quantisation becomes high-frequency noise that the photodiode blur removes.
    """
    levels = process.grey_levels - 1
    lo, hi = process.t_range
    out = np.empty_like(t)
    carry = 0.0
    for i, ti in enumerate(t):
        want = min(max(ti + carry, lo), hi)
        q = round(float(process.grey_for(want)) * levels) / levels
        out[i] = q
        carry = ti + carry - float(process.printed_transmittance(q))
    return out


def _band_art(
    mask, params, geometry, process, stats: HalftoneStats, x_off: np.ndarray, strip_rows=None
) -> list[MaskArt]:
    """Art of every band; detector k's art starts at mask-local x = -W/2 + x_off[k] (the
    square's edge moved onto the sheet's addressable grid) and lies on that grid."""
    w = geometry.mask_side_m
    half = w / 2
    g = process.grid_m
    total = round(w / g)
    edges_y = mask.band_edges(geometry).detach().cpu().numpy()
    arts: list[MaskArt] = []
    per_det: list[list[BandArt]] = [[] for _ in range(4)]
    if process.method == "grey":
        sg = max(1, round(process.grey_strip_m / g))
        steps = np.unique(np.concatenate([np.arange(0, total, sg), [total]]))
        for k in range(4):
            xe = -half + x_off[k] + steps * g
            tm = _cell_means(mask, geometry, xe, 16)
            for r in range(tm.shape[1]):
                if edges_y[k, r + 1] - edges_y[k, r] <= _EMPTY_M:
                    continue
                t = tm[k, r]
                grey = _grey_diffuse(t, process)
                keep = np.concatenate([[True], grey[1:] != grey[:-1]])
                idx = np.flatnonzero(keep)
                e = np.concatenate([xe[idx], [xe[-1]]])
                gm = grey[idx]
                y0, y1 = float(edges_y[k, r]), float(edges_y[k, r + 1])
                tp = process.printed_transmittance(gm)
                per_det[k].append(BandArt(k, r, y0, y1, e, gm, tp))
    elif process.halftone == "pwm2d" and params.kind != "freeform":
        stats.halftone = "pwm2d"
        ncell = max(1, round(w / process.halftone_pitch_m))
        cell_grid = np.round(np.linspace(0, total, ncell + 1)).astype(np.int64)
        n_sub = 16
        frac = (np.arange(n_sub) + 0.5) / n_sub
        for k in range(4):
            xe = -half + x_off[k] + cell_grid * g
            xs = (xe[:-1, None] + np.diff(xe)[:, None] * frac[None, :]).ravel()
            prof = design_profiles(mask, geometry, xs)
            fills = process.grey_for(prof.reshape(4, prof.shape[1], ncell, n_sub)[k])
            for r in range(fills.shape[0]):
                y0, y1 = float(edges_y[k, r]), float(edges_y[k, r + 1])
                if y1 - y0 <= _EMPTY_M:
                    continue
                # rows stay >= row_m after their edges are snapped to the grid (<= 1 step)
                n_rows = max(1, math.floor((y1 - y0) / (process.row_m + g) + 1e-9))
                keep = np.ones(n_rows + 1, dtype=bool)
                if strip_rows is not None and n_rows > 2 * strip_rows:
                    keep[strip_rows : n_rows - strip_rows] = False
                rows, adj, ndash = pwm2d_bars(fills[r], cell_grid, process, n_rows, keep)
                stats.cells += ncell * n_rows
                stats.adjusted += adj
                stats.dashed += ndash
                ye = np.linspace(y0, y1, n_rows + 1)
                j0 = 0
                for j in range(1, n_rows + 1):  # rows with the same art are one BandArt
                    if j < n_rows and keep[j] == keep[j0] and (rows[j] == rows[j0]):
                        continue
                    if not keep[j0]:
                        j0 = j
                        continue
                    e, grey, tp = _intervals_to_profile(
                        rows[j0], total, g, -half + x_off[k], process
                    )
                    cw, dw = _feature_widths(e, grey)
                    if cw:
                        stats.min_clear_m = min(stats.min_clear_m, float(min(cw)))
                    if dw:
                        stats.min_dark_m = min(stats.min_dark_m, float(min(dw)))
                    per_det[k].append(BandArt(k, r, float(ye[j0]), float(ye[j]), e, grey, tp))
                    j0 = j
                stats.min_row_m = min(stats.min_row_m, (y1 - y0) / n_rows)
    else:  # 1-D pwm (also pwm2d profiles for freeform masks, which vary along y)
        stats.halftone = "pwm"
        ncell = max(1, round(w / process.halftone_pitch_m))
        cell_grid = np.round(np.linspace(0, total, ncell + 1)).astype(np.int64)
        min_row = max(process.min_line_m, process.min_space_m)
        for k in range(4):
            xe = -half + x_off[k] + cell_grid * g
            tm = _cell_means(mask, geometry, xe, 32)
            for r in range(tm.shape[1]):
                y0, y1 = float(edges_y[k, r]), float(edges_y[k, r + 1])
                if y1 - y0 <= _EMPTY_M:
                    continue
                n_rows = max(1, round((y1 - y0) / process.halftone_pitch_m))
                while n_rows > 1 and (y1 - y0) / n_rows < min_row:
                    n_rows -= 1
                rows, adj = pwm_bars(tm[k, r], cell_grid, process, n_rows)
                stats.cells += ncell * n_rows
                stats.adjusted += adj
                ye = np.linspace(y0, y1, n_rows + 1)
                for j, clear in enumerate(rows):
                    e, grey, tp = _intervals_to_profile(clear, total, g, -half + x_off[k], process)
                    cw, dw = _feature_widths(e, grey)
                    if cw:
                        stats.min_clear_m = min(stats.min_clear_m, float(min(cw)))
                    if dw:
                        stats.min_dark_m = min(stats.min_dark_m, float(min(dw)))
                    per_det[k].append(BandArt(k, r, float(ye[j]), float(ye[j + 1]), e, grey, tp))
                stats.min_row_m = min(stats.min_row_m, (y1 - y0) / n_rows)
    for k in range(4):
        arts.append(MaskArt(k, DETECTOR_NAMES[k], (0, 0, 0, 0), per_det[k]))
    return arts


def _snap(v: float, g_mm: float) -> float:
    return round(round(v / g_mm) * g_mm, 9)


def _snap_mask(lay: Layout, ma: MaskArt, g_mm: float) -> None:
    """Move the y edges of a mask's rows onto the addressable grid of the sheet (x is built
    on it, see ``_band_art``); rows that snapping empties are dropped. The art then
    rasterises exactly at the printer's resolution and its multiples."""
    k = ma.detector
    py = lay.geometry.photodiode_xy_m[k, 1]
    oy = lay.origin_mm[1]
    for b in ma.bands:
        y0, y1 = lay.local_to_sheet_y(k, [b.y0_m, b.y1_m])
        b.y0_m = float((np.round(y0 / g_mm) * g_mm - oy) / MM_PER_M - py)
        b.y1_m = float((np.round(y1 / g_mm) * g_mm - oy) / MM_PER_M - py)
    ma.bands = [b for b in ma.bands if b.y1_m - b.y0_m > _EMPTY_M]


def _project_version() -> str:
    try:
        from importlib.metadata import version

        return version("minimalist-vio")
    except Exception:  # not installed: fall back to the package's own version string
        from optics import __version__

        return __version__


def describe_params(params: MaskParams) -> str:
    if params.kind == "freeform":
        n = params.pixels.shape[-1]
        return f"kind=freeform  pixels={n}x{n}  T=[{params.t_min:.5g}, {params.t_max:.5g}]"
    return (
        f"kind={params.kind}  xi0={params.xi0:.4f} cyc/W  sigma={params.sigma:.4f}  "
        f"alpha={params.alpha:.4f}  T=[{params.t_min:.5g}, {params.t_max:.5g}]"
    )


def describe_process(process: ProcessProfile) -> str:
    if process.method == "binary":
        return (
            f"process: {process.name} (binary {process.halftone}, pitch "
            f"{process.halftone_pitch_m * 1e6:.0f} um, "
            f"min line/space {process.min_line_m * 1e6:.0f}/{process.min_space_m * 1e6:.0f} um, "
            f"T clear/dark {process.t_clear:.4g}/{process.t_dark:.3g})"
        )
    return (
        f"process: {process.name} (grey, strips {process.grey_strip_m * 1e6:.0f} um, "
        f"{process.grey_levels} levels, T {process.t_range[0]:.5g}..{process.t_range[1]:.4g})"
    )


def build_layout(
    params: MaskParams,
    geometry: SensorGeometry,
    process: ProcessProfile,
    *,
    title: str = "",
    source: str = "",
    version: str | None = None,
    strip_rows: int | None = None,
) -> Layout:
    """The sheet for a mask set on a process (see the module docstring).

    ``version``: the project version printed in the text block (default: this one; an
    artwork is rebuilt with the version it was made with). ``strip_rows`` (pwm2d only): keep
    only the first and last ``strip_rows`` halftone rows of each band, exactly as in the full
    sheet (the dash schedule is that of the whole band); a representative strip for property
    tests of the halftone, not printable artwork."""
    mask = Mask(params, learnable=False)
    w_mm = geometry.mask_side_m * MM_PER_M
    d_mm = geometry.pitch_m * MM_PER_M
    block = d_mm / 2 + w_mm / 2  # half extent of the four squares
    reg_off = block + 5.0  # registration mark centres
    side = 22.5  # margin from the block to the sheet edge, left/right (80 mm sheet)
    top = 14.0  # orientation mark and labels above the block
    text_lines = 7
    line_h = 2.4
    bottom = 8.0 + 6.0 + text_lines * line_h + 4.0
    width = 2 * (block + side)
    height = top + 2 * block + bottom
    origin = (width / 2, bottom + block)
    stats = HalftoneStats()
    g_mm = process.grid_m * MM_PER_M
    sgn = -1.0 if process.mirror else 1.0
    x_off = np.zeros(4)
    for k in range(4):
        px = geometry.photodiode_xy_m[k, 0]
        edge = origin[0] + sgn * (px - geometry.mask_side_m / 2) * MM_PER_M
        x_off[k] = sgn * (_snap(edge, g_mm) - edge) / MM_PER_M
    masks = _band_art(mask, params, geometry, process, stats, x_off, strip_rows)
    lay = Layout(
        width_mm=round(width, 6),
        height_mm=round(height, 6),
        origin_mm=origin,
        mirror=process.mirror,
        params=params,
        geometry=geometry,
        process=process,
        masks=masks,
        halftone=stats,
    )
    # ---- the art is on the printer's addressable grid of the sheet; snap y and the sheet
    lay.width_mm = round(round(width / g_mm) * g_mm, 9)
    lay.height_mm = round(round(height / g_mm) * g_mm, 9)
    half = geometry.mask_side_m / 2
    for ma in masks:
        _snap_mask(lay, ma, g_mm)
    # ---- mask rectangles
    for ma in masks:
        k = ma.detector
        xs = sorted(lay.local_to_sheet_x(k, [-half, half]).tolist())
        ys = lay.local_to_sheet_y(k, [-half, half]).tolist()
        ma.square_mm = (
            _snap(xs[0], g_mm),
            _snap(ys[0], g_mm),
            _snap(xs[1], g_mm),
            _snap(ys[1], g_mm),
        )
        for b in ma.bands:
            y0, y1 = lay.local_to_sheet_y(k, [b.y0_m, b.y1_m]).tolist()
            xe = lay.local_to_sheet_x(k, b.edges_m)
            for i, gv in enumerate(b.grey):
                if gv >= 1.0:
                    continue  # no ink: the film is left clear
                xa, xb = sorted((float(xe[i]), float(xe[i + 1])))
                lay.rects.append(
                    Rect(
                        _snap(xa, g_mm),
                        _snap(y0, g_mm),
                        _snap(xb, g_mm),
                        _snap(y1, g_mm),
                        float(gv),
                        "mask",
                        k,
                    )
                )
    # ---- labels, crop marks
    for ma in masks:
        x0, y0, x1, y1 = ma.square_mm
        cx = 0.5 * (x0 + x1)
        top_row = geometry.photodiode_xy_m[ma.detector, 1] > 0
        ly = y1 + 1.6 if top_row else y0 - 3.0
        lay.texts.append(Text(cx, ly, 1.8, ma.name, "middle"))
        g0, ln = 0.3, 0.9
        for xc, sx in ((x0, -1), (x1, 1)):
            for yc, sy in ((y0, -1), (y1, 1)):
                lay.polys.append(
                    Poly(((xc + sx * g0, yc), (xc + sx * (g0 + ln), yc)), width_mm=0.1)
                )
                lay.polys.append(
                    Poly(((xc, yc + sy * g0), (xc, yc + sy * (g0 + ln))), width_mm=0.1)
                )
    # ---- registration marks: circle + cross at the four corners around the block
    ox, oy = origin
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = ox + sx * reg_off, oy + sy * reg_off
            r = 1.5
            pts = tuple(
                (cx + r * math.cos(a), cy + r * math.sin(a))
                for a in np.linspace(0, 2 * math.pi, 49)[:-1]
            )
            lay.polys.append(Poly(pts, width_mm=0.1, closed=True))
            lay.polys.append(Poly(((cx - 2.2, cy), (cx + 2.2, cy)), width_mm=0.1))
            lay.polys.append(Poly(((cx, cy - 2.2), (cx, cy + 2.2)), width_mm=0.1))
    # ---- orientation mark: arrow along the direction of motion, side note
    s = -1.0 if lay.mirror else 1.0
    ay = oy + block + 7.5
    tail, tip = ox - s * 6.0, ox + s * 6.0
    lay.polys.append(Poly(((tail, ay), (tip - s * 1.6, ay)), width_mm=0.35))
    lay.polys.append(
        Poly(
            ((tip, ay), (tip - s * 1.8, ay + 0.9), (tip - s * 1.8, ay - 0.9)),
            fill=True,
            closed=True,
        )
    )
    lay.texts.append(Text(tip + s * 1.0, ay - 0.6, 1.8, "motion +x", "start" if s > 0 else "end"))
    side_note = (
        "PRINTED SIDE FACES PHOTODIODES (as seen from them)"
        if not lay.mirror
        else "PRINTED SIDE FACES GROUND (artwork mirrored)"
    )
    lay.texts.append(Text(ox, ay + 2.6, 1.5, side_note, "middle"))
    # ---- 10 mm scale bar
    sb_y = oy - block - 8.0 - 1.5
    sb_x0 = ox - 5.0
    lay.rects.append(Rect(sb_x0, sb_y, sb_x0 + 10.0, sb_y + 0.4, 0.0, "mark"))
    for t in (0.0, 5.0, 10.0):
        xa = sb_x0 + t - (0.1 if t == 10.0 else 0.0) - (0.05 if t == 5.0 else 0.0)
        lay.rects.append(Rect(xa, sb_y, xa + 0.1, sb_y + 1.2, 0.0, "mark"))
    lay.texts.append(Text(sb_x0 + 10.0 + 1.0, sb_y, 1.6, "10 mm", "start"))
    # ---- text block
    version = version or _project_version()
    lines = [
        f"minimalist-vio mask set, project version {version}",
        describe_params(params),
        (
            f"h_nom={geometry.h_nom_m * 1e3:.2f} mm  f={geometry.mask_distance_m * 1e3:.2f} mm  "
            f"W={w_mm:.2f} mm  pitch={d_mm:.2f} mm  PD={geometry.photodiode_side_m * 1e3:.3f} mm  "
            f"gate={'on' if geometry.gate_to_shared else 'off'}"
        ),
        describe_process(process),
        "order: cos+ (-x,+y)  cos- (-x,-y)  sin+ (+x,+y)  sin- (+x,-y); sheet at 1:1 scale",
        f"source: {source}" if source else "source: (in memory)",
        f"title: {title}" if title else "",
    ]
    ty = sb_y - 4.0
    tx = 3.0
    for line in lines:
        if line:
            lay.texts.append(Text(tx, ty, 1.3, line, "start"))
        ty -= line_h
    lay.metadata = {
        "title": title,
        "source": source,
        "version": version,
        "lines": [ln for ln in lines if ln],
        "params": describe_params(params),
        "process": process.name,
    }
    return lay
