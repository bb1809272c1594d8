"""Film masks: the Gabor family of docs/conventions.md, its ablation variants, and freeform pixels.

Pattern coordinate inside mask k (x measured in the mask plane from the mask-square centre):

    u = 2 pi (x - o_k) / W,      o_k = c_k - p_k  (the pattern offset, about -1.5 mm at 6 cm)

so u spans about [-pi, pi] across the mask width, xi0 is in cycles per mask width and sigma
in units of u. The Gabor pair is

    G_cos(u) = alpha exp(-u^2 / (2 sigma^2)) cos(xi0 u),   G_sin = same with sin,

split into printable non-negative parts M+ = max(G, 0), M- = max(-G, 0), and mapped into the
fabrication range: T = t_min + (t_max - t_min) M. Outside the ground region the four views
share at h_nom the mask is t_min (``SensorGeometry.gate_to_shared``).

Every mask is described to its consumers the same way, as horizontal *bands*: band r of
detector k covers mask-local y in [edges[k, r], edges[k, r+1]] and has a transmittance
profile along x. Gabor masks vary along x only and have three bands (t_min, gated pattern,
t_min); a freeform mask of n x n pixels has n bands. The analytic simulator's fast path, the
reference images, the Mitsuba scene and the printed artwork are all built from these bands.

Images follow one orientation: seen from above (from the photodiodes), x to the right
(direction of motion), y up; row 0 is the +y edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .geometry import SensorGeometry

MASK_KINDS = ("gabor", "gabor_no_envelope", "gabor_single_pair", "freeform")

# Bounds of the learnable parameters (open intervals; sigmoid parameterisation).
XI0_BOUNDS = (0.5, 16.0)  # cycles per mask width
SIGMA_BOUNDS = (0.15, 8.0)  # units of u (u spans [-pi, pi])
ALPHA_BOUNDS = (0.02, 1.0)  # |G| <= alpha <= 1 keeps M in [0, 1] without clipping

# Inkjet on transparency, as the authors measured (docs/conventions.md).
INKJET_T_MIN = 0.00988
INKJET_T_MAX = 0.672


class MaskParamsError(ValueError):
    """Invalid mask parameters or mask-parameter file (names the key and value)."""


@dataclass(frozen=True)
class MaskParams:
    """Plain, validated description of a mask set (what TOML files hold).

    Attributes:
        kind: one of ``gabor`` (the paper's learned/fixed Gabor), ``gabor_no_envelope``
            (cosine/sine without the Gaussian envelope), ``gabor_single_pair`` (cosine pair
            only; the sine films are opaque at t_min), ``freeform`` (per-pixel masks).
        xi0: Gabor frequency, cycles per mask width, in (0.5, 16). Paper's Fixed Gabor: 6.
        sigma: Gaussian envelope width in units of u, in (0.15, 8). Fixed Gabor: 1.
        alpha: amplitude, in (0.02, 1]. Fixed Gabor: 1.
        t_min, t_max: printable transmittance range, 0 <= t_min < t_max <= 1 (default: the
            authors' inkjet on transparency, 0.00988 to 0.672).
        pixels: freeform only, (4, n, n) mask values in [0, 1] before the mapping into
            [t_min, t_max], in detector order and image orientation (row 0 at +y).
    """

    kind: str = "gabor"
    xi0: float = 6.0
    sigma: float = 1.0
    alpha: float = 1.0
    t_min: float = INKJET_T_MIN
    t_max: float = INKJET_T_MAX
    pixels: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.kind not in MASK_KINDS:
            raise MaskParamsError(f"mask kind must be one of {MASK_KINDS}, got {self.kind!r}")
        for name, (lo, hi) in (
            ("xi0", XI0_BOUNDS),
            ("sigma", SIGMA_BOUNDS),
            ("alpha", ALPHA_BOUNDS),
        ):
            v = getattr(self, name)
            ok = isinstance(v, int | float) and math.isfinite(v) and lo < v <= hi
            if name != "alpha":
                ok = ok and v < hi
            if not ok:
                raise MaskParamsError(
                    f"mask {name} must lie in ({lo}, {hi}{']' if name == 'alpha' else ')'}, "
                    f"got {v!r}"
                )
        if not (0.0 <= self.t_min < self.t_max <= 1.0):
            raise MaskParamsError(
                f"mask transmittance range needs 0 <= t_min < t_max <= 1, got "
                f"t_min={self.t_min!r}, t_max={self.t_max!r}"
            )
        if self.kind == "freeform":
            if self.pixels is None:
                raise MaskParamsError("freeform masks need pixels of shape (4, n, n)")
            px = np.asarray(self.pixels, dtype=np.float64)
            if px.ndim != 3 or px.shape[0] != 4 or px.shape[1] != px.shape[2] or px.shape[1] < 1:
                raise MaskParamsError(
                    f"freeform pixels must have shape (4, n, n), got {tuple(px.shape)}"
                )
            if not np.all(np.isfinite(px)) or px.min() < 0 or px.max() > 1:
                raise MaskParamsError(
                    "freeform pixels must be finite and within [0, 1], got range "
                    f"[{np.nanmin(px)!r}, {np.nanmax(px)!r}]"
                )
            object.__setattr__(self, "pixels", px)
        elif self.pixels is not None:
            raise MaskParamsError(f"pixels are only allowed for kind 'freeform', not {self.kind!r}")

    def replace(self, **kw) -> MaskParams:
        return replace(self, **kw)

    # ------------------------------------------------------------------ TOML
    def to_toml_dict(self, pixels_file: str | None = None) -> dict:
        d = {
            "kind": self.kind,
            "xi0": float(self.xi0),
            "sigma": float(self.sigma),
            "alpha": float(self.alpha),
            "t_min": float(self.t_min),
            "t_max": float(self.t_max),
        }
        if self.kind == "freeform":
            if pixels_file is None:
                raise MaskParamsError("freeform masks are written with a pixels_file")
            d["pixels_file"] = pixels_file
        return {"mask": d}

    def save(self, path: str | Path) -> Path:
        """Write ``[mask]`` TOML (and ``<stem>_pixels.npy`` beside it for freeform), atomically."""
        from common.io import atomic_write_bytes, dumps_toml

        path = Path(path)
        pixels_file = None
        if self.kind == "freeform":
            pixels_file = path.stem + "_pixels.npy"
            import io as _io

            buf = _io.BytesIO()
            np.save(buf, self.pixels)
            atomic_write_bytes(path.parent / pixels_file, buf.getvalue())
        atomic_write_bytes(path, dumps_toml(self.to_toml_dict(pixels_file)).encode())
        return path

    @classmethod
    def from_toml_dict(cls, data: dict, *, source: str = "<dict>", base_dir: Path | None = None):
        if "mask" not in data or not isinstance(data["mask"], dict):
            raise MaskParamsError(f"{source}: missing [mask] table")
        m = dict(data["mask"])
        allowed = {"kind", "xi0", "sigma", "alpha", "t_min", "t_max", "pixels_file"}
        unknown = sorted(set(m) - allowed)
        if unknown:
            raise MaskParamsError(
                f"{source}: unknown key(s) {unknown} in [mask]; allowed: {sorted(allowed)}"
            )
        for k, v in m.items():
            if k in ("kind", "pixels_file"):
                if not isinstance(v, str):
                    raise MaskParamsError(f"{source}: [mask] {k} must be a string, got {v!r}")
            elif isinstance(v, bool) or not isinstance(v, int | float):
                raise MaskParamsError(f"{source}: [mask] {k} must be a number, got {v!r}")
        pixels_file = m.pop("pixels_file", None)
        if pixels_file is not None:
            p = Path(pixels_file)
            if not p.is_absolute():
                p = (base_dir or Path(".")) / p
            try:
                m["pixels"] = np.load(p, allow_pickle=False)
            except (OSError, ValueError) as e:
                raise MaskParamsError(f"{source}: cannot read pixels_file {str(p)!r}: {e}") from e
        try:
            return cls(
                **{k: (float(v) if k not in ("kind", "pixels") else v) for k, v in m.items()}
            )
        except MaskParamsError as e:
            raise MaskParamsError(f"{source}: {e}") from e

    @classmethod
    def load(cls, path: str | Path) -> MaskParams:
        from common.io import load_toml

        path = Path(path)
        data = load_toml(path, "mask parameter file", MaskParamsError)
        return cls.from_toml_dict(data, source=str(path), base_dir=path.parent)


FIXED_GABOR = MaskParams()
"""The paper's Fixed Gabor masks: xi0 = 6, sigma = 1, alpha = 1."""


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _to_raw(v: float, bounds: tuple[float, float]) -> float:
    lo, hi = bounds
    p = (v - lo) / (hi - lo)
    p = min(max(p, 1e-6), 1 - 1e-6)
    return _logit(p)


def _from_raw(raw: torch.Tensor, bounds: tuple[float, float]) -> torch.Tensor:
    lo, hi = bounds
    return lo + (hi - lo) * torch.sigmoid(raw)


def gabor_pair(
    u: torch.Tensor, xi0: torch.Tensor, sigma: torch.Tensor | None, alpha: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(G_cos(u), G_sin(u)); ``sigma=None`` means no envelope."""
    env = alpha if sigma is None else alpha * torch.exp(-(u**2) / (2.0 * sigma**2))
    return env * torch.cos(xi0 * u), env * torch.sin(xi0 * u)


class Mask(nn.Module):
    """A differentiable set of four film masks (cos+, cos-, sin+, sin-).

    Learnable parameters live in an unbounded space (``raw_*``) and are mapped into their
    bounds with a sigmoid, so any optimiser step gives a printable mask. ``learnable=False``
    freezes them (the Fixed Gabor baseline).
    """

    def __init__(self, params: MaskParams = FIXED_GABOR, *, learnable: bool = True):
        super().__init__()
        self.kind = params.kind
        self.t_min = float(params.t_min)
        self.t_max = float(params.t_max)
        rg = learnable
        dt = torch.float64
        self.raw_xi0 = nn.Parameter(torch.tensor(_to_raw(params.xi0, XI0_BOUNDS), dtype=dt), rg)
        self.raw_sigma = nn.Parameter(
            torch.tensor(_to_raw(params.sigma, SIGMA_BOUNDS), dtype=dt),
            rg and params.kind in ("gabor", "gabor_single_pair"),
        )
        self.raw_alpha = nn.Parameter(
            torch.tensor(_to_raw(params.alpha, ALPHA_BOUNDS), dtype=dt), rg
        )
        if params.kind == "freeform":
            px = np.clip(params.pixels, 1e-4, 1 - 1e-4)
            self.raw_pixels = nn.Parameter(torch.logit(torch.tensor(px, dtype=dt)), rg)
            self.raw_xi0.requires_grad_(False)
            self.raw_sigma.requires_grad_(False)
            self.raw_alpha.requires_grad_(False)
        else:
            self.register_parameter("raw_pixels", None)

    # ------------------------------------------------------------ parameters
    @property
    def xi0(self) -> torch.Tensor:
        return _from_raw(self.raw_xi0, XI0_BOUNDS)

    @property
    def sigma(self) -> torch.Tensor:
        return _from_raw(self.raw_sigma, SIGMA_BOUNDS)

    @property
    def alpha(self) -> torch.Tensor:
        return _from_raw(self.raw_alpha, ALPHA_BOUNDS)

    @property
    def device(self) -> torch.device:
        """Where the parameters live; the simulator computes there."""
        return self.raw_xi0.device

    @property
    def pixels(self) -> torch.Tensor | None:
        return None if self.raw_pixels is None else torch.sigmoid(self.raw_pixels)

    @property
    def is_separable(self) -> bool:
        """True when each mask varies along x only (within its gate)."""
        return self.kind != "freeform"

    def to_params(self) -> MaskParams:
        """Current values as plain :class:`MaskParams` (clamped just inside the bounds)."""

        def inside(v: float, b: tuple[float, float]) -> float:
            eps = 1e-9 * (b[1] - b[0])
            return float(min(max(v, b[0] + eps), b[1] - eps))

        pixels = None if self.raw_pixels is None else self.pixels.detach().cpu().numpy()
        return MaskParams(
            kind=self.kind,
            xi0=inside(self.xi0.item(), XI0_BOUNDS),
            sigma=inside(self.sigma.item(), SIGMA_BOUNDS),
            alpha=min(inside(self.alpha.item(), ALPHA_BOUNDS), 1.0),
            t_min=self.t_min,
            t_max=self.t_max,
            pixels=pixels,
        )

    @classmethod
    def freeform(
        cls, n: int = 16, *, seed: int = 0, t_min=INKJET_T_MIN, t_max=INKJET_T_MAX
    ) -> Mask:
        """Freeform masks of n x n pixels, initialised near 0.5 with seeded noise."""
        rng = np.random.default_rng(seed)
        px = np.clip(0.5 + 0.05 * rng.standard_normal((4, n, n)), 0.01, 0.99)
        return cls(MaskParams(kind="freeform", pixels=px, t_min=t_min, t_max=t_max))

    # ------------------------------------------------------------ evaluation
    def signed_patterns(self, u: torch.Tensor) -> torch.Tensor:
        """(2, ...) the signed Gabor functions (G_cos, G_sin) at pattern coordinates u."""
        if self.kind == "freeform":
            raise ValueError("freeform masks have no Gabor pattern")
        u = u.to(self.raw_xi0.dtype)
        sigma = None if self.kind == "gabor_no_envelope" else self.sigma
        gc, gs = gabor_pair(u, self.xi0, sigma, self.alpha)
        if self.kind == "gabor_single_pair":
            gs = torch.zeros_like(gs)
        return torch.stack([gc, gs])

    def band_edges(self, geometry: SensorGeometry) -> torch.Tensor:
        """(4, R+1) mask-local y edges (m) of the horizontal bands, increasing."""
        half = geometry.mask_side_m / 2
        if self.kind == "freeform":
            n = self.raw_pixels.shape[-1]
            e = torch.linspace(-half, half, n + 1, dtype=torch.float64, device=self.device)
            return e.expand(4, n + 1).clone()
        if not geometry.gate_to_shared:
            return torch.tensor([[-half, half]] * 4, dtype=torch.float64, device=self.device)
        gh = geometry.gate_half_width_m()
        oy = geometry.pattern_offset_m[:, 1]
        e = [[-half, o - gh, o + gh, half] for o in oy]
        return torch.tensor(e, dtype=torch.float64, device=self.device).clamp(-half, half)

    def band_profiles(self, x_local_m: torch.Tensor, geometry: SensorGeometry) -> torch.Tensor:
        """(4, R, N) transmittance of each band along x at mask-local x (m), 0 outside the film.

        ``x_local_m`` is (N,) or (4, N) (per-detector sample positions).
        """
        x = x_local_m.to(device=self.device, dtype=torch.float64)
        if x.ndim == 1:
            x = x.expand(4, -1)
        half = geometry.mask_side_m / 2
        inside = (x.abs() <= half).to(x.dtype)
        lo, span = self.t_min, self.t_max - self.t_min
        if self.kind == "freeform":
            n = self.raw_pixels.shape[-1]
            # Column index of each x; rows ordered bottom (-y) to top (+y) as band_edges.
            col = ((x + half) / geometry.mask_side_m * n).floor().clamp(0, n - 1).long()
            px = self.pixels.flip(-2)  # image row 0 is +y; band 0 is -y
            vals = torch.stack([px[k][:, col[k]] for k in range(4)])  # (4, n, N)
            return (lo + span * vals) * inside[:, None, :]
        off = torch.as_tensor(geometry.pattern_offset_m[:, 0], dtype=x.dtype, device=x.device)
        u = 2.0 * math.pi * (x - off[:, None]) / geometry.mask_side_m
        g = self.signed_patterns(u)  # (2, 4, N): pattern per detector's own u
        gc, gs = g[0], g[1]
        sign = torch.tensor([1.0, -1.0, 1.0, -1.0], dtype=x.dtype, device=x.device)[:, None]
        pair = torch.stack([gc[0], gc[1], gs[2], gs[3]])
        pattern = torch.clamp(sign * pair, min=0.0)
        if self.kind == "gabor_single_pair":
            keep = torch.tensor([1.0, 1.0, 0.0, 0.0], dtype=x.dtype, device=x.device)
            pattern = pattern * keep[:, None]
        t_in = lo + span * pattern
        if geometry.gate_to_shared:
            gh = geometry.gate_half_width_m()
            gate_x = ((x - off[:, None]).abs() <= gh).to(x.dtype)
            t_in = lo + (t_in - lo) * gate_x
            t_out = torch.full_like(t_in, lo)
            return torch.stack([t_out, t_in, t_out], dim=1) * inside[:, None, :]
        return t_in[:, None, :] * inside[:, None, :]

    def image(
        self, geometry: SensorGeometry, resolution: int = 128, supersample: int = 1
    ) -> torch.Tensor:
        """(4, n, n) transmittance images over each W x W square (row 0 at +y, col 0 at -x).

        ``supersample`` > 1 averages s x s point samples per pixel (the pixel's mean
        transmittance, as a rasteriser gives), which makes sums over the image converge as
        O(pixel^2) instead of O(pixel) at the gate edges.
        """
        if resolution < 1 or supersample < 1:
            raise ValueError(
                f"mask image resolution and supersample must be >= 1, got {resolution!r}, "
                f"{supersample!r}"
            )
        if supersample > 1:
            fine = self.image(geometry, resolution * supersample)
            return torch.nn.functional.avg_pool2d(fine[None], supersample)[0]
        w = geometry.mask_side_m
        c = torch.arange(resolution, dtype=torch.float64, device=self.device)
        c = (c + 0.5) * (w / resolution) - w / 2
        prof = self.band_profiles(c, geometry)  # (4, R, n) along x
        edges = self.band_edges(geometry)  # (4, R+1)
        y = c.flip(0)  # row i -> y = w/2 - (i + 0.5) w / n
        # band index of each row: number of inner edges below y
        band = (y[None, :, None] >= edges[:, None, 1:-1]).sum(-1)  # (4, n)
        out = torch.stack([prof[k][band[k]] for k in range(4)])  # (4, n_rows, n_cols)
        return out

    def forward(self, geometry: SensorGeometry, resolution: int = 128) -> torch.Tensor:
        return self.image(geometry, resolution)


def load_mask(path: str | Path, *, learnable: bool = True) -> Mask:
    """A :class:`Mask` from a ``[mask]`` TOML file."""
    return Mask(MaskParams.load(path), learnable=learnable)
