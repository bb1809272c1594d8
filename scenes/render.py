"""Dr.Jit estimators on a :class:`~scenes.scene.SensorScene`: detector irradiance, views,
response kernels, mask-parameter gradients and crosstalk.

Light transport. Every rig surface is black and the films neither scatter nor reflect, so
the ground is the only scattering surface; a light path is photodiode -> (film) -> ground
-> (film) -> LED or sky, plus the direct photodiode -> (film) -> LED or sky. The estimator
samples it exactly, one light sample per light at each ground point (next-event
estimation); ground-to-ground interreflection of an undulating terrain is left out (see
``docs/scenes.md``). On a planar ground with a black rig nothing else exists, so the
estimator is unbiased for the whole transport.

Detector k's signal is E_k = (1/A) int_A int L(q, w) D(theta) dw dq (W/m^2), with q over the
photodiode's active area A, theta the angle of incidence from the photodiode's normal (-z
of the sensor) and D = cos^n theta (n = 1: irradiance). Directions are drawn from a mixture
of (a) points on a film, distributed like the film's initial transmittance image: the
neighbours' films (crosstalk) with the fractions of :func:`crosstalk_sampling`, the rest of
``SceneConfig.film_sampling`` on the detector's own film, and (b) the cos^n lobe over the
whole lower hemisphere; one-sample multiple importance sampling (balance heuristic) weighs
them, so every direction is covered.

Monte Carlo error: each detector's samples are summed in blocks (of <= 8192 samples, in
float32) and the block means combined in float64; the standard error is the spread of the
block means over sqrt(number of blocks).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from common.io import derive_seed
from optics.geometry import DETECTOR_NAMES

from .scene import Pose, SensorScene, led_frame

SAMPLES_PER_PASS = 1 << 18  # lanes in one kernel launch (all detectors together)
N_BLOCKS = 32  # blocks per detector and pass for the standard error
EPS_OFFSET = 1e-6  # m, ray origin offset from the ground


def _rng(n: int, seed: int):
    """PCG32 streams for n lanes, decorrelated by hashing (seed, lane) with TEA.

    The seed enters as an opaque value, so a new seed does not recompile the kernel.
    """
    import drjit as dr
    import mitsuba as mi

    idx = dr.arange(mi.UInt32, n)
    lo = dr.opaque(mi.UInt32, seed & 0xFFFFFFFF)
    hi = dr.opaque(mi.UInt32, (seed >> 32) & 0xFFFFFFFF)
    v0, v1 = mi.sample_tea_32(lo, idx, 8)
    w0, w1 = mi.sample_tea_32(hi ^ v0, v1, 8)
    rng = mi.PCG32()
    rng.seed((mi.UInt64(v0) << 32) | mi.UInt64(v1), (mi.UInt64(w0) << 32) | mi.UInt64(w1))
    return rng


# ---------------------------------------------------------------- Dr.Jit helpers
class Frame:
    """Opaque sensor->world rigid transform (rotation R, translation t)."""

    def __init__(self, rot: np.ndarray, t: np.ndarray):
        import drjit as dr
        import mitsuba as mi

        self.r = [[dr.opaque(mi.Float, float(rot[i, j])) for j in range(3)] for i in range(3)]
        self.t = [dr.opaque(mi.Float, float(t[i])) for i in range(3)]

    def to_world_v(self, v):
        import mitsuba as mi

        r = self.r
        return mi.Vector3f(
            r[0][0] * v.x + r[0][1] * v.y + r[0][2] * v.z,
            r[1][0] * v.x + r[1][1] * v.y + r[1][2] * v.z,
            r[2][0] * v.x + r[2][1] * v.y + r[2][2] * v.z,
        )

    def to_world_p(self, p):
        import mitsuba as mi

        v = self.to_world_v(p)
        return mi.Point3f(v.x + self.t[0], v.y + self.t[1], v.z + self.t[2])

    def to_sensor_v(self, v):
        import mitsuba as mi

        r = self.r
        return mi.Vector3f(
            r[0][0] * v.x + r[1][0] * v.y + r[2][0] * v.z,
            r[0][1] * v.x + r[1][1] * v.y + r[2][1] * v.z,
            r[0][2] * v.x + r[1][2] * v.y + r[2][2] * v.z,
        )

    def to_sensor_p(self, p):
        import mitsuba as mi

        d = mi.Vector3f(p.x - self.t[0], p.y - self.t[1], p.z - self.t[2])
        return mi.Point3f(self.to_sensor_v(d))


class Tracer:
    """Radiance along rays of the sensor frame (one scene, one pose)."""

    def __init__(self, scene: SensorScene, frame: Frame):
        import drjit as dr
        import mitsuba as mi

        self.s = scene
        self.frame = frame
        g = scene.geometry
        self.f = g.mask_distance_m
        self.w = g.mask_side_m
        self.pxy = g.photodiode_xy_m
        self.n = scene.mask_resolution
        cfg = scene.config
        self.cfg = cfg
        self.film = scene.film_texels
        self.albedo = scene.albedo_texels
        self.tex_h, self.tex_w = scene.texture_shape
        self.ps = float(scene.texture.pixel_size_m)
        self.sky_on = cfg.daylight.on and cfg.daylight.irradiance_w_m2 > 0
        self.led_on = scene.led_scene is not None and cfg.led.power_w > 0
        self.amb = float(cfg.ambient_irradiance_w_m2)
        self.dr, self.mi = dr, mi

    # -------------------------------------------------------------- films
    def film_crossing(self, o, d, active):
        """(t, film id in 0..3 or 4 for none, transmittance) where the ray crosses z = -f."""
        dr, mi = self.dr, self.mi
        tz = (-self.f - o.z) / d.z
        ok = active & (tz > 0) & dr.isfinite(tz)
        x = o.x + tz * d.x
        y = o.y + tz * d.y
        fid = mi.UInt32(4)
        lx = mi.Float(0.0)
        ly = mi.Float(0.0)
        hw = 0.5 * self.w
        for k in range(4):
            px, py = float(self.pxy[k, 0]), float(self.pxy[k, 1])
            inside = ok & (dr.abs(x - px) <= hw) & (dr.abs(y - py) <= hw)
            fid = dr.select(inside, k, fid)
            lx = dr.select(inside, x - px, lx)
            ly = dr.select(inside, y - py, ly)
        n = self.n
        col = mi.Int32(dr.clip(dr.floor((lx + hw) / self.w * n), 0, n - 1))
        row = mi.Int32(dr.clip(dr.floor((hw - ly) / self.w * n), 0, n - 1))
        on_film = fid < 4
        idx = mi.UInt32(dr.select(on_film, mi.Int32(fid) * (n * n) + row * n + col, 0))
        t_val = dr.gather(mi.Float, self.film, idx, on_film)
        trans = dr.select(on_film, t_val, 1.0)
        return dr.select(ok, tz, dr.inf), fid, trans

    # ------------------------------------------------------------- albedo
    def albedo_at(self, x, y, active):
        dr, mi = self.dr, self.mi
        ok = active & dr.isfinite(x) & dr.isfinite(y)
        x = dr.select(ok, x, 0.0)
        y = dr.select(ok, y, 0.0)
        w, h, ps = self.tex_w, self.tex_h, self.ps
        cf = x / ps + (w / 2 - 0.5)
        rf = (h / 2 - 0.5) - y / ps
        c0f, r0f = dr.floor(cf), dr.floor(rf)
        fc, fr = cf - c0f, rf - r0f
        # wrap (the texture repeats); keep the integer arithmetic exact
        c0 = mi.Int32(c0f - dr.floor(c0f / w) * w)
        r0 = mi.Int32(r0f - dr.floor(r0f / h) * h)
        c0 = dr.select(c0 >= w, c0 - w, dr.select(c0 < 0, c0 + w, c0))
        r0 = dr.select(r0 >= h, r0 - h, dr.select(r0 < 0, r0 + h, r0))
        c1 = dr.select(c0 + 1 >= w, 0, c0 + 1)
        r1 = dr.select(r0 + 1 >= h, 0, r0 + 1)

        def g(r, c):
            return dr.gather(mi.Float, self.albedo, mi.UInt32(r * w + c), ok)

        top = (1 - fc) * g(r0, c0) + fc * g(r0, c1)
        bot = (1 - fc) * g(r1, c0) + fc * g(r1, c1)
        return (1 - fr) * top + fr * bot

    # ---------------------------------------------------------- visibility
    def rig_transmission(self, p_w, d_w, maxt, active):
        """Transmittance through the rig of the world ray p_w + t d_w, t < maxt."""
        dr, mi = self.dr, self.mi
        o_s = self.frame.to_sensor_p(p_w)
        d_s = self.frame.to_sensor_v(d_w)
        ray = mi.Ray3f(mi.Ray3f(o_s, d_s), mi.Float(maxt))
        blocked = self.s.rig_scene.ray_test(ray, active)
        tz, fid, trans = self.film_crossing(o_s, d_s, active)
        trans = dr.select((fid < 4) & (tz < maxt), trans, 1.0)
        return dr.select(blocked, 0.0, trans)

    def terrain_visible(self, p_w, d_w, maxt, active):
        if self.s.ground_scene is None:
            return self.mi.Bool(True)
        ray = self.mi.Ray3f(self.mi.Ray3f(p_w, d_w), self.mi.Float(maxt))
        return ~self.s.ground_scene.ray_test(ray, active)

    def sky_radiance(self, d_w):
        dr = self.dr
        dl = self.cfg.daylight
        lz = dl.zenith_radiance
        if dl.model == "uniform":
            val = lz
        else:
            val = lz * (1.0 + 2.0 * dr.maximum(d_w.z, 0.0)) / 3.0
        return dr.select(d_w.z > 0, val, 0.0)

    # ------------------------------------------------------- ground shading
    def ground_irradiance(self, p_w, n_w, rng, active):
        """Irradiance (W/m^2) at ground point p_w (normal n_w): ambient + sky + LED."""
        dr, mi = self.dr, self.mi
        e = mi.Float(self.amb)
        p_off = p_w + n_w * EPS_OFFSET
        if self.sky_on:
            u1, u2 = rng.next_float32(), rng.next_float32()
            local = mi.warp.square_to_cosine_hemisphere(mi.Point2f(u1, u2))
            frame = mi.Frame3f(n_w)
            d = frame.to_world(local)
            vis = self.terrain_visible(p_off, d, dr.inf, active)
            tr = self.rig_transmission(p_off, d, dr.inf, active & vis)
            e += dr.select(vis, math.pi * self.sky_radiance(d) * tr, 0.0)
        if self.led_on:
            e += self.led_irradiance(p_off, n_w, rng, active)
        return e

    def led_point(self, u1, u2):
        """The point of the LED's square face (sensor frame) for uniform (u1, u2)."""
        c, _nl, e1, e2 = led_frame(self.cfg)
        a, b = 2 * u1 - 1, 2 * u2 - 1
        return self.mi.Point3f(*[c[i] + a * e1[i] + b * e2[i] for i in range(3)])

    def led_irradiance(self, p_off, n_w, rng, active):
        """One area sample of the LED's irradiance at the (offset) ground point p_off with
        normal n_w: L A cos(theta_p) cos(theta_l) / r^2, with terrain and rig occlusion."""
        dr, mi = self.dr, self.mi
        _c, nl, _e1, _e2 = led_frame(self.cfg)
        u1, u2 = rng.next_float32(), rng.next_float32()
        y_w = self.frame.to_world_p(self.led_point(u1, u2))
        nl_w = self.frame.to_world_v(mi.Vector3f(*[float(v) for v in nl]))
        dv = y_w - p_off
        r2 = dr.squared_norm(dv)
        r = dr.sqrt(r2)
        dn = dv / r
        cos_p = dr.maximum(dr.dot(n_w, dn), 0.0)
        cos_l = dr.maximum(-dr.dot(nl_w, dn), 0.0)
        g = self.cfg.led.radiance * self.cfg.led.size_m**2 * cos_p * cos_l / r2
        act = active & (g > 0)
        maxt = r * (1 - 1e-5)
        vis = self.terrain_visible(p_off, dn, maxt, act)
        tr = self.rig_transmission(p_off, dn, maxt, act & vis)
        return dr.select(act & vis, g * tr, 0.0)

    # ---------------------------------------------------------- primary rays
    def direct_led(self, q_s, rng, active, resp_exponent: float):
        """One-sample estimate of the LED light reaching q_s directly, weighted by cos^n.

        int_LED L cos(theta_l) cos^n(theta_i) / r^2 dA, through the films and the rig.
        Returns (value, film id crossed).
        """
        dr, mi = self.dr, self.mi
        _c, nl, _e1, _e2 = led_frame(self.cfg)
        u1, u2 = rng.next_float32(), rng.next_float32()
        y = self.led_point(u1, u2)
        dv = y - q_s
        r2 = dr.squared_norm(dv)
        r = dr.sqrt(r2)
        dn = dv / r
        cos_i = dr.maximum(-dn.z, 0.0)
        cos_l = dr.maximum(-(dn.x * nl[0] + dn.y * nl[1] + dn.z * nl[2]), 0.0)
        resp = dr.power(cos_i, resp_exponent) if resp_exponent != 1.0 else cos_i
        g = self.cfg.led.radiance * self.cfg.led.size_m**2 * cos_l * resp / r2
        act = active & (g > 0)
        maxt = r * (1 - 1e-5)
        blocked = self.s.rig_scene.ray_test(mi.Ray3f(mi.Ray3f(q_s, dn), maxt), act)
        tz, fid, trans = self.film_crossing(q_s, dn, act)
        through = (fid < 4) & (tz < maxt)
        trans = dr.select(through, trans, 1.0)
        o_w = self.frame.to_world_p(q_s)
        d_w = self.frame.to_world_v(dn)
        y_w = self.frame.to_world_p(y)
        vis = act & ~blocked & (y_w.z > 0)
        if self.s.ground_scene is not None:
            vis &= ~self.s.ground_scene.ray_test(mi.Ray3f(mi.Ray3f(o_w, d_w), maxt), vis)
        val = dr.select(vis, g * trans, 0.0)
        return val, dr.select(through, fid, 4)

    def radiance(self, q_s, d_s, rng, active, led_visible: bool = True):
        """(radiance W m^-2 sr^-1 arriving at q_s from direction -d_s, film id crossed).

        ``led_visible=False`` makes the LED's face black (its direct light is then sampled
        separately with :meth:`direct_led`)."""
        dr, mi = self.dr, self.mi
        t_film, fid, trans = self.film_crossing(q_s, d_s, active)
        ray_s = mi.Ray3f(q_s, d_s)
        si_rig = self.s.rig_scene.ray_intersect_preliminary(ray_s, active=active)
        t_rig = dr.select(si_rig.is_valid(), si_rig.t, dr.inf)
        t_led = mi.Float(dr.inf)
        if self.led_on:
            si_led = self.s.led_scene.ray_intersect_preliminary(ray_s, active=active)
            _c, nl, _e1, _e2 = led_frame(self.cfg)
            facing = (d_s.x * nl[0] + d_s.y * nl[1] + d_s.z * nl[2]) < 0
            t_led = dr.select(si_led.is_valid(), si_led.t, dr.inf)
            led_val = dr.select(facing & led_visible, self.cfg.led.radiance, 0.0)
        o_w = self.frame.to_world_p(q_s)
        d_w = self.frame.to_world_v(d_s)
        # ground: plane z = 0, or the height-field mesh where it exists
        t_plane = -o_w.z / d_w.z
        t_plane = dr.select((d_w.z < 0) & (t_plane > 0), t_plane, dr.inf)
        n_w = mi.Vector3f(0.0, 0.0, 1.0)
        t_g = t_plane
        if self.s.ground_scene is not None:
            si_g = self.s.ground_scene.ray_intersect(mi.Ray3f(o_w, d_w), active=active)
            hit = si_g.is_valid()
            t_g = dr.select(hit, si_g.t, t_plane)
            n_w = dr.select(hit, si_g.sh_frame.n, n_w)
            n_w = dr.select(dr.dot(n_w, d_w) > 0, -n_w, n_w)
        t_near = dr.minimum(dr.minimum(t_rig, t_led), t_g)
        hit_led = active & dr.isfinite(t_led) & (t_led <= t_near)
        hit_ground = active & dr.isfinite(t_g) & (t_g <= t_near) & ~hit_led
        escaped = active & ~dr.isfinite(t_near)
        p_w = o_w + d_w * t_g
        e_in = self.ground_irradiance(p_w, n_w, rng, hit_ground)
        lum = dr.select(hit_ground, self.albedo_at(p_w.x, p_w.y, hit_ground) * e_in / math.pi, 0.0)
        if self.led_on:
            lum = dr.select(hit_led, led_val, lum)
        if self.sky_on:
            lum = dr.select(escaped, self.sky_radiance(d_w), lum)
        through = t_film < t_near
        lum = lum * dr.select(through, trans, 1.0)
        fid = dr.select(through, fid, 4)
        return lum, fid


