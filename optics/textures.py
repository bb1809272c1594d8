"""Ground textures with a physical pixel size: image files, folders, built-in sets, tiling.

Placement convention: a texture's centre is at world (0, 0); columns run along +x, rows
along -y (row 0 is the +y edge, as an image is viewed from above); beyond its edges a texture
repeats. Values are albedo in [0, 1] (grey).

Everything the simulator and the renderer read goes through :meth:`Ground.raster`, which
resamples the ground onto a regular grid *after* band-limiting it (a flat-pass-band Fourier
low-pass of the periodic texture), so a view never aliases detail finer than its sampling.
"""

from __future__ import annotations

import abc
import csv
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

DEFAULT_PIXEL_SIZE_M = 0.5e-3
"""Physical pixel size assumed for an image file when none is given (0.5 mm/px)."""

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".bmp")
LABEL_FILES = ("labels.csv", "labels.txt", "labels.tsv")


class TextureError(ValueError):
    """An unreadable, empty or invalid texture (names the file or value)."""


# ----------------------------------------------------------------------------- core types
class Ground(abc.ABC):
    """Anything the sensor can look at: returns band-limited rasters of albedo."""

    name: str = "ground"

    @abc.abstractmethod
    def raster(
        self,
        x0_m: float,
        y0_m: float,
        nx: int,
        ny: int,
        pitch_m: float,
        band_limit_cpm: float | None = None,
    ) -> np.ndarray:
        """(ny, nx) float32 albedo at x = x0 + j pitch, y = y0 + i pitch (row i at increasing y).

        The ground is band-limited to at most ``band_limit_cpm`` cycles/m first (default:
        the Nyquist frequency of the pitch, 1 / (2 pitch)), so sampling it does not alias.
        """

    @property
    @abc.abstractmethod
    def finest_pixel_m(self) -> float:
        """The finest physical pixel size of the ground's sources, m."""

    @property
    @abc.abstractmethod
    def sources(self) -> tuple[Texture, ...]:
        """The textures the ground is made of; :meth:`texture_index` indexes into them."""

    def texture_index(self, x_m, y_m) -> np.ndarray:
        """Index into :attr:`sources` of the texture under each point (x, y), m (same shape
        as x): a ground of one texture answers 0 everywhere; a mosaic overrides this."""
        return np.zeros(np.broadcast(np.asarray(x_m), np.asarray(y_m)).shape, dtype=np.int64)


_LIMIT_STEPS = 16  # band-limit lattice steps per octave
_BLUR_CACHE_BYTES = 1 << 30  # filtered copies kept per texture


