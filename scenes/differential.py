"""Low-noise differential renders: s_cos = E(cos+) - E(cos-) and s_sin = E(sin+) - E(sin-)
estimated directly, with standard errors from independent batches.

The sensor's information is in the differential signals, a few per cent of each detector's
level; rendering the four detectors independently (:func:`scenes.render.measure`) leaves
them mostly noise. This estimator keeps the light transport of :mod:`scenes.render` (same
tracer, same films, rig, lights and ground) and changes only how paths are sampled:

1. **Mirrored common random numbers.** Each sample traces one path for the + detector of a
   pair and, from the same quasi-random point, the mirror image (y -> -y in the sensor
   frame) of that sampling for the - detector: photodiode point, film point (the -
   detector inverts its own film's density in mirrored coordinates), window choice, lobe
   direction, sky direction and LED point. Rig, shield and lights are mirror-symmetric
   (the LED when it lies in y = 0), so the two paths share their shadows, their light
   samples and their rare bright paths, and Var(f+ - f-) << Var(f+) + Var(f-). Where the
   symmetry is broken (roll, terrain, an off-axis LED) each path keeps its own exact pdf:
   the estimate stays unbiased, only less correlated. ``crn=False`` scrambles the two
   independently, without the mirror.
2. **Randomised quasi-Monte Carlo.** The random numbers are a Sobol sequence (Joe-Kuo
   direction numbers, from scipy) under a hash-based nested uniform (Owen) scramble
   (Burley 2020, "Practical hash-based Owen scrambling"). Each scrambled point is exactly
   uniform, so every batch mean is unbiased; batches use independent scrambles, so the
   spread of the batch means gives the standard error (at least ``N_BATCHES`` batches).
   The film point takes the first two Sobol dimensions (the best stratified projection)
   through an inverse CDF that reuses the remainder of each discrete choice.
3. **Importance sampling matched to the integrand.** On its own film a detector samples the
   film's own pixels (not a subsampled map) weighted by transmittance x cos^(n+3) (the
   response, the film's obliquity and 1/r^2), so the own-film weight is nearly constant;
   the neighbours' films (crosstalk, 15-17 % of the signal without baffles, and the rare
   bright paths that reach the sunlit or LED-lit ground outside the shield) get
   the fractions of :func:`scenes.render.crosstalk_sampling` (more in daylight and towards
   the LED's side, which the stock estimator uses too); the cos^n lobe
   keeps ``LOBE_SAMPLING`` so that every direction is covered (one-sample MIS, balance
   heuristic).
4. **Sky sampling under the shield.** A ground point under the shield sees the sky only
   through the gap between the shield's bottom edge and the ground, at low elevations, so
   a cosine-distributed sky sample is mostly blocked (the daylight case was the noisy
   one). For azimuth phi the sky is visible only below e_max(phi) = atan(gap / r(phi)), r
   the distance to where the ray leaves the walls' square footprint; one-sample MIS mixes
   the cosine lobe (``SKY_COSINE_WEIGHT``) with the cosine lobe restricted to elevations
   below a margin above e_max(phi). Visibility is still traced, so the estimate stays
   unbiased for any rig; the band only concentrates the samples.

The four detectors come for free (the + and - paths' own means and standard errors).
Everything that depends on the pose enters the kernels as opaque values, as in
:mod:`scenes.render`: a trajectory compiles its kernels once.
"""

from __future__ import annotations

import functools
import math
import time
import weakref
from dataclasses import dataclass

import numpy as np

from common.io import derive_seed

from .render import EPS_OFFSET, Frame, Tracer, cdf_segment, crosstalk_sampling
from .scene import Pose, SensorScene, led_frame

