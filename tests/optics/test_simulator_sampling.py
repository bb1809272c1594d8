"""The fast path's samples-per-cycle criterion (optics.settings.check_fast_sampling).

The criterion is only worth having if the grids it refuses or warns about really give wrong
signals and the grids it accepts do not: both are measured here against the 128-px grid.
"""

from __future__ import annotations

import warnings

import pytest
import torch

import optics.fast
import optics.simulator as sim
from optics import Mask, SensorGeometry
from optics.crosscheck import NO_ELECTRONICS, curvy_run
from optics.masks import MaskParams
from optics.simulator import OpticsSettings, SamplingWarning, SettingsError, simulate
from optics.textures import builtin_texture


def _diff(xi0: float, n: int) -> torch.Tensor:
    mask = Mask(MaskParams(xi0=xi0), learnable=False)
    with torch.no_grad():
        r = simulate(
            curvy_run(150),
            builtin_texture("gravel"),
            mask,
            SensorGeometry(),
            optics=OpticsSettings(fast_resolution=n),
            electronics=NO_ELECTRONICS,
        )
    return torch.cat([r.s_cos - r.s_cos.mean(), r.s_sin - r.s_sin.mean()], -1)


def _rel_err(xi0: float, n: int) -> float:
    ref = _diff(xi0, 128)
    return float((_diff(xi0, n) - ref).norm() / ref.norm())


def test_refused_warned_and_accepted_grids(monkeypatch):
    with pytest.raises(SettingsError, match=r"fast_resolution 16 for xi0 12.*>= 48"):
        _diff(12.0, 16)  # 1.3 samples per cycle
    with pytest.warns(SamplingWarning, match=r"2\.67 samples per cycle.*100 %"):
        warned = _diff(6.0, 16)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SamplingWarning)
        ok = _rel_err(6.0, 32)  # 5.3 samples per cycle
        ok_hi = _rel_err(15.9, 64)  # the default grid at the top of the xi0 range: 4.0
    ref = _diff(6.0, 128)
    assert float((warned - ref).norm() / ref.norm()) > 0.3  # the warning is deserved
    assert ok < 0.05 and ok_hi < 0.09
    # what is refused is far off indeed (measured with the check bypassed)
    monkeypatch.setattr(optics.fast, "check_fast_sampling", lambda xi0, opt: 0.0)
    assert _rel_err(12.0, 16) > 1.0


def test_default_grid_meets_the_criterion_over_the_whole_xi0_range():
    from optics.masks import XI0_BOUNDS

    opt = OpticsSettings()
    with warnings.catch_warnings():
        warnings.simplefilter("error", SamplingWarning)
        assert sim.check_fast_sampling(XI0_BOUNDS[1], opt) >= sim.MIN_SAMPLES_PER_CYCLE
