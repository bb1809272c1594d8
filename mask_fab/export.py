"""Library entry points behind ``mvio export-mask`` and ``mvio check-mask``."""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.io import load_toml
from optics.geometry import SensorGeometry
from optics.masks import MaskParams

from .artwork import (
    ArtworkError,
    compare_artwork,
    expected_artwork,
    layout_from_artwork,
    read_artwork,
    split_masks,
)
from .checks import CheckReport, CheckResult, CheckSettings, run_checks
from .layout import Layout, build_layout
from .process import ProcessProfile, load_process, profile_from_dict
from .writers import FORMATS, write_artwork


@dataclass
class Design:
    params: MaskParams
    geometry: SensorGeometry
    source: str
    process: ProcessProfile | None = None  # set when read back from an exported SVG


def load_geometry_table(path: Path) -> SensorGeometry | None:
    """SensorGeometry from a ``[geometry]`` table of a TOML file, None when absent."""
    if not path.exists():
        return None
    data = load_toml(path, "TOML file")
    g = data.get("geometry")
    if g is None:
        return None
    if not isinstance(g, dict):
        raise ValueError(f"{str(path)!r}: [geometry] must be a table, got {g!r}")
    return SensorGeometry.from_dict(g, source=f"{path} [geometry]")


@dataclass(frozen=True)
class TrainedDesign:
    """A trained run as the mask tools need it: its masks and geometry, and its decoder for
    the Monte Carlo speed RMSE (``decoder(s_cos, s_sin, fs_hz) -> speed``, windows of
    ``window_samples`` at 1 kHz). Built by :func:`mvio.runs.trained_design` from codesign's
    run loader."""

    design: Design
    decoder: Callable[[np.ndarray, np.ndarray, float], np.ndarray]
    decoder_name: str
    window_samples: int


def design_from_metadata(meta: dict, path: str | Path) -> Design:
    """The design embedded in an artwork file (``mask_fab.artwork`` reads the metadata)."""
    try:
        params = MaskParams.from_toml_dict(meta["mask"], source=str(path))
        geo = SensorGeometry.from_dict(meta["geometry"], source=f"{path} geometry")
        proc = profile_from_dict(meta["process_profile"], source=f"{path} process")
    except (ValueError, KeyError, TypeError) as e:
        raise ArtworkError(f"artwork {str(path)!r}: its embedded design is invalid: {e}") from e
    return Design(params, geo, str(meta.get("source") or path), proc)


def read_artwork_design(path: Path) -> Design:
    """The design embedded in an artwork file this package exported (SVG, PDF or GDSII)."""
    return design_from_metadata(read_artwork(path).metadata, path)


def load_design(*, params: str | Path, h_nom_m: float | None = None) -> Design:
    """Mask parameters and geometry from a mask TOML (its ``[mask]`` and optional
    ``[geometry]`` tables) or an exported SVG / PDF / GDSII. A trained run folder is not
    read here: its design comes with its decoder as a :class:`TrainedDesign`
    (:func:`mvio.runs.trained_design`, ``--run``)."""
    proc = None
    p = Path(params)
    if p.is_dir():
        raise ValueError(
            f"{str(p)!r} is a folder, not a mask parameter file; a trained run folder is "
            "read with --run"
        )
    if p.suffix.lower() in (".svg", ".pdf", ".gds"):
        d = read_artwork_design(p)
        mp, geo, proc, source = d.params, d.geometry, d.process, d.source
    else:
        mp = MaskParams.load(p)
        geo = load_geometry_table(p)
        source = str(p)
    geo = geo or SensorGeometry()
    if h_nom_m is not None:
        geo = geo.replace(h_nom_m=float(h_nom_m))
    return Design(mp, geo, source, proc)


def decoder_from_spec(spec: str | None, layout: Layout):
    """``None``, ``"analytic"`` or ``"package.module:callable"`` -> (decoder, name)."""
    if not spec:
        return None, ""
    if spec == "analytic":
        from .montecarlo import analytic_decoder

        return analytic_decoder(layout), "analytic (paper's baseline)"
    if not re.fullmatch(r"[\w.]+:[\w.]+", spec):
        raise ValueError(f"--decoder must be 'analytic' or 'module:callable', got {spec!r}")
    mod, _, name = spec.partition(":")
    try:
        obj = importlib.import_module(mod)
    except ImportError as e:
        raise ValueError(f"--decoder {spec!r}: cannot import module {mod!r} ({e})") from e
    for part in name.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError as e:
            raise ValueError(f"--decoder {spec!r}: module {mod!r} has no {name!r}") from e
    if not callable(obj):
        raise ValueError(f"decoder {spec!r} is not callable")
    return obj, spec


