"""Reading artwork back: the geometry actually in an SVG, PDF or GDSII file.

``check-mask FILE.svg|pdf|gds`` judges the file, not the design embedded in it. This module
owns that join:

* :func:`read_artwork` parses the file with a real parser for its format (SVG:
  ``xml.etree`` with units, ``viewBox`` and nested ``transform``; PDF: the objects and the
  page's content stream, uncompressed or Flate, with ``cm``/``q``/``Q``; GDSII: ``gdstk``,
  flattened, in um) into sheet millimetres (origin bottom-left, y up, as :class:`Layout`)
  and reads the design embedded in it (SVG ``<metadata>``, PDF Info ``/MaskFab``, GDSII
  labels on ``LAYER_META``);
* :func:`compare_artwork` rebuilds the expected sheet from that design, renders it with the
  same writer, reads it back with the same parser and compares the two: mask geometry
  exactly (the union of the dark, or each grey level's, area per mask on a 1 nm lattice) and
  marks (registration, crop, scale bar, arrow; their bounding boxes within 1 um).

Anything the parser does not understand (curves, clip paths, images, rotated shapes in a
mask, colour fills, object streams, ...) raises :class:`ArtworkError` naming the file and
the construct: a file is measured correctly or refused, never passed unread.
"""

from __future__ import annotations

import json
import math
import re
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from .writers import write_artwork

ARTWORK_SUFFIXES = (".svg", ".pdf", ".gds")
NM_PER_MM = 1e6
PT_PER_MM = 72.0 / 25.4
SVG_NS = "{http://www.w3.org/2000/svg}"
_MARK_TOL_MM = 1e-3  # marks compared within 1 um


class ArtworkError(ValueError):
    """An artwork file that cannot be read (names the file and what is wrong)."""


@dataclass
class Artwork:
    """Geometry of one artwork file in sheet mm (y up).

    ``rects``: (n, 5) filled axis-aligned rectangles x0, y0, x1, y1, grey (0 black, 1
    white); ``mask_hint``: (n,) True where the format says the rectangle is mask art (SVG
    ``<g id="masks">``, GDSII layer 1; every rectangle in a PDF); ``shapes``: bounding boxes
    (m, 4) of every other drawn element (paths, polygons, strokes); ``sheet_mm``: (w, h);
    ``metadata``: the embedded ``mask_fab`` dictionary.
    """

    path: str
    fmt: str
    sheet_mm: tuple[float, float]
    rects: np.ndarray
    mask_hint: np.ndarray
    shapes: np.ndarray
    metadata: dict = field(default_factory=dict)


def _bad(path, why: str) -> ArtworkError:
    return ArtworkError(f"cannot read artwork {str(path)!r}: {why}")


def _metadata(path, text: str | None) -> dict:
    if text is None or not text.strip():
        raise _bad(path, "no mask_fab metadata (not exported by mvio export-mask?)")
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise _bad(path, f"its mask_fab metadata is not valid JSON ({e})") from e
    if not isinstance(meta, dict) or not isinstance(meta.get("mask_fab"), dict):
        keys = sorted(meta) if isinstance(meta, dict) else type(meta).__name__
        raise _bad(path, f"its metadata is not mask_fab's (found {keys})")
    meta = meta["mask_fab"]
    for key in ("geometry", "process_profile"):
        if not isinstance(meta.get(key), dict):
            raise _bad(path, f"its mask_fab metadata lacks the {key!r} table")
    if "mask" not in meta:
        raise _bad(path, "freeform designs are not embedded in artwork; check the mask TOML")
    return meta


# ---------------------------------------------------------------------------- affine
def _mul(a: tuple, b: tuple) -> tuple:
    """Affine ``a @ b`` for (a, b, c, d, e, f): x' = a x + c y + e, y' = b x + d y + f."""
    a0, b0, c0, d0, e0, f0 = a
    a1, b1, c1, d1, e1, f1 = b
    return (
        a0 * a1 + c0 * b1,
        b0 * a1 + d0 * b1,
        a0 * c1 + c0 * d1,
        b0 * c1 + d0 * d1,
        a0 * e1 + c0 * f1 + e0,
        b0 * e1 + d0 * f1 + f0,
    )


def _apply(m: tuple, pts: np.ndarray) -> np.ndarray:
    a, b, c, d, e, f = m
    x, y = pts[:, 0], pts[:, 1]
    return np.stack([a * x + c * y + e, b * x + d * y + f], axis=1)


_ID = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0)


def _box_or_none(pts: np.ndarray, tol: float):
    """(x0, y0, x1, y1) when the 4 corners ``pts`` form an axis-aligned rectangle."""
    xs, ys = np.unique(np.round(pts[:, 0] / tol)), np.unique(np.round(pts[:, 1] / tol))
    if xs.size <= 2 and ys.size <= 2:
        return (pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max())
    return None


def _bbox(pts: np.ndarray) -> list[float]:
    return [pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max()]


# ------------------------------------------------------------------------------- SVG
_UNIT_MM = {"mm": 1.0, "cm": 10.0, "in": 25.4, "pt": 25.4 / 72, "pc": 25.4 / 6, "px": 25.4 / 96}
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _length_mm(path, v: str | None, what: str) -> float | None:
    if v is None:
        return None
    m = re.fullmatch(rf"\s*({_NUM})\s*([a-z%]*)\s*", v)
    if not m or m.group(2) not in (*_UNIT_MM, ""):
        raise _bad(path, f"svg {what} {v!r} is not a length in mm, cm, in, pt, pc or px")
    return float(m.group(1)) * _UNIT_MM[m.group(2) or "px"]