N_BATCHES = 16  # independent scrambles per measurement (the standard error's sample)
LANES_PER_PASS = 1 << 17  # lanes per kernel launch; each lane traces the + and the - path
SUB_BLOCK = 256  # float32 partial sums of this many lanes, combined in float64
SOBOL_BITS = 20  # at most 2^20 points per batch
SOBOL_DIMS = 16
FILM_FLOOR = 1e-3  # floor of the film-sampling density, relative to its peak
LOBE_SAMPLING = 0.05  # fraction drawn from the cos^n lobe (covers every direction)
SKY_COSINE_WEIGHT = 0.15  # MIS weight of the unrestricted cosine lobe for the sky sample
BAND_MARGIN = (1.15, 0.02)  # e_band = min(pi/2, 1.15 e_max + 0.02 rad): pitch, edge slack


@functools.cache
def sobol_direction_numbers(dims: int = SOBOL_DIMS, bits: int = SOBOL_BITS) -> np.ndarray:
    """(dims, bits) uint32 direction numbers V[j, b] of the unscrambled Sobol sequence.

    Point i's coordinate j is XOR over the set bits b of i of V[j, b] (times 2^-32). Taken
    from scipy's generator (Joe-Kuo numbers), which emits points in Gray-code order: its
    point n = 2^(b+1) - 1 has Gray code 2^b, so it is V[:, b] itself.
    """
    from scipy.stats import qmc

    eng = qmc.Sobol(dims, scramble=False, bits=32)
    out = np.zeros((dims, bits), dtype=np.uint64)
    for b in range(bits):
        eng.reset()
        eng.fast_forward((1 << (b + 1)) - 1)
        out[:, b] = np.round(eng.random(1)[0] * 2.0**32).astype(np.uint64)
    return out.astype(np.uint32)


def _reverse_bits(x):
    x = ((x >> 1) & 0x55555555) | ((x & 0x55555555) << 1)
    x = ((x >> 2) & 0x33333333) | ((x & 0x33333333) << 2)
    x = ((x >> 4) & 0x0F0F0F0F) | ((x & 0x0F0F0F0F) << 4)
    x = ((x >> 8) & 0x00FF00FF) | ((x & 0x00FF00FF) << 8)
    return (x >> 16) | (x << 16)


def _owen_scramble(x, seed):
    """Burley's hash-based nested uniform scramble of 32-bit fractions ``x``.

    In bit-reversed order (the most significant bit of the fraction first) the
    Laine-Karras permutation changes each bit as a function of the bits above it only (an
    added seed, then XORs with products by even constants), i.e. a nested permutation: the
    net structure survives, and adding a uniform seed makes every point exactly uniform.
    """
    x = _reverse_bits(x)
    x = x + seed
    x ^= x * 0x6C50B47C
    x ^= x * 0xB82F1E52
    x ^= x * 0xC7AFE638
    x ^= x * 0x8D22F6E6
    return _reverse_bits(x)


class _QmcStream:
    """Successive dimensions of scrambled Sobol points, with the ``next_float32`` interface
    the tracer's light sampling uses. :meth:`replay` gives a second stream over the same
    points (the - path consumes the same numbers in the same order)."""

    def __init__(self, index, bits: int, seed_lo, seed_hi, stream_id, cache=None):
        self.index, self.bits, self.lo, self.hi, self.sid = index, bits, seed_lo, seed_hi, stream_id
        self.cache = [] if cache is None else cache
        self.j = 0

    def replay(self) -> _QmcStream:
        return _QmcStream(self.index, self.bits, self.lo, self.hi, self.sid, self.cache)

    def next_float32(self):
        import drjit as dr
        import mitsuba as mi

        j = self.j
        self.j += 1
        if j < len(self.cache):
            return self.cache[j]
        v = sobol_direction_numbers()
        if j >= v.shape[0]:
            raise ValueError(f"the differential estimator needs more than {v.shape[0]} dimensions")
        x = mi.UInt32(0)
        for b in range(self.bits):
            on = ((self.index >> b) & 1) == 1
            x = x ^ dr.select(on, mi.UInt32(int(v[j, b])), mi.UInt32(0))
        s0, s1 = mi.sample_tea_32(self.lo, self.sid * SOBOL_DIMS + j, 6)
        seed, _ = mi.sample_tea_32(self.hi ^ s0, s1, 6)
        u = mi.Float(_owen_scramble(x, seed) >> 8) * (1.0 / (1 << 24))
        self.cache.append(u)
        return u