# -------------------------------------------------------------- the estimator
CROSSTALK_SAMPLING = 0.05
"""Fraction of a detector's samples aimed at each neighbour's film (no baffles)."""
CROSSTALK_SAMPLING_SKY = 0.12
"""In daylight: the neighbours' films see the sunlit ground outside the shield (65 % of the
differential variance at 0.05; 0.1-0.15 halves it, measured at 65 536 paths)."""
CROSSTALK_SAMPLING_LED = 0.12
"""Under the LED, towards the neighbours' films on the LED's side of a detector: their rays
land on the ground next to the LED, the brightest and rarest paths (the cos detectors'
crosstalk through the sin films: at 0.75 h_nom the stock estimator without it had a 3 %
standard error on those detectors at 2^20 samples, and its response kernels came out 8 %
low, which biased the kernel fit's crosstalk weight to 0.94)."""
ESTIMATOR_VERSION = 2
"""Bumped whenever an estimator's sampling changes (render caches key on it): 2 = the
neighbours' films sampled by :func:`crosstalk_sampling` in the stock estimator too."""


def crosstalk_sampling(scene: SensorScene) -> np.ndarray:
    """(4, 4) P[k, j]: the fraction of detector k's samples aimed at neighbour film j (zero
    diagonal), for both estimators: none with baffles (they block those rays),
    ``CROSSTALK_SAMPLING_SKY`` in daylight, under the LED alone ``CROSSTALK_SAMPLING_LED``
    towards films within 60 deg of the LED's direction from k (the cos detectors' sin films),
    else ``CROSSTALK_SAMPLING``."""
    cfg = scene.config
    hs = cfg.housing
    if hs.baffles:
        return np.zeros((4, 4))
    sky = cfg.daylight.on and cfg.daylight.irradiance_w_m2 > 0
    prob = np.full((4, 4), CROSSTALK_SAMPLING_SKY if sky else CROSSTALK_SAMPLING)
    if cfg.led.on and not sky:
        q, film = scene.geometry.photodiode_xy_m, scene.geometry.mask_centre_xy_m
        led_xy = np.asarray(cfg.led.position_m[:2], dtype=np.float64)
        for k in range(4):
            for j in range(4):
                # film j lies towards the LED from detector k (within 60 deg of it)
                a, b = film[j] - q[k], led_xy - q[k]
                if j != k and np.dot(a, b) > 0.5 * np.linalg.norm(a) * np.linalg.norm(b):
                    prob[k, j] = CROSSTALK_SAMPLING_LED
    np.fill_diagonal(prob, 0.0)
    return prob


