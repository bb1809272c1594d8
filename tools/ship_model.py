"""Ship a trained model: build ``codesign/models/NAME/`` from trained run folders.

    .venv/bin/python tools/ship_model.py RUN_DIR [RUN_DIR ...] NAME \\
        --selected-by "why these candidates" --command "the command that trained them"

Of the candidate run folders (finished: each has ``metrics.json``), the one with the lowest
**validation** RMSE is shipped; the test split never chooses (every candidate's validation
RMSE goes into the card). The model folder (:mod:`codesign.shipped`) holds the run's
``config.toml``, ``mask_params.toml`` and ``split.json`` as they are, its ``checkpoint.pt``
stripped to the weights and mask parameters (no optimiser moments, no RNG states), a
``README.md`` (the model card for people) and ``card.json`` (the same for programs, with the
sha256 of every other file).

The test figures: the per-window test errors of the run's ``cell.json`` where the run is an
ablation cell (``mvio ablate`` computed them on the run's whole test split; its config hash
must match), else recomputed here on the whole test split (``codesign.run.heldout_errors``,
slow); their RMSE with a 95 % bootstrap interval over test windows
(``codesign.stats.bootstrap_rmse_ci``). ``--subset N`` also evaluates the shipped model on the
first N test windows (``heldout_errors(NAME, "test", n=N)``) and stores those errors in the
card, so that a test can re-run the evaluation at that size and compare.

The folder is written next to its final place and renamed into it once complete; an
existing model is replaced only with ``--force``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shlex
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from codesign.cells import cell_hash
from codesign.checkpoint import load_checkpoint, save_checkpoint
from codesign.host import cpu_model, machine_description
from codesign.run import heldout_errors, load_run, mask_summary
from codesign.run_folder import (
    CHECKPOINT,
    CONFIG_FILE,
    MASK_FILE,
    METRICS_FILE,
    SPLIT_FILE,
    read_metrics,
)
from codesign.shipped import (
    CARD_FILE,
    CARD_FORMAT,
    MODEL_README,
    MODELS_DIR,
    file_hashes,
)
from codesign.stats import bootstrap_rmse_ci
from codesign.variants import TEST_ERR

KEEP_KEYS = ("format", "step", "epoch", "total_steps", "world_size", "model", "mask", "config")
"""The checkpoint entries a shipped model keeps (codesign.checkpoint.CHECKPOINT_KEYS and
the step bookkeeping); optimizer, rng, split and wall_s are dropped."""

DETECTORS = ("cos+", "cos-", "sin+", "sin-")
DECODER_RATE_HZ = 1000.0  # the decoder rate of every run (docs/conventions.md)
N_BOOT = 4000
ROUND = 7  # decimals of stored per-window errors (0.1 um/s: far below any figure quoted)


class ShipError(ValueError):
    """A candidate that cannot be shipped (names the folder and why)."""


def validation_rmse(run_dir: Path) -> float:
    m = read_metrics(run_dir)
    try:
        return float(m["val"]["rmse_m_s"])
    except (KeyError, TypeError, ValueError) as e:
        raise ShipError(f"{run_dir / METRICS_FILE}: no validation RMSE (val.rmse_m_s)") from e


def select_by_validation(runs: list[Path]) -> tuple[Path, list[dict]]:
    """The candidate with the lowest validation RMSE, and every candidate's record."""
    rows = []
    for r in runs:
        m = read_metrics(r)
        rows.append(
            {
                "run": str(r),
                "val_rmse_m_s": validation_rmse(r),
                "val_n": int(m["val"]["n"]),
                "seed": load_run(r).config.seed,
            }
        )
    best = min(range(len(rows)), key=lambda i: rows[i]["val_rmse_m_s"])
    for i, row in enumerate(rows):
        row["selected"] = i == best
    return runs[best], rows


def strip_checkpoint(src: Path, dst: Path) -> dict:
    """Write ``src``'s checkpoint with only :data:`KEEP_KEYS` to ``dst``; returns sizes."""
    ckpt = load_checkpoint(src)
    save_checkpoint(dst, {k: ckpt[k] for k in KEEP_KEYS if k in ckpt})
    return {
        "bytes_before": src.stat().st_size,
        "bytes": dst.stat().st_size,
        "kept": [k for k in KEEP_KEYS if k in ckpt],
        "dropped": sorted(set(ckpt) - set(KEEP_KEYS)),
    }


