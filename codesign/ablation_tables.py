"""The ablation's tables: per-seed summaries, the paired comparisons and ratios of Table I
(:data:`COMPARISONS`, :data:`RATIOS`, :mod:`codesign.stats`), and the markdown of
``ablation.md`` / ``height.md`` with ``results.json`` (:func:`write_tables`)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from common.io import (
    atomic_write_text,
)

from .stats import (
    UNRESOLVED,
    WITHIN,
    WORSE,
    MeanStd,
    mean_std,
    paired_bootstrap_rmse_ci,
    paired_bootstrap_rmse_ratio_ci,
    paired_t_ci,
    ratio_verdict,
    t_ci,
)
from .variants import TEST_ERR, VARIANTS

# ----------------------------------------------------------------------------- summaries
COMPARISONS = (
    ("learned_gabor", "fixed_gabor", "Learned − Fixed Gabor (both TCN)"),
    ("fixed_gabor", "analytic", "TCN − analytical decoder (both Fixed Gabor masks)"),
    ("learned_gabor", "analytic", "Learned Gabor TCN − analytical decoder"),
    ("streaming", "learned_gabor", "Streaming − TCN decoder (both learned Gabor masks)"),
    # every other row of Table I against the paper's reference row, Learned Gabor (TCN)
    ("freeform", "learned_gabor", "Freeform − Learned Gabor"),
    ("no_sine", "learned_gabor", "No sine masks − Learned Gabor"),
    ("no_envelope", "learned_gabor", "No Gaussian envelope − Learned Gabor"),
)
# (A, B, label, limit): RMSE(A) / RMSE(B) against a target; issue 16: the streaming decoder
# within 10 % of the TCN
RATIOS = (
    ("streaming", "learned_gabor", "Streaming / TCN decoder (both learned Gabor masks)", 1.10),
)
N_BOOT = 4000


def seed_summary(per_seed: dict, metric: str, sub: str | None = None) -> dict:
    vals = [c["test"][sub][metric] if sub else c["test"][metric] for c in per_seed.values()]
    d = asdict(mean_std(vals))
    return {**d, "std": None if d["n"] < 2 else d["std"]}  # strict JSON: no NaN


def compare(res_ablation: dict, a: str, b: str) -> dict:
    """Paired RMSE difference a - b: over seeds (t, needs >= 2) and over test windows."""
    sa, sb = res_ablation[a]["seeds"], res_ablation[b]["seeds"]
    seeds = [s for s in sa if s in sb]
    out: dict = {"a": a, "b": b, "seeds": [int(s) for s in seeds]}
    ra = [sa[s]["test"]["rmse_m_s"] for s in seeds]
    rb = [sb[s]["test"]["rmse_m_s"] for s in seeds]
    out["seeds_ci"] = paired_t_ci(ra, rb).to_dict() if len(seeds) >= 2 else None
    ea = np.array([sa[s][TEST_ERR] for s in seeds])
    eb = np.array([sb[s][TEST_ERR] for s in seeds])
    out["windows_ci"] = paired_bootstrap_rmse_ci(ea, eb, n_boot=N_BOOT, seed=0).to_dict()
    return out


def _ratio_interval(iv) -> dict:
    d = iv.to_dict()
    del d["significant"]  # "excludes zero": meaningless for a ratio
    return d


def compare_ratio(res_ablation: dict, a: str, b: str, limit: float) -> dict:
    """RMSE ratio a / b: the mean over seeds of the per-seed ratios, with a t interval over
    seeds (needs >= 2) and a paired bootstrap over the test windows, and the
    :func:`codesign.stats.ratio_verdict` of both against ``limit``."""
    sa, sb = res_ablation[a]["seeds"], res_ablation[b]["seeds"]
    seeds = [s for s in sa if s in sb]
    ratios = [sa[s]["test"]["rmse_m_s"] / sb[s]["test"]["rmse_m_s"] for s in seeds]
    seeds_ci = _ratio_interval(t_ci(ratios)) if len(seeds) >= 2 else None
    ea = np.array([sa[s][TEST_ERR] for s in seeds])
    eb = np.array([sb[s][TEST_ERR] for s in seeds])
    windows_ci = _ratio_interval(paired_bootstrap_rmse_ratio_ci(ea, eb, n_boot=N_BOOT, seed=0))
    intervals = [None if seeds_ci is None else (seeds_ci["lo"], seeds_ci["hi"])]
    intervals.append((windows_ci["lo"], windows_ci["hi"]))
    return {
        "a": a,
        "b": b,
        "seeds": [int(s) for s in seeds],
        "per_seed_ratio": ratios,
        "limit": limit,
        "seeds_ci": seeds_ci,
        "windows_ci": windows_ci,
        "verdict": ratio_verdict(intervals, limit),
    }


def _pct(r: float) -> str:
    return "$h_{nom}$" if r == 0 else f"$h_{{nom}} \\pm {r * 100:g}\\%$"


def _ms(d: dict, digits: int = 4) -> str:
    return MeanStd(**d).format(digits)


def _seeds_text(res: dict) -> str:
    s = res.get("seeds", [])
    if len(s) < 2:
        return f"One seed ({', '.join(map(str, s))}): no spread over seeds."
    return (
        f"Mean ± sample std (ddof 1) over {len(s)} seeds ({', '.join(map(str, s))}); every "
        "seed trains on the same windows (the seed changes initialisation, batch order, "
        "reversals, dropout and noise)."
    )


def provenance_text(label: str, counts: dict[str, int] | None, noun: str) -> str:
    """``"LABEL: A (2 NOUNs); B (1 NOUN). "`` from machine -> count, sorted; "" if none."""
    if not counts:
        return ""
    return (
        f"{label}: "
        + "; ".join(f"{k} ({n} {noun}{'s' if n > 1 else ''})" for k, n in sorted(counts.items()))
        + ". "
    )


def _computed_on_text(res: dict) -> str:
    return provenance_text("Cells computed on", res.get("cells_computed_on"), "cell")


def _header(res: dict, title: str) -> list[str]:
    w = res["windows"]
    return [
        f"### {title}",
        "",
        f"Config `{res['config']}` ({res.get('config_source', '')}), scale {res['scale']:g}: "
        f"{w['train']} train / {w['val']} val / {w['test']} test windows (held-out textures "
        f"and trajectories), {res['epochs']} epochs. Machine: {res['machine']}. "
        + _computed_on_text(res)
        + _seeds_text(res),
        "",
    ]


def _ci_cell(ci: dict | None) -> str:
    if ci is None:
        return "n/a (one seed)"
    word = "significant" if ci["significant"] else "not significant"
    return f"[{ci['lo']:+.4f}, {ci['hi']:+.4f}] ({word})"


def comparisons_markdown(res: dict) -> list[str]:
    comps = res.get("comparisons") or []
    if not comps:
        return []
    labels = {(a, b): t for a, b, t in COMPARISONS}
    lines = [
        "",
        "| Paired difference A − B | ΔRMSE (m/s) | 95 % CI over seeds | "
        "95 % CI over test windows |",
        "|---|---|---|---|",
    ]
    verdicts = []
    for c in comps:
        w = c["windows_ci"]
        lines.append(
            f"| {labels[(c['a'], c['b'])]} | {w['estimate']:+.4f} | {_ci_cell(c['seeds_ci'])} | "
            f"{_ci_cell(w)} |"
        )
        s = c["seeds_ci"]
        if s is not None and s["significant"]:
            verdicts.append(
                f"{labels[(c['a'], c['b'])]}: significant over seeds and windows"
                if w["significant"]
                else f"{labels[(c['a'], c['b'])]}: significant over seeds only"
            )
        elif w["significant"]:
            verdicts.append(
                f"{labels[(c['a'], c['b'])]}: significant over test windows only (not across "
                "retraining)"
                if s is not None
                else f"{labels[(c['a'], c['b'])]}: significant over test windows (one seed: "
                "retraining variability not measured)"
            )
        else:
            verdicts.append(f"{labels[(c['a'], c['b'])]}: not significant")
    n_w = comps[0]["windows_ci"]["n"]
    lines += [
        "",
        "ΔRMSE < 0: A is better. Over seeds: paired t interval of the per-seed test RMSE "
        "differences, n − 1 degrees of freedom (covers retraining: initialisation, batches, "
        f"noise). Over test windows: percentile paired bootstrap ({N_BOOT} resamples, fixed "
        f"seed 0) of the mean over seeds of RMSE(A) − RMSE(B), resampling the same {n_w} "
        "held-out windows for both variants and every seed (covers the finite test set "
        "only). A difference is called significant only when its interval excludes zero.",
        "",
    ]
    lines += [f"- {v}." for v in verdicts]
    return lines


def verdict_text(verdict: str, limit: float) -> str:
    pct = f"{(limit - 1) * 100:.3g} %"
    return {
        WITHIN: f"within {pct}",
        WORSE: f"more than {pct} worse",
        UNRESOLVED: "not resolved at this many seeds",
    }[verdict]


def _ratio_ci_cell(ci: dict | None) -> str:
    return "n/a (one seed)" if ci is None else f"[{ci['lo']:.3f}, {ci['hi']:.3f}]"


def ratios_markdown(res: dict) -> list[str]:
    ratios = res.get("ratios") or []
    if not ratios:
        return []
    labels = {(a, b): t for a, b, t, _ in RATIOS}
    lines = [
        "",
        "| RMSE ratio A / B | ratio | 95 % CI over seeds | 95 % CI over test windows |",
        "|---|---|---|---|",
    ]
    for r in ratios:
        lines.append(
            f"| {labels[(r['a'], r['b'])]} | {r['windows_ci']['estimate']:.3f} | "
            f"{_ratio_ci_cell(r['seeds_ci'])} | {_ratio_ci_cell(r['windows_ci'])} |"
        )
    lines += [
        "",
        "Ratio: the mean over seeds of the per-seed RMSE(A) / RMSE(B). Over seeds: t interval "
        "of the per-seed ratios, n − 1 degrees of freedom. Over test windows: percentile "
        f"paired bootstrap ({N_BOOT} resamples, fixed seed 0) of that mean, resampling the "
        "same held-out windows for both variants and every seed. Verdict against the limit "
        "L: within only when both upper bounds are <= L, worse only when both lower bounds "
        "exceed L (one seed: not resolved).",
        "",
    ]
    for r in ratios:
        lines.append(
            f"- {labels[(r['a'], r['b'])]}, target ratio <= {r['limit']:.2f}: "
            f"{verdict_text(r['verdict'], r['limit'])}."
        )
    return lines


def ablation_markdown(res: dict) -> str:
    lines = _header(res, "Ablation on mask designs and system components")
    lines += ["| Configuration | RMSE (m/s) | MAE (m/s) | train time (s) |", "|---|---|---|---|"]
    groups = (
        ("learned_gabor", "streaming"),
        ("fixed_gabor", "freeform"),
        ("no_sine", "no_envelope", "analytic"),
    )
    present = [[k for k in grp if k in res["ablation"]] for grp in groups]
    for gi, grp in enumerate(g for g in present if g):
        if gi:  # a blank row between groups, as the paper's rules
            lines.append("| | | | |")
        for key in grp:
            r = res["ablation"][key]
            wall = np.mean([c.get("wall_s", 0.0) for c in r["seeds"].values()])
            lines.append(
                f"| {VARIANTS[key]['label']} | {_ms(r['rmse_m_s'])} | {_ms(r['mae_m_s'])} | "
                f"{wall:.0f} |"
            )
    lines.append("")
    lines.append("Train time: mean seconds per seed.")
    lines += comparisons_markdown(res)
    lines += ratios_markdown(res)
    learned = res["ablation"].get("learned_gabor")
    if learned:
        lines += ["", "Learned Gabor masks:"]
        for s, c in learned["seeds"].items():
            if c.get("mask"):
                lines.append(
                    f"- seed {s}: " + ", ".join(f"{k} = {v:.3f}" for k, v in c["mask"].items())
                )
    return "\n".join(lines) + "\n"


def height_markdown(res: dict) -> str:
    h = res.get("height") or {}
    if not h:
        return ""
    ranges = h["ranges"]
    lines = _header(res, "Speed RMSE (m/s) as height deviates from h_nom (MAE in brackets)")
    lines.append("| Train height range | " + " | ".join(_pct(q) for q in ranges) + " |")
    lines.append("|---" * (len(ranges) + 1) + "|")
    for r in ranges:
        row = h["rows"].get(f"{r:g}")
        if row is None:
            continue
        cells = [
            f"{_ms(row['rmse_m_s'][f'{q:g}'])} ({MeanStd(**row['mae_m_s'][f'{q:g}']).mean:.4f})"
            for q in ranges
        ]
        lines.append(f"| {_pct(r)} | " + " | ".join(cells) + " |")
    lines += ["", "Rows: the height range trained on; columns: the range tested on. MAE: mean."]
    return "\n".join(lines) + "\n"


def write_tables(out: Path, res: dict) -> None:
    atomic_write_text(out / "results.json", json.dumps(res, indent=1, default=float))
    if res.get("ablation"):
        atomic_write_text(out / "ablation.md", ablation_markdown(res))
    if res.get("height"):
        atomic_write_text(out / "height.md", height_markdown(res))