def _svg_transform(path, s: str | None) -> tuple:
    m = _ID
    if not s:
        return m
    for name, args in re.findall(r"(\w+)\s*\(([^)]*)\)", s):
        v = [float(x) for x in re.findall(_NUM, args)]
        if name == "matrix" and len(v) == 6:
            t = tuple(v)
        elif name == "translate" and len(v) in (1, 2):
            t = (1, 0, 0, 1, v[0], v[1] if len(v) == 2 else 0.0)
        elif name == "scale" and len(v) in (1, 2):
            t = (v[0], 0, 0, v[-1], 0, 0)
        elif name == "rotate" and len(v) in (1, 3):
            r = math.radians(v[0])
            t = (math.cos(r), math.sin(r), -math.sin(r), math.cos(r), 0, 0)
            if len(v) == 3:
                t = _mul(_mul((1, 0, 0, 1, v[1], v[2]), t), (1, 0, 0, 1, -v[1], -v[2]))
        elif name in ("skewX", "skewY") and len(v) == 1:
            k = math.tan(math.radians(v[0]))
            t = (1, 0, k, 1, 0, 0) if name == "skewX" else (1, k, 0, 1, 0, 0)
        else:
            raise _bad(path, f"svg transform {name}({args}) is not understood")
        m = _mul(m, t)
    return m


def _style(el) -> dict:
    d = {k: v for k, v in el.attrib.items()}
    for part in (el.get("style") or "").split(";"):
        if ":" in part:
            k, v = part.split(":", 1)
            d[k.strip()] = v.strip()
    return d


_NAMED = {"black": 0.0, "white": 1.0}


def _grey_of(path, v: str) -> float | None:
    v = v.strip().lower()
    if v in ("none", "transparent"):
        return None
    if v in _NAMED:
        return _NAMED[v]
    m = re.fullmatch(r"#([0-9a-f]{3}|[0-9a-f]{6})", v)
    if m:
        h = m.group(1)
        rgb = (
            [int(c * 2, 16) for c in h]
            if len(h) == 3
            else [int(h[i : i + 2], 16) for i in (0, 2, 4)]
        )
    else:
        m = re.fullmatch(r"rgb\(\s*(\d+)\s*,\s*(\d+)\s*,\s*(\d+)\s*\)", v)
        if not m:
            raise _bad(path, f"svg colour {v!r} is not understood")
        rgb = [int(x) for x in m.groups()]
    if len(set(rgb)) != 1:
        raise _bad(path, f"svg colour {v!r} is not a grey (masks are printed in grey)")
    return rgb[0] / 255.0


def _svg_path_points(path, d: str) -> list[np.ndarray]:
    """Subpaths of a path made of straight segments (M L H V Z, absolute or relative)."""
    toks = re.findall(rf"[MLHVZmlhvz]|{_NUM}", d)
    bad = re.sub(rf"[MLHVZmlhvz]|{_NUM}|[\s,]", "", d)
    if bad:
        raise _bad(path, f"svg path command(s) {sorted(set(bad))!r} (curves) are not read")
    subs, cur, pos, start, cmd, i = [], [], (0.0, 0.0), (0.0, 0.0), None, 0
    while i < len(toks):
        t = toks[i]
        if t.isalpha():
            cmd = t
            i += 1
            if cmd in "Zz":
                if cur:
                    cur.append(start)
                pos = start
            continue
        if cmd is None:
            raise _bad(path, f"svg path {d[:40]!r} does not start with a command")
        rel = cmd.islower()
        c = cmd.upper()
        if c in "ML":
            x, y = float(toks[i]), float(toks[i + 1])
            i += 2
            if rel:
                x, y = pos[0] + x, pos[1] + y
            if c == "M":
                if cur:
                    subs.append(cur)
                cur, start = [(x, y)], (x, y)
                cmd = "l" if rel else "L"
            else:
                cur.append((x, y))
            pos = (x, y)
        elif c == "H":
            x = float(toks[i]) + (pos[0] if rel else 0.0)
            i += 1
            pos = (x, pos[1])
            cur.append(pos)
        elif c == "V":
            y = float(toks[i]) + (pos[1] if rel else 0.0)
            i += 1
            pos = (pos[0], y)
            cur.append(pos)
        else:
            i += 1
    if cur:
        subs.append(cur)
    return [np.asarray(s, dtype=float) for s in subs]


