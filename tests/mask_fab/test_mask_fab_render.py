"""mask_fab: the exported SVG (cairosvg) and PDF (poppler's pdftoppm) rasterised by
independent renderers reproduce the designed transmittance; signals through the raster
match the ideal mask's."""

from __future__ import annotations

import io
import re
import subprocess
from copy import deepcopy

import cairosvg
import numpy as np
import pytest
from PIL import Image
from scipy.ndimage import uniform_filter1d

from mask_fab.layout import BandArt, build_layout, design_profiles
from mask_fab.pdf import render_pdf
from mask_fab.process import load_process
from mask_fab.signal import READ_NOISE_V, halftone_residue
from mask_fab.svg import render_svg
from optics import Mask, MaskParams, SensorGeometry

FILM_PARAMS = MaskParams(t_min=1e-4, t_max=0.87)


@pytest.fixture(scope="module")
def inkjet():
    lay = build_layout(MaskParams(xi0=6.5, sigma=1.2), SensorGeometry(), load_process("inkjet"))
    return lay, render_svg(lay), render_pdf(lay)


@pytest.fixture(scope="module")
def film():
    lay = build_layout(FILM_PARAMS, SensorGeometry(), load_process("film-10k"))
    return lay, render_svg(lay), render_pdf(lay)


def crop_box(lay, k, half_height_mm):
    """Sheet-mm crop (x0, y0, x1, y1) across mask k's pattern band, on the process grid."""
    g = lay.process.grid_m * 1e3
    x0, _, x1, _ = lay.masks[k].square_mm
    rows = [b for b in lay.masks[k].bands if b.band == 1]
    yc = float(lay.local_to_sheet_y(k, 0.5 * (rows[0].y0_m + rows[-1].y1_m)))
    n = round(half_height_mm / g)
    yc = round(yc / g) * g
    return x0, yc - n * g, x1, yc + n * g


def raster_svg(svg: str, lay, box, dpi) -> np.ndarray:
    x0, y0, x1, y1 = box
    H = lay.height_mm
    w, h = x1 - x0, y1 - y0
    head = f'width="{w:.6f}mm" height="{h:.6f}mm" viewBox="{x0:.6f} {H - y1:.6f} {w:.6f} {h:.6f}"'
    cropped = re.sub(r'width="[^"]*mm" height="[^"]*mm" viewBox="[^"]*"', head, svg, count=1)
    png = cairosvg.svg2png(bytestring=cropped.encode(), dpi=dpi, background_color="white")
    img = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=np.float64) / 255.0
    assert img.shape == (round(h / 25.4 * dpi), round(w / 25.4 * dpi))
    return img


def raster_pdf(pdf: bytes, lay, box, dpi, tmp_path) -> np.ndarray:
    x0, y0, x1, y1 = box
    H = lay.height_mm
    p = tmp_path / "m.pdf"
    p.write_bytes(pdf)
    px = lambda v: round(v / 25.4 * dpi)  # noqa: E731
    cmd = ["pdftoppm", "-r", str(dpi), "-gray", "-png", "-singlefile"]
    cmd += ["-x", str(px(x0)), "-y", str(px(H - y1)), "-W", str(px(x1 - x0))]
    cmd += ["-H", str(px(y1 - y0)), str(p), str(tmp_path / "r")]
    subprocess.run(cmd, check=True, capture_output=True)
    img = Image.open(tmp_path / "r.png").convert("L")
    return np.asarray(img, dtype=np.float64) / 255.0


def pixel_local_x(lay, k, box, n_px):
    x0, _, x1, _ = box
    xs = x0 + (np.arange(n_px) + 0.5) * (x1 - x0) / n_px  # sheet mm, pixel centres
    s = -1.0 if lay.mirror else 1.0
    return s * (xs - lay.origin_mm[0]) / 1e3 - lay.geometry.photodiode_xy_m[k, 0]


