"""Every script of benchmarks/ runs its main path at its smallest size and prints its figures.

Each benchmark's ``main(argv)`` runs in this process (no interpreter start per script) with
arguments that make it cheap: a few poses, paths, windows or steps, the tiny config, and
the runs a module fixture trains. The figures are timings and accuracies at that size, so
the checks are that the lines a reader looks for are printed and their numbers finite; what a
default run measures is unchanged (the defaults are the documented sizes).
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from codesign.config import load_config
from codesign.train import train

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"

# every benchmark trains, renders or times something: none belongs in the quick loop
pytestmark = pytest.mark.slow

_NUMBER = r"[-+]?(?:\d[\d,]*(?:\.\d*)?|\.\d+)(?:e[-+]?\d+)?"  # 1,234.5 too


def bench(name: str):
    """benchmarks/<name>.py as a module (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def figure(out: str, pattern: str) -> float:
    """The number that ``pattern`` (with one ``{x}`` where it stands) finds in ``out``;
    it must be finite."""
    m = re.search(pattern.replace("{x}", f"({_NUMBER})"), out, flags=re.M)
    assert m, f"no line matching {pattern!r} in:\n{out}"
    x = float(m.group(1).replace(",", ""))
    assert math.isfinite(x), m.group(0)
    return x


def table_numbers(out: str, first_cell: str) -> list[float]:
    """The numeric cells of the markdown table row starting with ``| first_cell |``."""
    row = next((line for line in out.splitlines() if line.startswith(f"| {first_cell} |")), None)
    assert row is not None, f"no table row {first_cell!r} in:\n{out}"
    cells = [c.strip().replace(",", "").rstrip("%") for c in row.strip("|").split("|")]
    nums = [float(c) for c in cells if re.fullmatch(_NUMBER, c)]
    assert nums and all(math.isfinite(x) for x in nums), row
    return nums


@pytest.fixture(autouse=True)
def _threads():
    """The benchmarks set torch's thread count for their timings: put it back."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def seed_dir(tmp_path_factory):
    """An ``mvio ablate``-like seed folder of two tiny runs on the same data: the paper's
    TCN (``learned_gabor/``) and the streaming decoder (``streaming/``), one epoch each."""
    d = tmp_path_factory.mktemp("bench") / "seed0"
    tiny = load_config("tiny").with_section("train", epochs=1)
    train(tiny, d / "learned_gabor", progress=False)
    stream = tiny.replace(decoder="streaming").with_section("streaming", hidden=16, head_hidden=8)
    train(stream, d / "streaming", progress=False)
    return d


def test_decoder_accuracy(seed_dir, capsys):
    assert bench("decoder_accuracy").main([str(seed_dir)]) == 0
    out = capsys.readouterr().out
    assert figure(out, r"ratio of the mean RMSEs, streaming / TCN: {x}") > 0
    assert figure(out, r"paired streaming - TCN: {x} m/s") == pytest.approx(
        figure(out, r"streaming  RMSE {x}") - figure(out, r"TCN        RMSE {x}"), abs=1e-4
    )


def test_decoder_cost(seed_dir, capsys):
    argv = ["--tcn-run", str(seed_dir / "learned_gabor")]
    argv += ["--streaming-run", str(seed_dir / "streaming"), "--accuracy"]
    assert bench("decoder_cost").main(argv) == 0
    out = capsys.readouterr().out
    assert figure(out, r"TCN window update / streaming update: {x} x the MACs") > 1
    assert figure(out, r"streaming: {x} MAC per update") > 0
    r32, r8 = table_numbers(out, "streaming | " + str(seed_dir / "streaming"))[1:3]
    assert r32 > 0 and r8 > 0  # held-out RMSE of the float32 and the int8 graph


def test_decoder_throughput(capsys):
    bench("decoder_throughput").main(["--windows", "4", "--batch", "2"])
    out = capsys.readouterr().out
    assert figure(out, r"^torch: {x} ms per window") > 0
    assert figure(out, r"^onnxruntime: {x} ms per window") > 0
    assert figure(out, r"torch / onnxruntime: {x}x") > 0
    assert figure(out, r"largest output difference {x}") < 1e-5


def test_decoder_errors(seed_dir, capsys):
    assert bench("decoder_errors").main([str(seed_dir / "learned_gabor")]) == 0
    out = capsys.readouterr().out
    assert figure(out, r"\(tcn\): test RMSE {x} \(n \d+\) m/s") > 0


def test_decoder_latency(seed_dir, capsys):
    argv = ["--streaming-run", str(seed_dir / "streaming"), "--reps", "3"]
    assert bench("decoder_latency").main(argv) == 0
    out = capsys.readouterr().out
    for runtime in ("PyTorch", "onnxruntime", "PyTorch step", "onnxruntime int8"):
        row = next(r for r in out.splitlines() if f"| {runtime} |" in r)
        us = float(row.split("|")[4].replace(",", ""))
        assert math.isfinite(us) and us > 0, row


def test_decoder_stream(seed_dir, capsys):
    argv = ["--run", str(seed_dir / "streaming"), "--tcn-run", str(seed_dir / "learned_gabor")]
    argv += ["--seconds", "1.2", "--recordings", "1", "--stride", "50"]
    assert bench("decoder_stream").main(argv) == 0
    out = capsys.readouterr().out
    for k in ("stream", "windows", "tcn windows"):
        rmse, mae = table_numbers(out, k)
        assert 0 < mae <= rmse


def test_differential_render(capsys):
    argv = ["--light", "ambient", "--spp", "256", "--poses", "2", "--variant", "llvm_ad_mono"]
    assert bench("differential_render").main(argv) == 0
    out = capsys.readouterr().out
    assert figure(out, r"efficiency: {x}x") > 0


def test_fast_resolution(capsys, monkeypatch):
    import optics.simulator

    # the benchmark lifts the simulator's sampling check for its coarse grids: restore it
    monkeypatch.setattr(
        optics.simulator, "check_fast_sampling", optics.simulator.check_fast_sampling
    )
    argv = ["--xi0", "6", "--resolutions", "16", "32", "--textures", "gravel", "--steps", "20"]
    bench("fast_resolution").main(argv)
    out = capsys.readouterr().out
    rows = [r.split() for r in out.splitlines()[1:] if r.strip()]
    assert len(rows) == 2, out  # one xi0 x two grids
    nums = [[float(x.rstrip("%")) for x in r] for r in rows]
    assert all(math.isfinite(x) for r in nums for x in r)
    assert nums[0][3] >= nums[1][3]  # the coarser grid (fewer samples per cycle) errs more


def test_mask_fab_halftone_sweep(capsys):
    bench("mask_fab_halftone_sweep").main(["--n", "1", "--process", "film-10k"])
    out = capsys.readouterr().out
    assert re.search(r"film-10k: [01] of 1 designs DRC-clean", out), out
    assert figure(out, r"narrowest feature {x} um") > 0


def test_render(capsys):
    argv = ["--variant", "llvm_ad_mono", "--spp", "256", "--repeats", "1"]
    argv += ["--kernel-spp", "1024", "--gradient-spp", "256"]
    assert bench("render").main(argv) == 0
    out = capsys.readouterr().out
    assert figure(out, r"spp +256: {x} s per 4-detector measurement") > 0
    assert figure(out, r"relative stderr {x}") > 0
    assert figure(out, r"response kernel, 1024 spp, one detector: {x} s") > 0
    assert figure(out, r"mask-parameter gradients, 4 detectors x 2 passes x 256 spp: {x} s") > 0


def test_simulator(capsys):
    argv = ["--windows", "1", "--ref-windows", "1", "--repeat", "1", "--threads", "1"]
    argv += ["--samples", "100"]
    bench("simulator").main(argv)
    out = capsys.readouterr().out
    assert figure(out, r"ratio fast/reference \(forward\): {x}x") > 0
    assert figure(out, r"fast path      : +{x} detector-samples/s") > 0
    assert figure(out, r"TCN training step, batch 32: {x} steps/s") > 0


def test_simulator_accuracy(capsys):
    bench("simulator_accuracy").main(["--textures", "gravel", "--steps", "30"])
    out = capsys.readouterr().out
    row = next(r for r in out.splitlines() if r.startswith("gravel")).split()[1:]
    det, diff, corr, *jcos = (float(x) for x in row)
    assert 0 <= det < 0.05 and 0 <= diff < 0.1 and corr > 0.99  # the two paths agree
    assert all(c > 0.99 for c in jcos)  # and so do their Jacobians


def test_study_cost(capsys):
    argv = ["--config", "tiny", "--seeds", "1", "--windows", "8"]
    argv += ["--steps-short", "1", "--steps-long", "2"]
    bench("study_cost").main(argv)
    out = capsys.readouterr().out
    for key in ("learned_gabor", "fixed_gabor", "freeform"):
        assert re.search(rf"^{key} +: step \(batch 8\) {_NUMBER} s wall", out, re.M), out
    assert figure(out, r"projected Table I \+ Table II, 1 seeds: {x} h CPU") >= 0


def test_terrain_cast(capsys):
    bench("terrain_cast").main(["--seconds", "0.02"])
    out = capsys.readouterr().out
    assert figure(out, r"rays / planar: {x}x") > 0
    assert figure(out, r"rays_exact / rays: {x}x") > 0
    assert figure(out, r"differential {x}") < 3e-3


def test_terrain_fidelity(capsys):
    bench("terrain_fidelity").main(["--poses", "2", "--spp", "64", "--path", "fast"])
    out = capsys.readouterr().out
    for case in ("planar", "1 mm rms", "8 mm rms", "3 deg pitch", "3 deg roll"):
        line = next(r for r in out.splitlines() if r.strip().startswith(f"{case} |"))
        pct = [float(x) for x in re.findall(rf"({_NUMBER})%", line)]
        assert len(pct) == 6 and all(math.isfinite(x) for x in pct), line


def test_terrain_prepare(capsys):
    rev = "991beaa"  # the benchmark's baseline caster, read from git history
    if subprocess.run(["git", "cat-file", "-e", f"{rev}:optics/terrain.py"], cwd=ROOT).returncode:
        pytest.skip(f"git history without {rev} (the benchmark's baseline)")
    try:
        bench("terrain_prepare").main(["--config", "tiny", "--windows", "1", "--repeats", "1"])
    finally:
        sys.modules.pop("optics._terrain_baseline", None)
    out = capsys.readouterr().out
    for name in ("planar", "terrain", "terrain, baseline", "terrain, dense steps"):
        assert figure(out, rf"^ *{name}: +{{x}} s per window") > 0
    assert figure(out, r"speed-up: {x}x") > 0


def test_terrain_training(tmp_path, capsys):
    argv = ["--config", "tiny", "--scale", "0.25", "--seeds", "0,1", "--epochs", "1"]
    argv += ["--window-samples", "250"]
    bench("terrain_training").main([*argv, "--out", str(tmp_path)])
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["rmse_m_s"]) == 4 and len(summary["differences"]) == 3
    for per_seed in summary["rmse_m_s"].values():
        assert len(per_seed) == 2 and all(math.isfinite(x) and x > 0 for x in per_seed)
    assert "paired differences of RMSE" in out


def test_train(capsys):
    bench("train").main(["--pairs", "1", "--steps", "1", "--windows", "8", "--batch-size", "8"])
    out = capsys.readouterr().out
    assert figure(out, r"fp32 path    : {x} steps/s") > 0
    assert figure(out, r"default path : {x} steps/s") > 0
    assert figure(out, r"speed-up: {x}x") > 0


def test_train_accuracy(tmp_path, capsys):
    argv = ["--config", "tiny", "--scale", "1", "--seeds", "0", "--out", str(tmp_path)]
    bench("train_accuracy").main(argv)
    out = capsys.readouterr().out
    assert figure(out, r"seed 0: test RMSE old fp32 path {x} m/s") > 0
    assert figure(out, r"default\s+path {x} m/s") > 0


def test_every_benchmark_has_a_smoke_test():
    tested = {n.removeprefix("test_") for n in globals() if n.startswith("test_")}
    assert {p.stem for p in BENCH.glob("*.py")} <= tested
