"""Dr.Jit derivatives of rendered irradiance: mask parameters and ground response kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optics.geometry import SensorGeometry
from optics.masks import Mask, MaskParams
from optics.textures import builtin_texture

# slow: renders with Mitsuba (Dr.Jit AD)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", autouse=True)
def variant():
    from scenes.variant import set_variant

    return set_variant("llvm_ad_mono")


@pytest.fixture(scope="module")
def gabor_scene():
    from scenes.config import SceneConfig
    from scenes.scene import SensorScene

    params = MaskParams(xi0=5.0, sigma=1.2, alpha=0.8)
    tex = builtin_texture("grass", pixel_size_m=1e-3)
    return SensorScene(SensorGeometry(), Mask(params), tex, SceneConfig(mask_resolution=128))


def test_mask_gradients_match_central_differences(gabor_scene):
    from scenes.render import detector_passes, mask_parameter_gradients
    from scenes.scene import Pose

    sc = gabor_scene
    pose = Pose(0.01, -0.02, 0.2, 0.06)
    spp, passes = 1 << 16, 3
    res = mask_parameter_gradients(sc, pose, spp=spp, seed=4, passes=passes)
    p0 = sc.mask.to_params()
    steps = {"xi0": 0.005, "sigma": 0.01, "alpha": 0.01}
    try:
        for name, h in steps.items():
            e = []
            for s in (+1, -1):
                sc.set_mask(Mask(p0.replace(**{name: getattr(p0, name) + s * h})))
                e.append(np.array([detector_passes(sc, pose, k, spp, 4, passes) for k in range(4)]))
            fd_pass = (e[0] - e[1]) / (2 * h)  # (4, passes), same samples as the gradients
            fd = fd_pass.mean(1)
            fd_se = fd_pass.std(1, ddof=1) / math.sqrt(passes)
            ad, ad_se = res["grad"][name], res["grad_stderr"][name]
            tol = 2.0 * np.hypot(ad_se, fd_se)
            assert np.all(np.abs(ad - fd) < tol), (name, ad, fd, tol)
            if name != "xi0":  # large derivatives: also within 1 %
                assert np.all(np.abs(ad / fd - 1) < 0.01), (name, ad, fd)
    finally:
        sc.set_mask(Mask(p0))
    # sigma and alpha widen / brighten the transmitting lobes: both raise every signal
    assert np.all(res["grad"]["sigma"] > 0) and np.all(res["grad"]["alpha"] > 0)


def test_response_kernel_predicts_shifted_renders(gabor_scene):
    from scenes.render import measure, response_kernel
    from scenes.scene import Pose

    sc = gabor_scene
    alb = sc.texture.image.astype(np.float64)
    ps = sc.texture.pixel_size_m
    k = 2
    pose = Pose(0.0, 0.0, 0.0, 0.06)
    kernels = []
    for seed in range(3):
        K, meta = response_kernel(sc, pose, k, spp=1 << 18, seed=seed)
        # linear in albedo: the same samples give E = sum(K * albedo) exactly
        assert abs((K * alb).sum() / meta["irradiance"] - 1) < 1e-4
        kernels.append(K)
    assert meta["pixel_size_m"] == ps and meta["shape"] == alb.shape
    nh, nw = alb.shape
    assert meta["origin_xy_m"] == pytest.approx(((0.5 - nw / 2) * ps, (nh / 2 - 0.5) * ps))
    # shift the sensor by whole texels: +x moves columns, +y moves rows upwards
    for sx, sy in ((7, 0), (-3, 11)):
        shifted = np.roll(alb, (sy, -sx), axis=(0, 1))  # shifted[i, j] = alb[i - sy, j + sx]
        pred = np.array([(K * shifted).sum() for K in kernels])
        direct = measure(sc, Pose(sx * ps, sy * ps, 0.0, 0.06), spp=1 << 17, seed=9)
        se = math.hypot(pred.std(ddof=1) / math.sqrt(len(pred)), direct.stderr[k])
        assert abs(pred.mean() - direct.irradiance[k]) < 3 * se, (pred, direct.irradiance[k], se)
        assert abs(pred.mean() / direct.irradiance[k] - 1) < 0.01
    # the kernel lives where detector k looks: its centroid is near the common ground point
    kk = np.mean(kernels, 0)
    h, w = kk.shape
    xs = ((np.arange(w) + 0.5) - w / 2) * ps
    ys = (h / 2 - (np.arange(h) + 0.5)) * ps
    cx = (kk.sum(0) * xs).sum() / kk.sum()
    cy = (kk.sum(1) * ys).sum() / kk.sum()
    assert abs(cx) < 0.01 and abs(cy) < 0.01