def blurred_error(lay, k, box, img):
    """max |printed - design| after the photodiode blur, along the band, and the raster T."""
    t_row = lay.process.printed_transmittance(img).mean(0)
    xl = pixel_local_x(lay, k, box, img.shape[1])
    des = design_profiles(Mask(lay.params, learnable=False), lay.geometry, xl)[k, 1]
    dx = (box[2] - box[0]) / img.shape[1] / 1e3
    nb = round(float(lay.geometry.blur_width_mask_m(lay.geometry.h_nom_m)) / dx)
    a = uniform_filter1d(t_row, nb, mode="nearest")
    b = uniform_filter1d(des, nb, mode="nearest")
    return float(np.max(np.abs(a - b))), t_row, xl


@pytest.mark.parametrize("renderer", ["svg", "pdf"])
def test_inkjet_raster_reproduces_design(inkjet, renderer, tmp_path):
    lay, svg, pdf = inkjet
    tol = lay.process.transmittance_tolerance
    for k in range(4):
        box = crop_box(lay, k, 0.1)
        img = (
            raster_svg(svg, lay, box, 4800)
            if renderer == "svg"
            else raster_pdf(pdf, lay, box, 4800, tmp_path)
        )
        err, t_row, _ = blurred_error(lay, k, box, img)
        assert err < tol, (k, err)
        # the pattern is really there: the raster spans most of the printable range
        assert t_row.max() > 0.5 and t_row.min() < 0.011


@pytest.mark.slow
@pytest.mark.parametrize("renderer", ["svg", "pdf"])
def test_film_raster_is_the_layout_and_close_to_design(film, renderer, tmp_path):
    lay, svg, pdf = film
    for k in (0, 3):
        box = crop_box(lay, k, 0.37)  # one photodiode blur box tall
        img = (
            raster_svg(svg, lay, box, 10000)
            if renderer == "svg"
            else raster_pdf(pdf, lay, box, 10000, tmp_path)
        )
        # binary: essentially every pixel is fully clear or fully dark (edges on the grid)
        assert np.mean((img > 0.02) & (img < 0.98)) < 0.002
        # pixel-exact against the layout's own rows in the crop
        xl = pixel_local_x(lay, k, box, img.shape[1])
        ys = box[1] + (np.arange(img.shape[0])[::-1] + 0.5) * (box[3] - box[1]) / img.shape[0]
        y_local = (ys - lay.origin_mm[1]) / 1e3 - lay.geometry.photodiode_xy_m[k, 1]
        expect = np.zeros_like(img)
        for i, yl in enumerate(y_local):
            row = next(b for b in lay.masks[k].bands if b.y0_m <= yl < b.y1_m)
            j = np.clip(np.searchsorted(row.edges_m, xl, side="right") - 1, 0, row.grey.size - 1)
            expect[i] = row.grey[j]
        assert np.mean(np.abs(img - expect) > 0.5) < 1e-3
        err, _, _ = blurred_error(lay, k, box, img)
        assert err < 2.5 * lay.process.transmittance_tolerance, err


@pytest.mark.slow
def test_signal_through_raster_matches_ideal(inkjet):
    lay, svg, _ = inkjet
    ref = halftone_residue(lay)
    assert ref.rms_v.max() < READ_NOISE_V
    rast = deepcopy(lay)
    for k in range(4):
        box = crop_box(lay, k, 0.1)
        img = raster_svg(svg, lay, box, 4800)
        t_row = lay.process.printed_transmittance(img).mean(0)
        xl = pixel_local_x(lay, k, box, img.shape[1])
        dx = xl[1] - xl[0]
        edges = np.concatenate([xl - dx / 2, [xl[-1] + dx / 2]])
        ma = rast.masks[k]
        for i, b in enumerate(ma.bands):
            if b.band == 1:  # the pattern band: replace its art by the raster
                ma.bands[i] = BandArt(k, 1, b.y0_m, b.y1_m, edges, img.mean(0), t_row)
    res = halftone_residue(rast)
    # the raster's signals differ from the ideal mask's by less than the read noise, and
    # by about what the checks predicted from the layout
    assert res.rms_v.max() < READ_NOISE_V
    assert np.all(np.abs(res.rms_v - ref.rms_v) < 0.5 * ref.rms_v + 30e-6)
    # and a wrong print is caught: shift the raster of cos+ by 100 um
    bad = deepcopy(rast)
    b = next(b for b in bad.masks[0].bands if b.band == 1)
    b.edges_m = b.edges_m + 100e-6
    assert halftone_residue(bad).rms_v[0] > 10 * READ_NOISE_V
