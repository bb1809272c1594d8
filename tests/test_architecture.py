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
    assert {dst for src, dst in edges if src == "optics"} == {"common"}
    assert not any(src == "common" for src, _ in edges)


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


def test_no_module_import_circles():
    edges = ig.module_edges()
    # the graph is read from real files, lazy imports included
    assert "scenes.calibrate.pipeline" in edges["scenes.calibrate.run"]
    assert "codesign.inference" in edges["codesign.run"]
    assert "mask_fab.writers" in edges["mask_fab.artwork"]
    assert ig.module_cycles(edges) == []


def test_an_import_circle_is_reported_with_its_modules(tmp_path):
    def write(rel: str, text: str) -> None:
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)

    write("optics/__init__.py", "from .masks import Mask\n")  # a package re-exporting
    write("optics/masks.py", "import numpy\nfrom optics import geometry\n")
    write("optics/geometry.py", "def f():\n    from .masks import Mask\n")  # lazy: still a circle
    write("scenes/__init__.py", "")
    write("scenes/calibrate/__init__.py", "from .run import run\n")
    write("scenes/calibrate/run.py", "from .pipeline import x\nfrom ..config import C\n")
    write("scenes/calibrate/pipeline.py", "from typing import TYPE_CHECKING\nimport optics.masks\n")
    write("scenes/config.py", "if TYPE_CHECKING:\n    from scenes.calibrate.report import R\n")
    write("scenes/calibrate/report.py", "from scenes import config\n")
    edges = ig.module_edges(root=tmp_path)
    assert edges["scenes.calibrate.run"] == {"scenes.calibrate.pipeline", "scenes.config"}
    assert edges["scenes.calibrate.pipeline"] == {"optics.masks"}
    assert edges["optics"] == {"optics.masks"}
    assert ig.module_cycles(edges) == [
        ("optics.geometry", "optics.masks"),
        ("scenes.calibrate.report", "scenes.config"),
    ]


# Imports of another module's private names that stay for now, each with its reason
# ("FILE: module.name": "why"); an entry that no longer matches an import fails the test
# below (delete it). None stay.
PRIVATE_IMPORTS_ALLOWED: dict[str, str] = {}


def test_no_module_imports_another_modules_private_names():
    found = ig.private_imports()
    new = [f for f in found if f not in PRIVATE_IMPORTS_ALLOWED]
    assert new == [], "give these names a public spelling in the module that owns them"
    stale = sorted(set(PRIVATE_IMPORTS_ALLOWED) - set(found))
    assert stale == [], "these imports are gone: delete them from PRIVATE_IMPORTS_ALLOWED"


def test_a_private_import_is_reported_with_its_file(tmp_path):
    def write(rel: str, text: str) -> None:
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)

    write("optics/__init__.py", "from .sim import _kernel\n")  # the package's own module: too
    write("optics/sim.py", "from torch._C import x\nfrom .io import atomic, __version__\n")
    write("scenes/render.py", "def f():\n    from optics.sim import _kernel as k\n")
    write("mvio/cli/__init__.py", "from ._args import Parser\nfrom . import _args\n")  # its own
    write("mvio/cli/train.py", "from ._args import _common\n")
    write("mvio/cli/_args.py", "")
    write("benchmarks/acc.py", "from test_paths import _jacobian\nimport optics._hidden\n")
    test = "tests/optics/test_paths" + ".py"  # spelled apart: no pointer to a missing file
    write(test, "from mvio.cli._args import Parser\n")
    assert ig.private_imports(root=tmp_path) == [
        "optics/__init__.py: optics.sim._kernel",
        "scenes/render.py: optics.sim._kernel",
        "mvio/cli/train.py: mvio.cli._args._common",
        "benchmarks/acc.py: test_paths._jacobian",
        "benchmarks/acc.py: optics._hidden",
        f"{test}: mvio.cli._args.Parser",
    ]


# where the project's text names a test file: tests/<folder>/test_<name>.py
_TEST_PATH = re.compile(r"(?<![\w/.-])tests/[\w/.-]*?\.py\b")
_NOT_OURS = {".venv", ".git", "runs", "node_modules", "build", "dist"}


def test_every_test_file_the_project_names_exists():
    named = []
    for path in sorted(ROOT.rglob("*")):
        rel = path.relative_to(ROOT)
        if path.suffix not in (".py", ".md") or _NOT_OURS & set(rel.parts):
            continue
        if any(part.endswith(".egg-info") for part in rel.parts) or not path.is_file():
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        named += [(rel.as_posix(), m) for m in _TEST_PATH.findall(text)]
    assert len(named) > 10  # the pattern finds the project's many pointers
    missing = [f"{f}: {m}" for f, m in named if not (ROOT / m).is_file()]
    assert missing == [], "these files point to test files that do not exist"
