"""mask_fab: profiles, layout rules, checks, writers (without rasterisation)."""

from __future__ import annotations

import argparse
import math
import re
import subprocess
from dataclasses import replace
from pathlib import Path
from xml.etree import ElementTree as ET

import gdstk
import numpy as np
import pytest

from mask_fab.checks import CheckSettings, check_min_features, run_checks
from mask_fab.export import load_design, make_layout
from mask_fab.gds import LAYER_MASK
from mask_fab.layout import build_layout
from mask_fab.montecarlo import analytic_decoder, run_monte_carlo, simulate_pairs
from mask_fab.pdf import PT_PER_MM, pdf_string, render_pdf
from mask_fab.process import (
    ProcessError,
    fit_transfer_curve,
    load_process,
    profile_from_dict,
    shipped_processes,
)
from mask_fab.signal import Perturbation, freq_phase
from mask_fab.svg import render_svg
from mask_fab.writers import write_artwork
from mvio.cli import check_mask, export_mask
from optics import MaskParams, SensorGeometry

SVG_NS = "{http://www.w3.org/2000/svg}"
FILM_PARAMS = MaskParams(t_min=1e-4, t_max=0.87)
HOSTILE = '<script>alert("x")</script> & "quoted" \\ (paren'


@pytest.fixture(scope="module")
def inkjet_layout():
    return build_layout(MaskParams(), SensorGeometry(), load_process("inkjet"), title=HOSTILE)


@pytest.fixture(scope="module")
def film_layout():
    return build_layout(FILM_PARAMS, SensorGeometry(), load_process("film-10k"))


def fast_settings(**kw):
    return CheckSettings(monte_carlo_samples=4, **kw)


# ------------------------------------------------------------------------- profiles
def test_shipped_profiles_load_with_expected_figures():
    assert {"inkjet", "film-10k", "film-20k"} <= set(shipped_processes())
    ink = load_process("inkjet")
    assert ink.method == "grey"
    assert ink.t_range == pytest.approx((0.00988, 0.672))
    f10, f20 = load_process("film-10k"), load_process("film-20k")
    assert f10.method == f20.method == "binary"
    assert f10.min_line_m == pytest.approx(48e-6) and f20.min_line_m == pytest.approx(16e-6)
    assert f10.tolerance.thermal_expansion_per_K == pytest.approx(18e-6)
    assert f10.grid_m == pytest.approx(2.54e-6)


def test_profile_errors_name_key_and_value(tmp_path):
    base = load_process("film-10k").to_toml_dict()
    bad = {"process": {**base["process"], "method": "laser"}}
    with pytest.raises(ProcessError, match=r"method.*'laser'"):
        profile_from_dict(bad)
    bad = {"process": {**base["process"], "min_line_m": -1.0}}
    with pytest.raises(ProcessError, match=r"min_line_m.*-1\.0"):
        profile_from_dict(bad)
    bad = {"process": {**base["process"], "colour": "red"}}
    with pytest.raises(ProcessError, match="colour"):
        profile_from_dict(bad)
    with pytest.raises(ProcessError, match="shipped profiles"):
        load_process("no-such-process")
    # a user's own file round-trips
    from common.io import dumps_toml

    p = tmp_path / "mine.toml"
    p.write_text(dumps_toml(load_process("inkjet").to_toml_dict()))
    assert load_process(p).curve_transmittance == load_process("inkjet").curve_transmittance


def test_transfer_curve_inverse_and_step_wedge_fit():
    ink = load_process("inkjet")
    t = np.linspace(0.00988, 0.672, 50)
    assert np.allclose(ink.printed_transmittance(ink.grey_for(t)), t, atol=1e-12)
    rng = np.random.default_rng(1)
    g = np.repeat(np.linspace(0, 1, 11), 3)
    truth = 0.01 + 0.6 * g**2.2
    gs, ts = fit_transfer_curve(g, truth + rng.normal(0, 0.004, g.size))
    assert gs[0] == 0 and gs[-1] == 1
    assert np.all(np.diff(ts) > 0)
    assert np.allclose(ts, 0.01 + 0.6 * np.asarray(gs) ** 2.2, atol=0.02)
    with pytest.raises(ProcessError, match="grey 0 and 1"):
        fit_transfer_curve([0.2, 0.5], [0.1, 0.2])