def cdf_segment(tr: Tracer, cdf, base, u, m: int):
    """First index i in [0, m) with cdf[base + i] > u: the segment of a piecewise-constant
    CDF (m ascending values from ``base``, the last 1) that u falls in, by a branch-free
    binary search of ceil(log2 m) gathers per lane."""
    dr, mi = tr.dr, tr.mi
    lo = mi.UInt32(0)
    size = m
    while size > 1:
        half = size // 2
        mid = lo + half
        v = dr.gather(mi.Float, cdf, base + mid - 1)
        lo = dr.select(v <= u, mid, lo)
        size -= half
    return lo


def _sample_film(tr: Tracer, k, rng):
    """Points on film k, distributed like its importance map; area pdf."""
    dr, mi = tr.dr, tr.mi
    s = tr.s
    m = s.importance_cells
    u_r, u_c = rng.next_float32(), rng.next_float32()
    row = cdf_segment(tr, s.importance_row_cdf, k * m, u_r, m)
    col = cdf_segment(tr, s.importance_col_cdf, (k * m + row) * m, u_c, m)
    pmf = dr.gather(mi.Float, s.importance_cell_pmf, (k * m + row) * m + col)
    cell = tr.w / m
    jx, jy = rng.next_float32(), rng.next_float32()
    px = dr.gather(mi.Float, mi.Float(tr.pxy[:, 0].astype(np.float32)), k)
    py = dr.gather(mi.Float, mi.Float(tr.pxy[:, 1].astype(np.float32)), k)
    x = px - 0.5 * tr.w + (mi.Float(col) + jx) * cell
    y = py + 0.5 * tr.w - (mi.Float(row) + jy) * cell
    return x, y, pmf / (cell * cell)