def test_errors(run_dir: Path, cfg) -> tuple[np.ndarray, str]:
    """Per-window test errors of the run: its cell.json (an ablation cell) or recomputed."""
    cell_file = run_dir / "cell.json"
    if cell_file.is_file():
        cell = json.loads(cell_file.read_text())
        if cell.get("config_hash") != cell_hash(cfg):
            raise ShipError(
                f"{cell_file} records config hash {cell.get('config_hash')!r}, the run's "
                f"config.toml hashes to {cell_hash(cfg)!r}: not this run's cell"
            )
        return np.asarray(cell[TEST_ERR], np.float64), (
            f"{cell_file.name} of the run ({TEST_ERR}: mvio ablate's per-window errors on "
            "the run's whole test split)"
        )
    err = heldout_errors(run_dir, "test")
    return err, "codesign.run.heldout_errors(RUN, 'test') on the whole test split"


def decoder_cost(tr) -> dict:
    """Parameters and MACs per update (one window for the TCN) of the run's decoder,
    measured from its ONNX graph (codesign.onnx_export.graph_cost)."""
    from codesign.onnx_export import export_decoder, graph_cost

    dec = tr.decoder
    with tempfile.TemporaryDirectory() as tmp:
        p = export_decoder(dec.tcn, Path(tmp) / "decoder.onnx", dec.window_samples)
        c = graph_cost(p)
    return {
        "kind": dec.kind,
        "label": dec.label,
        "parameters": int(dec.tcn.num_parameters()),
        "window_samples": int(dec.window_samples),
        "rate_hz": DECODER_RATE_HZ,
        "update": "one window" if dec.kind != "streaming" else "one sample",
        "macs_per_update": int(c.macs),
        "matrix_weight_bytes_float32": int(c.matrix_bytes),
        "cost_from": "codesign.onnx_export.graph_cost of the exported ONNX graph (opset 17)",
    }


def data_record(cfg, split: dict) -> dict:
    d, s, g = cfg.data, cfg.synth, cfg.geometry
    return {
        "source": d.source,
        "textures": split.get("textures"),
        "trajectories": {k: len(v) for k, v in split.get("trajectories", {}).items()},
        "windows": {"train": d.n_train_windows, "val": d.n_val_windows, "test": d.n_test_windows},
        "window_s": d.window_samples / s.rate_hz,
        "conditions": {
            "h_nom_m": g.h_nom_m,
            "height_range_frac": {"train": d.height_range_frac, "test": d.test_height_range_frac},
            "max_speed_m_s": s.max_speed_m_s,
            "max_accel_m_s2": s.max_accel_m_s2,
            "max_yaw_rate_rad_s": s.max_yaw_rate_rad_s,
            "terrain_amplitude_m": s.terrain_amplitude_m,
        },
    }


def _r(x: float, n: int = 4) -> str:
    return f"{x:.{n}f}"