# --------------------------------------------------------------------------- layout
def _row_features(rects, tol=1e-9):
    """Dark widths and clear gaps along x per row of mask rectangles (independent of the
    layout's own bookkeeping)."""
    rows = {}
    for r in rects:
        rows.setdefault((r.detector, round(r.y0, 6), round(r.y1, 6)), []).append((r.x0, r.x1))
    dark, clear = [], []
    for segs in rows.values():
        segs.sort()
        for a, b in segs:
            dark.append(b - a)
        for (_, b0), (a1, _) in zip(segs, segs[1:]):
            assert a1 >= b0 - tol, "dark rectangles of one row overlap"
            clear.append(a1 - b0)
    return np.array(dark), np.array(clear)


def test_film_bars_respect_min_line_and_space(film_layout):
    dark, clear = _row_features(film_layout.mask_rects())
    pr = film_layout.process
    assert dark.min() >= pr.min_line_m * 1e3 - 1e-6
    assert clear.min() >= pr.min_space_m * 1e3 - 1e-6
    # binary art: only full black rectangles
    assert {r.grey for r in film_layout.mask_rects()} == {0.0}
    res = check_min_features(film_layout)
    assert res.passed, res.message
    ft = res.values["features"]
    assert min(ft.dark_y_m, ft.clear_y_m) >= pr.row_m - 1e-12  # dashes: whole rows


def test_layout_positions_follow_geometry(inkjet_layout):
    lay = inkjet_layout
    geo = lay.geometry
    ox, oy = lay.origin_mm
    for ma in lay.masks:
        x0, y0, x1, y1 = ma.square_mm
        px, py = geo.photodiode_xy_m[ma.detector] * 1e3
        assert (x0 + x1) / 2 == pytest.approx(ox + px, abs=0.011)  # within half a 1200 dpi dot
        assert (y0 + y1) / 2 == pytest.approx(oy + py, abs=0.011)
        assert x1 - x0 == pytest.approx(16.0, abs=0.022)
    # the gated pattern band of cos+ is centred on the pattern centre c_k (offset for h_nom)
    band = next(b for b in lay.masks[0].bands if b.band == 1)
    centre_y = 0.5 * (band.y0_m + band.y1_m)
    assert centre_y == pytest.approx(geo.pattern_offset_m[0, 1], abs=2e-5)
    assert geo.pattern_offset_m[0, 1] == pytest.approx(-0.0095 * 11.4 / 71.4)


@pytest.mark.slow
def test_mirroring_puts_cos_masks_on_the_right():
    proc = load_process("film-10k").with_print_side("ground")
    lay = build_layout(FILM_PARAMS, SensorGeometry(), proc)
    ox = lay.origin_mm[0]
    cos_x = [0.5 * (r.x0 + r.x1) for r in lay.mask_rects() if r.detector in (0, 1)]
    assert min(cos_x) > ox
    assert any("GROUND" in t.text for t in lay.texts)
    # the physical mask seen from the photodiodes is unchanged: same fit, same phases
    fp_m = freq_phase(lay)
    fp = freq_phase(build_layout(FILM_PARAMS, SensorGeometry(), load_process("film-10k")))
    assert fp_m.phase_cos_deg == pytest.approx(fp.phase_cos_deg, abs=0.3)


# --------------------------------------------------------------------------- checks
@pytest.mark.slow
@pytest.mark.parametrize(
    "process,params",
    [
        ("inkjet", MaskParams()),
        ("film-10k", FILM_PARAMS),
        ("inkjet", MaskParams(xi0=7.3, sigma=1.4, alpha=0.8)),
        ("film-20k", MaskParams(xi0=4.2, sigma=1.8, alpha=0.9, t_min=1e-4, t_max=0.87)),
    ],
)
def test_printed_frequency_and_phase_match_design(process, params):
    lay = build_layout(params, SensorGeometry(), load_process(process))
    fp = freq_phase(lay)
    assert fp.xi_err < 0.005
    assert abs(fp.quad_err_deg) < 1.0
    assert abs(fp.phase_cos_deg) < 1.0


def test_fit_detects_scale_and_shift(inkjet_layout):
    base = freq_phase(inkjet_layout)
    scaled = freq_phase(inkjet_layout, Perturbation(scale=0.01))
    assert scaled.xi_cos / base.xi_cos == pytest.approx(1 / 1.01, rel=1e-3)
    d = 20e-6
    shifted = freq_phase(inkjet_layout, Perturbation(0.0, (d, d, 0.0, 0.0)))
    expect = -360.0 * 6.0 * d / 0.016  # phase of cos(xi u + phi) for a shift +d along x
    assert shifted.phase_cos_deg - base.phase_cos_deg == pytest.approx(expect, rel=0.02)
    assert shifted.quad_err_deg - base.quad_err_deg == pytest.approx(expect, rel=0.02)


