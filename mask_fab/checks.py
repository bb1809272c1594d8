"""Fabrication checks: one pass/fail line per rule, with the numbers.

Hard rules (a failure stops the export unless ``--force``; ``check-mask`` exits non-zero):

* ``min-line-space``: every printed dark line >= min_line_m and clear space >= min_space_m
  (binary: measured on the written rectangles, :mod:`mask_fab.drc`: scanlines along x and
  y and corner-to-corner distances; grey: the narrowest constant-grey run);
* ``transmittance-range``: every design transmittance within the process range;
* ``halftone-residue``: RMS difference between the signals of the print and of the ideal
  mask (:mod:`mask_fab.signal`: natural 1/f texture, the worse of a stripe texture and an
  isotropic 2-D one, after the photodiode blur in x and y, zero-mean windows) below the read
  noise; the white-noise texture figures are given too;
* ``frequency``: printed xi0 within ``xi0_tolerance`` (0.5 %) of the design;
* ``quadrature``: printed cos/sin phase difference within ``quadrature_tolerance_deg`` of 90
  deg (with the height bias that phase error would mimic).

Advisory rules (reported, never block): sensitivity of frequency and quadrature to the
profile's print scale error, mask placement error and film expansion; the Monte Carlo of
those errors (and the speed RMSE it costs, when a decoder is given).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .layout import Layout
from .montecarlo import Decoder, run_monte_carlo
from .signal import (
    READ_NOISE_V,
    Perturbation,
    design_on_grid,
    evaluate_residue,
    freq_phase,
    grid,
    prepare_residue,
    quadrature_per_height_deg_per_m,
)


@dataclass
class CheckSettings:
    xi0_tolerance: float = 0.005
    quadrature_tolerance_deg: float = 2.0
    read_noise_v: float = READ_NOISE_V
    texture: str = "natural"
    monte_carlo_samples: int = 40
    seed: int = 0
    decoder: Decoder | None = None
    decoder_name: str = ""
    decoder_window_samples: int = 1000
    """Samples per window the decoder reads (at 1 kHz)."""


@dataclass
class CheckResult:
    rule: str
    passed: bool
    hard: bool
    message: str
    values: dict = field(default_factory=dict)

    def line(self) -> str:
        tag = "PASS" if self.passed else ("FAIL" if self.hard else "WARN")
        kind = "" if self.hard else " (advisory)"
        return f"{tag}  {self.rule}{kind}: {self.message}"


@dataclass
class CheckReport:
    results: list[CheckResult]

    @property
    def hard_failures(self) -> list[CheckResult]:
        return [r for r in self.results if r.hard and not r.passed]

    @property
    def ok(self) -> bool:
        return not self.hard_failures

    def text(self) -> str:
        lines = [r.line() for r in self.results]
        n_hard = len(self.hard_failures)
        lines.append(
            "RESULT: all hard rules pass"
            if n_hard == 0
            else f"RESULT: {n_hard} hard rule(s) fail: "
            + ", ".join(r.rule for r in self.hard_failures)
        )
        return "\n".join(lines)

    def get(self, rule: str) -> CheckResult:
        return next(r for r in self.results if r.rule == rule)


def _um(x: float) -> str:
    return f"{x * 1e6:.1f} um"


def check_min_features(layout: Layout) -> CheckResult:
    pr = layout.process
    if pr.method == "binary":
        from .drc import measure_features

        ft = measure_features(layout)
        hs = layout.halftone
        tol = 1e-12
        ok = ft.dark_m >= pr.min_line_m - tol and ft.clear_m >= pr.min_space_m - tol
        fmt = lambda v: "none" if not math.isfinite(v) else _um(v)  # noqa: E731
        how = (
            f"{hs.adjusted} of {hs.cells} cells"
            if hs.halftone == "pwm"
            else f"{hs.adjusted} dashed lines and {hs.dashed} dashed columns"
        )
        msg = (
            f"measured on the {ft.rects} dark rectangles: narrowest dark line "
            f"{fmt(ft.dark_m)} (x {fmt(ft.dark_x_m)}, y {fmt(ft.dark_y_m)}, corners "
            f"{fmt(ft.dark_corner_m)}; min {_um(pr.min_line_m)}), narrowest clear space "
            f"{fmt(ft.clear_m)} (x {fmt(ft.clear_x_m)}, y {fmt(ft.clear_y_m)}, corners "
            f"{fmt(ft.clear_corner_m)}; min {_um(pr.min_space_m)}); {hs.halftone} halftone, "
            f"the rule made {how} ({pr.low_fill_rule})"
        )
        return CheckResult(
            "min-line-space",
            ok,
            True,
            msg,
            {
                "min_dark_m": ft.dark_m,
                "min_clear_m": ft.clear_m,
                "features": ft,
                "adjusted": hs.adjusted,
            },
        )
    widths = [float(np.min(np.diff(b.edges_m))) for ma in layout.masks for b in ma.bands]
    # a run touching the square's edge may be cut by the edge; interior runs are what matters
    inner = []
    for ma in layout.masks:
        for b in ma.bands:
            d = np.diff(b.edges_m)
            if d.size > 2:
                inner.append(float(d[1:-1].min()))
    narrow = min(inner) if inner else min(widths)
    need = max(pr.min_line_m, pr.min_space_m)
    ok = narrow >= need - 1e-12
    return CheckResult(
        "min-line-space",
        ok,
        True,
        f"narrowest constant-grey run {_um(narrow)} (min feature {_um(need)})",
        {"min_run_m": narrow},
    )


def check_range(layout: Layout) -> CheckResult:
    _, gc = grid(layout.geometry, 4e-6)
    des = design_on_grid(layout, gc)
    lo = min(float(d.min()) for d in des)
    hi = max(float(d.max()) for d in des)
    plo, phi = layout.process.t_range
    eps = 1e-9
    ok = lo >= plo - eps and hi <= phi + eps
    hint = ""
    if not ok:
        hint = (
            f"; retrain or re-map the masks with t_min >= {plo:.5g} and t_max <= {phi:.5g}"
            " (MaskParams t_min/t_max)"
        )
    return CheckResult(
        "transmittance-range",
        ok,
        True,
        f"design transmittance {lo:.5g}..{hi:.5g} within process {plo:.5g}..{phi:.5g}{hint}",
        {"t_lo": lo, "t_hi": hi, "process_lo": plo, "process_hi": phi},
    )


def check_residue(layout: Layout, s: CheckSettings) -> CheckResult:
    """Judged by the natural (1/f) texture, the worse of stripes and 2-D (docs/mask_fab.md);
    the white texture is reported beside it."""
    prep = prepare_residue(layout)
    r = evaluate_residue(prep, texture=s.texture, seed=s.seed)
    other = "white" if s.texture == "natural" else "natural"
    r2 = evaluate_residue(prep, texture=other, seed=s.seed, n_textures=2)
    worst = float(r.rms_v.max())
    ok = worst < s.read_noise_v
    uv = lambda a: f"{float(np.max(a)) * 1e6:.1f}"  # noqa: E731
    msg = (
        f"max {worst * 1e6:.1f} uV rms over detectors ({s.texture} texture: stripes "
        f"{uv(r.stripe_v)}, 2-D {uv(r.field_v)} uV; {other}: stripes {uv(r2.stripe_v)}, 2-D "
        f"{uv(r2.field_v)} uV) vs read noise {s.read_noise_v * 1e6:.0f} uV; "
        f"blur {r.blur_m * 1e3:.3f} mm, ideal signal {r.signal_rms_v.min() * 1e3:.1f} mV rms"
    )
    if not ok and layout.process.method == "binary":
        msg += "; a finer process (smaller min line, then a smaller halftone pitch) helps"
        if layout.params.t_min > layout.process.t_dark * 1.5 + 1e-6:
            msg += (
                f", and so does designing with t_min = t_dark ({layout.process.t_dark:.3g}): "
                f"t_min {layout.params.t_min:.5g} needs sparse dashes"
            )
    return CheckResult(
        "halftone-residue",
        ok,
        True,
        msg,
        {
            "residue_v": r.rms_v.tolist(),
            "stripe_v": r.stripe_v.tolist(),
            "field_v": r.field_v.tolist(),
            "other_v": r2.rms_v.tolist(),
            "signal_v": r.signal_rms_v,
        },
    )


def _fp_message(layout: Layout, fp, s: CheckSettings) -> tuple[str, str | None]:
    per_m = quadrature_per_height_deg_per_m(layout.geometry, layout.params.xi0)
    f = (
        f"xi0 cos {fp.xi_cos:.5f}"
        + (f", sin {fp.xi_sin:.5f}" if fp.xi_sin is not None else "")
        + f" vs {layout.params.xi0:.5f} cyc/W (worst {fp.xi_err * 100:.3f} %, "
        f"tol {s.xi0_tolerance * 100:.2f} %)"
    )
    q = None
    if fp.quad_err_deg is not None:
        q = (
            f"cos-sin phase {90 + fp.quad_err_deg:.3f} deg (error {fp.quad_err_deg:+.3f} deg, "
            f"tol {s.quadrature_tolerance_deg:.2f} deg; mimics a height error of "
            f"{abs(fp.quad_err_deg) / per_m * 1e3:.3f} mm)"
        )
    return f, q


def hard_checks(layout: Layout, settings: CheckSettings | None = None) -> list[CheckResult]:
    """The hard rules only (what blocks an export), in report order."""
    s = settings or CheckSettings()
    res = [check_min_features(layout), check_range(layout), check_residue(layout, s)]
    if layout.params.kind == "freeform":
        na = "not applicable: freeform masks have no design frequency or phase"
        return res + [CheckResult(rule, True, True, na) for rule in ("frequency", "quadrature")]
    fp = freq_phase(layout)
    fm, qm = _fp_message(layout, fp, s)
    res.append(
        CheckResult(
            "frequency", fp.xi_err <= s.xi0_tolerance, True, fm, {"xi_err": fp.xi_err, "fp": fp}
        )
    )
    if qm is None:
        res.append(CheckResult("quadrature", True, True, "not applicable: no sine pair"))
    else:
        ok = abs(fp.quad_err_deg) <= s.quadrature_tolerance_deg
        res.append(CheckResult("quadrature", ok, True, qm, {"quad_err_deg": fp.quad_err_deg}))
    return res


def run_checks(
    layout: Layout, settings: CheckSettings | None = None, extra: list[CheckResult] = ()
) -> CheckReport:
    """Every rule; ``extra`` results (e.g. ``artwork-geometry`` of a file) come first."""
    s = settings or CheckSettings()
    res = list(extra) + hard_checks(layout, s)
    p = layout.params
    if p.kind == "freeform":
        na = "not applicable: freeform masks have no design frequency or phase"
        res.append(CheckResult("sensitivity", True, False, na))
        res.append(CheckResult("monte-carlo", True, False, na))
        return CheckReport(res)
    fp = next(r for r in res if r.rule == "frequency").values["fp"]
    # sensitivities, each relative to the nominal print
    tol = layout.process.tolerance
    t_exp = tol.thermal_expansion_per_K * tol.temperature_range_K
    h_exp = tol.humidity_expansion_per_pct_rh * tol.humidity_range_pct_rh
    d = tol.placement_m
    cases = [
        ("sensitivity-scale", f"print scale {tol.scale * 100:+.3f} %", Perturbation(tol.scale)),
        (
            "sensitivity-placement",
            f"cos masks {d * 1e6:+.1f} um, sin masks {-d * 1e6:+.1f} um",
            Perturbation(0.0, (d, d, -d, -d)),
        ),
        (
            "sensitivity-expansion",
            f"film +{(t_exp + h_exp) * 1e6:.0f} um/m ({tol.temperature_range_K:g} K x "
            f"{tol.thermal_expansion_per_K * 1e6:g} ppm/K + {tol.humidity_range_pct_rh:g} %RH x "
            f"{tol.humidity_expansion_per_pct_rh * 1e6:g} ppm/%RH)",
            Perturbation(t_exp + h_exp),
        ),
    ]
    for rule, what, pert in cases:
        f2 = freq_phase(layout, pert)
        dxi = (
            max(
                abs(f2.xi_cos - fp.xi_cos),
                abs((f2.xi_sin or 0.0) - (fp.xi_sin or 0.0)),
            )
            / p.xi0
        )
        msg = f"{what}: frequency {dxi * 100:.4f} %"
        ok = dxi <= s.xi0_tolerance
        vals = {"dxi": dxi}
        if f2.quad_err_deg is not None:
            dq = f2.quad_err_deg - fp.quad_err_deg
            msg += f", quadrature {dq:+.3f} deg"
            ok = ok and abs(dq) <= s.quadrature_tolerance_deg
            vals["dquad_deg"] = dq
        msg += (
            f", cos phase {f2.phase_cos_deg - fp.phase_cos_deg:+.3f} deg "
            f"(tol {s.xi0_tolerance * 100:.2f} %, {s.quadrature_tolerance_deg:.2f} deg)"
        )
        res.append(CheckResult(rule, ok, False, msg, vals))
    mc = run_monte_carlo(
        layout,
        n=s.monte_carlo_samples,
        seed=s.seed,
        decoder=s.decoder,
        n_t=s.decoder_window_samples,
    )
    msg = (
        f"{mc.n} samples of scale, expansion and placement: frequency error rms "
        f"{mc.xi_err_rms * 100:.4f} % (95 % {mc.xi_err_p95 * 100:.4f} %)"
    )
    ok = mc.xi_err_p95 <= s.xi0_tolerance
    if mc.quad_err_rms_deg is not None:
        msg += (
            f", quadrature error rms {mc.quad_err_rms_deg:.3f} deg "
            f"(95 % {mc.quad_err_p95_deg:.3f} deg)"
        )
        ok = ok and mc.quad_err_p95_deg <= s.quadrature_tolerance_deg
    if mc.speed_cost is None:
        msg += "; no trained decoder given: speed RMSE not evaluated (frequency/phase only)"
    else:
        msg += (
            f"; decoder {s.decoder_name or 'given'}: speed RMSE {mc.speed_rmse_mean:.5f} m/s "
            f"(95 % {mc.speed_rmse_p95:.5f}) vs {mc.speed_rmse_nominal:.5f} m/s unperturbed, "
            f"cost {mc.speed_cost:+.5f} m/s"
        )
    res.append(CheckResult("monte-carlo", ok, False, msg, {"mc": mc}))
    return CheckReport(res)