# ------------------------------------------------------------------ per-scene setup
@dataclass(frozen=True)
class _Setup:
    window_prob: np.ndarray  # (4, 4) P[k, j]: detector k aims at window j
    lobe_prob: float  # the rest: the cos^n lobe over the hemisphere
    band: tuple | None  # (half side of the walls' square, z of their bottom edge), sensor frame
    m: int  # film-sampling cells per side (the film's own pixels)
    row_cdf: object  # (8, m) float32: the four films' maps, then the same maps mirrored
    col_cdf: object  # (8, m, m) float32
    cell_pmf: object  # (8, m, m) float32: the cell probabilities those float32 CDFs sample
    led_sign: tuple  # (s1, s2): the mirror y -> -y maps c + a e1 + b e2 to c + s1 a e1 + s2 b e2


_SETUPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _setup(scene: SensorScene) -> _Setup:
    """Direction-sampling mixture, film-sampling maps and the sky band of one scene, built at
    its first differential measurement and frozen (a later ``set_mask`` keeps the same
    samples for the same seed, as :func:`scenes.render.measure` does).

    Detector k draws ``LOBE_SAMPLING`` of its directions from the cos^n lobe, the fractions
    :func:`scenes.render.crosstalk_sampling` gives towards each neighbour's film (none with
    baffles), and the rest towards its own film. On film j the density
    is proportional to the film's own pixels' transmittance times the geometric factor
    cos^(n+3) seen from the photodiode's centre (n the angular exponent: response cos^n,
    cos of the film's tilt, 1/r^2), floored at
    ``FILM_FLOOR`` of its peak, so that the own-film weight T D G / pdf is nearly constant.
    """
    got = _SETUPS.get(scene)
    if got is not None:
        return got
    import mitsuba as mi

    from .scene import cdf_rows_cols

    cfg = scene.config
    hs = cfg.housing
    prob = crosstalk_sampling(scene)
    np.fill_diagonal(prob, 1.0 - LOBE_SAMPLING - prob.sum(1))
    band = None
    if hs.shield or hs.mask_plate:
        depth = hs.shield_depth_m if hs.shield else scene.geometry.mask_distance_m
        band = (0.5 * hs.inner_side_m(), -depth)
    img = scene.mask_image
    n = img.shape[-1]
    g = scene.geometry
    c = (np.arange(n) + 0.5) / n * g.mask_side_m - 0.5 * g.mask_side_m
    r2 = c[None, :] ** 2 + c[::-1, None] ** 2  # offsets from the photodiode's centre
    cos = g.mask_distance_m / np.sqrt(r2 + g.mask_distance_m**2)
    w = img * cos[None] ** (float(cfg.angular_exponent) + 3.0)
    w = np.maximum(w, FILM_FLOOR * w.max(axis=(1, 2), keepdims=True))
    # the - detector samples in mirrored coordinates (image rows flipped): the same
    # density, but a quasi-random point lands on the mirror image of the + detector's
    row_cdf, col_cdf, pmf = cdf_rows_cols(np.concatenate([w, w[:, ::-1]]))
    c, _n, e1, e2 = led_frame(cfg)
    mir = np.array([1.0, -1.0, 1.0])
    sign = [1.0 if np.allclose(mir * e, e) else -1.0 for e in (e1, e2)]
    led_sym = abs(c[1]) < 1e-12 and all(np.allclose(mir * e, s * e) for e, s in zip((e1, e2), sign))
    setup = _Setup(
        window_prob=prob,
        lobe_prob=LOBE_SAMPLING,
        band=band,
        m=n,
        row_cdf=mi.Float(row_cdf.ravel()),
        col_cdf=mi.Float(col_cdf.ravel()),
        cell_pmf=mi.Float(pmf.astype(np.float32).ravel()),
        led_sign=tuple(sign) if led_sym else (1.0, 1.0),
    )
    _SETUPS[scene] = setup
    return setup