@pytest.mark.slow
def test_inkjet_fixed_gabor_passes_all_hard_rules(inkjet_layout):
    report = run_checks(inkjet_layout, fast_settings())
    assert report.ok, report.text()
    text = report.text()
    for rule in ("min-line-space", "transmittance-range", "halftone-residue", "frequency"):
        assert re.search(rf"^PASS  {rule}", text, re.M)
    assert "no trained decoder given" in text
    res = report.get("halftone-residue").values["residue_v"]
    assert max(res) < 175e-6


@pytest.mark.slow
def test_min_line_violation_fails_and_blocks_export(tmp_path):
    prof = replace(load_process("inkjet"), grey_strip_m=20e-6)  # one 21 um dot < 80 um
    lay = build_layout(MaskParams(), SensorGeometry(), prof)
    res = run_checks(lay, fast_settings()).get("min-line-space")
    assert not res.passed and res.hard
    assert "21.2 um" in res.message and "80.0 um" in res.message


@pytest.mark.slow
def test_freeform_rows_thinner_than_min_line_fail():
    rng = np.random.default_rng(0)
    px = rng.uniform(0.2, 0.8, (4, 350, 350))  # 45.7 um rows < 48 um on film-10k
    params = MaskParams(kind="freeform", pixels=px, t_min=1e-4, t_max=0.87)
    # freeform masks vary along y: the 1-D pwm rule is used (192 um cells: at 150 um its
    # jogs between rows come closer than 48 um at corners, which the check measures)
    prof = replace(load_process("film-10k"), halftone_pitch_m=192e-6)
    lay = build_layout(params, SensorGeometry(), prof)
    report = run_checks(lay, fast_settings())
    r = report.get("min-line-space")
    # freeform masks use the 1-D pwm rule; the measured y runs are the thin pixel rows
    assert not r.passed and re.search(r"y 4[0-7]\.\d um", r.message), r.message
    assert report.get("frequency").passed and "not applicable" in report.get("frequency").message
    ok = build_layout(replace(params, pixels=px[:, :100, :100]), SensorGeometry(), lay.process)
    assert check_min_features(ok).passed


@pytest.mark.slow
def test_range_check_fails_outside_process():
    prof = replace(load_process("film-10k"), t_dark=0.02)
    lay = build_layout(MaskParams(), SensorGeometry(), prof)  # t_min 0.00988 < 0.02
    r = run_checks(lay, fast_settings()).get("transmittance-range")
    assert not r.passed and "0.00988" in r.message and "0.02" in r.message


def test_sensitivity_lines_scale_with_tolerance(inkjet_layout):
    rep = run_checks(inkjet_layout, fast_settings())
    place = rep.get("sensitivity-placement").values["dquad_deg"]
    d = inkjet_layout.process.tolerance.placement_m
    assert abs(place) == pytest.approx(2 * 360 * 6.0 * d / 0.016, rel=0.03)
    sc = rep.get("sensitivity-scale").values["dxi"]
    assert sc == pytest.approx(inkjet_layout.process.tolerance.scale, rel=0.05)
    assert not rep.get("sensitivity-scale").hard


def test_monte_carlo_with_analytic_decoder(inkjet_layout):
    speeds = np.array([0.3, -0.35, 0.25])
    dec = analytic_decoder(inkjet_layout)
    sc, ss = simulate_pairs(inkjet_layout, Perturbation(), speeds)
    nominal = dec(sc, ss, 1000.0)
    assert np.allclose(nominal, speeds, atol=0.015)  # right sign and scale
    # each mask stretched 3 % about its own photodiode (pattern centres stay in place)
    e, h = 0.03, 0.0095
    pert = Perturbation(scale=e, shift_m=(e * h, e * h, -e * h, -e * h))
    sc, ss = simulate_pairs(inkjet_layout, pert, speeds)
    ratio = dec(sc, ss, 1000.0) / nominal  # same textures and noise
    # a stretched print reads slow: at least the 3 % of the pattern frequency (the fixed
    # photodiode blur and the texture spectrum tilt the measured peak a little further)
    assert np.all((ratio < 1 / 1.03 + 0.003) & (ratio > 0.94))
    mc = run_monte_carlo(inkjet_layout, n=3, decoder=dec, n_windows=3)
    assert mc.speed_cost is not None and mc.speed_rmse_nominal < 0.05
    no_dec = run_monte_carlo(inkjet_layout, n=3)
    assert no_dec.speed_cost is None and no_dec.quad_err_rms_deg > 0


