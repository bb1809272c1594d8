"""The import graph between this project's packages, read from the code, and its rules.

    python tools/import_graph.py            # the edges, one per line, with file counts
    python tools/import_graph.py --mermaid  # the diagram that docs/architecture.md shows

Every ``import`` and ``from ... import`` statement counts, including those inside functions
(a lazy import is still a dependency) and under ``if TYPE_CHECKING:``. Relative imports stay
inside their package.

The same statements give the graph between modules (:func:`module_edges`), and no module may
reach itself through it (:func:`module_cycles`; the script reports every circle it finds).
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PACKAGES: tuple[str, ...] = (
    "common",
    "optics",
    "scenes",
    "mask_fab",
    "odometry",
    "codesign",
    "mvio",
)
"""The top-level packages, from the lowest layer up."""

ALLOWED: dict[str, frozenset[str]] = {
    "common": frozenset(),
    "optics": frozenset({"common"}),
    "scenes": frozenset({"common", "optics"}),
    "mask_fab": frozenset({"common", "optics"}),
    "odometry": frozenset({"common", "optics"}),
    "codesign": frozenset({"common", "optics", "scenes"}),
    "mvio": frozenset({"common", "optics", "scenes", "mask_fab", "odometry", "codesign"}),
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


def module_name(path: Path, root: Path = ROOT) -> str:
    """``scenes/calibrate/run.py`` -> ``scenes.calibrate.run``; a package is its ``__init__``."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported_modules(tree: ast.AST, module: str, is_package: bool, known: set[str]) -> set[str]:
    """The modules of ``known`` that the statements of ``module`` import.

    ``from X import y`` imports the module ``X.y`` where there is one, else ``X``;
    ``import X.Y`` imports ``X.Y``. A name that is not a module of ours resolves to its
    longest prefix that is (``from optics.masks import Mask`` -> ``optics.masks``). The
    parent packages Python runs first are not counted: only what the statement names.
    """
    base = module.split(".") if is_package else module.split(".")[:-1]
    named: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            named += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                up = base[: len(base) - (node.level - 1)]
                src = ".".join(up + ([node.module] if node.module else []))
            else:
                src = node.module or ""
            named += [f"{src}.{a.name}" if f"{src}.{a.name}" in known else src for a in node.names]
    found: set[str] = set()
    for name in named:
        while name and name not in known:
            name = name.rpartition(".")[0]
        if name and name != module:
            found.add(name)
    return found


def module_edges(root: Path = ROOT) -> dict[str, set[str]]:
    """module -> the modules of this project (the packages in ``PACKAGES``) it imports."""
    paths = {
        module_name(p, root): p
        for pkg in PACKAGES
        if (root / pkg).is_dir()
        for p in sorted((root / pkg).rglob("*.py"))
    }
    known = set(paths)
    return {
        mod: _imported_modules(
            ast.parse(p.read_text(encoding="utf-8"), filename=str(p)),
            mod,
            p.name == "__init__.py",
            known,
        )
        for mod, p in sorted(paths.items())
    }


def module_cycles(edges: dict[str, set[str]]) -> list[tuple[str, ...]]:
    """The import circles: each set of modules that import one another, directly or round a
    loop (a strongly connected component of two or more), sorted, as a tuple of names."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[tuple[str, ...]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(tuple(sorted(comp)))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(found)


SCRIPT_DIRS: tuple[str, ...] = ("benchmarks", "tools", "tests")
"""The project's folders of scripts and tests, beside the packages."""


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_imports(root: Path = ROOT) -> list[str]:
    """``file: module.name`` for every import of an underscore-prefixed name from another
    module of the project (a package module, or a script or test module of
    ``SCRIPT_DIRS`` imported by name), e.g. ``from .render import _Tracer``.

    A private *module* imported by its own package (``from ._args import X`` inside
    ``mvio.cli``) is the package's own business and is not listed; a private module of
    another package is.
    """
    dirs = [d for d in (*PACKAGES, *SCRIPT_DIRS) if (root / d).is_dir()]
    files = [p for d in dirs for p in sorted((root / d).rglob("*.py"))]
    scripts = {p.stem for p in files if p.parts[len(root.parts)] in SCRIPT_DIRS}
    known = {module_name(p, root) for p in files if p.parts[len(root.parts)] in PACKAGES}
    out: list[str] = []
    for path in files:
        rel = path.relative_to(root).as_posix()
        mod = module_name(path, root)
        is_pkg = path.name == "__init__.py"
        base = mod.split(".") if is_pkg else mod.split(".")[:-1]
        own_pkg = ".".join(base)
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    up = base[: len(base) - (node.level - 1)]
                    src = ".".join(up + ([node.module] if node.module else []))
                elif node.module and node.module.split(".")[0] in (*PACKAGES, *scripts):
                    src = node.module
                else:
                    continue  # not ours (the standard library, numpy, torch, __future__)
                full = [f"{src}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                full = [a.name for a in node.names if a.name.split(".")[0] in PACKAGES]
            else:
                continue
            for name in full:
                parts = name.split(".")
                bad = [i for i, part in enumerate(parts) if _is_private(part)]
                if not bad:
                    continue
                owner, i = ".".join(parts[: bad[0]]), bad[0]
                own_module = ".".join(parts[: i + 1]) in known and len(bad) == 1
                if own_module and (own_pkg == owner or own_pkg.startswith(owner + ".")):
                    continue  # a private module of the importer's own package
                out.append(f"{rel}: {name}")
    return out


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
    bad += [f"import circle: {' <-> '.join(c)}" for c in module_cycles(module_edges())]
    for line in bad:
        print(f"violation: {line}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