# ---------------------------------------------------------------------- the tracer
class _PairTracer(Tracer):
    """The tracer of :mod:`scenes.render` with shield-aware, mirror-equivariant light
    sampling: ``sigma`` = -1 (the - detector's path) mirrors every sampled y component in
    the sensor frame (sky azimuth, LED point), +1 leaves it."""

    def __init__(self, scene, frame, setup: _Setup, sigma: float = 1.0):
        super().__init__(scene, frame)
        self.setup = setup
        self.sigma = float(sigma)

    def led_point(self, u1, u2):
        c, _nl, e1, e2 = led_frame(self.cfg)
        s1, s2 = self.setup.led_sign if self.sigma < 0 else (1.0, 1.0)
        a, b = s1 * (2 * u1 - 1), s2 * (2 * u2 - 1)
        return self.mi.Point3f(*[c[i] + a * e1[i] + b * e2[i] for i in range(3)])

    def ground_irradiance(self, p_w, n_w, rng, active):
        """Irradiance (W/m^2) at ground point p_w (normal n_w): ambient + sky + LED."""
        mi = self.mi
        e = mi.Float(self.amb)
        p_off = p_w + n_w * EPS_OFFSET
        if self.sky_on:
            e += self._sky_irradiance(p_w, p_off, n_w, rng, active)
        if self.led_on:
            e += self.led_irradiance(p_off, n_w, rng, active)
        return e

    def _sky_irradiance(self, p_w, p_off, n_w, rng, active):
        dr, mi = self.dr, self.mi
        u1, u2, u3 = rng.next_float32(), rng.next_float32(), rng.next_float32()
        n_s = self.frame.to_sensor_v(n_w)
        p_s = self.frame.to_sensor_p(p_w)
        # tangent frame from the sensor's x axis (invariant under y -> -y): the mirror maps
        # (a, b, n) to (M a, -M b, M n), hence b * sigma
        a = dr.normalize(mi.Vector3f(1.0, 0.0, 0.0) - n_s.x * n_s)
        b = dr.cross(n_s, a) * self.sigma
        phi = 2 * math.pi * u1
        hdir = a * dr.cos(phi) + b * dr.sin(phi)
        w = SKY_COSINE_WEIGHT
        if self.setup.band is not None:
            half, z_bot = self.setup.band

            def slab(p, h):
                h = dr.select(dr.abs(h) < 1e-12, 1e-12, h)
                t1, t2 = (-half - p) / h, (half - p) / h
                return dr.minimum(t1, t2), dr.maximum(t1, t2)

            _nx, fx = slab(p_s.x, hdir.x)
            _ny, fy = slab(p_s.y, hdir.y)
            # only a point inside the walls' footprint is confined to the gap; from outside
            # the sky is also seen over the housing (r = 0: the whole hemisphere)
            inside = (dr.abs(p_s.x) < half) & (dr.abs(p_s.y) < half)
            r = dr.select(inside, dr.minimum(fx, fy), 0.0)
            gap = dr.maximum(z_bot - p_s.z, 1e-4)
            e_max = dr.atan2(gap, r)
            e_band = dr.minimum(BAND_MARGIN[0] * e_max + BAND_MARGIN[1], 0.5 * math.pi)
            sm = dr.sin(e_band)
            cos_t = dr.select(u3 >= w, dr.sqrt(u2) * sm, dr.sqrt(u2))
            denom = w + (1.0 - w) * dr.select(cos_t < sm, 1.0 / (sm * sm), 0.0)
        else:
            cos_t = dr.sqrt(u2)
            denom = mi.Float(1.0)
        sin_t = dr.safe_sqrt(1 - cos_t * cos_t)
        d = self.frame.to_world_v(hdir * sin_t + n_s * cos_t)
        vis = self.terrain_visible(p_off, d, dr.inf, active)
        tr = self.rig_transmission(p_off, d, dr.inf, active & vis)
        # L V cos / pdf, pdf = (cos / pi) (w + (1 - w) [in band] / sin^2 e_band)
        return dr.select(vis, math.pi * self.sky_radiance(d) * tr / denom, 0.0)


def _sample_film(setup: _Setup, tr: Tracer, j, u_r, u_c, sigma: float):
    """A point (sensor x, y) on film j drawn like its importance map, by inversion that
    reuses the remainder of each discrete choice as the position inside the cell; sigma =
    -1 inverts the mirrored map and mirrors the point back (the same density)."""
    dr, mi = tr.dr, tr.mi
    m = setup.m

    def search(cdf, base, u):
        # the segment u falls in, and where u lies inside it
        lo = cdf_segment(tr, cdf, base, u, m)
        c_lo = dr.select(lo > 0, dr.gather(mi.Float, cdf, base + lo - 1, lo > 0), 0.0)
        c_hi = dr.gather(mi.Float, cdf, base + lo)
        frac = dr.clip((u - c_lo) / dr.maximum(c_hi - c_lo, 1e-30), 0.0, 1.0 - 2.0**-24)
        return lo, frac

    jm = j + (4 if sigma < 0 else 0)
    row, fr = search(setup.row_cdf, jm * m, u_r)
    col, fc = search(setup.col_cdf, (jm * m + row) * m, u_c)
    cell = tr.w / m
    pxy = tr.pxy.astype(np.float32)
    px = dr.gather(mi.Float, mi.Float(pxy[:, 0]), j)
    py = dr.gather(mi.Float, mi.Float(pxy[:, 1]), j)
    ly = 0.5 * tr.w - (mi.Float(row) + fr) * cell
    return px - 0.5 * tr.w + (mi.Float(col) + fc) * cell, py + sigma * ly


def _film_pdf(setup: _Setup, tr: Tracer, k, q, d, sigma: float):
    """Solid-angle pdf of direction d from q under detector k's film strategies (the
    windows are disjoint: only the one d crosses contributes); sigma = -1: the mirrored
    maps' own float32 cell probabilities."""
    dr, mi = tr.dr, tr.mi
    m = setup.m
    tz = (-tr.f - q.z) / d.z
    x, y = q.x + tz * d.x, q.y + tz * d.y
    hw = 0.5 * tr.w
    j = mi.UInt32(4)
    lx, ly = mi.Float(0.0), mi.Float(0.0)
    for i in range(4):
        px, py = float(tr.pxy[i, 0]), float(tr.pxy[i, 1])
        inside = (tz > 0) & (dr.abs(x - px) < hw) & (dr.abs(y - py) < hw)
        j = dr.select(inside, i, j)
        lx = dr.select(inside, x - px, lx)
        ly = dr.select(inside, y - py, ly)
    on = j < 4
    col = mi.UInt32(dr.clip(dr.floor((lx + hw) / tr.w * m), 0, m - 1))
    row = mi.UInt32(dr.clip(dr.floor((hw - ly) / tr.w * m), 0, m - 1))
    jj = dr.select(on, j, 0)
    if sigma < 0:  # the mirrored map of film j: rows flipped
        pmf = dr.gather(mi.Float, setup.cell_pmf, ((jj + 4) * m + (m - 1 - row)) * m + col, on)
    else:
        pmf = dr.gather(mi.Float, setup.cell_pmf, (jj * m + row) * m + col, on)
    prob = dr.gather(
        mi.Float, mi.Float(setup.window_prob.astype(np.float32).ravel()), k * 4 + jj, on
    )
    cell = tr.w / m
    dist2 = tz * tz * dr.squared_norm(d)
    cos_m = dr.abs(d.z) / dr.norm(d)
    return dr.select(on, prob * pmf / (cell * cell) * dist2 / cos_m, 0.0)


