"""README's results table is generated from the committed results (tools/results_table.py)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location(
        "results_table", ROOT / "tools" / "results_table.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


rt = _tool()


def test_readme_results_table_is_the_generated_one():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert rt.splice(readme, rt.table()) == readme, (
        "README.md's results table is stale: run `python tools/results_table.py --write`"
    )


def test_table_rows_are_the_json_values(tmp_path):
    d = tmp_path / "docs" / "results" / "paper-study"
    d.mkdir(parents=True)
    ci = {"estimate": 0.0123, "lo": 0.004, "hi": 0.0201, "significant": True}
    summary = {
        "seeds": [0, 1, 2],
        "rows": {
            "learned_gabor": {
                "label": "Learned Gabors (ours)",
                "rmse_m_s": {"mean": 0.1234, "std": 0.0056, "n": 3},
                "paper_rmse_m_s": 0.054,
                "vs_reference": None,
            },
            "fixed_gabor": {
                "label": "Fixed Gabors",
                "rmse_m_s": {"mean": 0.1357, "std": 0.0011, "n": 3},
                "paper_rmse_m_s": 0.076,
                "vs_reference": {"seeds_ci": ci, "windows_ci": ci},
            },
        },
    }
    (d / "ablation.json").write_text(json.dumps(summary))
    lines = rt.table(tmp_path).splitlines()
    assert lines[2].startswith("| Learned Gabors (ours) | paper's conditions")
    assert "| 0.054 | 0.123 ± 0.006 (3 seeds) | reference |" in lines[2]
    assert "| 0.076 | 0.136 ± 0.001 (3 seeds) | +0.012 [+0.004, +0.020] |" in lines[3]
    assert "(docs/results/paper-study/README.md)" in lines[3]


def test_splice_needs_both_markers_once():
    with pytest.raises(SystemExit, match="once each"):
        rt.splice("no markers here", "| table |\n")
    text = f"a\n{rt.BEGIN}\nold\n{rt.END}\nb\n"
    assert rt.splice(text, "new\n") == f"a\n{rt.BEGIN}\nnew\n{rt.END}\nb\n"


def test_readme_other_measurements_are_the_figures_of_their_pages():
    """The rows below the generated table are typed, so each is checked against the page it
    links: every number in a row must appear on that page (a page re-measured without its
    README row fails here)."""
    import re

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    part = readme[readme.index(rt.END) :]
    table = part[: part.index("\n\n", part.index("|"))]
    rows = [line for line in table.splitlines() if line.startswith("| ") and "](docs/" in line]
    assert len(rows) >= 5
    for line in rows:
        link = re.search(r"\]\((docs/[^)#]+)\)", line).group(1)
        page = (ROOT / link).read_text(encoding="utf-8")
        figures = re.findall(r"\d+(?:[.,]\d+)*", " ".join(line.split("|")[1:-2]))
        missing = [n for n in figures if n not in page]
        assert not missing, f"README row for {link}: {missing} not on the page"