def read_svg(path: Path, data: bytes) -> Artwork:
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise _bad(path, f"not well-formed SVG/XML ({e})") from e
    if root.tag != SVG_NS + "svg":
        raise _bad(path, f"the root element is {root.tag!r}, not an SVG <svg>")
    vb = [float(x) for x in re.findall(_NUM, root.get("viewBox") or "")]
    w_mm = _length_mm(path, root.get("width"), "width")
    h_mm = _length_mm(path, root.get("height"), "height")
    if len(vb) != 4 or vb[2] <= 0 or vb[3] <= 0:
        raise _bad(path, f"svg viewBox {root.get('viewBox')!r} is missing or not 4 numbers")
    w_mm = w_mm if w_mm is not None else vb[2] * _UNIT_MM["px"]
    h_mm = h_mm if h_mm is not None else vb[3] * _UNIT_MM["px"]
    sx, sy = w_mm / vb[2], h_mm / vb[3]
    if not math.isclose(sx, sy, rel_tol=1e-6):  # else preserveAspectRatio would apply
        raise _bad(path, f"svg viewBox aspect differs from width/height ({sx} vs {sy} mm/unit)")
    # user units -> sheet mm with y up
    base = (sx, 0.0, 0.0, -sy, -vb[0] * sx, h_mm + vb[1] * sy)
    md = root.find(SVG_NS + "metadata")
    meta = _metadata(path, "".join(md.itertext()) if md is not None else None)
    rects, hints, shapes = [], [], []
    skip = {"title", "desc", "metadata", "text", "tspan", "defs", "namedview", "style"}

    def walk(el, m, inherited: dict, in_masks: bool) -> None:
        tag = el.tag.split("}")[-1]
        if tag in skip or not el.tag.startswith(SVG_NS):
            return  # text is not mask geometry; foreign (sodipodi:...) elements draw nothing
        st = {**inherited, **{k: v for k, v in _style(el).items() if k != "transform"}}
        for k in ("clip-path", "mask", "filter"):
            if st.get(k, "none") != "none" and k in _style(el):
                raise _bad(path, f"svg {k} on <{tag}> is not read")
        for k in ("opacity", "fill-opacity"):
            if k in _style(el) and float(_style(el)[k]) != 1.0:
                raise _bad(path, f"svg {k}={_style(el)[k]} on <{tag}> is not read")
        m = _mul(m, _svg_transform(path, el.get("transform")))
        in_masks = in_masks or el.get("id") == "masks"
        if tag in ("svg", "g"):
            if tag == "svg" and el is not root:
                raise _bad(path, "nested <svg> elements are not read")
            for ch in el:
                walk(ch, m, st, in_masks)
            return
        fill = _grey_of(path, st.get("fill", "black"))
        stroke = st.get("stroke", "none")
        if tag == "rect":
            if float(el.get("rx") or 0) or float(el.get("ry") or 0):
                raise _bad(path, "svg <rect> with rounded corners is not read")
            x, y = float(el.get("x") or 0), float(el.get("y") or 0)
            w, h = float(el.get("width") or 0), float(el.get("height") or 0)
            pts = _apply(m, np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]]))
            box = _box_or_none(pts, 1e-9)
            if fill is not None and box is not None and (stroke == "none"):
                rects.append([*box, fill])
                hints.append(in_masks)
            else:
                if in_masks:
                    raise _bad(path, "a rotated, skewed or stroked <rect> in the masks group")
                shapes.append(_bbox(pts))
        elif tag in ("path", "polygon", "polyline", "line"):
            if in_masks:
                raise _bad(path, f"svg <{tag}> in the masks group (only <rect> is read there)")
            if tag == "path":
                subs = _svg_path_points(path, el.get("d") or "")
            elif tag == "line":
                subs = [
                    np.array(
                        [
                            [float(el.get(k) or 0) for k in ("x1", "y1")],
                            [float(el.get(k) or 0) for k in ("x2", "y2")],
                        ]
                    )
                ]
            else:
                v = [float(x) for x in re.findall(_NUM, el.get("points") or "")]
                subs = [np.asarray(v, dtype=float).reshape(-1, 2)]
            for s in subs:
                if len(s):
                    shapes.append(_bbox(_apply(m, s)))
        elif tag in ("circle", "ellipse", "image", "use", "symbol", "pattern", "foreignObject"):
            raise _bad(path, f"svg <{tag}> elements are not read")

    walk(root, base, {}, False)
    return _artwork(path, "svg", (w_mm, h_mm), rects, hints, shapes, meta)


def _artwork(path, fmt, sheet, rects, hints, shapes, meta) -> Artwork:
    return Artwork(
        str(path),
        fmt,
        (float(sheet[0]), float(sheet[1])),
        np.asarray(rects, dtype=float).reshape(-1, 5),
        np.asarray(hints, dtype=bool),
        np.asarray(shapes, dtype=float).reshape(-1, 4),
        meta,
    )


# ------------------------------------------------------------------------------- PDF
_PDF_TOK = re.compile(
    rb"\s*(?:(%[^\r\n]*)|(<<|>>|\[|\]|\{|\})|(/[^\s/\[\]()<>{}%]*)|(\()|(<[0-9A-Fa-f\s]*>)"
    rb"|([-+]?(?:\d+\.?\d*|\.\d+))|([^\s/\[\]()<>{}%]+))"
)


class _PdfRef(tuple):
    pass


