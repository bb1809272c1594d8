"""README's "Results at a glance" table, generated from the committed results' JSON files.

    .venv/bin/python tools/results_table.py           # print the table
    .venv/bin/python tools/results_table.py --write   # replace it in README.md
    .venv/bin/python tools/results_table.py --check   # exit 1 if README.md is stale

The table sits in README.md between the lines ``<!-- results-table:begin -->`` and
``<!-- results-table:end -->``. Its rows come from ``docs/results/*/ablation.json`` (written
by ``tools/publish_study.py``): each Table I row beside the paper's figure (arXiv
2605.19990), with mean +- std over seeds, the paired difference against Learned Gabors and
its 95 % interval over test windows, in the paper's order, and a link to the study's page
(the command, machine and date). Nothing in the table is typed by hand.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN = "<!-- results-table:begin -->"
END = "<!-- results-table:end -->"

STUDIES = {
    # folder under docs/results: how the conditions read in the table
    "paper-study": "paper's conditions: 20 cm, up to 5 m/s",
    "study": "robot's conditions: 6 cm, up to 0.4 m/s",
}


def _ms(d: dict, digits: int = 3) -> str:
    if d["std"] is None:
        return f"{d['mean']:.{digits}f}"
    return f"{d['mean']:.{digits}f} ± {d['std']:.{digits}f}"


def _diff(row: dict) -> str:
    p = row.get("vs_reference")
    if p is None:
        return "reference"
    w = p["windows_ci"]
    return f"{w['estimate']:+.3f} [{w['lo']:+.3f}, {w['hi']:+.3f}]"


def table(root: Path = ROOT) -> str:
    lines = [
        "| Table I row (speed RMSE, m/s) | conditions | paper | this project | "
        "vs Learned Gabors, 95 % CI over test windows | page |",
        "|---|---|---|---|---|---|",
    ]
    found = False
    for folder, conditions in STUDIES.items():
        path = root / "docs" / "results" / folder / "ablation.json"
        if not path.is_file():
            continue
        found = True
        s = json.loads(path.read_text())
        n = len(s["seeds"])
        page = f"[{folder}](docs/results/{folder}/README.md)"
        # the paper's order (best first); rows the paper has no figure for go last
        order = sorted(
            s["rows"].values(),
            key=lambda r: (r.get("paper_rmse_m_s") is None, r.get("paper_rmse_m_s") or 0.0),
        )
        for row in order:
            paper = row.get("paper_rmse_m_s")
            lines.append(
                f"| {row['label']} | {conditions} | {'—' if paper is None else f'{paper:.3f}'} "
                f"| {_ms(row['rmse_m_s'])} ({n} seeds) | {_diff(row)} | {page} |"
            )
    if not found:
        raise SystemExit("no docs/results/*/ablation.json: publish a study first")
    return "\n".join(lines) + "\n"


def splice(readme: str, block: str) -> str:
    if readme.count(BEGIN) != 1 or readme.count(END) != 1:
        raise SystemExit(f"README.md must hold {BEGIN} and {END} once each")
    head, rest = readme.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{block}{END}{tail}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--write", action="store_true", help="replace the table in README.md")
    g.add_argument("--check", action="store_true", help="exit 1 if README.md's table is stale")
    args = ap.parse_args()
    block = table()
    readme_path = ROOT / "README.md"
    if args.write or args.check:
        readme = readme_path.read_text(encoding="utf-8")
        new = splice(readme, block)
        if args.check:
            if new != readme:
                print("README.md's results table is stale: run tools/results_table.py --write")
                return 1
            return 0
        readme_path.write_text(new, encoding="utf-8")
        return 0
    sys.stdout.write(block)
    return 0


if __name__ == "__main__":
    sys.exit(main())
