"""A small Markdown-to-HTML converter for the reports this project writes.

It handles exactly what the reports use: ATX headings, paragraphs, bullet lists, fenced code,
pipe tables, images and inline code/bold/links. Everything else is escaped text, so a report
can never inject markup.
"""

from __future__ import annotations

import html
import re

_IMG = re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)")
_LINK = re.compile(r"\[([^\]]+)\]\(([^)\s]+)\)")
_CODE = re.compile(r"`([^`]+)`")
_BOLD = re.compile(r"\*\*([^*]+)\*\*")
_SEP = re.compile(r"^\s*\|?\s*:?-+:?\s*(\|\s*:?-+:?\s*)+\|?\s*$")  # | --- |:-:| row


def _inline(text: str) -> str:
    out, pos = [], 0
    # code spans first (their content is literal)
    for m in _CODE.finditer(text):
        out.append(_inline_plain(text[pos : m.start()]))
        out.append(f"<code>{html.escape(m.group(1))}</code>")
        pos = m.end()
    out.append(_inline_plain(text[pos:]))
    return "".join(out)


def _inline_plain(text: str) -> str:
    s = html.escape(text, quote=True)
    s = _IMG.sub(lambda m: f'<img alt="{m.group(1)}" src="{m.group(2)}">', s)
    s = _LINK.sub(lambda m: f'<a href="{m.group(2)}">{m.group(1)}</a>', s)
    return _BOLD.sub(lambda m: f"<strong>{m.group(1)}</strong>", s)


_NUMERIC = re.compile(r"^(\*\*)?[+\-\u2212\u00b1\u2264\u2265<>~]?\s?[\d.]")


def _cell(text: str) -> str:
    """A table cell; numbers are right-aligned, words left-aligned."""
    cls = ' class="num"' if _NUMERIC.match(text) else ""
    return f"<td{cls}>{_inline(text)}</td>"


def _row(line: str) -> list[str]:
    cells = line.strip().strip("|").split("|")
    return [c.strip() for c in cells]


def markdown_to_html(md: str, title: str = "report") -> str:
    lines = md.splitlines()
    body: list[str] = []
    i = 0
    para: list[str] = []

    def flush():
        if para:
            body.append(f"<p>{_inline(' '.join(para))}</p>")
            para.clear()

    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            flush()
            j = i + 1
            block = []
            while j < len(lines) and not lines[j].startswith("```"):
                block.append(lines[j])
                j += 1
            body.append(f"<pre><code>{html.escape(chr(10).join(block))}</code></pre>")
            i = j + 1
            continue
        m = re.match(r"^(#{1,6})\s+(.*)$", line)
        if m:
            flush()
            n = len(m.group(1))
            body.append(f"<h{n}>{_inline(m.group(2))}</h{n}>")
            i += 1
            continue
        if line.strip().startswith("|") and i + 1 < len(lines) and _SEP.match(lines[i + 1]):
            flush()
            head = _row(line)
            rows = []
            j = i + 2
            while j < len(lines) and lines[j].strip().startswith("|"):
                rows.append(_row(lines[j]))
                j += 1
            t = ["<table>", "<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr>"]
            for r in rows:
                if not any(r):  # a spacer row (| | |): nothing to show
                    continue
                t.append("<tr>" + "".join(_cell(c) for c in r) + "</tr>")
            t.append("</table>")
            body.append("\n".join(t))
            i = j
            continue
        if re.match(r"^\s*[-*]\s+", line):
            flush()
            items = []
            j = i
            while j < len(lines) and re.match(r"^\s*[-*]\s+", lines[j]):
                items.append(re.sub(r"^\s*[-*]\s+", "", lines[j]))
                j += 1
            body.append("<ul>" + "".join(f"<li>{_inline(x)}</li>" for x in items) + "</ul>")
            i = j
            continue
        if not line.strip():
            flush()
        else:
            para.append(line.strip())
        i += 1
    flush()
    style = (
        "body{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.45}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
        "padding:.25em .6em;text-align:left;vertical-align:top}td.num{text-align:right}"
        "th{background:#eee}img{max-width:100%}code{background:#f4f4f4}"
        "pre{background:#f4f4f4;padding:.6em;white-space:pre-wrap}"
    )
    return (
        f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}"
        f"</title><style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )
