"""check-mask judges the artwork in the file (mask_fab.artwork), bad files are named, and the
pwm2d halftone is DRC-clean by construction (property test over random designs)."""

from __future__ import annotations

import re
import zlib

import gdstk
import numpy as np
import pytest

from mask_fab.artwork import (
    ArtworkError,
    compare_artwork,
    expected_artwork,
    read_artwork,
    split_masks,
)
from mask_fab.checks import check_min_features
from mask_fab.drc import measure_rects
from mask_fab.feasibility import can_make, drc_guarantee, sample_designs
from mask_fab.layout import build_layout
from mask_fab.process import load_process, shipped_processes
from mask_fab.writers import write_artwork
from optics import MaskParams, SensorGeometry

FILM = MaskParams(xi0=6.26, sigma=1.35)  # the design: 15.2 um spaces before the fix


def _strip(process="film-20k", params=FILM, rows=3):
    """A strip of the real sheet (first/last rows of every band) with its metadata."""
    pr = load_process(process)
    lay = build_layout(params, SensorGeometry(), pr, strip_rows=rows)
    lay.metadata.update(
        mask=params.to_toml_dict(),
        geometry=lay.geometry.to_dict(),
        process_profile=pr.to_toml_dict(),
    )
    return lay


@pytest.fixture(scope="module")
def strip():
    return _strip()


def _diffs(path, lay, fmt):
    art = read_artwork(path)
    sq = [m.square_mm for m in lay.masks]
    return compare_artwork(
        art, expected_artwork(lay, fmt), sq, [m.name for m in lay.masks], lay.process
    )


@pytest.mark.parametrize("fmt", ["svg", "pdf", "gds"])
def test_pristine_artwork_matches_and_its_drc_is_measured_from_the_file(tmp_path, strip, fmt):
    p = tmp_path / f"a.{fmt}"
    write_artwork(strip, p, fmt)
    assert _diffs(p, strip, fmt) == []
    art = read_artwork(p)
    found, _ = split_masks(art, [m.square_mm for m in strip.masks], strip.process)
    assert sum(len(m.rects_mm) for m in found) == len(strip.mask_rects())
    # the DRC measured on the file's rectangles equals the DRC of the layout itself
    ft = measure_rects(
        [m.rects_mm[m.rects_mm[:, 4] <= 0.5, :4] for m in found],
        [m.square_mm for m in strip.masks],
        strip.process,
    )
    ref = check_min_features(strip).values["features"]
    assert ft.dark_m == pytest.approx(ref.dark_m, abs=1e-10)
    assert ft.clear_m == pytest.approx(ref.clear_m, abs=1e-10)


def _svg_rects(text):
    return list(re.finditer(r'<rect x="([-\d.]+)" y="[-\d.]+" width="([-\d.]+)"[^>]*/>', text))


@pytest.mark.slow
def test_damaged_svg_fails_removed_moved_and_scaled(tmp_path, strip):
    p = tmp_path / "a.svg"
    write_artwork(strip, p, "svg")
    text = p.read_text()
    masks = text[text.index('<g id="masks"') : text.index('<g id="marks"')]
    # every mask rect removed: the dark area is gone
    bad = tmp_path / "removed.svg"
    bad.write_text(text.replace(masks, re.sub(r"<rect [^>]*/>", "", masks)))
    d = _diffs(bad, strip, "svg")
    assert any(re.search(r"mask cos\+: 0 rectangles found, \d+ expected", x) for x in d), d
    # one rect moved by 5 um
    m = _svg_rects(masks)[10]
    moved = text.replace(
        m.group(0),
        m.group(0).replace(f'x="{m.group(1)}"', f'x="{float(m.group(1)) + 0.005:.6f}"'),
        1,
    )
    bad.write_text(moved)
    d = _diffs(bad, strip, "svg")
    assert len(d) == 1 and "mask cos+" in d[0] and "first differing slab" in d[0], d
    # the whole sheet rescaled by 0.1 % (width/height in mm): every mask and the marks move
    sc = re.sub(
        r'width="([\d.]+)mm" height="([\d.]+)mm"',
        lambda g: (
            f'width="{float(g.group(1)) * 1.001:.6f}mm" height="{float(g.group(2)) * 1.001:.6f}mm"'
        ),
        text,
        count=1,
    )
    bad.write_text(sc)
    d = _diffs(bad, strip, "svg")
    assert any("sheet" in x and "wrong scale" in x for x in d) and any("marks" in x for x in d), d