def readme_text(card: dict) -> str:
    m, dec, data, te, va = card["masks"], card["decoder"], card["data"], card["test"], card["val"]
    cond = data["conditions"]
    ci = f"[{_r(te['ci95'][0])}, {_r(te['ci95'][1])}]"
    cands = "\n".join(
        f"| `{c['run']}` | {c['seed']} | {_r(c['val_rmse_m_s'])} | "
        f"{'**shipped**' if c['selected'] else ''} |"
        for c in card["selection"]["candidates"]
    )
    tex = data["textures"] or {}
    sub = card.get("reproduce")
    sub_text = (
        f"\nThe first {sub['n']} test windows, re-evaluated on the shipped files "
        f"(`codesign.run.heldout_errors('{card['name']}', 'test', n={sub['n']})`): RMSE "
        f"{_r(sub['rmse_m_s'])} m/s (stored per window in card.json; "
        "tests/codesign/test_shipped_models.py re-runs it).\n"
        if sub
        else ""
    )
    return f"""# Model card: `{card["name"]}`

{card["summary"]}

    mvio odometry --run {card["name"]} --log LOG --out runs/odo
    python -c "from codesign.run import load_run; print(load_run('{card["name"]}').masks)"

## What it is

- **Masks** ({m["kind"]}, the four detectors {", ".join(DETECTORS)} share one parameter set;
  the cos / sin pairs are in quadrature and each pair's masks complementary):
  xi0 = {_r(m["xi0"])} cycles per mask width, sigma = {_r(m["sigma"])}, alpha = {_r(m["alpha"])}
  (transmission {m["t_min"]:g} to {m["t_max"]:g}).
- **Decoder:** {dec["label"]} ({dec["kind"]}), {dec["parameters"]:,} parameters,
  {dec["macs_per_update"]:,} MAC per {dec["update"]} of {dec["window_samples"]} samples at
  {dec["rate_hz"]:g} Hz ({dec["cost_from"]}).
- **Config:** `{card["config"]["name"]}`, hash `{card["config"]["hash"]}`
  ({card["config"]["hash_of"]}).
- **Conditions:** h_nom = {cond["h_nom_m"] * 100:g} cm (height range
  ±{cond["height_range_frac"]["test"] * 100:g} % at test), speeds up to
  {cond["max_speed_m_s"]:g} m/s, yaw rates up to {cond["max_yaw_rate_rad_s"]:g} rad/s,
  terrain amplitude {cond["terrain_amplitude_m"]:g} m. Outside them the figures below do not
  hold.

## How it was trained

    {card["command"]}

- **Data:** {data["source"]}; textures train {", ".join(tex.get("train", []))}; validation
  {", ".join(tex.get("val", []))}; test {", ".join(tex.get("test", []))}. Windows of
  {data["window_s"]:g} s: {data["windows"]["train"]} train, {data["windows"]["val"]}
  validation, {data["windows"]["test"]} test, from {data["trajectories"].get("train", "?")} /
  {data["trajectories"].get("val", "?")} / {data["trajectories"].get("test", "?")} trajectories.
- **Machine:** {card["trained"]["machine"]}; {card["trained"]["steps"]} steps in
  {card["trained"]["wall_s"]:.0f} s; finished {card["trained"]["date"]}.

## How it was chosen

{card["selection"]["selected_by"]} The rule: {card["selection"]["rule"]}.

| candidate run | seed | validation RMSE, m/s | |
|---|---|---|---|
{cands}

## How well it does

| split | windows | RMSE, m/s | 95 % interval | MAE, m/s |
|---|---|---|---|---|
| validation | {va["n"]} | {_r(va["rmse_m_s"])} | | {_r(va["mae_m_s"])} |
| test | {te["n"]} | {_r(te["rmse_m_s"])} | {ci} | {_r(te["mae_m_s"])} |

Test interval: {te["interval"]}. Test errors from {te["errors_from"]}.
{sub_text}
## Files

Shipped {card["shipped"]["date"]} on {card["shipped"]["machine"]} with
`{card["shipped"]["command"]}`. The checkpoint keeps {", ".join(card["checkpoint"]["kept"])}
({card["checkpoint"]["bytes"]:,} bytes; the training's was
{card["checkpoint"]["bytes_before"]:,}): it decodes, it does not resume training. card.json
holds the sha256 of every file; `codesign.run.load_run` refuses a file that differs.
"""