# -------------------------------------------------------------------------- writers
def test_svg_true_size_vector_only_and_escaped(inkjet_layout):
    svg = render_svg(inkjet_layout)
    root = ET.fromstring(svg)
    assert root.get("width") == f"{inkjet_layout.width_mm:.6f}".rstrip("0").rstrip(".") + "mm"
    vb = [float(v) for v in root.get("viewBox").split()]
    assert vb == pytest.approx([0, 0, inkjet_layout.width_mm, inkjet_layout.height_mm])
    tags = {el.tag.replace(SVG_NS, "") for el in root.iter()}
    assert tags <= {"svg", "title", "desc", "metadata", "g", "rect", "path", "text"}
    assert "<script" not in svg and "<image" not in svg
    texts = [el.text for el in root.iter(SVG_NS + "text")]
    assert f"title: {HOSTILE}" in texts
    for label in ("cos+", "cos-", "sin+", "sin-", "10 mm", "motion +x"):
        assert label in texts
    assert any("h_nom=60.00 mm" in t for t in texts)
    assert any("inkjet" in t for t in texts)


def test_pdf_page_size_and_text(tmp_path, inkjet_layout):
    p = tmp_path / "m.pdf"
    p.write_bytes(render_pdf(inkjet_layout))
    info = subprocess.run(["pdfinfo", str(p)], capture_output=True, text=True, check=True).stdout
    m = re.search(r"Page size:\s+([\d.]+) x ([\d.]+) pts", info)
    assert float(m.group(1)) == pytest.approx(inkjet_layout.width_mm * PT_PER_MM, abs=1e-3)
    assert float(m.group(2)) == pytest.approx(inkjet_layout.height_mm * PT_PER_MM, abs=1e-3)
    txt = subprocess.run(
        ["pdftotext", "-raw", str(p), "-"], capture_output=True, text=True, check=True
    ).stdout
    assert HOSTILE in txt
    assert "cos+" in txt and "10 mm" in txt
    assert b"/Image" not in p.read_bytes()
    assert pdf_string("a(b)\\c\n") == "(a\\(b\\)\\\\c\\012)"


def test_gds_polygons_match_svg_geometry(tmp_path, film_layout):
    svg = render_svg(film_layout)
    root = ET.fromstring(svg)
    H = film_layout.height_mm
    masks = next(g for g in root.iter(SVG_NS + "g") if g.get("id") == "masks")
    svg_rects = set()
    for r in masks.iter(SVG_NS + "rect"):
        x, y, w, h = (float(r.get(k)) for k in ("x", "y", "width", "height"))
        svg_rects.add(tuple(round(v * 1000, 2) for v in (x, H - y - h, x + w, H - y)))
    path = tmp_path / "m.gds"
    write_artwork(film_layout, path, "gds")
    lib = gdstk.read_gds(str(path))
    polys = [p for p in lib.top_level()[0].polygons if p.layer == LAYER_MASK]
    gds_rects = set()
    for p in polys:
        assert len(p.points) == 4
        (x0, y0), (x1, y1) = p.bounding_box()
        assert p.area() == pytest.approx((x1 - x0) * (y1 - y0), rel=1e-9)
        gds_rects.add(tuple(round(v, 2) for v in (x0, y0, x1, y1)))
    assert len(polys) == len(svg_rects) > 1000
    assert gds_rects == svg_rects
    assert lib.unit == pytest.approx(1e-6)
    marks = [p for p in lib.top_level()[0].polygons if p.layer != LAYER_MASK]
    assert len(marks) > 50  # marks, scale bar and polygon text
    with pytest.raises(ValueError, match="binary process"):
        write_artwork(
            build_layout(MaskParams(), SensorGeometry(), load_process("inkjet")), path, "gds"
        )


# ------------------------------------------------------------------------------ CLI
def _mvio(argv):
    parser = argparse.ArgumentParser(prog="mvio")
    sub = parser.add_subparsers(dest="command", required=True)
    check_mask.register(sub)
    export_mask.register(sub)
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.mark.slow
def test_cli_export_blocks_on_hard_failure_unless_forced(tmp_path, capsys):
    params = tmp_path / "mask.toml"
    MaskParams().save(params)
    prof = load_process("inkjet").to_toml_dict()
    prof["process"]["grey_strip_m"] = 20e-6
    from common.io import dumps_toml

    bad = tmp_path / "bad.toml"
    bad.write_text(dumps_toml(prof))
    out = tmp_path / "o" / "m.svg"
    common = ["--params", str(params), "--out", str(out), "--mc-samples", "2"]
    assert _mvio(["export-mask", *common, "--process", str(bad)]) == 1
    assert not out.exists()
    text = capsys.readouterr()
    assert "FAIL  min-line-space" in text.out and "no artwork written" in text.err
    assert _mvio(["export-mask", *common, "--process", str(bad), "--force"]) == 1
    assert out.exists()
    assert _mvio(["export-mask", *common, "--process", "inkjet", "--title", "<&>"]) == 0
    assert "<&>" not in out.read_text() and "&lt;&amp;&gt;" in out.read_text()
    # the exported SVG carries its design: check-mask re-reads it
    capsys.readouterr()
    assert _mvio(["check-mask", str(out), "--mc-samples", "2"]) == 0
    assert "RESULT: all hard rules pass" in capsys.readouterr().out