def _pdf_literal(buf: bytes, i: int) -> tuple[bytes, int]:
    """A literal string starting after its ``(`` at ``buf[i]``: (bytes, index after ``)``)."""
    out, depth = bytearray(), 1
    esc = {b"n": b"\n", b"r": b"\r", b"t": b"\t", b"b": b"\b", b"f": b"\f"}
    while i < len(buf):
        c = buf[i : i + 1]
        if c == b"\\":
            n = buf[i + 1 : i + 2]
            if n in esc:
                out += esc[n]
                i += 2
            elif n.isdigit():
                m = re.match(rb"[0-7]{1,3}", buf[i + 1 : i + 4])
                out.append(int(m.group(0), 8) & 255)
                i += 1 + len(m.group(0))
            elif n in (b"\r", b"\n"):
                i += 2
            else:
                out += n
                i += 2
            continue
        if c == b"(":
            depth += 1
        elif c == b")":
            depth -= 1
            if depth == 0:
                return bytes(out), i + 1
        out += c
        i += 1
    raise ValueError("unterminated string")


def _pdf_tokens(buf: bytes, i: int = 0):
    while True:
        m = _PDF_TOK.match(buf, i)
        if not m or m.end() == i:
            return
        i = m.end()
        if m.group(1):
            continue
        if m.group(4):
            s, i = _pdf_literal(buf, i)
            yield ("str", s), i
        elif m.group(5):
            yield ("str", bytes.fromhex(m.group(5)[1:-1].decode())), i
        elif m.group(6):
            yield ("num", float(m.group(6))), i
        elif m.group(3):
            yield ("name", m.group(3)[1:].decode("latin-1")), i
        elif m.group(2):
            yield ("delim", m.group(2).decode()), i
        else:
            yield ("op", m.group(7).decode("latin-1")), i


def _pdf_value(buf: bytes, i: int):
    """The object at ``buf[i]`` (``N G R`` folded into a ref) and the index after it."""
    toks, depth, end = [], 0, i
    for t, e in _pdf_tokens(buf, i):
        toks.append(t)
        end = e
        if t[0] == "delim" and t[1] in ("[", "<<"):
            depth += 1
        elif t[0] == "delim" and t[1] in ("]", ">>"):
            depth -= 1
        if depth <= 0:
            break
    folded = []
    for t in toks:
        if t == ("op", "R") and len(folded) >= 2 and folded[-1][0] == folded[-2][0] == "num":
            g, n = folded.pop(), folded.pop()
            folded.append(("ref", (int(n[1]), int(g[1]))))
        else:
            folded.append(t)
    pos = 0

    def build():
        nonlocal pos
        t = folded[pos]
        pos += 1
        if t == ("delim", "["):
            out = []
            while folded[pos] != ("delim", "]"):
                out.append(build())
            pos += 1
            return out
        if t == ("delim", "<<"):
            d = {}
            while folded[pos] != ("delim", ">>"):
                k = folded[pos]
                if k[0] != "name":
                    raise ValueError(f"dictionary key {k[1]!r} is not a name")
                pos += 1
                d[k[1]] = build()
            pos += 1
            return d
        if t[0] == "ref":
            return _PdfRef(t[1])
        return t[1]

    if not folded:
        raise ValueError("empty object")
    return build(), end


def read_pdf(path: Path, data: bytes) -> Artwork:
    if not data.startswith(b"%PDF-"):
        raise _bad(path, "not a PDF (no %PDF- header)")
    if b"%%EOF" not in data[-1024:]:
        raise _bad(path, "truncated PDF (no %%EOF at the end)")
    objs: dict[tuple[int, int], object] = {}
    streams: dict[tuple[int, int], bytes] = {}
    head = re.compile(rb"(?<![\d])(\d+)\s+(\d+)\s+obj\b")
    pos = 0
    try:
        while m := head.search(data, pos):
            key = (int(m.group(1)), int(m.group(2)))
            val, end = _pdf_value(data, m.end())
            objs[key] = val
            pos = end
            sm = re.match(rb"\s*stream\r?\n", data[end : end + 8])
            if isinstance(val, dict) and sm:
                s0 = end + sm.end()
                n = val.get("Length")
                if not isinstance(n, float | int):  # indirect: up to endstream, trimmed below
                    n = data.find(b"endstream", s0) - s0
                if n < 0 or s0 + n > len(data):
                    raise ValueError(f"stream of object {key[0]} runs past the end of the file")
                streams[key] = (s0, int(n))
                pos = s0 + int(n)
    except (ValueError, StopIteration, IndexError) as e:
        raise _bad(path, f"PDF object syntax not understood ({e})") from e

    def res(v):
        return objs.get(tuple(v)) if isinstance(v, _PdfRef) else v

    def stream(key) -> bytes:
        d = objs[key]
        s0, n = streams[key]
        ln = res(d.get("Length"))
        raw = data[s0 : s0 + int(ln if isinstance(ln, float | int) else n)]
        f = res(d.get("Filter"))
        f = [f] if isinstance(f, str) else (f or [])
        for name in f:
            if name != "FlateDecode":
                raise _bad(path, f"PDF stream filter /{name} is not read (only /FlateDecode)")
            if d.get("DecodeParms"):
                raise _bad(path, "PDF stream /DecodeParms (predictors) are not read")
            try:
                raw = zlib.decompress(raw)
            except zlib.error as e:
                raise _bad(path, f"a Flate stream is damaged ({e})") from e
        return raw

    if any(isinstance(v, dict) and v.get("Type") in ("ObjStm", "XRef") for v in objs.values()):
        raise _bad(path, "PDF object streams (PDF 1.5 compression) are not read")
    pages = [k for k, v in objs.items() if isinstance(v, dict) and v.get("Type") == "Page"]
    if len(pages) != 1:
        raise _bad(path, f"expected one page, found {len(pages)}")
    page = objs[pages[0]]
    mb = res(page.get("MediaBox"))
    if not (isinstance(mb, list) and len(mb) == 4):
        raise _bad(path, f"page /MediaBox {mb!r} not understood")
    mb = [float(res(x)) for x in mb]
    if page.get("Rotate") or page.get("UserUnit"):
        raise _bad(path, "page /Rotate or /UserUnit is not read")
    meta_text = None
    for v in objs.values():
        if isinstance(v, dict) and "MaskFab" in v:
            mf = res(v["MaskFab"])
            if isinstance(mf, bytes):
                meta_text = mf.decode("latin-1")
    meta = _metadata(path, meta_text)
    cont = res(page.get("Contents"))
    refs = page.get("Contents")
    refs = refs if isinstance(refs, list) else [refs]
    if not all(isinstance(r, _PdfRef) and tuple(r) in streams for r in refs) or cont is None:
        raise _bad(path, "the page has no content stream")
    content = b"\n".join(stream(tuple(r)) for r in refs)
    base = (1 / PT_PER_MM, 0, 0, 1 / PT_PER_MM, -mb[0] / PT_PER_MM, -mb[1] / PT_PER_MM)
    rects, shapes = _pdf_paint(path, content, base)
    w, h = (mb[2] - mb[0]) / PT_PER_MM, (mb[3] - mb[1]) / PT_PER_MM
    return _artwork(path, "pdf", (w, h), rects, [True] * len(rects), shapes, meta)


