"""A small vector PDF writer: one page at the exact sheet size, rectangles, paths, text.

The MediaBox is the sheet size in points (1 mm = 72 / 25.4 pt); the content stream scales
user space to millimetres once (``cm``) and then draws in sheet mm (y up, as the layout).
Fills are DeviceGray; text uses the standard Helvetica font (no embedding needed, WinAnsi);
PDF string delimiters and backslashes are escaped and characters outside Latin-1 replaced.
The content stream is Flate-compressed; the cross-reference table has exact byte offsets.
The Info dictionary's ``/MaskFab`` string holds the design as JSON (``mask_fab.artwork``).
"""

from __future__ import annotations

import json
import zlib

from .layout import Layout

PT_PER_MM = 72.0 / 25.4


def _n(v: float) -> str:
    s = f"{v:.5f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def pdf_string(text: str) -> str:
    """A PDF literal string ``(...)`` for ``text``: escape ``\\ ( )`` and control chars."""
    out = []
    for ch in text:
        o = ord(ch)
        if ch in "\\()":
            out.append("\\" + ch)
        elif o < 32 or o == 127:
            out.append(f"\\{o:03o}")
        elif o < 128:
            out.append(ch)
        elif o < 256:
            out.append(f"\\{o:03o}")
        else:
            out.append("?")
    return "(" + "".join(out) + ")"


def _text_width_mm(text: str, size: float) -> float:
    return 0.5 * size * len(text)  # Helvetica averages ~0.5 em per character


def render_pdf(layout: Layout) -> bytes:
    c = [f"{PT_PER_MM:.12f} 0 0 {PT_PER_MM:.12f} 0 0 cm"]  # exact scale: 1 ppm is 0.1 um
    last_grey = None
    for r in layout.rects:
        if r.grey != last_grey:
            c.append(f"{_n(r.grey)} g")
            last_grey = r.grey
        c.append(f"{_n(r.x0)} {_n(r.y0)} {_n(r.x1 - r.x0)} {_n(r.y1 - r.y0)} re f")
    c.append("0 g 0 G 0 J 0 j")
    for p in layout.polys:
        segs = [f"{_n(x)} {_n(y)} {'m' if i == 0 else 'l'}" for i, (x, y) in enumerate(p.points)]
        if p.closed:
            segs.append("h")
        if p.fill:
            c.append(" ".join(segs) + " f")
        else:
            c.append(f"{_n(p.width_mm)} w " + " ".join(segs) + " S")
    for t in layout.texts:
        x = t.x
        if t.anchor == "middle":
            x -= _text_width_mm(t.text, t.size_mm) / 2
        elif t.anchor == "end":
            x -= _text_width_mm(t.text, t.size_mm)
        c.append(f"BT /F1 {_n(t.size_mm)} Tf {_n(x)} {_n(t.y)} Td {pdf_string(t.text)} Tj ET")
    content = zlib.compress(("\n".join(c) + "\n").encode("latin-1"))
    w_pt = layout.width_mm * PT_PER_MM
    h_pt = layout.height_mm * PT_PER_MM
    title = layout.metadata.get("title") or "minimalist-vio mask set"
    # the design, for check-mask to rebuild and compare the artwork (ASCII JSON)
    meta = json.dumps({"mask_fab": layout.metadata}, sort_keys=True, default=str)
    objs = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (
            f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {w_pt:.6f} {h_pt:.6f}] "
            "/Resources << /Font << /F1 4 0 R >> >> /Contents 5 0 R >>"
        ).encode(),
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
        f"<< /Length {len(content)} /Filter /FlateDecode >>\nstream\n".encode()
        + content
        + b"\nendstream",
        (
            f"<< /Title {pdf_string(title)} /Producer (minimalist-vio mask_fab) "
            f"/Subject {pdf_string(' | '.join(layout.metadata.get('lines', [])))} "
            f"/MaskFab {pdf_string(meta)} >>"
        ).encode("latin-1"),
    ]
    buf = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for i, body in enumerate(objs, start=1):
        offsets.append(len(buf))
        buf += f"{i} 0 obj\n".encode() + body + b"\nendobj\n"
    xref = len(buf)
    buf += f"xref\n0 {len(objs) + 1}\n0000000000 65535 f \n".encode()
    for off in offsets:
        buf += f"{off:010d} 00000 n \n".encode()
    buf += (
        f"trailer\n<< /Size {len(objs) + 1} /Root 1 0 R /Info {len(objs)} 0 R >>\n"
        f"startxref\n{xref}\n%%EOF\n"
    ).encode()
    return bytes(buf)