def _film_pdf(tr: Tracer, k, q, d):
    """Solid-angle pdf of direction d from q under the strategy of film k's map."""
    dr, mi = tr.dr, tr.mi
    s = tr.s
    m = s.importance_cells
    tz = (-tr.f - q.z) / d.z
    x, y = q.x + tz * d.x, q.y + tz * d.y
    px = dr.gather(mi.Float, mi.Float(tr.pxy[:, 0].astype(np.float32)), k)
    py = dr.gather(mi.Float, mi.Float(tr.pxy[:, 1].astype(np.float32)), k)
    lx, ly = x - px, y - py
    hw = 0.5 * tr.w
    inside = (tz > 0) & (dr.abs(lx) < hw) & (dr.abs(ly) < hw)
    col = mi.UInt32(dr.clip(dr.floor((lx + hw) / tr.w * m), 0, m - 1))
    row = mi.UInt32(dr.clip(dr.floor((hw - ly) / tr.w * m), 0, m - 1))
    pmf = dr.gather(mi.Float, s.importance_cell_pmf, (k * m + row) * m + col, inside)
    cell = tr.w / m
    dist2 = tz * tz * dr.squared_norm(d)
    cos_m = dr.abs(d.z) / dr.norm(d)
    return dr.select(inside, pmf / (cell * cell) * dist2 / cos_m, 0.0)


