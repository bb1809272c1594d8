"""mask_fab: the pwm2d film halftone (bars dashed along y), its measured min line/space, its
rasterised transmittance, and the 2-D residue model."""

from __future__ import annotations

import re
import subprocess
from copy import deepcopy
from dataclasses import replace
from xml.etree import ElementTree as ET

import cairosvg
import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d

from mask_fab.checks import CheckSettings, check_min_features, check_residue
from mask_fab.drc import measure_features
from mask_fab.layout import BandArt, Rect, build_layout, design_profiles
from mask_fab.pdf import render_pdf
from mask_fab.process import ProcessError, load_process, profile_from_dict
from mask_fab.signal import READ_NOISE_V, halftone_residue
from mask_fab.svg import render_svg
from optics import Mask, MaskParams, SensorGeometry

SVG_NS = "{http://www.w3.org/2000/svg}"
FILM_PARAMS = MaskParams(t_min=1e-4, t_max=0.87)


@pytest.fixture(scope="module")
def film20k():
    lay = build_layout(FILM_PARAMS, SensorGeometry(), load_process("film-20k"))
    return lay, render_svg(lay)


def _svg_mask_rects(svg: str, height_mm: float, detector: str):
    """Dark rectangles (sheet mm, y up) of one mask group of an exported SVG."""
    root = ET.fromstring(svg)
    g = next(e for e in root.iter(SVG_NS + "g") if e.get("id") == f"mask-{detector}")
    out = []
    for r in g.iter(SVG_NS + "rect"):
        x, y, w, h = (float(r.get(k)) for k in ("x", "y", "width", "height"))
        out.append((x, height_mm - y - h, x + w, height_mm - y))
    return np.array(out)


def _runs(a: np.ndarray):
    """Lengths (pixels) of the dark (True) and clear runs along axis 1 that do not touch the
    ends of the window (those may be cut by it, or be the clear film outside)."""
    dark, clear = [], []
    for row in a:
        b = np.concatenate([[0], np.flatnonzero(np.diff(row.astype(np.int8))) + 1, [row.size]])
        for s, e in zip(b[:-1], b[1:]):
            if s > 0 and e < row.size:
                (dark if row[s] else clear).append(e - s)
    return np.array(dark), np.array(clear)


@pytest.mark.slow
def test_pwm2d_export_min_line_space_measured_on_the_rectangles(film20k):
    lay, svg = film20k
    pr = lay.process
    assert pr.halftone == "pwm2d" and lay.halftone.halftone == "pwm2d"
    assert lay.halftone.dashed > 0  # dashes along y were needed and made
    res = check_min_features(lay)
    assert res.passed, res.message
    ft = res.values["features"]
    for v in (ft.dark_x_m, ft.dark_y_m, ft.dark_corner_m):
        assert v >= pr.min_line_m
    for v in (ft.clear_x_m, ft.clear_y_m, ft.clear_corner_m):
        assert v >= pr.min_space_m
    # independently: rasterise the SVG's rectangles of cos+ on the printer grid across the
    # pattern and measure the runs along x and y
    g = pr.grid_m * 1e3
    rects = _svg_mask_rects(svg, lay.height_mm, "cos+")
    q = np.round(rects / g).astype(np.int64)
    assert np.allclose(rects / g, q, atol=1e-3)  # every edge on the addressable grid
    x0, y0, x1, _ = (round(v / g) for v in lay.masks[0].square_mm)
    yc = round(float(lay.local_to_sheet_y(0, lay.geometry.pattern_offset_m[0, 1])) / g)
    win = (x0 - 20, yc - 800, x1 + 20, yc + 800)  # whole width, 2 mm tall
    img = np.zeros((win[3] - win[1], win[2] - win[0]), dtype=bool)
    for a, b, c, d in q:
        img[max(b, win[1]) - win[1] : max(min(d, win[3]) - win[1], 0),
            max(a, win[0]) - win[0] : max(min(c, win[2]) - win[0], 0)] = True  # fmt: skip
    ml, ms = pr.min_line_m / pr.grid_m, pr.min_space_m / pr.grid_m
    for axis_img in (img, img.T):  # along x, then along y
        dk, cl = _runs(axis_img)
        assert dk.size and cl.size
        assert dk.min() >= ml and cl.min() >= ms, (dk.min(), cl.min())
    # no two features meet only at a corner (a checkerboard 2x2 block of pixels)
    a, b, c, d = img[:-1, :-1], img[:-1, 1:], img[1:, :-1], img[1:, 1:]
    assert not np.any((a == d) & (b == c) & (a != b))