def _pair_lanes(scene, frame, setup, n_lanes: int, points: int, seed: int, batch0: int, crn: bool):
    """Per-lane (f+, f-) for lanes = (pair, batch, point): one path per detector of the pair,
    the - path the mirror image (y -> -y) of the + path's sampling from the same scrambled
    point (``crn``), or both unmirrored from independent scrambles."""
    import drjit as dr
    import mitsuba as mi

    cfg = scene.config
    nexp = float(cfg.angular_exponent)
    idx = dr.arange(mi.UInt32, n_lanes)
    per_pair = n_lanes // 2
    pair = idx // per_pair
    rem = idx % per_pair
    batch = dr.opaque(mi.UInt32, batch0) + rem // points
    point = rem % points
    lo = dr.opaque(mi.UInt32, seed & 0xFFFFFFFF)
    hi = dr.opaque(mi.UInt32, (seed >> 32) & 0xFFFFFFFF)
    bits = int(points).bit_length() - 1
    sid = batch * 4 + pair * 2
    first = _QmcStream(point, bits, lo, hi, sid)
    second = first.replay() if crn else _QmcStream(point, bits, lo, hi, sid + 1)
    a = scene.geometry.photodiode_side_m
    pxy = scene.geometry.photodiode_xy_m.astype(np.float32)
    # cumulative P[k, k ^ i], i = 0..3
    ks = np.arange(4)[:, None]
    cum = np.cumsum(setup.window_prob[ks, ks ^ np.arange(4)], 1).astype(np.float32)
    out = []
    for side, st in ((0, first), (1, second)):
        sigma = -1.0 if (crn and side == 1) else 1.0
        tr = _PairTracer(scene, frame, setup, sigma)
        k = 2 * pair + side
        px = dr.gather(mi.Float, mi.Float(pxy[:, 0]), k)
        py = dr.gather(mi.Float, mi.Float(pxy[:, 1]), k)
        u_r, u_c = st.next_float32(), st.next_float32()
        uq1, uq2 = st.next_float32(), st.next_float32()
        pick = st.next_float32()
        ul1, ul2 = st.next_float32(), st.next_float32()
        q = mi.Point3f(px + (uq1 - 0.5) * a, py + sigma * (uq2 - 0.5) * a, 0.0)
        # window k ^ i for the first i with pick < cumulative P (own film, pair partner, the
        # other pair's two; the mirror k -> k ^ 1 keeps this order); beyond them, the lobe
        j = mi.UInt32(4)
        for i in (3, 2, 1, 0):
            c = dr.gather(mi.Float, mi.Float(cum.ravel()), k * 4 + i)
            j = dr.select(pick < c, k ^ i, j)
        on_film = j < 4
        fx, fy = _sample_film(setup, tr, dr.select(on_film, j, 0), u_r, u_c, sigma)
        da = dr.normalize(mi.Vector3f(fx - q.x, fy - q.y, -tr.f))
        cos_t = dr.power(ul1, 1.0 / (nexp + 1.0))
        sin_t = dr.safe_sqrt(1 - cos_t * cos_t)
        phi = 2 * math.pi * ul2
        db = mi.Vector3f(sin_t * dr.cos(phi), sigma * sin_t * dr.sin(phi), -cos_t)
        d = dr.select(on_film, da, db)
        cos_i = dr.maximum(-d.z, 0.0)
        resp = dr.power(cos_i, nexp) if nexp != 1.0 else cos_i
        pdf = setup.lobe_prob * (nexp + 1.0) / (2 * math.pi) * resp
        pdf = pdf + _film_pdf(setup, tr, k, q, d, sigma)
        active = (pdf > 0) & (cos_i > 0)
        lum, _fid = tr.radiance(q, d, st, active, led_visible=False)
        val = dr.select(active, lum * resp / pdf, 0.0)
        if tr.led_on:
            val = val + tr.direct_led(q, st, mi.Bool(True), nexp)[0]
        out.append(val)
    return out[0], out[1]