def _pdf_paint(path, content: bytes, base: tuple):
    """Filled rectangles and other shapes drawn by a content stream (in sheet mm)."""
    rects, shapes = [], []
    ctm, stack, fill = base, [], 0.0
    subs: list[tuple[str, np.ndarray]] = []  # ("re" | "poly", points in user space)
    cur: list = []
    ops = []
    try:
        for t, _ in _pdf_tokens(content):
            ops.append(t)
    except ValueError as e:
        raise _bad(path, f"PDF content stream not understood ({e})") from e
    args: list = []
    in_text = False
    for kind, v in ops:
        if kind != "op":
            args.append(v)
            continue
        op, a = v, args
        args = []
        if in_text:
            in_text = op != "ET"
            continue
        if op == "BT":
            in_text = True
        elif op == "q":
            stack.append((ctm, fill))
        elif op == "Q":
            if not stack:
                raise _bad(path, "PDF Q without q")
            ctm, fill = stack.pop()
        elif op == "cm":
            ctm = _mul(ctm, tuple(float(x) for x in a[-6:]))
        elif op == "g":
            fill = float(a[-1])
        elif op == "rg":
            if len(set(a[-3:])) != 1:
                raise _bad(path, f"PDF fill colour {a[-3:]} is not a grey")
            fill = float(a[-1])
        elif op == "k":
            if any(a[-4:-1]):
                raise _bad(path, f"PDF fill colour cmyk {a[-4:]} is not a grey")
            fill = 1.0 - float(a[-1])
        elif op in ("G", "RG", "K", "w", "J", "j", "M", "d", "ri", "i", "gs", "BMC", "BDC"):
            pass
        elif op in ("EMC", "MP", "DP"):
            pass
        elif op == "re":
            x, y, w, h = (float(u) for u in a[-4:])
            subs.append(("re", np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]])))
        elif op == "m":
            if cur:
                subs.append(("poly", np.asarray(cur)))
            cur = [(float(a[-2]), float(a[-1]))]
        elif op == "l":
            cur.append((float(a[-2]), float(a[-1])))
        elif op == "h":
            if cur:
                cur.append(cur[0])
        elif op in ("c", "v", "y"):
            raise _bad(path, "PDF curves (c, v, y) are not read")
        elif op in ("f", "F", "f*", "S", "s", "B", "B*", "b", "b*", "n"):
            if cur:
                subs.append(("poly", np.asarray(cur)))
                cur = []
            for sk, pts in subs:
                p = _apply(ctm, pts)
                box = _box_or_none(p, 1e-9) if sk == "re" else None
                if op in ("f", "F", "f*") and box is not None:
                    rects.append([*box, fill])
                elif op != "n":
                    shapes.append(_bbox(p))
            subs = []
        elif op in ("W", "W*"):
            raise _bad(path, "PDF clipping paths are not read")
        elif op in ("Do", "sh", "BI", "ID", "EI", "cs", "sc", "scn", "CS", "SC", "SCN"):
            raise _bad(path, f"PDF operator {op!r} (images, shadings, colour spaces) not read")
        else:
            raise _bad(path, f"PDF operator {op!r} is not understood")
    return rects, shapes


# ----------------------------------------------------------------------------- GDSII
def read_gds(path: Path, data: bytes) -> Artwork:
    import gdstk

    from .gds import LAYER_MASK, LAYER_META, LAYER_OUTLINE, META_PREFIX

    if len(data) < 4 or data[2:4] != b"\x00\x02":
        raise _bad(path, "not a GDSII stream (no HEADER record)")
    try:
        lib = gdstk.read_gds(str(path), unit=1e-6)
    except Exception as e:  # gdstk raises RuntimeError/IOError on damaged streams
        raise _bad(path, f"GDSII stream damaged or truncated ({e})") from e
    tops = lib.top_level()
    if len(tops) != 1:
        raise _bad(path, f"expected one top cell, found {len(tops)}")
    cell = tops[0].copy(tops[0].name + "_flat").flatten()
    chunks = {}
    for lb in cell.labels:
        if lb.layer == LAYER_META and lb.text.startswith(META_PREFIX):
            i, _, body = lb.text[len(META_PREFIX) :].partition(":")
            if i.isdigit():
                chunks[int(i)] = body
    meta = _metadata(path, "".join(chunks[i] for i in sorted(chunks)) if chunks else None)
    rects, hints, shapes = [], [], []
    sheet = None
    s = 1e-3  # um -> mm
    mask_pts = []
    for p in cell.polygons:
        pts = p.points * s
        if p.layer == LAYER_OUTLINE:
            sheet = (pts[:, 0].max() - pts[:, 0].min(), pts[:, 1].max() - pts[:, 1].min())
        elif p.layer == LAYER_MASK:
            if len(pts) != 4:
                raise _bad(
                    path,
                    f"a layer-{LAYER_MASK} polygon with {len(pts)} vertices (only rectangles "
                    "are read as mask art)",
                )
            mask_pts.append(pts)
        else:
            shapes.append(_bbox(pts))
    if mask_pts:  # (n, 4, 2): axis-aligned when every corner shares x or y with the next
        q = np.stack(mask_pts)
        nx = np.roll(q, -1, axis=1)
        same = (np.abs(q - nx) < 1e-7).any(axis=2).all(axis=1)
        if not same.all():
            raise _bad(path, f"a rotated layer-{LAYER_MASK} polygon at {q[~same][0].tolist()} mm")
        lo, hi = q.min(axis=1), q.max(axis=1)
        rects = np.concatenate([lo, hi, np.zeros((len(q), 1))], axis=1)
        hints = [True] * len(q)
    for fp in list(cell.paths):
        for p in fp.to_polygons():
            shapes.append(_bbox(p.points * s))
    if sheet is None:
        raise _bad(path, f"no sheet outline on layer {LAYER_OUTLINE}")
    return _artwork(path, "gds", sheet, rects, hints, shapes, meta)


def read_artwork(path: str | Path) -> Artwork:
    """Parse an artwork file (by suffix: .svg, .pdf, .gds) into sheet geometry + metadata."""
    path = Path(path)
    suf = path.suffix.lower()
    if suf not in ARTWORK_SUFFIXES:
        raise ArtworkError(
            f"cannot read artwork {str(path)!r}: unknown extension {suf or '(none)'!r} "
            f"(artwork is {', '.join(ARTWORK_SUFFIXES)})"
        )
    try:
        data = path.read_bytes()
    except FileNotFoundError as e:
        raise ArtworkError(f"artwork file not found: {str(path)!r}") from e
    except OSError as e:
        raise _bad(path, str(e)) from e
    if not data:
        raise _bad(path, "the file is empty")
    if suf == ".svg":
        return read_svg(path, data)
    if suf == ".pdf":
        return read_pdf(path, data)
    return read_gds(path, data)


# ------------------------------------------------------------------------ comparison
@dataclass(frozen=True)
class MaskGeometry:
    """One mask's art as found: ``slabs`` per grey level (grey, y0, y1, x-intervals) on a
    1 nm lattice, the union area fraction of dark (grey <= 0.5) film in its square, the mean
    printed transmittance, and its rectangles (sheet mm)."""

    slabs: tuple
    dark_fraction: float
    mean_transmittance: float
    rects_mm: np.ndarray


def _slabs(r_nm: np.ndarray) -> tuple:
    """Canonical union of integer rectangles: ((y0, y1, ((x0, x1), ...)), ...), consecutive
    slabs with the same intervals merged. Equal unions give equal results."""
    if not len(r_nm):
        return ()
    ys = np.unique(np.concatenate([r_nm[:, 1], r_nm[:, 3]]))
    i0, i1 = np.searchsorted(ys, r_nm[:, 1]), np.searchsorted(ys, r_nm[:, 3])
    span = i1 - i0
    rep = np.repeat(np.arange(len(r_nm)), span)
    slab = np.concatenate([np.arange(a, b) for a, b in zip(i0, i1)]) if len(rep) else rep
    order = np.lexsort((r_nm[rep, 0], slab))
    slab, x0, x1 = slab[order], r_nm[rep, 0][order], r_nm[rep, 2][order]
    out, prev = [], None
    for s in np.unique(slab):
        sel = slice(*np.searchsorted(slab, [s, s + 1]))
        a, b = x0[sel], x1[sel]
        hi = np.maximum.accumulate(b)
        new = np.concatenate([[True], a[1:] > hi[:-1]])
        starts = a[new]
        ends = np.maximum.reduceat(b, np.flatnonzero(new))
        iv = tuple(zip(starts.tolist(), ends.tolist()))
        y0, y1 = int(ys[s]), int(ys[s + 1])
        if prev is not None and out[-1][1] == y0 and out[-1][2] == iv:
            out[-1] = (out[-1][0], y1, iv)
        else:
            out.append((y0, y1, iv))
        prev = s
    return tuple(out)


def _slab_area(slabs) -> int:
    return sum((y1 - y0) * sum(b - a for a, b in iv) for y0, y1, iv in slabs)