def _crop_svg(svg: str, lay, box) -> str:
    """The SVG with the viewBox of ``box`` (sheet mm) and only the rectangles near it."""
    x0, y0, x1, y1 = box
    H = lay.height_mm
    w, h = x1 - x0, y1 - y0
    head = f'width="{w:.6f}mm" height="{h:.6f}mm" viewBox="{x0:.6f} {H - y1:.6f} {w:.6f} {h:.6f}"'
    svg = re.sub(r'width="[^"]*mm" height="[^"]*mm" viewBox="[^"]*"', head, svg, count=1)

    def keep(m):
        y, hh = float(m.group(1)), float(m.group(2))
        return m.group(0) if (y < H - y0 + 0.01 and y + hh > H - y1 - 0.01) else ""

    return re.sub(r'<rect x="[^"]*" y="([^"]*)" width="[^"]*" height="([^"]*)"[^>]*/>', keep, svg)


@pytest.mark.slow
@pytest.mark.parametrize("renderer", ["svg", "pdf"])
def test_pwm2d_raster_averaged_over_the_blur_reproduces_design(film20k, renderer, tmp_path):
    from PIL import Image

    lay, svg = film20k
    geo, pr = lay.geometry, lay.process
    dpi = 20000  # one pixel per addressable dot
    g = 25.4 / dpi
    blur = float(geo.blur_width_mask_m(geo.h_nom_m)) * 1e3
    k = 2  # sin+
    x0, _, x1, _ = lay.masks[k].square_mm
    yc = round(float(lay.local_to_sheet_y(k, geo.pattern_offset_m[k, 1])) / g) * g
    n = round(blur / 2 / g)
    box = (x0, yc - n * g, x1, yc + n * g)  # the full width, one blur box tall
    if renderer == "svg":
        png = cairosvg.svg2png(
            bytestring=_crop_svg(svg, lay, box).encode(), dpi=dpi, background_color="white"
        )
        p = tmp_path / "r.png"
        p.write_bytes(png)
    else:
        pdf = tmp_path / "m.pdf"
        pdf.write_bytes(render_pdf(lay))
        px = lambda v: round(v / 25.4 * dpi)  # noqa: E731
        cmd = ["pdftoppm", "-r", str(dpi), "-gray", "-png", "-singlefile"]
        cmd += ["-x", str(px(box[0])), "-y", str(px(lay.height_mm - box[3]))]
        cmd += ["-W", str(px(box[2] - box[0])), "-H", str(px(box[3] - box[1]))]
        subprocess.run([*cmd, str(pdf), str(tmp_path / "r")], check=True, capture_output=True)
        p = tmp_path / "r.png"
    img = np.asarray(Image.open(p).convert("L"), dtype=np.float64) / 255.0
    assert np.mean((img > 0.02) & (img < 0.98)) < 0.003  # binary, edges on the pixel grid
    t_row = pr.printed_transmittance(img).mean(0)  # averaged along y over the blur height
    xs = x0 + (np.arange(img.shape[1]) + 0.5) * (x1 - x0) / img.shape[1]
    xl = (xs - lay.origin_mm[0]) / 1e3 - geo.photodiode_xy_m[k, 0]
    des = design_profiles(Mask(lay.params, learnable=False), geo, xl)[k, 1]
    nb = round(blur / ((x1 - x0) / img.shape[1]))
    a = uniform_filter1d(t_row, nb, mode="nearest")
    b = uniform_filter1d(des, nb, mode="nearest")
    err = float(np.max(np.abs(a - b)[nb:-nb]))  # where the box lies inside the square
    assert err < pr.transmittance_tolerance, err
    assert t_row.max() > 0.8 and b.max() > 0.5  # the pattern is there


