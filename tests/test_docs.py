"""The documentation a user's clone holds is self-contained, linked and readable.

* No tracked file points outside the repository to the design notes or the paper's source
  (conventions live in docs/conventions.md; the paper is cited as arXiv 2605.19990).
* Every relative link in README.md and docs/**/*.md reaches a file that exists.
* README.md is short, and it and the results pages are written for a reader: no
  development history (work stops, sessions, "this checkout", commit hashes).
* CITATION.cff is YAML and cites the paper, arXiv 2605.19990.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Spelled in pieces so that this file does not contain what it forbids.
_SHARED = "shared"
FORBIDDEN_PATHS = ("../" + _SHARED, _SHARED + "/DESIGN", _SHARED + "/seed")

README_MAX_LINES = 150
ARXIV_ID = "2605.19990"
RESULTS_BEGIN = "<!-- results-table:begin -->"
RESULTS_END = "<!-- results-table:end -->"

# Development-history words that a reader's page should not need.
HISTORY_PATTERNS = (
    re.compile(r"\bstop \d", re.IGNORECASE),
    re.compile(r"this checkout", re.IGNORECASE),
    re.compile(r"session", re.IGNORECASE),
)
# A commit hash: 7 to 40 hex digits with at least one letter and one digit, standing alone
# (not part of a hyphenated or underscored name such as a run folder's content hash, and
# not a sha256 digest that a generated table names as such).
COMMIT_HASH = re.compile(
    r"(?<![\w-])(?<!sha256 )(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}(?![\w-])"
)

_FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.MULTILINE | re.DOTALL)
_CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1", re.DOTALL)
_INLINE_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REF_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$", re.MULTILINE)


def tracked_files() -> list[Path]:
    """The files git tracks (or, outside a git checkout, every file but build outputs)."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
        ).stdout
        names = [n for n in out.decode("utf-8", "surrogateescape").split("\0") if n]
        files = [ROOT / n for n in names]
    except (OSError, subprocess.CalledProcessError):
        skip = {".git", ".venv", "runs", "__pycache__", ".pytest_cache", ".ruff_cache"}
        files = [
            p
            for p in ROOT.rglob("*")
            if p.is_file() and not skip.intersection(p.relative_to(ROOT).parts)
        ]
    return [p for p in files if p.is_file() and ".git" not in p.relative_to(ROOT).parts]


def markdown_pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def reader_pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs" / "results").rglob("*.md"))]


def _rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


def prose(text: str) -> str:
    """Markdown text without fenced code blocks and code spans (links there are not links)."""
    return _CODE_SPAN.sub("", _FENCE.sub("", text))


def relative_links(text: str) -> list[str]:
    """Targets of the inline and reference links in markdown ``text`` that are relative
    paths (no URL scheme, not a bare #anchor), without their #fragment or ?query."""
    body = prose(text)
    out = []
    for target in _INLINE_LINK.findall(body) + _REF_LINK.findall(body):
        if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith("#"):
            continue
        path = re.split(r"[#?]", target, maxsplit=1)[0]
        if path:
            out.append(path)
    return out


# ------------------------------------------------------------------------- the checks
def test_no_tracked_file_points_outside_the_repository():
    hits = []
    for path in tracked_files():
        data = path.read_bytes()
        for needle in FORBIDDEN_PATHS:
            if needle.encode() in data:
                line = data[: data.index(needle.encode())].count(b"\n") + 1
                hits.append(f"{_rel(path)}:{line}: {needle}")
    assert not hits, (
        "files point to notes outside this repository (use docs/conventions.md for the "
        "conventions, 'arXiv 2605.19990' for the paper):\n" + "\n".join(hits)
    )


def test_relative_links_in_the_docs_reach_existing_files():
    broken = []
    for page in markdown_pages():
        for target in relative_links(page.read_text(encoding="utf-8")):
            dest = (ROOT / target.lstrip("/")) if target.startswith("/") else page.parent / target
            if not dest.exists():
                broken.append(f"{_rel(page)}: ({target})")
    assert not broken, "links to missing files:\n" + "\n".join(broken)


def test_link_finder_sees_links_and_skips_code_and_urls():
    text = (
        "[a](docs/a.md#x) ![img](img/b.png) [web](https://x.org/c.md) [here](#top)\n"
        "`[not](code.md)`\n```\n[not](fenced.md)\n```\n[ref]: other/d.md\n"
    )
    assert relative_links(text) == ["docs/a.md", "img/b.png", "other/d.md"]


def test_readme_is_short_and_holds_the_results_markers():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines"
    assert lines.count(RESULTS_BEGIN) == 1 and lines.count(RESULTS_END) == 1
    assert lines.index(RESULTS_BEGIN) < lines.index(RESULTS_END)


@pytest.mark.parametrize("page", reader_pages(), ids=_rel)
def test_reader_pages_hold_no_development_history(page):
    text = page.read_text(encoding="utf-8")
    found = []
    for n, line in enumerate(text.splitlines(), 1):
        for pat in (*HISTORY_PATTERNS, COMMIT_HASH):
            m = pat.search(line)
            if m:
                found.append(f"{_rel(page)}:{n}: {m.group(0)!r} in {line.strip()[:80]!r}")
    assert not found, "development history on a reader's page:\n" + "\n".join(found)


def test_commit_hash_pattern():
    assert COMMIT_HASH.search("at commit 15391c7, the EPYC")
    assert COMMIT_HASH.search("a96d36e")
    for ok in (
        "runs/study/runs/learned_gabor-s4-d72176a9da5f",
        "decoder sha256 fd351e521080",
        "2026-12-22",
        "184123 parameters",
        "xi0 = 4.755",
    ):
        assert not COMMIT_HASH.search(ok), ok


def _citation() -> dict:
    text = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    try:
        import yaml
    except ImportError:  # the few top-level scalars this test needs, read by hand
        data = {}
        for line in text.splitlines():
            m = re.match(r"^([A-Za-z-]+):\s*(.*?)\s*$", line)
            if m and m.group(2):
                data[m.group(1)] = m.group(2).strip("\"'")
        data["_text"] = text
        return data
    data = yaml.safe_load(text)
    assert isinstance(data, dict), "CITATION.cff is not a YAML mapping"
    data["_text"] = text
    return data


def test_citation_cff_parses_and_cites_the_paper():
    cff = _citation()
    assert str(cff["cff-version"]) == "1.2.0"
    for key in ("message", "title", "authors"):
        assert key in cff, f"CITATION.cff has no {key!r}"
    assert f"arXiv:{ARXIV_ID}" in cff["_text"] or f"arxiv.org/abs/{ARXIV_ID}" in cff["_text"]
    if isinstance(cff.get("references"), list):  # parsed as YAML
        papers = [r for r in cff["references"] if ARXIV_ID in str(r)]
        papers += (
            [cff["preferred-citation"]] if ARXIV_ID in str(cff.get("preferred-citation")) else []
        )
        assert papers, "no reference or preferred-citation names arXiv " + ARXIV_ID
        paper = papers[0]
        assert paper["title"] == "Minimalist Visual Inertial Odometry"
        assert [a["family-names"] for a in paper["authors"]] == [
            "Pasti",
            "Klotz",
            "Bellotto",
            "Nayar",
        ]
        assert int(paper["year"]) == 2026