@dataclass(frozen=True, eq=False)
class Texture(Ground):
    """A grey albedo image with a physical pixel size, repeated beyond its edges.

    Attributes:
        image: (H, W) float32 albedo in [0, 1]; row 0 at +y, column 0 at -x.
        pixel_size_m: side of one pixel on the ground, m (> 0).
        name: label used in splits, reports and file names.
        label: material category (for splits by category), or "".
    """

    image: np.ndarray
    pixel_size_m: float = DEFAULT_PIXEL_SIZE_M
    name: str = "texture"
    label: str = ""
    _blur_cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.ndim != 2 or min(img.shape) < 2:
            raise TextureError(
                f"texture {self.name!r}: need a 2-D image of at least 2x2, got shape {img.shape}"
            )
        img = img.astype(np.float32, copy=False)
        if not np.all(np.isfinite(img)):
            raise TextureError(f"texture {self.name!r} has non-finite values")
        if img.min() < 0 or img.max() > 1:
            raise TextureError(
                f"texture {self.name!r} must hold albedo in [0, 1], got range "
                f"[{img.min():.4g}, {img.max():.4g}]"
            )
        if not (math.isfinite(self.pixel_size_m) and self.pixel_size_m > 0):
            raise TextureError(
                f"texture {self.name!r}: pixel_size_m must be positive, got {self.pixel_size_m!r}"
            )
        object.__setattr__(self, "image", img)

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape  # type: ignore[return-value]

    @property
    def extent_m(self) -> tuple[float, float]:
        """(width along x, height along y) in metres."""
        h, w = self.image.shape
        return w * self.pixel_size_m, h * self.pixel_size_m

    @property
    def finest_pixel_m(self) -> float:
        return self.pixel_size_m

    @property
    def sources(self) -> tuple[Texture, ...]:
        return (self,)

    @property
    def mean(self) -> float:
        return float(self.image.mean())

    def _prefiltered(self, band_limit_cpm: float) -> np.ndarray:
        """The image low-passed to ``band_limit_cpm`` (cycles/m, rounded down by < 4.4 %),
        periodic, cached.

        A radial raised-cosine filter in the Fourier domain of the (periodic) texture: flat
        up to 0.6 of the band limit, zero from the band limit on. A flat pass band keeps the
        signal frequencies of the masks untouched (a Gaussian pre-filter strong enough to
        stop aliasing would already attenuate them by several per cent).
        """
        nyq = 0.5 / self.pixel_size_m
        if band_limit_cpm >= nyq:
            return self.image
        # the limit is rounded down onto a lattice 1/16 octave (4.4 %) apart: windows at
        # continuously varying heights share a few filtered copies instead of one FFT of
        # the whole texture each, and a lower limit never aliases
        key = 2.0 ** (math.floor(math.log2(band_limit_cpm) * _LIMIT_STEPS + 1e-9) / _LIMIT_STEPS)
        band_limit_cpm = key
        cached = self._blur_cache.get(key)
        if cached is not None:
            self._blur_cache[key] = self._blur_cache.pop(key)  # most recently used last
        else:
            h, w = self.image.shape
            fy = np.fft.fftfreq(h, d=self.pixel_size_m)[:, None]
            fx = np.fft.rfftfreq(w, d=self.pixel_size_m)[None, :]
            fr = np.sqrt(fx**2 + fy**2)
            f_stop, f_pass = band_limit_cpm, 0.6 * band_limit_cpm
            ramp = np.clip((fr - f_pass) / (f_stop - f_pass), 0.0, 1.0)
            filt = 0.5 * (1.0 + np.cos(np.pi * ramp))
            spec = np.fft.rfft2(self.image.astype(np.float64)) * filt
            # no clipping: the band-limited texture may ring slightly outside [0, 1], and the
            # simulator must stay linear in the texture
            cached = np.fft.irfft2(spec, s=(h, w)).astype(np.float32)
            # least recently used copies go first, within a byte budget (at least one kept)
            while self._blur_cache and (
                sum(a.nbytes for a in self._blur_cache.values()) + cached.nbytes > _BLUR_CACHE_BYTES
            ):
                self._blur_cache.pop(next(iter(self._blur_cache)))
            self._blur_cache[key] = cached
        return cached

    def raster(self, x0_m, y0_m, nx, ny, pitch_m, band_limit_cpm=None) -> np.ndarray:
        img = self._prefiltered(0.5 / pitch_m if band_limit_cpm is None else band_limit_cpm)
        h, w = img.shape
        xs = x0_m + pitch_m * np.arange(nx)
        ys = y0_m + pitch_m * np.arange(ny)
        # world -> pixel-centre coordinates (column c at x = (c + 0.5 - w/2) ps; row r at
        # y = (h/2 - r - 0.5) ps)
        col = xs / self.pixel_size_m + w / 2 - 0.5
        row = h / 2 - 0.5 - ys / self.pixel_size_m
        return bilinear_wrap(img, row, col)

    def with_pixel_size(self, pixel_size_m: float) -> Texture:
        return Texture(self.image, pixel_size_m, self.name, self.label)


