"""Where each Table I row's test error comes from: per-window errors against the motion.

An ablation's cells keep every held-out window's error e = v_hat - v
(:data:`codesign.variants.TEST_ERR`, in the order of the data set's test windows). The windows
themselves are rebuilt from the config without any optics (:func:`codesign.data.build_dataset`
is deterministic), so each error meets the window's motion:

- the target speed v (the mean forward speed over the last ``target_span_s``);
- the forward acceleration over the window: the least-squares slope of the per-sample
  forward speed, m/s^2, in absolute value;
- the mean |yaw rate| over the window (rad/s, from the poses' yaw);
- the texture under the sensor over the target's span (the mosaic's own tile choice).

For every variant (errors pooled over seeds) it gives the RMSE in bins of each quantity,
and the regression v_hat = a + b v over all windows (b < 1: regression to the mean, the
signature of a decoder that cannot tell speeds apart). Bins hold equal numbers of test
windows by rank, the same for every variant, so rows compare bin by bin.

    python -m codesign.breakdown runs/paper-study  [--bins 4]

writes ``breakdown.json`` and ``breakdown.md`` beside the study's ``results.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from common.io import atomic_write_text
from optics.sampling import sensor_origin_world

from . import data as D
from .config import load_config
from .variants import TEST_ERR, VARIANTS

STILL_M_S = 0.01
"""A speed below this (m/s) counts as standing still."""

QUANTITIES = {
    "speed_m_s": "|target speed| (m/s)",
    "accel_m_s2": "|forward acceleration| (m/s²)",
    "yaw_rate_rad_s": "mean |yaw rate| (rad/s)",
}


def window_motion(windows: D.Windows) -> dict[str, np.ndarray]:
    """Per-window |v|, |forward acceleration| (least-squares slope of the forward speed over
    the window) and mean |yaw rate|, each (N,)."""
    if windows.speed is None:
        raise D.DataError("these windows keep no per-sample speed: the breakdown needs it")
    v = windows.speed.numpy().astype(np.float64)  # (N, T)
    poses = windows.poses.numpy()
    t = poses[0, :, 0]
    tc = t - t.mean()
    slope = (v - v.mean(1, keepdims=True)) @ tc / float(tc @ tc)
    yaw = np.unwrap(poses[:, :, 3], axis=1)
    yaw_rate = np.abs(np.diff(yaw, axis=1)).sum(1) / (t[-1] - t[0])
    return {
        "speed_m_s": np.abs(windows.target.numpy().astype(np.float64)),
        "accel_m_s2": np.abs(slope),
        "yaw_rate_rad_s": yaw_rate,
    }


def window_textures(windows: D.Windows, geometry, span: int) -> list[str]:
    """Per window, the name of the texture under the sensor for most of the target's span
    (the last ``span`` samples): the ground's own tile choice
    (:meth:`optics.textures.Ground.texture_index`) at the sensor's position."""
    xy = sensor_origin_world(windows.poses, geometry).numpy()  # (N, T, 2)
    names = []
    for j, ground in enumerate(windows.grounds):
        k = ground.texture_index(xy[j, -span:, 0], xy[j, -span:, 1])
        names.append(ground.sources[int(np.bincount(k).argmax())].name)
    return names


def regression(target: np.ndarray, pred: np.ndarray) -> dict:
    """Least squares pred = a + b target."""
    b, a = np.polyfit(target, pred, 1)
    return {"a_m_s": float(a), "b": float(b)}


def breakdown(
    res_ablation: dict, windows: D.Windows, bins: int = 4, textures: list[str] | None = None
) -> dict:
    """RMSE per quantile bin of each motion quantity, per variant (errors pooled over seeds),
    each variant's v_hat = a + b v fit, and, given each window's texture
    (:func:`window_textures`), the RMSE and mean error per texture."""
    if bins < 2:
        raise ValueError(f"bins must be >= 2, got {bins}")
    motion = window_motion(windows)
    target = windows.target.numpy().astype(np.float64)
    for key, r in res_ablation.items():
        for seed, c in r["seeds"].items():
            if len(c[TEST_ERR]) != target.size:
                raise ValueError(
                    f"{key}, seed {seed}: {len(c[TEST_ERR])} test errors, but the config gives "
                    f"{target.size} test windows: not this study's config"
                )
    if target.size < bins:
        raise ValueError(f"{target.size} test windows cannot fill {bins} bins")
    # equal-count bins by rank (ties, such as the many windows standing still, are split
    # by window order, so every bin holds n / bins windows)
    which = {}
    ranges = {}
    for q, x in motion.items():
        rank = np.empty(x.size, dtype=np.int64)
        rank[np.argsort(x, kind="stable")] = np.arange(x.size)
        which[q] = rank * bins // x.size
        ranges[q] = [
            [float(x[which[q] == k].min()), float(x[which[q] == k].max())] for k in range(bins)
        ]
    out: dict = {"n_windows": int(target.size), "bins": ranges}
    rows = {}
    for key, r in res_ablation.items():
        errs = np.array([c[TEST_ERR] for c in r["seeds"].values()], dtype=np.float64)
        row = {"label": VARIANTS[key]["label"], "rmse_m_s": float(np.sqrt(np.mean(errs**2)))}
        for q in motion:
            row[q] = [float(np.sqrt(np.mean(errs[:, which[q] == k] ** 2))) for k in range(bins)]
        row["fit"] = regression(np.tile(target, len(errs)), (errs + target).ravel())
        # how the speed bins fail: read as standing still (|v_hat| < STILL_M_S), the wrong
        # direction, or a scale (median v_hat / v over the moving windows)
        pred = errs + target
        moving = np.abs(target) >= STILL_M_S
        row["speed_read_still"] = [
            float(np.mean(np.abs(pred[:, which["speed_m_s"] == k]) < STILL_M_S))
            for k in range(bins)
        ]
        row["speed_wrong_sign"] = [
            float(np.mean(np.sign(pred[:, sel]) != np.sign(target[sel])))
            for sel in (moving & (which["speed_m_s"] == k) for k in range(bins))
        ]
        row["speed_median_ratio"] = [
            float(np.median(pred[:, sel] / target[sel]))
            for sel in (moving & (which["speed_m_s"] == k) for k in range(bins))
        ]
        if textures is not None:
            tex = np.asarray(textures)
            row["texture"] = {
                name: {
                    "n_windows": int((tex == name).sum()),
                    "rmse_m_s": float(np.sqrt(np.mean(errs[:, tex == name] ** 2))),
                    "mean_err_m_s": float(np.mean(errs[:, tex == name])),
                }
                for name in sorted(set(textures))
            }
        rows[key] = row
    out["rows"] = rows
    return out