def test_inkscape_style_transform_is_read_correctly(tmp_path, strip):
    """An SVG re-saved with a group transform and px units (as Inkscape does) still reads
    as the same geometry; a rotation inside the masks is refused, never passed."""
    p = tmp_path / "a.svg"
    write_artwork(strip, p, "svg")
    text = p.read_text()
    w, h = strip.width_mm, strip.height_mm
    px = 96 / 25.4  # user unit = 1 px now: everything inside is scaled by px/mm
    text = re.sub(r'viewBox="0 0 [\d.]+ [\d.]+"', f'viewBox="0 0 {w * px:.9f} {h * px:.9f}"', text)
    text = text.replace(
        '<g id="masks"', f'<g transform="matrix({px:.12f},0,0,{px:.12f},0,0)"><g id="masks"', 1
    )
    text = text.replace("</svg>", "</g></svg>")
    q = tmp_path / "b.svg"
    q.write_text(text)
    assert _diffs(q, strip, "svg") == []
    q.write_text(text.replace('<g id="masks"', '<g id="masks" transform="rotate(0.5)"', 1))
    with pytest.raises(ArtworkError, match=r"b\.svg.*rotated"):
        read_artwork(q)


def test_damaged_pdf_and_gds_fail(tmp_path, strip):
    p = tmp_path / "a.pdf"
    write_artwork(strip, p, "pdf")
    data = p.read_bytes()
    s0 = data.index(b"stream\n") + 7
    e0 = data.index(b"\nendstream")
    content = zlib.decompress(data[s0:e0]).decode("latin-1")
    lines = content.split("\n")
    i = next(k for k, ln in enumerate(lines) if ln.endswith(" re f") and k > 20)
    del lines[i]  # one rectangle removed, the file otherwise rewritten consistently
    raw = b"\n".join(ln.encode("latin-1") for ln in lines)
    obj = data[data.rindex(b"5 0 obj", 0, s0) : e0 + 10]
    new_obj = b"5 0 obj\n<< /Length %d >>\nstream\n" % len(raw) + raw + b"\nendstream"
    bad = tmp_path / "b.pdf"
    bad.write_bytes(data.replace(obj, new_obj))  # uncompressed stream: also read
    d = _diffs(bad, strip, "pdf")
    assert len(d) == 1 and re.match(r"mask \S+: (\d+) rectangles found, (\d+) expected", d[0]), d
    n_found, n_exp = map(int, re.match(r"mask \S+: (\d+) rectangles found, (\d+)", d[0]).groups())
    assert n_exp - n_found == 1
    # GDS: one mask rectangle shifted by 3 um
    g = tmp_path / "a.gds"
    write_artwork(strip, g, "gds")
    lib = gdstk.read_gds(str(g))
    cell = lib.top_level()[0]
    poly = next(pp for pp in cell.polygons if pp.layer == 1)
    poly.translate(3.0, 0)
    g2 = tmp_path / "b.gds"
    lib.write_gds(str(g2))
    d = _diffs(g2, strip, "gds")
    assert len(d) == 1 and "first differing slab" in d[0], d


def _mvio(argv):
    """Run a subcommand without the command line's error handling (errors propagate)."""
    from mvio.cli import build_parser

    args = build_parser().parse_args(argv)
    return args.func(args)


def _bad_files(tmp_path):
    good = '<svg xmlns="http://www.w3.org/2000/svg" width="10mm" height="10mm" viewBox="0 0 10 10">'
    return {
        "empty.svg": (b"", "the file is empty"),
        "binary.svg": (bytes(range(256)) * 4, "not well-formed"),
        "trunc.svg": (good.encode() + b"<metadata>{", "not well-formed"),
        "foreign.svg": (
            good.encode() + b'<metadata>{"other": 1}</metadata></svg>',
            "not mask_fab's",
        ),
        "badjson.svg": (good.encode() + b"<metadata>{not json</metadata></svg>", "not valid JSON"),
        "nometa.svg": (good.encode() + b"</svg>", "no mask_fab metadata"),
        "binary.pdf": (b"\x00\x01garbage" * 50, "not a PDF"),
        "trunc.pdf": (b"%PDF-1.4\n1 0 obj\n<< /Type /Catalog", "truncated PDF"),
        "binary.gds": (b"\xff\xfe\x00" * 100, "not a GDSII stream"),
        "trunc.gds": (b"\x00\x06\x00\x02\x02\x58\x00\x1c\x01\x02", "damaged or truncated"),
        "mask.png": (b"\x89PNG", "cannot tell what"),
    }


