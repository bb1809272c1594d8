"""Which designs a process can make: :func:`can_make`, before anything is trained for it.

A design is makeable on a process when the artwork built for it passes every hard rule of
:mod:`mask_fab.checks` (what ``export-mask`` needs to write it without ``--force``). One of
them holds by construction and is not a property of the design:

* ``min-line-space``: the pwm2d halftone keeps every line >= ``min_line_m`` and every space
  >= ``min_space_m`` for every Gabor-family design (``layout.pwm2d_bars``: each side of a
  clear cell carries at most ``(pitch - min_space) // 2`` of dark, clear dashes have margins
  >= ``min_line``, dashes are whole rows >= both rules). Freeform masks and the 1-D ``pwm``
  halftone have no such guarantee (corner contacts between rows); :func:`drc_guarantee`
  says so, and their artwork is judged only by the measured check.

The others depend on the design and are evaluated on its artwork: the transmittance range
(the gated design within ``t_dark..t_clear`` or the transfer curve's ends), the halftone
residue below the read noise (film-10k fails it for every design sampled, see
docs/mask_fab.md), and the printed frequency and quadrature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from optics.geometry import SensorGeometry
from optics.masks import MaskParams

from .checks import CheckSettings, hard_checks
from .layout import build_layout
from .process import ProcessProfile

GABOR_KINDS = ("gabor", "gabor_no_envelope", "gabor_single_pair")


@dataclass(frozen=True)
class Makeability:
    """Result of :func:`can_make`: ``ok``; ``reasons``, one line per failed hard rule (the
    rule's own message); ``drc_by_construction``, the min line/space guarantee (or None)."""

    ok: bool
    reasons: tuple[str, ...]
    drc_by_construction: str | None

    def text(self) -> str:
        if self.ok:
            return "can make: every hard rule passes"
        return "cannot make: " + "; ".join(self.reasons)


def drc_guarantee(params: MaskParams, process: ProcessProfile) -> str | None:
    """Why the halftone of ``params`` on ``process`` meets min line/space by construction,
    or None where it does not (freeform masks, or the 1-D pwm halftone, on film)."""
    if process.method == "grey":
        return (
            f"grey strips of {process.grey_strip_m * 1e6:.0f} um (>= the "
            f"{max(process.min_line_m, process.min_space_m) * 1e6:.0f} um feature), merged"
            if process.grey_strip_m >= max(process.min_line_m, process.min_space_m)
            else None
        )
    if process.halftone == "pwm2d" and params.kind in GABOR_KINDS:
        return "pwm2d halftone: lines, spaces and dashes kept >= the rules by construction"
    return None


def can_make(
    params: MaskParams,
    geometry: SensorGeometry | None = None,
    process: ProcessProfile | None = None,
    settings: CheckSettings | None = None,
) -> Makeability:
    """Whether ``process`` can make ``params`` (module docstring), with the reasons when not.

    Builds the artwork and runs the hard rules (a few seconds on film-20k): the same rules,
    on the same artwork, that decide whether ``export-mask`` writes it."""
    if process is None:
        raise ValueError("can_make needs a process profile (mask_fab.process.load_process)")
    geometry = geometry or SensorGeometry()
    lay = build_layout(params, geometry, process)
    res = hard_checks(lay, settings)
    reasons = tuple(f"{r.rule}: {r.message}" for r in res if not r.passed)
    return Makeability(not reasons, reasons, drc_guarantee(params, process))


def sample_designs(process: ProcessProfile, n: int, seed: int) -> list[MaskParams]:
    """``n`` random Gabor-family designs inside the parameter ranges and the process's
    transmittance range (seeded): kind uniform, xi0 uniform in (0.5, 16), sigma log-uniform
    in (0.15, 8), alpha uniform in (0.02, 1], t_min in the lower half of the range, t_max
    above it by at least 5 % of the range."""
    rng = np.random.default_rng(seed)
    lo, hi = process.t_range
    out = []
    for _ in range(n):
        t_min = lo + 0.5 * (hi - lo) * rng.uniform()
        t_max = rng.uniform(t_min + 0.05 * (hi - lo), hi)
        out.append(
            MaskParams(
                kind=str(rng.choice(GABOR_KINDS)),
                xi0=float(rng.uniform(0.5 + 1e-9, 16.0)),
                sigma=float(
                    np.clip(
                        math.exp(rng.uniform(math.log(0.15), math.log(8.0))), 0.15 + 1e-9, 8 - 1e-9
                    )
                ),
                alpha=float(min(1.0, rng.uniform(0.02, 1.0) + 1e-9)),
                t_min=float(t_min),
                t_max=float(min(t_max, hi)),
            )
        )
    return out