def markdown(b: dict, title: str) -> str:
    lines = [f"### {title}", ""]
    lines.append(
        f"Test RMSE (m/s) per bin of equally many windows (each head: the bin's range), "
        f"errors pooled over seeds, {b['n_windows']} held-out windows; fit: v̂ = a + b v "
        "over all windows (b < 1: regression to the mean)."
    )
    for q, label in QUANTITIES.items():
        heads = [f"{lo:.2f}–{hi:.2f}" for lo, hi in b["bins"][q]]
        lines += ["", f"| {label} | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
        for r in b["rows"].values():
            lines.append(f"| {r['label']} | " + " | ".join(f"{x:.4f}" for x in r[q]) + " |")
    heads = [f"{lo:.2f}–{hi:.2f}" for lo, hi in b["bins"]["speed_m_s"]]
    lines += [
        "",
        f"How each |target speed| bin fails: the fraction read as standing still (|v̂| < "
        f"{STILL_M_S} m/s) / the fraction of moving windows read in the wrong direction / the "
        "median v̂ / v of the moving windows.",
        "",
        "| Configuration | " + " | ".join(heads) + " |",
        "|---" * (len(heads) + 1) + "|",
    ]
    for r in b["rows"].values():
        cells = [
            f"{a:.2f} / {w:.2f} / {m:.2f}"
            for a, w, m in zip(
                r["speed_read_still"], r["speed_wrong_sign"], r["speed_median_ratio"]
            )
        ]
        lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    first = next(iter(b["rows"].values()))
    if "texture" in first:
        names = list(first["texture"])
        heads = [f"{n} ({first['texture'][n]['n_windows']} windows)" for n in names]
        lines += [
            "",
            "Per texture under the sensor (the target's span): RMSE, and in brackets the mean "
            "error (m/s).",
            "",
            "| Configuration | " + " | ".join(heads) + " |",
            "|---" * (len(names) + 1) + "|",
        ]
        for r in b["rows"].values():
            cells = [
                f"{r['texture'][n]['rmse_m_s']:.4f} ({r['texture'][n]['mean_err_m_s']:+.4f})"
                for n in names
            ]
            lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    lines += ["", "| Configuration | RMSE | a (m/s) | b |", "|---|---|---|---|"]
    for r in b["rows"].values():
        f = r["fit"]
        lines.append(f"| {r['label']} | {r['rmse_m_s']:.4f} | {f['a_m_s']:+.4f} | {f['b']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="per-window test errors of a study against motion")
    ap.add_argument("study", help="the folder given to `mvio ablate --out`")
    ap.add_argument("--bins", type=int, default=4)
    args = ap.parse_args(argv)
    study = Path(args.study)
    path = study / "results.json"
    if not path.is_file():
        print(f"error: no ablation results at {str(path)!r}", file=sys.stderr)
        return 2
    res = json.loads(path.read_text())
    cfg = load_config(study / "config.toml")
    ds = D.build_dataset(cfg, splits=("test",))
    w = ds.windows["test"]
    tex = window_textures(w, cfg.geometry, cfg.data.target_span_samples)
    b = breakdown(res["ablation"], w, args.bins, textures=tex)
    b["config"] = res["config"]
    b["config_hash"] = res.get("config_hash")
    b["command"] = f"python -m codesign.breakdown {args.study} --bins {args.bins}"
    atomic_write_text(study / "breakdown.json", json.dumps(b, indent=1) + "\n")
    atomic_write_text(
        study / "breakdown.md", markdown(b, f"Test error against motion, config `{res['config']}`")
    )
    print(study / "breakdown.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