@pytest.mark.slow
def test_residue_passes_on_film20k_and_fails_on_a_coarse_profile(film20k):
    lay, _ = film20k
    s = CheckSettings()
    r = check_residue(lay, s)
    assert r.passed, r.message
    assert max(r.values["residue_v"]) < READ_NOISE_V
    assert "stripes" in r.message and "2-D" in r.message and "white" in r.message
    coarse = replace(load_process("film-10k"), halftone_pitch_m=400e-6, halftone_row_m=200e-6)
    bad = check_residue(build_layout(FILM_PARAMS, SensorGeometry(), coarse), s)
    assert not bad.passed and max(bad.values["residue_v"]) > 3 * READ_NOISE_V


@pytest.mark.slow
def test_residue_model_sees_the_print_along_y():
    """An error that cancels along y is invisible to a stripe texture, not to a 2-D one."""
    lay = build_layout(MaskParams(), SensorGeometry(), load_process("inkjet"))
    ref = halftone_residue(lay, n_textures=2)
    bad = deepcopy(lay)
    ma = bad.masks[0]
    i, b = next((i, b) for i, b in enumerate(ma.bands) if b.band == 1)
    cut = [b.y0_m, -2e-3, 0.0, 2e-3, b.y1_m]  # +-10 % in two 2 mm blocks symmetric about y=0
    rows = []
    for (ya, yb), d in zip(zip(cut[:-1], cut[1:]), (0.0, 0.1, -0.1, 0.0)):
        rows.append(BandArt(0, 1, ya, yb, b.edges_m, b.grey, b.t_print * (1 + d)))
    ma.bands[i : i + 1] = rows
    res = halftone_residue(bad, n_textures=2)
    assert res.stripe_v[0] < ref.stripe_v[0] + 60e-6  # the y-mean is (nearly) unchanged
    assert res.field_v[0] > 5 * ref.field_v[0] and res.field_v[0] > 3 * READ_NOISE_V
    assert np.allclose(res.rms_v, np.maximum(res.stripe_v, res.field_v))


@pytest.mark.slow
def test_drc_measures_corners_and_runs(film20k):
    lay, _ = film20k
    g = lay.process.grid_m * 1e3
    x0, y0, _, _ = lay.masks[0].square_mm
    ox, oy = x0 + 400 * g, y0 + 400 * g

    def rect(a, b, c, d):
        return Rect(ox + a * g, oy + b * g, ox + c * g, oy + d * g, 0.0, "mask", 0)

    def feats(rs):
        return measure_features(replace(lay, rects=rs))

    # two 40 x 40 dots touching at a corner: zero space and zero line there
    f = feats([rect(0, 0, 40, 40), rect(40, 40, 80, 80)])
    assert f.clear_corner_m == 0.0 and f.dark_corner_m == 0.0
    assert f.dark_x_m == pytest.approx(40 * lay.process.grid_m)
    # 5 steps apart diagonally: a 7.1-step space no scanline sees
    f = feats([rect(0, 0, 40, 40), rect(45, 45, 85, 85)])
    assert f.clear_corner_m == pytest.approx(np.hypot(5, 5) * lay.process.grid_m)
    assert not np.isfinite(f.clear_x_m) and not np.isfinite(f.clear_y_m)
    # a 20-step slot between two bars along y; a 10-step tall bar
    f = feats([rect(0, 0, 100, 30), rect(0, 50, 100, 60)])
    assert f.clear_y_m == pytest.approx(20 * lay.process.grid_m)
    assert f.dark_y_m == pytest.approx(10 * lay.process.grid_m)


def test_halftone_mode_is_a_profile_field():
    base = load_process("film-10k").to_toml_dict()
    assert base["process"]["halftone"] == "pwm2d"
    one_d = profile_from_dict({"process": {**base["process"], "halftone": "pwm"}})
    lay = build_layout(FILM_PARAMS, SensorGeometry(), one_d)
    assert lay.halftone.halftone == "pwm" and "binary pwm" in lay.metadata["lines"][3]
    with pytest.raises(ProcessError, match=r"halftone.*'dots'"):
        profile_from_dict({"process": {**base["process"], "halftone": "dots"}})
    with pytest.raises(ProcessError, match=r"halftone_pitch_m.*2 min_line_m"):
        profile_from_dict({"process": {**base["process"], "halftone_pitch_m": 100e-6}})
    with pytest.raises(ProcessError, match="halftone_row_m"):
        profile_from_dict({"process": {**base["process"], "halftone_row_m": 20e-6}})