def _to_nm(v_mm: np.ndarray, grid_mm: float) -> np.ndarray:
    """Coordinates on the 1 nm lattice; those within 1e-3 of a printer grid line (the
    writers' decimal rounding) are put exactly on it, the others (moved or rescaled art)
    are kept where they are."""
    q = np.round(v_mm / grid_mm)
    on = np.abs(v_mm / grid_mm - q) < 1e-3
    return np.round(np.where(on, q * grid_mm, v_mm) * NM_PER_MM).astype(np.int64)


def split_masks(art: Artwork, squares_mm, process) -> tuple[list[MaskGeometry], np.ndarray]:
    """Rectangles of ``art`` inside each mask square (mask art) and everything else (marks:
    bounding boxes (m, 4) of the other rectangles and shapes)."""
    r = art.rects
    inside = np.full(len(r), -1)
    for k, (x0, y0, x1, y1) in enumerate(squares_mm):
        # rows are snapped to the grid independently of the square: up to one step out
        t = process.grid_m * 1e3 * (1 + 1e-3)
        ok = (
            art.mask_hint
            & (r[:, 0] >= x0 - t)
            & (r[:, 2] <= x1 + t)
            & (r[:, 1] >= y0 - t)
            & (r[:, 3] <= y1 + t)
        )
        inside[ok & (inside < 0)] = k
    out = []
    for k, sq in enumerate(squares_mm):
        rk = r[inside == k]
        nm = _to_nm(rk[:, :4], process.grid_m * 1e3)
        greys = np.round(rk[:, 4] * 1e4).astype(np.int64)  # grey levels, 1e-4 resolution
        slabs = tuple((int(gv), _slabs(nm[greys == gv])) for gv in np.unique(greys))
        sq_nm = _to_nm(np.asarray(sq, dtype=float), process.grid_m * 1e3)
        area = float((sq_nm[2] - sq_nm[0]) * (sq_nm[3] - sq_nm[1]))
        dark = _slab_area(_slabs(nm[greys <= 5000])) / area
        t = 0.0
        covered = 0.0
        for gv, s in slabs:
            a = _slab_area(s) / area
            t += a * float(process.printed_transmittance(gv / 1e4))
            covered += a
        t += max(0.0, 1.0 - covered) * float(process.printed_transmittance(1.0))
        out.append(MaskGeometry(slabs, dark, t, rk))
    marks = np.concatenate([r[inside < 0, :4], art.shapes], axis=0)
    return out, marks


def _first_difference(got, want) -> str:
    for (ga, gs), (wa, ws) in zip(got, want):
        if ga != wa or gs != ws:
            break
    if len(got) != len(want) or [g for g, _ in got] != [g for g, _ in want]:
        return (
            f"grey levels {[g / 1e4 for g, _ in got]} found, {[g / 1e4 for g, _ in want]} expected"
        )
    for (gv, gs), (_, ws) in zip(got, want):
        for a, b in zip(gs, ws):
            if a != b:
                return (
                    f"grey {gv / 1e4:g}: first differing slab y {a[0] / 1e6:.4f}..{a[1] / 1e6:.4f}"
                    f" mm ({len(a[2])} dark intervals) vs expected y {b[0] / 1e6:.4f}.."
                    f"{b[1] / 1e6:.4f} mm ({len(b[2])})"
                )
        if len(gs) != len(ws):
            return f"grey {gv / 1e4:g}: {len(gs)} slabs found, {len(ws)} expected"
    return "differs"


def _bbox_of(r: np.ndarray):
    return None if not len(r) else (r[:, 0].min(), r[:, 1].min(), r[:, 2].max(), r[:, 3].max())


def compare_artwork(art: Artwork, expected: Artwork, squares_mm, names, process) -> list[str]:
    """Differences between the geometry in ``art`` and the expected geometry (both read by
    the same parser): sheet size, per mask the exact dark/grey area (missing, extra, moved
    or rescaled shapes), and the marks (bounding boxes within 1 um). Empty when equal."""
    out = []
    if not np.allclose(art.sheet_mm, expected.sheet_mm, atol=_MARK_TOL_MM):
        out.append(
            f"sheet {art.sheet_mm[0]:.4f} x {art.sheet_mm[1]:.4f} mm, expected "
            f"{expected.sheet_mm[0]:.4f} x {expected.sheet_mm[1]:.4f} mm (wrong scale?)"
        )
    got, gm = split_masks(art, squares_mm, process)
    want, wm = split_masks(expected, squares_mm, process)
    for name, g, w in zip(names, got, want):
        if g.slabs == w.slabs:
            continue
        msg = (
            f"mask {name}: {len(g.rects_mm)} rectangles found, {len(w.rects_mm)} expected; "
            f"dark area {g.dark_fraction * 100:.3f} % vs {w.dark_fraction * 100:.3f} %"
        )
        bg, bw = _bbox_of(g.rects_mm), _bbox_of(w.rects_mm)
        if bg is not None and bw is not None:
            sx = (bg[2] - bg[0]) / max(bw[2] - bw[0], 1e-12)
            msg += (
                f"; art extent moved by ({bg[0] - bw[0]:+.4f}, {bg[1] - bw[1]:+.4f}) mm, "
                f"scaled x{sx:.5f}"
            )
        out.append(msg + "; " + _first_difference(g.slabs, w.slabs))
    key = lambda m: np.lexsort((m[:, 3], m[:, 2], m[:, 1], m[:, 0]))  # noqa: E731
    a = gm[key(gm)] if len(gm) else gm
    b = wm[key(wm)] if len(wm) else wm
    if a.shape != b.shape:
        out.append(f"marks: {len(a)} drawn elements found outside the masks, {len(b)} expected")
    elif len(a) and not np.allclose(a, b, atol=_MARK_TOL_MM):
        i = int(np.flatnonzero(np.any(np.abs(a - b) > _MARK_TOL_MM, axis=1))[0])
        out.append(
            f"marks: element at {np.round(b[i], 4).tolist()} mm expected, found "
            f"{np.round(a[i], 4).tolist()} mm (registration/crop marks or scale bar moved)"
        )
    return out