@dataclass(frozen=True, eq=False)
class TileMosaic(Ground):
    """Random tiles from a set of textures laid on a square grid (as the paper's panoramas).

    World tile (i, j) of side ``tile_m`` shows texture ``choice(i, j)`` from ``textures``,
    with a random offset into it; the choice is a hash of (seed, i, j), so any region is
    reproducible without storing the mosaic.
    """

    textures: Sequence[Texture]
    tile_m: float = 0.25
    seed: int = 0
    name: str = "mosaic"

    def __post_init__(self) -> None:
        if not self.textures:
            raise TextureError("a TileMosaic needs at least one texture")
        if not (self.tile_m > 0 and math.isfinite(self.tile_m)):
            raise TextureError(f"TileMosaic.tile_m must be positive, got {self.tile_m!r}")

    @property
    def finest_pixel_m(self) -> float:
        return min(t.pixel_size_m for t in self.textures)

    @property
    def sources(self) -> tuple[Texture, ...]:
        return tuple(self.textures)

    def _choice(self, i: int, j: int) -> tuple[int, float, float]:
        h = hashlib.blake2b(f"{self.seed}:{i}:{j}".encode(), digest_size=12).digest()
        k = int.from_bytes(h[:4], "little") % len(self.textures)
        ox = int.from_bytes(h[4:8], "little") / 2**32
        oy = int.from_bytes(h[8:12], "little") / 2**32
        return k, ox, oy

    def texture_index(self, x_m, y_m) -> np.ndarray:
        """Index into ``textures`` of the tile under each point (x, y), m: the choice
        :meth:`raster` draws the tile with (evaluated once per distinct tile)."""
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        x, y = np.broadcast_arrays(x, y)
        ti = np.floor(x / self.tile_m).astype(np.int64)
        tj = np.floor(y / self.tile_m).astype(np.int64)
        pairs, inv = np.unique(np.stack([ti, tj], -1).reshape(-1, 2), axis=0, return_inverse=True)
        k = np.array([self._choice(int(i), int(j))[0] for i, j in pairs], dtype=np.int64)
        return k[inv.reshape(-1)].reshape(x.shape)

    def raster(self, x0_m, y0_m, nx, ny, pitch_m, band_limit_cpm=None) -> np.ndarray:
        out = np.empty((ny, nx), dtype=np.float32)
        xs = x0_m + pitch_m * np.arange(nx)
        ys = y0_m + pitch_m * np.arange(ny)
        ti = np.floor(xs / self.tile_m).astype(int)
        tj = np.floor(ys / self.tile_m).astype(int)
        for i in np.unique(ti):
            cols = np.nonzero(ti == i)[0]
            for j in np.unique(tj):
                rows = np.nonzero(tj == j)[0]
                k, ox, oy = self._choice(int(i), int(j))
                tex = self.textures[k]
                ex, ey = tex.extent_m
                # local texture coordinates: tile origin maps to a random point of the texture
                lx0 = xs[cols[0]] - i * self.tile_m + ox * ex
                ly0 = ys[rows[0]] - j * self.tile_m + oy * ey
                out[np.ix_(rows, cols)] = tex.raster(
                    lx0, ly0, len(cols), len(rows), pitch_m, band_limit_cpm
                )
        return out


def bilinear_wrap(img: np.ndarray, row: np.ndarray, col: np.ndarray) -> np.ndarray:
    """(len(row), len(col)) bilinear samples of a periodic image at the pixel-centre
    coordinates row x col (a regular, axis-aligned grid): separable, rows then columns.
    Equal to ``ndimage.map_coordinates(img, meshgrid(row, col), order=1, mode="grid-wrap")``
    (tests/optics/test_optics_io.py compares them); in torch for its threads and fused lerp."""
    h, w = img.shape
    src = torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32))

    def taps(pos: np.ndarray, n: int):
        i0 = np.floor(pos)
        fr = torch.from_numpy((pos - i0).astype(np.float32))
        i0 = i0.astype(np.int64) % n
        return torch.from_numpy(i0), torch.from_numpy((i0 + 1) % n), fr

    r0, r1, fr = taps(np.asarray(row, dtype=np.float64), h)
    c0, c1, fc = taps(np.asarray(col, dtype=np.float64), w)
    tmp = torch.lerp(src[r0], src[r1], fr[:, None])  # (ny, w)
    return torch.lerp(tmp[:, c0], tmp[:, c1], fc[None, :]).numpy()