@pytest.mark.slow
def test_bad_artwork_files_give_a_named_error_and_exit_2(tmp_path, capsys):
    from mvio.cli import main

    for name, (data, why) in _bad_files(tmp_path).items():
        p = tmp_path / name
        p.write_bytes(data)
        rc = main(["check-mask", str(p)])
        err = capsys.readouterr().err
        assert rc == 2, (name, err)
        assert str(p) in err and why in err and "Traceback" not in err, (name, err)


def test_artwork_options_that_do_not_apply_are_refused(tmp_path, strip):
    p = tmp_path / "a.svg"
    write_artwork(strip, p, "svg")
    with pytest.raises(ValueError, match=r"--process do\(es\) not apply to the artwork"):
        _mvio(["check-mask", str(p), "--process", "film-10k"])


@pytest.mark.slow
def test_check_mask_on_svg_with_every_rect_removed_fails(tmp_path, capsys):
    """The issue's case, end to end on a full inkjet sheet: all hard rules passed before."""
    from mask_fab.export import Design, make_layout

    lay = make_layout(Design(MaskParams(), SensorGeometry(), "m.toml"), load_process("inkjet"))
    p = tmp_path / "a.svg"
    write_artwork(lay, p, "svg")
    text = p.read_text()
    masks = text[text.index('<g id="masks"') : text.index('<g id="marks"')]
    p.write_text(text.replace(masks, re.sub(r"<rect [^>]*/>", "", masks)))
    rc = _mvio(["check-mask", str(p), "--mc-samples", "1"])
    out = capsys.readouterr().out
    assert rc == 1
    assert re.search(r"FAIL  artwork-geometry: svg .*a\.svg' differs .*0 rectangles found", out)
    assert "cos+ 0.00 % dark" in out and "RESULT: " in out and "all hard rules pass" not in out


# ------------------------------------------------------------- halftone by construction
@pytest.mark.slow
@pytest.mark.parametrize("process", [p for p in shipped_processes() if p != "inkjet"])
def test_pwm2d_is_drc_clean_for_random_designs(process):
    """Every sampled design inside the ranges gets artwork whose *measured* min line/space
    (mask_fab.drc on the written rectangles, first/last 2 rows of every band, where bands
    and the square's edges meet) meets the process rules; before the fix 6 of 40 film-20k
    full sheets failed (down to 2.5 um)."""
    pr = load_process(process)
    designs = sample_designs(pr, 24, seed=1) + [FILM, MaskParams(xi0=3.7475, sigma=1.2723)]
    for p in designs:
        lay = build_layout(p, SensorGeometry(), pr, strip_rows=2)
        r = check_min_features(lay)
        assert r.passed, (p, r.message)
        assert drc_guarantee(p, pr) is not None


@pytest.mark.slow
def test_grey_strips_meet_the_rule_for_random_designs():
    pr = load_process("inkjet")
    for p in sample_designs(pr, 40, seed=2):
        r = check_min_features(build_layout(p, SensorGeometry(), pr))
        assert r.passed, (p, r.message)


@pytest.mark.slow
def test_can_make_states_why_film10k_cannot_and_film20k_can():
    p = MaskParams(t_min=1e-4, t_max=0.87)
    m10 = can_make(p, SensorGeometry(), load_process("film-10k"))
    assert not m10.ok and m10.reasons[0].startswith("halftone-residue: max ")
    assert "cannot make: halftone-residue" in m10.text()
    assert (
        drc_guarantee(
            MaskParams(kind="freeform", pixels=np.zeros((4, 4, 4))), load_process("film-10k")
        )
        is None
    )


@pytest.mark.parametrize(
    "fmt,why",
    [
        ("svg", "not well-formed"),
        ("pdf", "truncated PDF"),
        ("gds", "GDSII stream damaged or truncated"),
    ],
)
def test_real_artwork_cut_in_half_is_refused_with_the_file_named(tmp_path, strip, fmt, why):
    p = tmp_path / f"half.{fmt}"
    write_artwork(strip, p, fmt)
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(ArtworkError, match=rf"cannot read artwork '{re.escape(str(p))}': {why}"):
        read_artwork(p)