def make_layout(design: Design, process: ProcessProfile, title: str = "") -> Layout:
    lay = build_layout(design.params, design.geometry, process, title=title, source=design.source)
    if design.params.kind != "freeform":
        lay.metadata["mask"] = design.params.to_toml_dict()
    lay.metadata["geometry"] = design.geometry.to_dict()
    lay.metadata["process_profile"] = process.to_toml_dict()
    return lay


def format_for(out: str | Path, fmt: str | None) -> str:
    if fmt:
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
        return fmt
    suf = Path(out).suffix.lower().lstrip(".")
    if suf in FORMATS:
        return suf
    raise ValueError(f"cannot tell the format from {str(out)!r}: give --format {'|'.join(FORMATS)}")


def export_mask(
    design: Design,
    process: ProcessProfile,
    out: str | Path,
    fmt: str,
    *,
    settings: CheckSettings | None = None,
    force: bool = False,
    title: str = "",
) -> tuple[CheckReport, Path | None]:
    """Build, check and (unless a hard rule fails and not ``force``) write the artwork."""
    lay = make_layout(design, process, title)
    report = run_checks(lay, settings)
    if not report.ok and not force:
        return report, None
    return report, write_artwork(lay, out, fmt)


def resolve_process(name: str | None, design: Design, print_side: str | None) -> ProcessProfile:
    proc = load_process(name) if name else (design.process or load_process("inkjet"))
    if print_side:
        proc = proc.with_print_side(print_side)
    return proc


def check_artwork(path: str | Path, settings_for=None) -> CheckReport:
    """Check an artwork file from the geometry in it (``mask_fab.artwork``).

    The design embedded in the file is rebuilt, rendered by the same writer and read back
    by the same parser; ``artwork-geometry`` (hard) fails on any difference (missing,
    extra, moved or rescaled shapes, marks, sheet size). Every other rule is then measured
    on a layout whose mask art is the file's: min line/space on its rectangles, residue,
    frequency and quadrature on the rows rebuilt from its area, coverage per mask.
    ``settings_for(layout) -> CheckSettings`` (default: the defaults) gets the rebuilt
    layout (a decoder may need it)."""
    art = read_artwork(path)
    meta = art.metadata
    d = design_from_metadata(meta, path)
    lay = build_layout(
        d.params,
        d.geometry,
        d.process,
        title=str(meta.get("title") or ""),
        source=str(meta.get("source") or ""),
        version=str(meta.get("version") or "") or None,
    )
    lay.metadata.update(
        mask=d.params.to_toml_dict(),
        geometry=d.geometry.to_dict(),
        process_profile=d.process.to_toml_dict(),
    )
    squares = [ma.square_mm for ma in lay.masks]
    names = [ma.name for ma in lay.masks]
    diffs = compare_artwork(art, expected_artwork(lay, art.fmt), squares, names, d.process)
    found, _ = split_masks(art, squares, d.process)
    cov = ", ".join(
        f"{n} {m.dark_fraction * 100:.2f} % dark, mean T {m.mean_transmittance:.4f}"
        for n, m in zip(names, found)
    )
    n_rects = sum(len(m.rects_mm) for m in found)
    if diffs:
        msg = f"{art.fmt} {str(path)!r} differs from its embedded design: " + "; ".join(diffs)
    else:
        msg = (
            f"the {n_rects} mask rectangles, the marks and the sheet of {art.fmt} "
            f"{str(path)!r} match the embedded design exactly"
        )
    geo_res = CheckResult(
        "artwork-geometry", not diffs, True, f"{msg}; measured: {cov}", {"diffs": diffs}
    )
    settings = settings_for(lay) if settings_for else None
    return run_checks(layout_from_artwork(lay, found), settings, extra=[geo_res])