# ------------------------------------------------------------------------ results
@dataclass(frozen=True)
class DifferentialMeasurement:
    """The differential signals at one pose, estimated directly.

    Attributes:
        s_cos, s_sin: E(cos+) - E(cos-), E(sin+) - E(sin-), W/m^2.
        s_cos_stderr, s_sin_stderr: their standard errors, W/m^2 (spread of ``batches``
            independent batch means / sqrt(batches)).
        irradiance: (4,) the four detectors' own estimates, W/m^2 (cos+, cos-, sin+, sin-).
        stderr: (4,) their standard errors, W/m^2.
        batch_means: (batches, 2) the batch estimates of (s_cos, s_sin), W/m^2.
        spp: paths per detector; batches: independent batches; seconds: wall time.
    """

    s_cos: float
    s_sin: float
    s_cos_stderr: float
    s_sin_stderr: float
    irradiance: np.ndarray
    stderr: np.ndarray
    batch_means: np.ndarray
    spp: int
    batches: int
    seconds: float


def plan(spp: int, batches: int = N_BATCHES) -> tuple[int, int, int]:
    """(points per batch (a power of two), batches, batches per kernel launch) for ``spp``
    paths per detector: the largest power of two <= spp / batches, and as many whole
    batches as fit in ``spp`` (at least ``batches``; fewer than 2 batches' worth is lost)."""
    if not (isinstance(batches, int) and batches >= 2):
        raise ValueError(f"batches must be an int >= 2, got {batches!r}")
    if not (isinstance(spp, (int, np.integer)) and spp >= 2 * batches):
        raise ValueError(f"spp must be an int of at least {2 * batches}, got {spp!r}")
    points = 1 << int(math.floor(math.log2(spp / batches)))
    points = min(points, 1 << SOBOL_BITS, LANES_PER_PASS // 2)
    n_batch = int(spp // points)
    cap = max(1, LANES_PER_PASS // (2 * points))
    # equal launches (one compiled kernel): the largest batch count per launch dividing it
    per_launch = max(d for d in range(1, min(cap, n_batch) + 1) if n_batch % d == 0)
    return points, n_batch, per_launch


def measure_differential(
    scene: SensorScene,
    pose: Pose,
    spp: int = 65536,
    seed: int = 0,
    batches: int = N_BATCHES,
    crn: bool = True,
) -> DifferentialMeasurement:
    """s_cos and s_sin (W/m^2) at one pose with standard errors, and the four detectors.

    ``spp`` paths per detector (the same budget as :func:`scenes.render.measure`: each
    sample traces one + path and one mirrored - path); split into at least ``batches``
    independently scrambled Sobol batches of a power-of-two size (see :func:`plan`).
    The same ``seed`` gives the same samples at any pose. ``crn=False`` traces the - path
    from an independent scramble without the mirror (for comparison; noisier).
    """
    import drjit as dr

    t0 = time.perf_counter()
    points, n_batch, per_launch = plan(spp, batches)
    setup = _setup(scene)
    frame = Frame(*scene.pose_transform(pose))
    lanes = 2 * per_launch * points
    sub = min(SUB_BLOCK, points)
    s64 = derive_seed("differential", seed, bits=64) % (1 << 62)
    plus, minus, diff = [], [], []
    for b0 in range(0, n_batch, per_launch):
        fp, fm = _pair_lanes(scene, frame, setup, lanes, points, s64, b0, crn)
        sums = [dr.block_sum(v, sub) for v in (fp, fm, fp - fm)]
        dr.eval(*sums)
        for acc, s in zip((plus, minus, diff), sums):
            # (2 pairs, per_launch batches) batch means, float64
            a = np.asarray(s, dtype=np.float64).reshape(2, per_launch, points // sub)
            acc.append(a.sum(-1) / points)
    bp, bm, bd = (np.concatenate(x, 1) for x in (plus, minus, diff))  # (2, n_batch)
    rt = math.sqrt(n_batch)

    def se(x):
        return x.std(-1, ddof=1) / rt

    irr = np.array([bp[0].mean(), bm[0].mean(), bp[1].mean(), bm[1].mean()])
    irr_se = np.array([se(bp[0]), se(bm[0]), se(bp[1]), se(bm[1])])
    s, s_se = bd.mean(-1), se(bd)
    return DifferentialMeasurement(
        s_cos=float(s[0]),
        s_sin=float(s[1]),
        s_cos_stderr=float(s_se[0]),
        s_sin_stderr=float(s_se[1]),
        irradiance=irr,
        stderr=irr_se,
        batch_means=bd.T.copy(),
        spp=points * n_batch,
        batches=n_batch,
        seconds=time.perf_counter() - t0,
    )


@dataclass(frozen=True)
class DifferentialSeries:
    """Differential signals along a trajectory.

    Attributes:
        t_s: (N,) s. s_cos, s_sin, s_cos_stderr, s_sin_stderr: (N,) W/m^2.
        irradiance, stderr: (N, 4) the four detectors, W/m^2.
        seconds_per_step: wall time per step; spp: paths per detector and step.
    """

    t_s: np.ndarray
    s_cos: np.ndarray
    s_sin: np.ndarray
    s_cos_stderr: np.ndarray
    s_sin_stderr: np.ndarray
    irradiance: np.ndarray
    stderr: np.ndarray
    seconds_per_step: float
    spp: int

    def relative_noise(self) -> tuple[float, float]:
        """(RMS standard error / RMS signal) of s_cos and of s_sin over the series."""

        def rel(se, s):
            return float(np.sqrt(np.mean(se**2) / np.mean(s**2)))

        return rel(self.s_cos_stderr, self.s_cos), rel(self.s_sin_stderr, self.s_sin)


def render_differential_trajectory(
    scene: SensorScene,
    trajectory,
    spp: int = 65536,
    seed: int = 0,
    rate_hz: float | None = 1000.0,
    batches: int = N_BATCHES,
    progress=None,
) -> DifferentialSeries:
    """:func:`measure_differential` along a trajectory (resampled to ``rate_hz``; None keeps
    it). Step i uses seed (seed, i): independent noise per step, reproducible per run; the
    kernels compile at the first step only."""
    traj = trajectory.resample(rate_hz) if rate_hz else trajectory
    n = len(traj)
    cols = {k: np.zeros(n) for k in ("s_cos", "s_sin", "s_cos_stderr", "s_sin_stderr")}
    irr, se = np.zeros((n, 4)), np.zeros((n, 4))
    t0 = time.perf_counter()
    m = None
    for i in range(n):
        pose = Pose(traj.x_m[i], traj.y_m[i], traj.yaw_rad[i], traj.h_m[i])
        m = measure_differential(
            scene, pose, spp, derive_seed("dtraj", seed, i, bits=64) % (1 << 62), batches
        )
        for k in cols:
            cols[k][i] = getattr(m, k)
        irr[i], se[i] = m.irradiance, m.stderr
        if progress is not None:
            progress(i + 1, n)
    return DifferentialSeries(
        t_s=traj.t_s.copy(),
        irradiance=irr,
        stderr=se,
        seconds_per_step=(time.perf_counter() - t0) / max(n, 1),
        spp=0 if m is None else m.spp,
        **cols,
    )
