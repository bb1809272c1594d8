"""The import rules of docs/architecture.md hold in the code, and the doc's graph is the code's."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _import_graph():
    # tools/ is not a package: load the script by path (as `python tools/import_graph.py` runs)
    spec = importlib.util.spec_from_file_location(
        "import_graph", ROOT / "tools" / "import_graph.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


ig = _import_graph()


def test_no_package_imports_against_the_rules():
    edges = ig.import_edges()
    assert ig.violations(edges) == []
    # the graph is read from real files: every library package imports optics
    for pkg in ("scenes", "mask_fab", "odometry", "codesign", "mvio"):
        assert (pkg, "optics") in edges, pkg
    assert not any(src == "optics" for src, _ in edges)


def test_architecture_doc_shows_the_graph_of_the_code():
    doc = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```mermaid\n.*?\n```", doc, flags=re.S)
    assert blocks == [ig.mermaid(ig.import_edges())], (
        "docs/architecture.md is out of date: paste `python tools/import_graph.py --mermaid`"
    )


def test_a_forbidden_import_is_reported_with_its_file(tmp_path):
    def write(rel: str, text: str) -> None:
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)

    write("optics/__init__.py", "")
    write("optics/sim.py", "import numpy\nfrom . import geometry\n")  # not ours / relative
    write("odometry/__init__.py", "from optics.sim import x\n")  # allowed
    write("odometry/fusion.py", "def f():\n    from codesign.run import load_run\n")  # lazy
    write("codesign/__init__.py", "import mvio.cli, optics\n")
    write("mvio/__init__.py", "import codesign, odometry\n")  # the top may import anything
    edges = ig.import_edges(root=tmp_path)
    assert edges == {
        ("odometry", "optics"): ["odometry/__init__.py"],
        ("odometry", "codesign"): ["odometry/fusion.py"],
        ("codesign", "mvio"): ["codesign/__init__.py"],
        ("codesign", "optics"): ["codesign/__init__.py"],
        ("mvio", "codesign"): ["mvio/__init__.py"],
        ("mvio", "odometry"): ["mvio/__init__.py"],
    }
    assert ig.violations(edges) == [
        "codesign may not import mvio (codesign/__init__.py)",
        "odometry may not import codesign (odometry/fusion.py)",
    ]
    assert "    odometry -->|1| codesign" in ig.mermaid(edges).splitlines()