@pytest.mark.slow
def test_mask_file_geometry_and_h_nom_override(tmp_path, capsys):
    # a mask TOML's [geometry] table; a trained run folder is read through codesign.run's
    # loader (--run, mvio.runs.trained_design: tests/codesign/test_run_loader.py), not here
    mp = tmp_path / "mask_params.toml"
    MaskParams(xi0=5.0).save(mp)
    mp.write_text(mp.read_text() + "\n[geometry]\nh_nom_m = 0.2\n")
    d = load_design(params=mp)
    assert d.geometry.h_nom_m == 0.2 and d.params.xi0 == 5.0
    assert load_design(params=mp, h_nom_m=0.05).geometry.h_nom_m == 0.05
    bare = tmp_path / "bare.toml"
    MaskParams(xi0=5.0).save(bare)
    assert load_design(params=bare).geometry.h_nom_m == SensorGeometry().h_nom_m
    with pytest.raises(ValueError, match="--run"):
        load_design(params=tmp_path)
    out = tmp_path / "m.pdf"
    argv = ["export-mask", "--params", str(bare), "--process", "inkjet", "--out", str(out)]
    assert _mvio([*argv, "--h-nom-m", "0.2", "--mc-samples", "2"]) == 0
    assert out.read_bytes().startswith(b"%PDF-1.4")
    lay = make_layout(load_design(params=bare, h_nom_m=0.2), load_process("inkjet"))
    assert any("h_nom=200.00 mm" in t.text for t in lay.texts)
    assert math.isclose(lay.geometry.pattern_offset_m[0, 0], 0.0095 * 11.4 / 211.4)
    assert Path(out).stat().st_size > 1000


def test_stripe_signal_is_optics_forward_model(inkjet_layout):
    """mask_fab's stripe-texture signal (the print, noise-free) is optics.simulate's (the
    design, reference path) on the same texture and motion: one forward model. They differ by
    the print's residue (~0.1 mV) and optics' texture resampling (its raster is bilinear
    again on a half-pixel grid, ~1 % of the AC signal); a wrong gain, weight, sign or phase
    would show as tens of %."""
    import torch

    from mask_fab.signal import SIM_PIXELS, texture_knots
    from optics.masks import Mask
    from optics.simulator import Electronics, simulate
    from optics.textures import Texture

    geo, fs, n_t, seed, v = inkjet_layout.geometry, 1000.0, 200, 5, 0.3
    sc, ss = simulate_pairs(
        inkjet_layout, Perturbation(), np.array([v]), fs=fs, n_t=n_t, seed=seed, read_noise_v=0.0
    )
    # the texture simulate_pairs drew, as an optics Texture (stripes, constant along y)
    h, f, w = geo.h_nom_m, geo.mask_distance_m, geo.mask_side_m
    t = np.arange(n_t) / fs
    span = v * t[-1] + 2 * (w + geo.pitch_m) * (f + h) / f
    ps = w * (f + h) / f / SIM_PIXELS
    n = np.arange(-span, span + ps, ps).size
    kv = texture_knots(np.random.default_rng(seed), n, "natural")
    tex = Texture(np.tile(kv, (4, 1)).astype(np.float32), ps)
    x0 = (0.5 - n / 2) * ps + span - geo.mount_offset_m  # knot 0 of mask_fab at texel 0
    poses = np.stack([t, v * t + x0, 0 * t, 0 * t, h + 0 * t], 1)
    with torch.no_grad():
        r = simulate(
            poses,
            tex,
            Mask(inkjet_layout.params, learnable=False),
            geo,
            electronics=Electronics(enabled=False),
            path="reference",
        )
    for ours, theirs in ((sc[0], r.s_cos[0].numpy()), (ss[0], r.s_sin[0].numpy())):
        a, b = ours - ours.mean(), theirs - theirs.mean()
        rms = np.sqrt(np.mean(b**2))
        assert rms > 0.01  # over 10 mV at the published gain: a real signal
        assert np.sqrt(np.mean((a - b) ** 2)) < 0.025 * rms
