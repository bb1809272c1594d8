"""The import graph between this project's packages, read from the code, and its rules.

    python tools/import_graph.py            # the edges, one per line, with file counts
    python tools/import_graph.py --mermaid  # the diagram that docs/architecture.md shows

Every ``import`` and ``from ... import`` statement counts, including those inside functions
(a lazy import is still a dependency). Relative imports stay inside their package.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PACKAGES: tuple[str, ...] = ("optics", "scenes", "mask_fab", "odometry", "codesign", "mvio")
"""The top-level packages, from the lowest layer up."""

ALLOWED: dict[str, frozenset[str]] = {
    "optics": frozenset(),
    "scenes": frozenset({"optics"}),
    "mask_fab": frozenset({"optics"}),
    "odometry": frozenset({"optics"}),
    "codesign": frozenset({"optics", "scenes"}),
    "mvio": frozenset({"optics", "scenes", "mask_fab", "odometry", "codesign"}),
}
"""What each package may import (the rules docs/architecture.md states)."""


def _imported_packages(tree: ast.AST) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found.update(n.split(".")[0] for n in names if n.split(".")[0] in PACKAGES)
    return found


def import_edges(root: Path = ROOT) -> dict[tuple[str, str], list[str]]:
    """(importer, imported) -> the files of the importer that import it.

    ``root`` holds the package folders (the repository; a test passes a fake tree). A
    package missing from ``root`` has no files and so no edges.
    """
    edges: dict[tuple[str, str], list[str]] = defaultdict(list)
    for pkg in PACKAGES:
        if not (root / pkg).is_dir():
            continue
        for path in sorted((root / pkg).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for dep in sorted(_imported_packages(tree) - {pkg}):
                edges[(pkg, dep)].append(path.relative_to(root).as_posix())
    return dict(edges)


def violations(edges: dict[tuple[str, str], list[str]]) -> list[str]:
    """One line per import that breaks ``ALLOWED``, naming the files."""
    return [
        f"{src} may not import {dst} ({', '.join(files)})"
        for (src, dst), files in sorted(edges.items())
        if dst not in ALLOWED[src]
    ]


def mermaid(edges: dict[tuple[str, str], list[str]]) -> str:
    """The graph as a mermaid block: one arrow per edge, labelled with its file count."""
    lines = ["```mermaid", "graph BT"]
    order = sorted(edges.items(), key=lambda e: (PACKAGES.index(e[0][0]), e[0][1]))
    for (src, dst), files in order:
        lines.append(f"    {src} -->|{len(files)}| {dst}")
    lines.append("```")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mermaid", action="store_true", help="print the mermaid diagram")
    args = ap.parse_args(argv)
    edges = import_edges()
    if args.mermaid:
        print(mermaid(edges))
    else:
        for (src, dst), files in sorted(edges.items()):
            print(f"{src} -> {dst}: {len(files)} files")
    bad = violations(edges)
    for line in bad:
        print(f"violation: {line}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