def _detector_values(scene: SensorScene, frame: Frame, det, n_lanes: int, seed: int):
    """Per-sample estimates of E_k (W/m^2) for lanes of detectors ``det``; film id crossed."""
    import drjit as dr
    import mitsuba as mi

    tr = Tracer(scene, frame)
    cfg = scene.config
    nexp = float(cfg.angular_exponent)
    rng = _rng(n_lanes, seed)
    a = scene.geometry.photodiode_side_m
    px = dr.gather(mi.Float, mi.Float(tr.pxy[:, 0].astype(np.float32)), det)
    py = dr.gather(mi.Float, mi.Float(tr.pxy[:, 1].astype(np.float32)), det)
    q = mi.Point3f(px + (rng.next_float32() - 0.5) * a, py + (rng.next_float32() - 0.5) * a, 0.0)
    p_a = float(cfg.film_sampling)
    # strategy (a): a film, j = det ^ i with probability rel[det, i] (i = 0: its own film,
    # 1: the y neighbour, 2: the x neighbour, 3: the diagonal one); the rest is the lobe
    px_ = crosstalk_sampling(scene)
    ks = np.arange(4)[:, None]
    rel = px_[ks, ks ^ np.arange(4)]
    rel[:, 0] = p_a - rel[:, 1:].sum(1)
    if p_a > 0 and np.any(rel[:, 0] <= 0):
        raise ValueError(
            f"SceneConfig.film_sampling = {p_a} leaves nothing for the own film after the "
            f"neighbours' {rel[:, 1:].sum(1).max():.2f}"
        )
    relf = mi.Float(rel.astype(np.float32).ravel())
    cum = np.cumsum(rel, 1).astype(np.float32)
    u_pick = rng.next_float32()
    pick_a = u_pick < p_a
    c0 = dr.gather(mi.Float, mi.Float(cum[:, 0]), det)
    c1 = dr.gather(mi.Float, mi.Float(cum[:, 1]), det)
    c2 = dr.gather(mi.Float, mi.Float(cum[:, 2]), det)
    one, two, three = mi.UInt32(1), mi.UInt32(2), mi.UInt32(3)
    rel_i = dr.select(
        u_pick < c0, mi.UInt32(0), dr.select(u_pick < c1, one, dr.select(u_pick < c2, two, three))
    )
    fx, fy, _ = _sample_film(tr, det ^ rel_i, rng)
    da = dr.normalize(mi.Vector3f(fx - q.x, fy - q.y, -tr.f))
    # strategy (b): cos^n lobe about -z
    u1, u2 = rng.next_float32(), rng.next_float32()
    cos_t = dr.power(u1, 1.0 / (nexp + 1.0))
    sin_t = dr.safe_sqrt(1 - cos_t * cos_t)
    phi = 2 * math.pi * u2
    db = mi.Vector3f(sin_t * dr.cos(phi), sin_t * dr.sin(phi), -cos_t)
    d = dr.select(pick_a, da, db)
    cos_i = dr.maximum(-d.z, 0.0)
    resp = dr.power(cos_i, nexp) if nexp != 1.0 else cos_i
    pdf_b = (nexp + 1.0) / (2 * math.pi) * resp
    pdf_a = mi.Float(0.0)
    if p_a > 0:
        for i in range(4):
            if np.any(rel[:, i] > 0):
                w_i = dr.gather(mi.Float, relf, det * 4 + i)
                pdf_a += w_i * _film_pdf(tr, det ^ i, q, d)
    pdf = pdf_a + (1 - p_a) * pdf_b
    active = (pdf > 0) & (cos_i > 0)
    lum, fid = tr.radiance(q, d, rng, active, led_visible=False)
    val = dr.select(active, lum * resp / pdf, 0.0)
    parts = [(val, fid)]
    if tr.led_on:
        parts.append(tr.direct_led(q, rng, mi.Bool(True), nexp))
    total = val
    for v, _ in parts[1:]:
        total = total + v
    return total, parts