def expected_artwork(layout, fmt: str) -> Artwork:
    """The layout rendered by the writer of ``fmt`` and read back by the same parser."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"expected.{fmt}"
        write_artwork(layout, p, fmt)
        return read_artwork(p)


def layout_from_artwork(expected, masks: list[MaskGeometry]):
    """``expected`` (the sheet rebuilt from the embedded design) with each mask's art
    replaced by what the file holds: its rectangles, and its rows (``BandArt``) rebuilt from
    the file's area (the union per grey level, the rest clear film), cut at the optics
    bands, so that every check that reads the layout measures the file."""
    from dataclasses import replace

    from optics.masks import Mask

    from .layout import BandArt, MaskArt, Rect

    lay = expected
    pr = lay.process
    edges_y = Mask(lay.params, learnable=False).band_edges(lay.geometry).detach().numpy()
    s = -1.0 if lay.mirror else 1.0
    new_masks, rects = [], []
    for ma, mg in zip(lay.masks, masks):
        k = ma.detector
        px, py = lay.geometry.photodiode_xy_m[k]
        x0, y0, x1, y1 = (np.asarray(ma.square_mm) * NM_PER_MM).round().astype(np.int64)
        x0, y0, x1, y1 = int(x0), int(y0), int(x1), int(y1)
        if ma.bands:  # rows span what the expected rows span (the art, not the square)
            ex = np.round(lay.local_to_sheet_x(k, ma.bands[0].edges_m[[0, -1]]) * NM_PER_MM)
            x0, x1 = int(ex.min()), int(ex.max())
        for _, sl in mg.slabs:  # rows may reach up to a grid step beyond the square
            for a, b, ints in sl:
                y0, y1 = min(y0, a), max(y1, b)
                x0, x1 = min(x0, ints[0][0]), max(x1, ints[-1][1])
        ys = set()  # cut where the file's slabs change
        for _, sl in mg.slabs:
            for a, b, _ in sl:
                ys.update((a, b))
        for b in ma.bands:  # and where the expected rows (hence their bands) change
            ys.update(
                int(v) for v in np.round(lay.local_to_sheet_y(k, [b.y0_m, b.y1_m]) * NM_PER_MM)
            )
        ys = np.array(sorted(v for v in ys if y0 <= v <= y1))
        bands = []
        starts = [np.array([a for a, _, _ in sl], dtype=np.int64) for _, sl in mg.slabs]
        for ya, yb in zip(ys[:-1], ys[1:]):
            iv = []  # (x0, x1, grey) of this row, sheet nm
            for (gv, sl), st in zip(mg.slabs, starts):
                i = int(np.searchsorted(st, ya, side="right")) - 1
                if i >= 0 and sl[i][0] <= ya and yb <= sl[i][1]:
                    iv += [(u, v, gv / 1e4) for u, v in sl[i][2]]
            iv.sort()
            xe, gr, pos = [int(x0)], [], int(x0)
            for u, v, gval in iv:
                u, v = max(u, pos), min(v, int(x1))
                if v <= u:
                    continue
                if u > pos:
                    xe.append(u)
                    gr.append(1.0)
                xe.append(v)
                gr.append(gval)
                pos = v
            if pos < x1:
                xe.append(int(x1))
                gr.append(1.0)
            xl = s * (np.asarray(xe) / NM_PER_MM - lay.origin_mm[0]) / 1e3 - px
            gr = np.asarray(gr)
            if s < 0:
                xl, gr = xl[::-1], gr[::-1]
            ylo = (ya / NM_PER_MM - lay.origin_mm[1]) / 1e3 - py
            yhi = (yb / NM_PER_MM - lay.origin_mm[1]) / 1e3 - py
            yc = 0.5 * (ylo + yhi)
            # the band of the expected row here (rows are snapped to the grid, bands not)
            band = next((b.band for b in ma.bands if b.y0_m <= yc < b.y1_m), None)
            if band is None:
                band = int(np.clip(np.searchsorted(edges_y[k], yc) - 1, 0, edges_y.shape[1] - 2))
            bands.append(BandArt(k, band, ylo, yhi, xl, gr, pr.printed_transmittance(gr)))
        new_masks.append(MaskArt(k, ma.name, ma.square_mm, bands))
        rects += [Rect(*map(float, r[:4]), float(r[4]), "mask", k) for r in mg.rects_mm]
    marks = [r for r in lay.rects if r.layer != "mask"]
    return replace(lay, masks=new_masks, rects=rects + marks)