# ------------------------------------------------------------------------------- loading
def _to_grey(arr: np.ndarray, source: str) -> np.ndarray:
    a = np.asarray(arr)
    if a.size == 0:
        raise TextureError(f"{source}: empty image")
    if a.dtype.kind in "ui":
        a = a.astype(np.float64) / np.iinfo(a.dtype).max
    elif a.dtype.kind == "f":
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise TextureError(f"{source}: image has non-finite values")
        top = a.max()
        if top > 1.0:  # HDR / linear float image: normalise its brightness to [0, 1]
            a = a / top
    elif a.dtype.kind == "b":
        a = a.astype(np.float64)
    else:
        raise TextureError(f"{source}: unsupported pixel type {a.dtype}")
    if a.ndim == 3:
        if a.shape[2] == 4:
            a = a[..., :3]
        if a.shape[2] == 3:
            a = a @ np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance
        elif a.shape[2] == 1:
            a = a[..., 0]
        else:
            raise TextureError(f"{source}: cannot read {a.shape[2]} channels as grey")
    if a.ndim != 2:
        raise TextureError(f"{source}: need a 2-D image, got shape {a.shape}")
    return np.clip(a, 0.0, 1.0).astype(np.float32)


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as f:
            ch = f.channels()
            if "RGB" in ch:
                return np.asarray(ch["RGB"].pixels)
            if "RGBA" in ch:
                return np.asarray(ch["RGBA"].pixels)
            for key in ("Y", "R", "L"):
                if key in ch:
                    return np.asarray(ch[key].pixels)
            first = next(iter(ch.values()))
            return np.asarray(first.pixels)
    except TextureError:
        raise
    except Exception as e:  # OpenEXR raises a variety of errors for bad files
        raise TextureError(f"{path}: not a readable EXR image: {e}") from e


def read_image(path: str | Path) -> np.ndarray:
    """Grey float32 [0, 1] image from PNG, JPEG, TIFF, BMP or EXR; errors name the file."""
    path = Path(path)
    if not path.exists():
        raise TextureError(f"texture file not found: {str(path)!r}")
    if path.is_dir():
        raise TextureError(f"{str(path)!r} is a folder; use load_texture_set for folders")
    if path.stat().st_size == 0:
        raise TextureError(f"{str(path)!r}: empty file")
    if path.suffix.lower() == ".exr":
        return _to_grey(_read_exr(path), str(path))
    import imageio.v3 as iio

    try:
        arr = iio.imread(path)
    except Exception as e:  # imageio raises many types for bad files
        # imageio's message lists plugins to pip install: misleading for a damaged file
        kind = path.suffix.lower().lstrip(".").upper() or "image"
        raise TextureError(
            f"{str(path)!r}: not a readable image (damaged, or not a {kind} file; "
            f"{type(e).__name__})"
        ) from e
    if arr.ndim == 3 and arr.shape[0] < 5 and arr.shape[-1] > 5:  # multi-page TIFF
        arr = arr[0]
    return _to_grey(arr, str(path))


def load_texture(
    path: str | Path, pixel_size_m: float = DEFAULT_PIXEL_SIZE_M, label: str = ""
) -> Texture:
    """One image file as a :class:`Texture` of the given physical pixel size."""
    path = Path(path)
    return Texture(read_image(path), pixel_size_m, name=path.stem, label=label)


def _read_labels(folder: Path) -> dict[str, str] | None:
    for name in LABEL_FILES:
        p = folder / name
        if p.exists():
            labels: dict[str, str] = {}
            delim = "\t" if p.suffix == ".tsv" else ","
            with open(p, newline="") as fh:
                for i, row in enumerate(csv.reader(fh, delimiter=delim), start=1):
                    if not row or row[0].strip().startswith("#"):
                        continue
                    if len(row) == 1 and " " in row[0]:
                        row = row[0].split()
                    if len(row) < 2:
                        raise TextureError(f"{p}: line {i} needs 'file,label', got {row!r}")
                    if i == 1 and row[0].strip().lower() in ("file", "filename", "image", "path"):
                        continue
                    labels[row[0].strip()] = row[1].strip()
            return labels
    return None


