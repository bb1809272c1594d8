"""A finished ``mvio ablate`` as the files committed under ``docs/results/NAME/``.

``mvio ablate`` writes its cells and tables under a run folder that a clone does not have;
:func:`publish` turns the folder's ``results.json`` into small files that the repository
keeps, from which every table and interval is rebuilt without the run folder:

===================  =======================================================================
file                 holds
===================  =======================================================================
``ablation.json``    Table I: one row per variant with its label, per-seed test RMSE and
                     MAE, validation RMSE and learned mask, mean +- std over seeds, the
                     paper's value, and the paired RMSE difference against Learned Gabor
                     with its 95 % intervals over seeds and over test windows; the config,
                     its hash, the command, machine and date
``height.json``      Table II: per training height range, the per-seed test RMSE on every
                     test range, mean +- std, the paper's value, and the paired difference
                     against the h_nom row on every test range
``validation.json``  every trained Table I cell's validation RMSE after each epoch (from
                     its ``log.csv``): whether a row is still improving at the end
``cells/*.json``     every Table I cell as ``mvio ablate`` wrote it (``cell.json``: config
                     hash, per-window test errors): the intervals are recomputed from these
                     (:func:`rebuild_ablation`, checked by the tests)
``ablation.md``      the tables as ``mvio ablate`` writes them, then the rows beside the
``height.md``        paper's (:func:`beside_paper_markdown`) and the validation curves
===================  =======================================================================

Every write is atomic; a study whose ``results.json`` has no ``finished_utc`` (still
running, or interrupted) is refused, so a partial study never looks complete.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from common.io import atomic_write_text

from . import paper
from .ablation_tables import N_BOOT, ablation_markdown, compare, height_markdown, seed_summary
from .run_folder import read_log
from .stats import paired_bootstrap_rmse_ci, paired_t_ci
from .variants import TEST_ERR, VARIANTS

REFERENCE = "learned_gabor"
"""The row every other Table I row is paired against (the paper's "ours")."""

SCHEMA = 1


class PublishError(ValueError):
    """A study folder that cannot be published (names the file and the problem)."""


def _read_results(src: Path) -> dict:
    path = src / "results.json"
    if not path.is_file():
        raise PublishError(f"no ablation results at {str(path)!r}: run `mvio ablate` first")
    res = json.loads(path.read_text())
    if "finished_utc" not in res:
        raise PublishError(
            f"{path} has no 'finished_utc': the study is still running or was interrupted; "
            "rerun its `mvio ablate` command to finish it"
        )
    return res


def command_of(res: dict, out: str) -> str:
    """The ``mvio ablate`` command line that computes (and resumes) this study."""
    tables = [t for t in ("ablation", "height") if res.get(t)]
    parts = ["mvio ablate", f"--config {res['config_source']}", f"--tables {','.join(tables)}"]
    if res.get("ablation"):
        parts.append(f"--variants {','.join(res['ablation'])}")
    parts.append(f"--seeds {','.join(str(s) for s in res['seeds'])}")
    if res.get("jobs", 1) > 1:
        parts.append(f"--jobs {res['jobs']}")
    parts.append(f"--out {out}")
    return " ".join(parts)


def _provenance(res: dict, out: str) -> dict:
    return {
        "schema": SCHEMA,
        "config": res["config"],
        "config_source": res["config_source"],
        "config_hash": res["config_hash"],
        "command": command_of(res, out),
        "machine": res["machine"],
        "cells_computed_on": res.get("cells_computed_on", {}),
        "finished_utc": res["finished_utc"],
        "wall_s": res.get("wall_s"),
        "seeds": res["seeds"],
        "data_seed": res["data_seed"],
        "windows": res["windows"],
        "epochs": res["epochs"],
        "paper": paper.CITATION,
    }


def _pairing(res_ablation: dict, key: str) -> dict | None:
    """The paired difference row - Learned Gabor (None for the reference itself)."""
    if key == REFERENCE or REFERENCE not in res_ablation:
        return None
    c = compare(res_ablation, key, REFERENCE)
    return {"minus": REFERENCE, "seeds_ci": c["seeds_ci"], "windows_ci": c["windows_ci"]}


def ablation_summary(res: dict, out: str) -> dict:
    """Table I of ``results.json`` as the committed ``ablation.json`` (no per-window arrays)."""
    rows = {}
    for key, r in res["ablation"].items():
        seeds = {}
        for s, c in r["seeds"].items():
            seeds[s] = {
                "config_hash": c["config_hash"],
                "test_rmse_m_s": c["test"]["rmse_m_s"],
                "test_mae_m_s": c["test"]["mae_m_s"],
                "val_rmse_m_s": (c.get("val") or {}).get("rmse_m_s"),
                "mask": c.get("mask"),
                "wall_s": c.get("wall_s"),
            }
        rows[key] = {
            "label": r["label"],
            "seeds": seeds,
            "rmse_m_s": r["rmse_m_s"],
            "mae_m_s": r["mae_m_s"],
            "paper_rmse_m_s": paper.TABLE_I_RMSE_M_S.get(key),
            "paper_mae_m_s": paper.TABLE_I_MAE_M_S.get(key),
            "vs_reference": _pairing(res["ablation"], key),
        }
    return {**_provenance(res, out), "table": "ablation", "rows": rows}


def height_pair(rows: dict, r: str, q: str, base: str = "0") -> dict | None:
    """Paired RMSE difference of training range ``r`` minus ``base`` on test range ``q``: t
    interval over seeds and paired bootstrap over the same test windows at ``q`` (the test
    windows of a range are the same for every training range). None without per-window
    errors (cells written before they were kept) or for the base row itself."""
    if r == base or base not in rows:
        return None
    sa, sb = rows[r]["seeds"], rows[base]["seeds"]
    seeds = [s for s in sa if s in sb]
    if not seeds or any(TEST_ERR not in c for c in (*sa.values(), *sb.values())):
        return None
    ra = [sa[s]["test"][q]["rmse_m_s"] for s in seeds]
    rb = [sb[s]["test"][q]["rmse_m_s"] for s in seeds]
    ea = np.array([sa[s][TEST_ERR][q] for s in seeds])
    eb = np.array([sb[s][TEST_ERR][q] for s in seeds])
    return {
        "minus": base,
        "seeds_ci": paired_t_ci(ra, rb).to_dict() if len(seeds) >= 2 else None,
        "windows_ci": paired_bootstrap_rmse_ci(ea, eb, n_boot=N_BOOT, seed=0).to_dict(),
    }


def height_summary(res: dict, out: str) -> dict:
    """Table II of ``results.json`` as the committed ``height.json``: each training range
    paired against the h_nom row on every test range (:func:`height_pair`)."""
    h = res["height"]
    ranges = [f"{q:g}" for q in h["ranges"]]
    rows = {}
    for r, row in h["rows"].items():
        rows[r] = {
            "seeds": {
                s: {
                    "config_hash": c["config_hash"],
                    "test_rmse_m_s": {q: t["rmse_m_s"] for q, t in c["test"].items()},
                    "test_mae_m_s": {q: t["mae_m_s"] for q, t in c["test"].items()},
                }
                for s, c in row["seeds"].items()
            },
            "rmse_m_s": row["rmse_m_s"],
            "mae_m_s": row["mae_m_s"],
            "paper_rmse_m_s": paper.TABLE_II_RMSE_M_S.get(r),
            "vs_h_nom": {q: height_pair(h["rows"], r, q) for q in ranges},
        }
    return {**_provenance(res, out), "table": "height", "ranges": h["ranges"], "rows": rows}


def rebuild_ablation(cells_dir: Path) -> dict:
    """``{variant: {"seeds": {seed: cell}, "rmse_m_s", "mae_m_s"}}`` from committed cells,
    the shape :func:`codesign.ablation_tables.compare` takes: the intervals can be recomputed."""
    out: dict = {}
    for p in sorted(cells_dir.glob("*.json")):
        c = json.loads(p.read_text())
        for k in ("variant", "seed", "config_hash", "test", TEST_ERR):
            if k not in c:
                raise PublishError(f"{p}: not an ablation cell (no {k!r})")
        out.setdefault(c["variant"], {"seeds": {}})["seeds"][str(c["seed"])] = c
    for key, r in out.items():
        r["seeds"] = dict(sorted(r["seeds"].items(), key=lambda kv: int(kv[0])))
        r["label"] = VARIANTS[key]["label"]
        r["rmse_m_s"] = seed_summary(r["seeds"], "rmse_m_s")
        r["mae_m_s"] = seed_summary(r["seeds"], "mae_m_s")
    return out


def _f(x: float | None, digits: int = 3) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _ci(ci: dict | None) -> str:
    if ci is None:
        return "—"
    tag = "significant" if ci["significant"] else "not significant"
    return f"[{ci['lo']:+.4f}, {ci['hi']:+.4f}] ({tag})"


def paper_rank(rows: dict) -> list[str]:
    keys = [k for k in rows if rows[k].get("paper_rmse_m_s") is not None]
    return sorted(keys, key=lambda k: rows[k]["paper_rmse_m_s"])


def measured_rank(rows: dict) -> list[str]:
    return sorted(rows, key=lambda k: rows[k]["rmse_m_s"]["mean"])


def beside_paper_markdown(summary: dict) -> str:
    """Table I beside the paper's: mean +- std over seeds, and each row's paired
    difference against Learned Gabor with its two 95 % intervals."""
    rows = summary["rows"]
    n = len(summary["seeds"])
    lines = [
        f"### Beside the paper ({paper.CITATION}, Table I)",
        "",
        f"RMSE in m/s. This project: mean ± std over {n} seeds. ΔRMSE: the row minus Learned "
        "Gabors, paired over seeds (t interval) and over the same test windows (bootstrap).",
        "",
        "| Configuration | paper RMSE | RMSE | ΔRMSE vs Learned | 95 % CI over seeds | "
        "95 % CI over test windows |",
        "|---|---|---|---|---|---|",
    ]
    for key in measured_rank(rows):
        r = rows[key]
        ms = r["rmse_m_s"]
        rmse = f"{ms['mean']:.4f}" + ("" if ms["std"] is None else f" ± {ms['std']:.4f}")
        p = r["vs_reference"]
        d = "reference" if p is None else f"{p['windows_ci']['estimate']:+.4f}"
        lines.append(
            f"| {r['label']} | {_f(r['paper_rmse_m_s'])} | {rmse} | {d} | "
            f"{_ci(None if p is None else p['seeds_ci'])} | "
            f"{_ci(None if p is None else p['windows_ci'])} |"
        )
    pr, mr = paper_rank(rows), [k for k in measured_rank(rows) if k in paper_rank(rows)]
    lines += [
        "",
        "Order, best first: paper "
        + " < ".join(rows[k]["label"] for k in pr)
        + "; here "
        + " < ".join(rows[k]["label"] for k in mr)
        + ".",
    ]
    return "\n".join(lines) + "\n"


def height_beside_paper_markdown(summary: dict) -> str:
    ranges = [f"{q:g}" for q in summary["ranges"]]
    lines = [
        f"### Beside the paper ({paper.CITATION}, Table II)",
        "",
        "RMSE in m/s, this project's mean over seeds / the paper's. Rows: the training height "
        "range; columns: the test range (fractions of h_nom).",
        "",
        "| Train range | " + " | ".join(f"±{float(q) * 100:g} %" for q in ranges) + " |",
        "|---" * (len(ranges) + 1) + "|",
    ]
    for r, row in summary["rows"].items():
        p = row["paper_rmse_m_s"] or {}
        cells = [f"{row['rmse_m_s'][q]['mean']:.4f} / {_f(p.get(q))}" for q in ranges]
        lines.append(f"| ±{float(r) * 100:g} % | " + " | ".join(cells) + " |")
    pairs = [
        (r, q, row["vs_h_nom"][q])
        for r, row in summary["rows"].items()
        for q in ranges
        if row.get("vs_h_nom", {}).get(q)
    ]
    if pairs:
        lines += [
            "",
            "Each training range minus the h_nom row, on the same test windows of each test "
            "range (ΔRMSE < 0: training with height variation helps):",
            "",
            "| Train range | Test range | ΔRMSE (m/s) | 95 % CI over seeds | "
            "95 % CI over test windows |",
            "|---|---|---|---|---|",
        ]
        for r, q, c in pairs:
            lines.append(
                f"| ±{float(r) * 100:g} % | ±{float(q) * 100:g} % | "
                f"{c['windows_ci']['estimate']:+.4f} | {_ci(c['seeds_ci'])} | "
                f"{_ci(c['windows_ci'])} |"
            )
    return "\n".join(lines) + "\n"


def validation_curves(res: dict, src: Path) -> dict:
    """``{variant: {seed: {"steps": [...], "val_rmse_m_s": [...]}}}``: each trained cell's
    validation RMSE after every epoch, from its run folder's ``log.csv`` (the one reader,
    :func:`codesign.run_folder.read_log`). The analytical decoder has no training log."""
    out: dict = {}
    for key, r in res["ablation"].items():
        if key == "analytic":
            continue
        for s, c in r["seeds"].items():
            log = read_log(src / c["run"])
            steps, val = log.validation()
            # the training batches' RMSE over each epoch (RMS of the logged batch RMSEs:
            # dropout on, reversals drawn): is the row still fitting its own data?
            ep, rmse = log.columns["epoch"], log.columns["rmse"]
            train = [float(np.sqrt(np.mean(rmse[ep == e] ** 2))) for e in np.unique(ep)]
            out.setdefault(key, {})[s] = {
                "steps": steps.tolist(),
                "val_rmse_m_s": val.tolist(),
                "train_rmse_m_s": train,
            }
    return out


def validation_markdown(curves: dict, summary: dict, fractions=(0.25, 0.5, 0.75, 1.0)) -> str:
    """Training and validation RMSE at fractions of the training steps (mean over seeds; the
    epoch nearest each fraction) beside the final test RMSE: is the row still improving?"""
    lines = [
        "### Validation RMSE along training",
        "",
        "Mean over seeds of the training batches' RMSE over the epoch / the validation RMSE "
        "after it (m/s), for the epoch nearest each fraction of the training steps, beside "
        "the final held-out test RMSE. A training RMSE still falling at 100 % means the row "
        "is limited by its training budget.",
        "",
        "| Configuration | "
        + " | ".join(f"{f:.0%} of steps" for f in fractions)
        + " | test RMSE |",
        "|---" * (len(fractions) + 2) + "|",
    ]
    for key, seeds in curves.items():
        cells = []
        for f in fractions:
            val, train = [], []
            for c in seeds.values():
                st = np.asarray(c["steps"], dtype=np.float64)
                i = int(np.argmin(np.abs(st - f * st.max())))
                val.append(c["val_rmse_m_s"][i])
                train.append(c["train_rmse_m_s"][i])
            cells.append(f"{np.mean(train):.3f} / {np.mean(val):.3f}")
        row = summary["rows"][key]
        lines.append(
            f"| {row['label']} | " + " | ".join(cells) + f" | {row['rmse_m_s']['mean']:.4f} |"
        )
    return "\n".join(lines) + "\n"


def publish(src: str | Path, dest: str | Path, out_name: str | None = None) -> list[Path]:
    """Write ``dest``'s committed files from the finished study in ``src``; returns them.

    ``out_name``: the ``--out`` shown in the recorded command (default: ``src`` as given)."""
    src, dest = Path(src), Path(dest)
    res = _read_results(src)
    shown = str(out_name or src)
    dest.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def write(name: str, text: str) -> None:
        atomic_write_text(dest / name, text)
        written.append(dest / name)

    if res.get("ablation"):
        cells = dest / "cells"
        cells.mkdir(exist_ok=True)
        for key, r in res["ablation"].items():
            for s, c in r["seeds"].items():
                write(f"cells/{key}-s{s}.json", json.dumps(c, indent=1) + "\n")
        summary = ablation_summary(res, shown)
        curves = validation_curves(res, src)
        write("ablation.json", json.dumps(summary, indent=1) + "\n")
        write("validation.json", json.dumps(curves, indent=1) + "\n")
        write(
            "ablation.md",
            ablation_markdown(res)
            + "\n"
            + beside_paper_markdown(summary)
            + "\n"
            + validation_markdown(curves, summary),
        )
    if res.get("height"):
        hs = height_summary(res, shown)
        write("height.json", json.dumps(hs, indent=1) + "\n")
        write("height.md", height_markdown(res) + "\n" + height_beside_paper_markdown(hs))
    return written