def ship(
    runs: list[Path],
    name: str,
    selected_by: str,
    command: str,
    summary: str = "",
    subset: int = 0,
    out_root: Path = MODELS_DIR,
    force: bool = False,
    argv: list[str] | None = None,
) -> Path:
    """Build ``out_root/name`` from the candidate with the lowest validation RMSE."""
    if not name or "/" in name or name.startswith(".") or name == "analytical":
        raise ShipError(f"a model name is a plain folder name (not 'analytical'), got {name!r}")
    final = out_root / name
    if final.exists() and not force:
        raise ShipError(f"{final} exists: pass --force to replace it")
    for r in runs:
        if not (r / METRICS_FILE).is_file():
            raise ShipError(f"{r} is not a finished run (no {METRICS_FILE})")
    best, candidates = select_by_validation(runs)
    print(f"selected {best} (lowest validation RMSE of {len(runs)})", flush=True)
    tr = load_run(best)
    cfg = tr.config
    metrics = read_metrics(best)
    err, errors_from = test_errors(best, cfg)
    ci = bootstrap_rmse_ci(err, level=0.95, n_boot=N_BOOT, seed=0)
    stored_test = metrics.get("test", {}).get("rmse_m_s")
    if stored_test is not None and abs(ci.estimate - stored_test) > 1e-4:
        raise ShipError(
            f"{best}: the per-window test errors give RMSE {ci.estimate:.6f}, metrics.json "
            f"says {stored_test:.6f}"
        )

    out_root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=out_root))
    try:
        for f in (CONFIG_FILE, MASK_FILE, SPLIT_FILE):
            shutil.copyfile(best / f, tmp / f)
        ck = strip_checkpoint(best / CHECKPOINT, tmp / CHECKPOINT)
        card = {
            "format": CARD_FORMAT,
            "name": name,
            "summary": summary or f"The {tr.decoder.label} of `{best.name}` and its masks.",
            "masks": {**mask_summary(tr.masks), "sha256": tr.masks_sha256},
            "decoder": decoder_cost(tr),
            "config": {
                "name": cfg.name,
                "hash": cell_hash(cfg),
                "hash_of": "codesign.cells.cell_hash: sha256 of Config.identity(), 12 hex",
                "seed": cfg.seed,
            },
            "command": command,
            "source_run": str(best),
            "data": data_record(cfg, tr.split),
            "val": metrics["val"],
            "test": {
                "rmse_m_s": ci.estimate,
                "ci95": [ci.lo, ci.hi],
                "interval": ci.method,
                "mae_m_s": float(np.mean(np.abs(err))),
                "n": int(err.size),
                "errors_from": errors_from,
                "per_window_errors_m_s": [round(float(e), ROUND) for e in err],
            },
            "selection": {
                "rule": "lowest validation RMSE (metrics.json val.rmse_m_s); test never chooses",
                "selected_by": selected_by,
                "candidates": candidates,
            },
            "trained": {
                "machine": metrics.get("machine", "unknown"),
                "steps": metrics.get("steps"),
                "wall_s": metrics.get("wall_s"),
                "date": dt.date.fromtimestamp((best / METRICS_FILE).stat().st_mtime).isoformat(),
                "date_from": "metrics.json's modification time",
            },
            "checkpoint": ck,
            "shipped": {
                "date": dt.date.today().isoformat(),
                "machine": machine_description(torch.device("cpu")),
                "cpu": cpu_model(),
                "command": shlex.join(["python", "tools/ship_model.py", *(argv or [])]),
            },
        }
        if subset:
            print(f"evaluating the first {subset} test windows", flush=True)
            sub = heldout_errors(load_run(tmp), "test", n=subset)
            full = err[:subset]
            card["reproduce"] = {
                "what": f"codesign.run.heldout_errors(MODEL, 'test', n={subset}): the first "
                f"{subset} test windows, the electronics noise drawn for {subset} windows",
                "n": subset,
                "rmse_m_s": float(np.sqrt(np.mean(sub**2))),
                "per_window_errors_m_s": [round(float(e), ROUND) for e in sub],
                "full_evaluation_rmse_m_s": float(np.sqrt(np.mean(full**2))),
                "max_abs_difference_to_full_evaluation_m_s": float(np.max(np.abs(sub - full))),
            }
        (tmp / MODEL_README).write_text(readme_text(card))
        card["files"] = file_hashes(tmp)
        (tmp / CARD_FILE).write_text(json.dumps(card, indent=1) + "\n")
        check = load_run(tmp)  # verifies every hash and the stripped checkpoint
        for k, v in tr.decoder.tcn.state_dict().items():
            if not torch.equal(v, check.decoder.tcn.state_dict()[k]):
                raise ShipError(f"the stripped checkpoint's {k} differs from {best}'s")
        if final.exists():
            shutil.rmtree(final)
        tmp.chmod(0o755)  # mkdtemp's folder is private; a model folder is not
        tmp.rename(final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return final


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR", help="candidate runs")
    p.add_argument("name", help="the model's name (its folder under codesign/models/)")
    p.add_argument(
        "--selected-by", required=True, help="why these candidates (recorded in the card)"
    )
    p.add_argument("--command", required=True, help="the command that trained the candidates")
    p.add_argument("--summary", default="", help="one paragraph: what the model is for")
    p.add_argument(
        "--subset",
        type=int,
        default=8,
        metavar="N",
        help="also evaluate the shipped model on the first N test windows (0: not)",
    )
    p.add_argument("--out-root", type=Path, default=MODELS_DIR, help=argparse.SUPPRESS)
    p.add_argument("--force", action="store_true", help="replace an existing model")
    a = p.parse_args(argv)
    try:
        out = ship(
            a.runs,
            a.name,
            a.selected_by,
            a.command,
            a.summary,
            a.subset,
            a.out_root,
            a.force,
            argv,
        )
    except ValueError as e:  # ShipError, RunLoadError, TrainError: named files
        print(f"error: {e}", file=sys.stderr)
        return 2
    card = json.loads((out / CARD_FILE).read_text())
    t = card["test"]
    print(
        f"{out}: {card['source_run']} (validation RMSE {card['val']['rmse_m_s']:.4f} m/s), "
        f"test RMSE {t['rmse_m_s']:.4f} [{t['ci95'][0]:.4f}, {t['ci95'][1]:.4f}] m/s over "
        f"{t['n']} windows; checkpoint {card['checkpoint']['bytes']:,} bytes"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
