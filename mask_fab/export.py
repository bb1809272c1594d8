"""Library entry points behind ``mvio export-mask`` and ``mvio check-mask``."""

from __future__ import annotations

import importlib
import json
import os
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from optics.geometry import SensorGeometry
from optics.io import atomic_write_bytes, atomic_write_text, load_toml
from optics.masks import MaskParams

from .checks import CheckReport, CheckSettings, run_checks
from .layout import Layout, build_layout
from .process import ProcessProfile, load_process, profile_from_dict

FORMATS = ("svg", "pdf", "gds")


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


def read_svg_design(path: Path) -> Design:
    """The design embedded in an SVG this package exported (its ``<metadata>``)."""
    from xml.etree import ElementTree as ET

    root = ET.parse(path).getroot()
    md = root.find("{http://www.w3.org/2000/svg}metadata")
    if md is None or not (md.text or "").strip():
        raise ValueError(f"{str(path)!r} has no mask_fab metadata (not exported by mvio?)")
    meta = json.loads(md.text)["mask_fab"]
    if "mask" not in meta:
        raise ValueError(
            f"{str(path)!r}: freeform designs are not embedded in the SVG; check the mask TOML"
        )
    params = MaskParams.from_toml_dict(meta["mask"], source=str(path))
    geo = SensorGeometry.from_dict(meta["geometry"], source=f"{path} geometry")
    proc = profile_from_dict(meta["process_profile"], source=f"{path} process")
    return Design(params, geo, str(path), proc)


def load_design(
    *, run: str | Path | None = None, params: str | Path | None = None, h_nom_m: float | None = None
) -> Design:
    """Mask parameters and geometry from a run folder or a mask TOML (or an exported SVG)."""
    if (run is None) == (params is None):
        raise ValueError("give exactly one of a run folder or a mask parameter file")
    geo = None
    proc = None
    if run is not None:
        run = Path(run)
        if not run.is_dir():
            raise FileNotFoundError(f"run folder not found: {str(run)!r}")
        mp = MaskParams.load(run / "mask_params.toml")
        geo = load_geometry_table(run / "config.toml")
        source = str(run / "mask_params.toml")
    else:
        p = Path(params)
        if p.is_dir():
            return load_design(run=p, h_nom_m=h_nom_m)
        if p.suffix.lower() == ".svg":
            d = read_svg_design(p)
            mp, geo, proc, source = d.params, d.geometry, d.process, d.source
        else:
            mp = MaskParams.load(p)
            geo = load_geometry_table(p)
            source = str(p)
    geo = geo or SensorGeometry()
    if h_nom_m is not None:
        geo = geo.replace(h_nom_m=float(h_nom_m))
    return Design(mp, geo, source, proc)


def load_decoder(spec: str | None, layout: Layout):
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


def write_artwork(layout: Layout, out: str | Path, fmt: str) -> Path:
    out = Path(out)
    if fmt == "svg":
        from .svg import render_svg

        return atomic_write_text(out, render_svg(layout))
    if fmt == "pdf":
        from .pdf import render_pdf

        return atomic_write_bytes(out, render_pdf(layout))
    if fmt == "gds":
        from .gds import build_library

        lib = build_library(layout)
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".gds", dir=out.parent)
        os.close(fd)
        try:
            lib.write_gds(tmp)
            data = Path(tmp).read_bytes()
        finally:
            os.unlink(tmp)
        return atomic_write_bytes(out, data)
    raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")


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
