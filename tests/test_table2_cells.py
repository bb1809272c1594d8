"""tools/table2_cells.py: Table II from committed cells, complete rows only."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("table2_cells", ROOT / "tools" / "table2_cells.py")
T = importlib.util.module_from_spec(spec)
spec.loader.exec_module(T)


def _write(folder, r, seed, scale, rng):
    errs = {q: list(scale * rng.standard_normal(64)) for q in ("0", "0.5")}
    test = {q: {"rmse_m_s": float(np.sqrt(np.mean(np.square(e))))} for q, e in errs.items()}
    cell = {"seed": seed, "test": test, "test_err_m_s": errs}
    (folder / f"learned_gabor-r{r}-s{seed}.json").write_text(json.dumps(cell))
    return test


def test_rows_are_the_cells_means_and_an_incomplete_row_is_left_out(tmp_path, capsys):
    rng = np.random.default_rng(0)
    base = [_write(tmp_path, "0", s, 0.3, rng) for s in (0, 1)]
    row = [_write(tmp_path, "0.25", s, 0.2, rng) for s in (0, 1)]
    _write(tmp_path, "0.1", 0, 0.2, rng)  # one seed of two: not shown
    assert T.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    m = np.mean([t["0.5"]["rmse_m_s"] for t in base])
    assert f"{m:.3f} ± " in out and "| ± 10 % |" not in out
    d = np.mean([a["0.5"]["rmse_m_s"] - b["0.5"]["rmse_m_s"] for a, b in zip(row, base)])
    diffs = out.split("Row − h_nom")[1]
    assert f"{d:+.3f} [" in diffs  # the paired estimate is the mean per-seed difference


def test_a_foreign_file_or_a_missing_h_nom_row_is_refused(tmp_path):
    (tmp_path / "notes.json").write_text("{}")
    with pytest.raises(ValueError, match="not a Table II cell"):
        T.load_cells(tmp_path)
    (tmp_path / "notes.json").unlink()
    _write(tmp_path, "0.1", 0, 0.2, np.random.default_rng(1))
    with pytest.raises(ValueError, match="no h_nom row"):
        T.load_cells(tmp_path)