@dataclass
class Measurement:
    """A four-detector measurement at one pose.

    Attributes:
        irradiance: (4,) W/m^2, detector order cos+, cos-, sin+, sin-.
        stderr: (4,) its Monte Carlo standard error, W/m^2.
        by_film: (4, 5) the part of each detector's irradiance that came through film
            j = 0..3 (detector order) or, in column 4, through no film (open space), W/m^2.
        spp: samples per detector; seconds: wall time of the measurement.
    """

    irradiance: np.ndarray
    stderr: np.ndarray
    by_film: np.ndarray
    spp: int
    seconds: float

    @property
    def crosstalk(self) -> np.ndarray:
        """(4,) fraction of each detector's irradiance that did not come through its own film."""
        own = self.by_film[np.arange(4), np.arange(4)]
        tot = self.by_film.sum(1)
        return np.where(tot > 0, 1.0 - own / np.where(tot > 0, tot, 1.0), 0.0)


def _plan(spp: int) -> tuple[int, int]:
    """(samples per detector per pass, passes) for ``spp`` samples per detector."""
    if spp < N_BLOCKS:
        raise ValueError(f"spp must be at least {N_BLOCKS}, got {spp!r}")
    per = SAMPLES_PER_PASS // 4
    if spp <= per:
        per = max(N_BLOCKS, (spp // N_BLOCKS) * N_BLOCKS)
        return per, 1
    passes = math.ceil(spp / per)
    return per, passes


def measure(scene: SensorScene, pose: Pose, spp: int = 65536, seed: int = 0) -> Measurement:
    """Irradiance (W/m^2) at the four photodiodes for one pose, with its standard error.

    ``spp`` samples per detector (rounded to a multiple of 32 and split into passes of at
    most 65536); the same ``seed`` gives the same samples (independent of the pose).
    """
    import drjit as dr
    import mitsuba as mi

    t0 = time.perf_counter()
    per, passes = _plan(spp)
    frame = Frame(*scene.pose_transform(pose))
    blocks, by_film = [], np.zeros((4, 5))
    n = 4 * per
    for p in range(passes):
        det = dr.arange(mi.UInt32, n) // per
        val, parts = _detector_values(
            scene, frame, det, n, derive_seed("measure", seed, p, bits=64)
        )
        bs = dr.block_sum(val, per // N_BLOCKS)
        cls = []
        for j in range(5):
            cj = mi.Float(0.0)
            for v, fid in parts:
                cj = cj + dr.select(fid == j, v, 0.0)
            cls.append(dr.block_sum(cj, per))
        dr.eval(bs, cls)
        blocks.append(np.asarray(bs, dtype=np.float64).reshape(4, N_BLOCKS) / (per // N_BLOCKS))
        by_film += np.stack([np.asarray(c, dtype=np.float64) for c in cls], 1) / per
    b = np.concatenate(blocks, 1)
    mean = b.mean(1)
    se = b.std(1, ddof=1) / math.sqrt(b.shape[1])
    return Measurement(mean, se, by_film / passes, per * passes, time.perf_counter() - t0)


# ------------------------------------------------------------------ time series
@dataclass
class TimeSeries:
    """Rendered signals along a trajectory (arrays in detector order)."""

    t_s: np.ndarray
    irradiance: np.ndarray  # (N, 4) W/m^2
    stderr: np.ndarray  # (N, 4) W/m^2
    crosstalk: np.ndarray  # (4,) mean fraction not through the own film
    seconds_per_step: float
    spp: int


def render_trajectory(
    scene: SensorScene,
    trajectory,
    spp: int = 16384,
    seed: int = 0,
    rate_hz: float | None = 1000.0,
    progress=None,
) -> TimeSeries:
    """Irradiance time series along a trajectory (resampled to ``rate_hz``; None keeps it).

    Step i uses seed (seed, i): independent noise per step, reproducible per run.
    """
    traj = trajectory.resample(rate_hz) if rate_hz else trajectory
    n = len(traj)
    irr = np.zeros((n, 4))
    se = np.zeros((n, 4))
    xt = np.zeros((n, 4))
    t0 = time.perf_counter()
    for i in range(n):
        pose = Pose(traj.x_m[i], traj.y_m[i], traj.yaw_rad[i], traj.h_m[i])
        m = measure(scene, pose, spp, seed=derive_seed("traj", seed, i, bits=64) % (1 << 62))
        irr[i], se[i], xt[i] = m.irradiance, m.stderr, m.crosstalk
        if progress is not None:
            progress(i + 1, n)
    dt = (time.perf_counter() - t0) / n
    return TimeSeries(traj.t_s.copy(), irr, se, xt.mean(0), dt, _plan(spp)[0] * _plan(spp)[1])


# ------------------------------------------------------------------------ views
def render_views(
    scene: SensorScene, pose: Pose, resolution: int = 128, spp: int = 4, seed: int = 0
) -> np.ndarray:
    """(4, R, R) radiance (W m^-2 sr^-1) each photodiode's centre sees through its film.

    A perspective camera at the photodiode's centre whose image plane is its film: pixel
    (i, j) looks through the film point at mask-local x = -W/2 + (j + 1/2) W/R,
    y = W/2 - (i + 1/2) W/R (row 0 at +y, column 0 at -x, as the mask image), so the field of
    view is the mask's. Values include the film's transmittance.
    """
    import drjit as dr
    import mitsuba as mi

    frame = Frame(*scene.pose_transform(pose))
    tr = Tracer(scene, frame)
    r = int(resolution)
    n = 4 * r * r * spp
    idx = dr.arange(mi.UInt32, n)
    pix = idx // spp
    det = pix // (r * r)
    ij = pix % (r * r)
    i, j = ij // r, ij % r
    rng = _rng(n, derive_seed("views", seed, bits=64))
    w = tr.w
    px = dr.gather(mi.Float, mi.Float(tr.pxy[:, 0].astype(np.float32)), det)
    py = dr.gather(mi.Float, mi.Float(tr.pxy[:, 1].astype(np.float32)), det)
    mx = -0.5 * w + (mi.Float(j) + rng.next_float32()) * (w / r)
    my = 0.5 * w - (mi.Float(i) + rng.next_float32()) * (w / r)
    q = mi.Point3f(px, py, 0.0)
    d = dr.normalize(mi.Vector3f(mx, my, -tr.f))
    lum, _ = tr.radiance(q, d, rng, mi.Bool(True))
    img = dr.block_sum(lum, spp) / spp
    dr.eval(img)
    return np.asarray(img, dtype=np.float64).reshape(4, r, r)


# ------------------------------------------------------- gradients and kernels
def _backward_pass(scene, frame, k: int, per: int, seed: int, want_film: bool, want_albedo: bool):
    import drjit as dr
    import mitsuba as mi

    film = mi.Float(scene.film_texels)
    alb = mi.Float(scene.albedo_texels)
    if want_film:
        dr.enable_grad(film)
    if want_albedo:
        dr.enable_grad(alb)
    saved = scene.film_texels, scene.albedo_texels
    scene.film_texels, scene.albedo_texels = film, alb
    try:
        det = dr.full(mi.UInt32, k, per)
        val, _ = _detector_values(scene, frame, det, per, seed)
        e64 = dr.sum(mi.Float64(dr.detach(val))) / per  # primal accumulated in float64
        if want_film or want_albedo:
            dr.backward(dr.sum(val) / per)
        g_film = dr.grad(film) if want_film else None
        g_alb = dr.grad(alb) if want_albedo else None
        dr.eval(e64, g_film, g_alb)
        out = (
            float(e64[0]),
            None if g_film is None else np.asarray(g_film, dtype=np.float64),
            None if g_alb is None else np.asarray(g_alb, dtype=np.float64),
        )
    finally:
        scene.film_texels, scene.albedo_texels = saved
    return out


def response_kernel(
    scene: SensorScene, pose: Pose, detector: int, spp: int = 1 << 20, seed: int = 0
) -> tuple[np.ndarray, dict]:
    """Detector ``detector``'s response kernel K = dE/d(albedo) over the ground texels.

    Returns (K (H, W) float64 in W/m^2 per unit albedo on the ground texture's pixel grid,
    metadata: ``pixel_size_m``, ``shape``, ``origin_xy_m`` (world centre of texel [0, 0]),
    ``period_m``, ``orientation``, ``detector``, ``detector_name``, ``pose``, ``spp``,
    ``irradiance`` (the same pass's E)). Signals are linear in the albedo, so
    sum(K * albedo') predicts the irradiance for any albedo' (and, shifting albedo', for any
    translation by whole texels). One reverse-mode pass per ``SAMPLES_PER_PASS`` samples.
    """
    import drjit as dr

    if detector not in range(4):
        raise ValueError(f"detector must be 0..3, got {detector!r}")
    frame = Frame(*scene.pose_transform(pose))
    per = min(SAMPLES_PER_PASS, max(1024, spp))
    passes = max(1, math.ceil(spp / per))
    acc = np.zeros(scene.texture_shape[0] * scene.texture_shape[1])
    e_sum = 0.0
    for p in range(passes):
        e, _, g = _backward_pass(
            scene, frame, detector, per, derive_seed("kernel", seed, p, bits=64), False, True
        )
        acc += g
        e_sum += e
    dr.flush_malloc_cache()
    meta = dict(scene.texel_grid())
    meta.update(
        detector=int(detector),
        detector_name=DETECTOR_NAMES[detector],
        pose=(pose.x_m, pose.y_m, pose.yaw_rad, pose.h_m),
        spp=per * passes,
        irradiance=e_sum / passes,
    )
    return (acc / passes).reshape(scene.texture_shape), meta


def detector_passes(
    scene: SensorScene,
    pose: Pose,
    detector: int,
    spp: int = 1 << 18,
    seed: int = 0,
    passes: int = 1,
) -> np.ndarray:
    """(passes,) irradiance of one detector, W/m^2, with exactly the samples that
    :func:`film_gradient` and :func:`mask_parameter_gradients` use for the same arguments
    (for finite differences with the same seed)."""
    frame = Frame(*scene.pose_transform(pose))
    out = []
    for p in range(passes):
        e, _, _ = _backward_pass(
            scene, frame, detector, spp, derive_seed("grad", seed, p, bits=64), False, False
        )
        out.append(e)
    return np.array(out)


def film_gradient(
    scene: SensorScene,
    pose: Pose,
    detector: int,
    spp: int = 1 << 18,
    seed: int = 0,
    passes: int = 1,
) -> tuple[float, np.ndarray, np.ndarray]:
    """(E, dE/dT (4, n, n), per-pass dE/dT (passes, 4, n, n)) for one detector.

    dE/dT is the derivative of detector ``detector``'s irradiance (W/m^2) with respect to
    the film transmittance pixels (all four films, image orientation), by reverse mode.
    """
    frame = Frame(*scene.pose_transform(pose))
    n = scene.mask_resolution
    grads, es = [], []
    for p in range(passes):
        e, g, _ = _backward_pass(
            scene, frame, detector, spp, derive_seed("grad", seed, p, bits=64), True, False
        )
        grads.append(g.reshape(4, n, n))
        es.append(e)
    g = np.stack(grads)
    return float(np.mean(es)), g.mean(0), g


def mask_parameter_gradients(
    scene: SensorScene, pose: Pose, spp: int = 1 << 18, seed: int = 0, passes: int = 4
) -> dict:
    """d(irradiance)/d(xi0, sigma, alpha) of each detector through the film texture.

    Reverse mode in Dr.Jit gives dE_k/dT over the film pixels; the vector-Jacobian product
    through the optics Mask's own torch image (``Mask.image``) gives dE_k/d(raw parameter),
    divided by d(parameter)/d(raw) for the parameter itself. Returns ``irradiance`` (4,),
    ``grad`` {name: (4,)}, ``grad_stderr`` {name: (4,)} (spread of the passes) in W/m^2 per
    unit of the parameter (xi0 in cycles per mask width, sigma in units of u).
    """
    import copy

    import torch

    if scene.mask is None:
        raise ValueError("mask-parameter gradients need a scene built from an optics Mask")
    mask = copy.deepcopy(scene.mask)
    names = ("xi0", "sigma", "alpha")
    raws = [mask.raw_xi0, mask.raw_sigma, mask.raw_alpha]
    for r in raws:
        r.requires_grad_(True)
    img = scene.film_image(mask)  # (4, n, n), differentiable
    dp_draw = []
    for name, r in zip(names, raws):
        (d,) = torch.autograd.grad(getattr(mask, name), r)
        dp_draw.append(float(d))
    e = np.zeros(4)
    g = {k: np.zeros(4) for k in names}
    se = {k: np.zeros(4) for k in names}
    for k in range(4):
        ek, _, per_pass = film_gradient(scene, pose, k, spp, seed, passes)
        e[k] = ek
        vals = np.zeros((passes, 3))
        for p in range(passes):
            go = torch.as_tensor(per_pass[p], dtype=img.dtype)
            gr = torch.autograd.grad(
                img, raws, grad_outputs=go, retain_graph=True, allow_unused=True
            )
            vals[p] = [0.0 if v is None else float(v) / dd for v, dd in zip(gr, dp_draw)]
        for i, name in enumerate(names):
            g[name][k] = vals[:, i].mean()
            se[name][k] = vals[:, i].std(ddof=1) / math.sqrt(passes) if passes > 1 else float("nan")
    return {"irradiance": e, "grad": g, "grad_stderr": se}