def load_texture_set(
    folder: str | Path, pixel_size_m: float = DEFAULT_PIXEL_SIZE_M
) -> list[Texture]:
    """Every image in a folder, labelled by material category.

    Two layouts are read (the Matador data set's material-per-image organisation): images in
    one sub-folder per category (``folder/<category>/*.png``), or images with a label file
    (``labels.csv``/``labels.txt``/``labels.tsv``: ``file,label`` per line, optional header).
    Images directly in ``folder`` without a label file get the label "".
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise TextureError(f"texture folder not found: {str(folder)!r}")
    labels = _read_labels(folder) or {}
    out: list[Texture] = []
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
            rel = p.relative_to(folder)
            label = labels.get(str(rel), labels.get(p.name, ""))
            if not label and len(rel.parts) > 1:
                label = rel.parts[0]
            t = load_texture(p, pixel_size_m, label=label)
            out.append(Texture(t.image, pixel_size_m, name=str(rel.with_suffix("")), label=label))
    if not out:
        raise TextureError(f"{str(folder)!r} holds no images ({', '.join(IMAGE_SUFFIXES)})")
    missing = [k for k in labels if not (folder / k).exists()]
    if missing:
        raise TextureError(f"{folder}: label file lists missing image(s) {missing[:5]}")
    return out


# ----------------------------------------------------------------------------- built-ins
def _normalise(a: np.ndarray, lo: float = 0.1, hi: float = 0.9) -> np.ndarray:
    a = a - a.min()
    a = a / max(a.max(), 1e-12)
    return (lo + (hi - lo) * a).astype(np.float32)


def fractal_noise(n: int = 1024, beta: float = 2.0, seed: int = 0) -> np.ndarray:
    """Isotropic 1/f^beta noise (power spectrum ~ |k|^-beta), periodic, in [0.1, 0.9]."""
    rng = np.random.default_rng(seed)
    kx = np.fft.fftfreq(n)[None, :]
    ky = np.fft.fftfreq(n)[:, None]
    k = np.sqrt(kx**2 + ky**2)
    k[0, 0] = 1.0
    amp = k ** (-beta / 2)
    amp[0, 0] = 0.0
    ph = np.fft.fft2(rng.standard_normal((n, n)))
    a = np.real(np.fft.ifft2(ph * amp))
    return _normalise(a)


def white_noise(n: int = 512, seed: int = 0) -> np.ndarray:
    """Spectrally flat noise (independent uniform pixels) in [0.1, 0.9]."""
    rng = np.random.default_rng(seed)
    return (0.1 + 0.8 * rng.random((n, n))).astype(np.float32)


def pebbles(n: int = 1024, cells: int = 180, seed: int = 0) -> np.ndarray:
    """Cellular (Worley) pebbles: shaded stones with dark gaps, periodic."""
    rng = np.random.default_rng(seed)
    pts = rng.random((cells, 2)) * n
    tone = rng.uniform(0.3, 1.0, cells)
    # periodic nearest-seed search via tiled copies
    offs = np.array([(dx, dy) for dx in (-n, 0, n) for dy in (-n, 0, n)])
    allp = (pts[None, :, :] + offs[:, None, :]).reshape(-1, 2)
    alltone = np.tile(tone, len(offs))
    from scipy.spatial import cKDTree

    yy, xx = np.mgrid[0:n, 0:n]
    q = np.stack([xx.ravel() + 0.5, yy.ravel() + 0.5], 1)
    d, idx = cKDTree(allp).query(q, k=2)
    edge = np.clip((d[:, 1] - d[:, 0]) / 6.0, 0, 1)  # dark mortar between stones
    dome = np.clip(1.0 - d[:, 0] / (1.2 * n / math.sqrt(cells)), 0, 1) ** 0.5
    a = alltone[idx[:, 0]] * (0.6 + 0.4 * dome) * edge
    a = a.reshape(n, n) + 0.03 * rng.standard_normal((n, n))
    return _normalise(a)


def tiles(n: int = 1024, brick_w: int = 96, brick_h: int = 40, seed: int = 0) -> np.ndarray:
    """Running-bond bricks/tiles with mortar lines and per-brick tone, periodic."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:n, 0:n]
    row = yy // brick_h
    shift = (row % 2) * (brick_w // 2)
    col = (xx + shift) // brick_w
    nrow, ncol = n // brick_h + 1, n // brick_w + 2
    tone = rng.uniform(0.35, 0.85, (nrow, ncol))
    a = tone[row % nrow, col % ncol]
    mortar = ((yy % brick_h) < 3) | (((xx + shift) % brick_w) < 3)
    a = np.where(mortar, 0.15, a) + 0.04 * ndimage.gaussian_filter(
        rng.standard_normal((n, n)), 1.0, mode="wrap"
    )
    return _normalise(a)


def wood(n: int = 1024, seed: int = 0) -> np.ndarray:
    """Wood grain: rings of a distorted distance field, planks along x."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:n, 0:n] / n
    warp = fractal_noise(n, beta=3.0, seed=seed + 101) - 0.5
    plank = np.floor(yy * 6)
    ring = np.sin(2 * math.pi * (28 * yy + 3.0 * warp + 0.6 * np.sin(2 * math.pi * xx)) + plank)
    a = 0.55 + 0.25 * ring + 0.1 * rng.standard_normal((n, n)) * 0.3
    a = np.where((yy * 6) % 1 < 0.01, 0.1, a)
    return _normalise(a)


def carpet(n: int = 1024, seed: int = 0) -> np.ndarray:
    """Carpet: dense short fibres (anisotropic fine noise) with a weave, periodic."""
    rng = np.random.default_rng(seed)
    fib = ndimage.gaussian_filter(rng.standard_normal((n, n)), (0.6, 2.0), mode="wrap")
    yy, xx = np.mgrid[0:n, 0:n]
    weave = 0.3 * np.sin(2 * math.pi * xx / 8) * np.sin(2 * math.pi * yy / 8)
    return _normalise(fib / fib.std() + weave)


def _skimage_photo(name: str) -> np.ndarray:
    import skimage.data

    return _to_grey(getattr(skimage.data, name)(), f"skimage.data.{name}")


PROCEDURAL_FAMILIES = {
    "fractal": fractal_noise,
    "pebbles": pebbles,
    "tiles": tiles,
    "wood": wood,
    "carpet": carpet,
}
PHOTOS = ("brick", "grass", "gravel")
BUILTIN_NAMES = (*PHOTOS, *PROCEDURAL_FAMILIES, "white")


@lru_cache(maxsize=64)
def _builtin_image(name: str, seed: int) -> np.ndarray:
    if name in PHOTOS:
        return _skimage_photo(name)
    if name == "white":
        return white_noise(512, seed)
    return PROCEDURAL_FAMILIES[name](seed=seed)


def builtin_texture(
    name: str, seed: int = 0, pixel_size_m: float = DEFAULT_PIXEL_SIZE_M
) -> Texture:
    """A built-in texture: scikit-image's ``brick``, ``grass``, ``gravel`` photographs or a
    seeded procedural family (``fractal``, ``pebbles``, ``tiles``, ``wood``, ``carpet``,
    ``white``). ``name-<seed>`` selects a seed too (``fractal-3``)."""
    base, _, s = name.partition("-")
    if s:
        try:
            seed = int(s)
        except ValueError as e:
            raise TextureError(f"bad built-in texture name {name!r} (seed must be an int)") from e
    if base not in BUILTIN_NAMES:
        raise TextureError(f"unknown built-in texture {name!r}; choose from {BUILTIN_NAMES}")
    img = _builtin_image(base, seed)
    label = base
    tag = base if base in PHOTOS else f"{base}-{seed}"
    return Texture(img, pixel_size_m, name=tag, label=label)


def resolve_texture(spec: str, pixel_size_m: float | None = None) -> Texture | list[Texture]:
    """A ``--texture`` argument: a built-in name, an image file, or a folder of images."""
    p = Path(spec)
    ps = DEFAULT_PIXEL_SIZE_M if pixel_size_m is None else pixel_size_m
    if p.is_dir():
        return load_texture_set(p, ps)
    if p.suffix.lower() in IMAGE_SUFFIXES or p.exists():
        return load_texture(p, ps)
    return builtin_texture(spec, pixel_size_m=ps)


# ------------------------------------------------------------------------------- splits
@dataclass(frozen=True)
class TextureSplit:
    """Textures split by texture (never a texture in two splits)."""

    train: tuple[Texture, ...]
    val: tuple[Texture, ...]
    test: tuple[Texture, ...]

    def names(self) -> dict[str, list[str]]:
        return {k: [t.name for t in getattr(self, k)] for k in ("train", "val", "test")}


def split_textures(
    textures: Sequence[Texture], fractions=(0.7, 0.1, 0.2), seed: int = 0
) -> TextureSplit:
    """Split by texture, stratified by label, deterministic for a seed.

    Within each label the textures are shuffled by a hash of (seed, name) and dealt into
    train/val/test in the given proportions; every split gets at least one texture when
    there are at least three.
    """
    if len(textures) < 3:
        raise TextureError(f"need at least 3 textures to split, got {len(textures)}")
    if abs(sum(fractions) - 1) > 1e-9 or min(fractions) < 0:
        raise TextureError(f"split fractions must be >= 0 and sum to 1, got {fractions!r}")
    names = [t.name for t in textures]
    if len(set(names)) != len(names):
        raise TextureError("texture names must be unique to split by texture")

    def key(t: Texture) -> str:
        return hashlib.sha1(f"{seed}:{t.name}".encode()).hexdigest()

    ordered = sorted(textures, key=lambda t: (t.label, key(t)))
    # deal round-robin across labels with a cumulative quota so proportions hold globally
    by_label: dict[str, list[Texture]] = {}
    for t in ordered:
        by_label.setdefault(t.label, []).append(t)
    interleaved = []
    lists = list(by_label.values())
    while any(lists):
        for lst in lists:
            if lst:
                interleaved.append(lst.pop(0))
    n = len(interleaved)
    n_val = max(1, round(fractions[1] * n))
    n_test = max(1, round(fractions[2] * n))
    n_train = n - n_val - n_test
    if n_train < 1:
        raise TextureError(f"too few textures ({n}) for split {fractions!r}")
    out = {"train": [], "val": [], "test": []}
    quota = {"train": n_train, "val": n_val, "test": n_test}
    order = ["test", "val", "train"]
    for i, t in enumerate(interleaved):
        # pick the split furthest behind its target share
        best = min(order, key=lambda s: (len(out[s]) - quota[s] * (i + 1) / n, order.index(s)))
        if len(out[best]) >= quota[best]:
            best = next(s for s in order if len(out[s]) < quota[s])
        out[best].append(t)
    return TextureSplit(tuple(out["train"]), tuple(out["val"]), tuple(out["test"]))


def builtin_texture_set(
    seeds_per_family: int = 4, pixel_size_m: float = DEFAULT_PIXEL_SIZE_M
) -> list[Texture]:
    """The three scikit-image photographs plus ``seeds_per_family`` of each procedural family."""
    out = [builtin_texture(p, pixel_size_m=pixel_size_m) for p in PHOTOS]
    for fam in PROCEDURAL_FAMILIES:
        out += [builtin_texture(fam, s, pixel_size_m) for s in range(seeds_per_family)]
    return out
