"""A tiny ablation's cell hashes and result files are byte-identical to the ones the code
wrote before the run-folder, ablation and training modules were split (golden values
recorded from that code): moving code between modules changes no result.

Compared: every cell's folder name (variant, seed, :func:`cell_hash`), the sha256 of
``config.toml`` and ``split.json``, and of ``results.json`` and each ``cell.json`` /
``height_cell.json`` re-serialised in their own key order with the fields that name the
machine or the clock removed by name (``VOLATILE_RESULTS``, ``VOLATILE_CELL``).

The ``height_cell.json`` values (and so ``results.json``'s) include the per-window errors on
every test range that 8e9fd2e added to Table II cells (that change was in the tree when the
values were recorded); Table I's ``cell.json``, ``config.toml`` and ``split.json`` were
recorded from the code before it, and match both.
"""

from __future__ import annotations

import hashlib
import json

import pytest
import torch

from codesign.ablate import ablate
from codesign.config import load_config

pytestmark = pytest.mark.slow

VARIANTS = ("learned_gabor", "fixed_gabor", "analytic")
SEEDS = (0,)
HEIGHT_RANGES = (0.0, 0.5)

VOLATILE_RESULTS = ("machine", "finished_utc", "wall_s", "cells_computed_on")
"""results.json's fields that name the machine or the clock."""
VOLATILE_CELL = ("wall_s", "computed_on")
"""A cell file's fields (also inside results.json's per-seed cells) that do."""

GOLDEN_TORCH = "2.13.0+cpu"
"""The torch build (on a 2-core AMD EPYC, 1 thread) that wrote the golden files."""
GOLDEN = {
    "results.json": "bc114cc20fc898d3a8332c63e7d89ed09c416f0266a275cb924f0d6ca79b4803",
    "config.toml": "3271bbe4bc80bb9d4e5e426e58f020baa291f5df5624551d8b0e873ad2c4bd6f",
    "split.json": "2aa5ed1d74f231f5a796e5331a0be02b8346b799637d17825f7d794baa66400c",
    "runs/analytic-s0-8ce0d75d4ed4/cell.json": (
        "884f4ca373a320938db8ffbdb81fcab425d363559127fd8471f32894621390c6"
    ),
    "runs/fixed_gabor-s0-cd50888fdcb1/cell.json": (
        "4ac7b77360955300aecf7587d0634535e7aaf745cb1b68303d9de21525e2dc88"
    ),
    "runs/learned_gabor-s0-8a84472dd6b1/cell.json": (
        "686a4e19dd3e3cdcfabb3cdc770d533e8087d8757fa9ac62fb6abea3a516d8d7"
    ),
    "runs/learned_gabor-s0-8a84472dd6b1/height_cell.json": (
        "36a908699d72aecb009bf31ade77283eb5cdd582ff6c3d7dfc34da0228803ec5"
    ),
    "runs/learned_gabor-s0-ebfd0a39b307/height_cell.json": (
        "66fdc6010ffca4d1533e10f3a7c61c4b975d56db1cfa2329dbcbb5ab45dc3fe5"
    ),
}
"""Relative path -> sha256 of the file without its volatile fields; the keys under runs/
are the cell folders (variant, seed, cell hash)."""


def _cell(c: dict) -> dict:
    return {k: v for k, v in c.items() if k not in VOLATILE_CELL}


def _stable_results(res: dict) -> dict:
    res = {k: v for k, v in res.items() if k not in VOLATILE_RESULTS}
    for row in res.get("ablation", {}).values():
        row["seeds"] = {s: _cell(c) for s, c in row["seeds"].items()}
    for row in res.get("height", {}).get("rows", {}).values():
        row["seeds"] = {s: _cell(c) for s, c in row["seeds"].items()}
    return res


def _sha(d: dict) -> str:
    # the files' own layout (key order, indent=1), less the removed fields
    return hashlib.sha256(json.dumps(d, indent=1, default=float).encode()).hexdigest()


def layout_hashes(out) -> dict[str, str]:
    """Relative path -> sha256 of the stable part of each result file of the ablation."""
    found = {"results.json": _sha(_stable_results(json.loads((out / "results.json").read_text())))}
    for name in ("config.toml", "split.json"):  # written whole: their bytes
        found[name] = hashlib.sha256((out / name).read_bytes()).hexdigest()
    for name in ("cell.json", "height_cell.json"):
        for p in sorted((out / "runs").glob(f"*/{name}")):
            found[p.relative_to(out).as_posix()] = _sha(_cell(json.loads(p.read_text())))
    return found


def test_a_tiny_ablation_writes_the_golden_cells_and_results(tmp_path):
    cfg = load_config("tiny").with_section("train", epochs=1)
    ablate(
        cfg,
        tmp_path,
        variants=VARIANTS,
        seeds=SEEDS,
        height_ranges=HEIGHT_RANGES,
        progress=False,
    )
    found = layout_hashes(tmp_path)
    # the cell folders (their hashes) depend on the configs alone
    assert [k for k in found if k.startswith("runs/")] == [
        k for k in GOLDEN if k.startswith("runs/")
    ]
    if torch.__version__ != GOLDEN_TORCH:  # the float results are this torch build's
        pytest.skip(f"golden files recorded with torch {GOLDEN_TORCH}, not {torch.__version__}")
    assert found == GOLDEN
