"""Texture and trajectory loading: formats, folders, splits and clear errors."""

import numpy as np
import pytest

from optics.textures import (
    Texture,
    TextureError,
    TileMosaic,
    builtin_texture,
    builtin_texture_set,
    load_texture,
    load_texture_set,
    resolve_texture,
    split_textures,
)
from optics.trajectory import Trajectory, TrajectoryError, load_trajectory, straight_run


def _write_png(path, arr):
    import imageio.v3 as iio

    iio.imwrite(path, arr)


def test_image_formats_load_as_grey(tmp_path):
    rng = np.random.default_rng(0)
    rgb = (rng.random((40, 50, 3)) * 255).astype(np.uint8)
    _write_png(tmp_path / "a.png", rgb)
    t = load_texture(tmp_path / "a.png", 1e-3)
    assert t.image.shape == (40, 50)
    expect = (rgb.astype(float) / 255) @ np.array([0.2126, 0.7152, 0.0722])
    np.testing.assert_allclose(t.image, expect, atol=1e-6)
    import imageio.v3 as iio

    g16 = (rng.random((20, 30)) * 65535).astype(np.uint16)
    iio.imwrite(tmp_path / "b.tif", g16)
    np.testing.assert_allclose(load_texture(tmp_path / "b.tif").image, g16 / 65535, atol=1e-6)
    iio.imwrite(tmp_path / "c.jpg", rgb)
    assert load_texture(tmp_path / "c.jpg").image.shape == (40, 50)


def test_exr_loads(tmp_path):
    import OpenEXR

    img = np.linspace(0, 4, 64 * 32, dtype=np.float32).reshape(32, 64)
    with OpenEXR.File(
        {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, {"Y": img}
    ) as f:
        f.write(str(tmp_path / "h.exr"))
    t = load_texture(tmp_path / "h.exr")
    np.testing.assert_allclose(t.image, img / 4, atol=1e-6)  # HDR normalised by its maximum


@pytest.mark.parametrize(
    "content,match", [(b"", "empty file"), (b"this is not an image", "not a readable image")]
)
def test_bad_image_files_named(tmp_path, content, match):
    p = tmp_path / "bad.png"
    p.write_bytes(content)
    with pytest.raises(TextureError, match=match) as e:
        load_texture(p)
    assert "bad.png" in str(e.value)


def test_missing_and_empty_folder(tmp_path):
    with pytest.raises(TextureError, match="not found"):
        load_texture(tmp_path / "nope.png")
    with pytest.raises(TextureError, match="holds no images"):
        load_texture_set(tmp_path)


def test_labelled_folders(tmp_path):
    rng = np.random.default_rng(1)
    for cat in ("wood", "stone"):
        (tmp_path / "cat" / cat).mkdir(parents=True)
        for i in range(2):
            _write_png(
                tmp_path / "cat" / cat / f"{i}.png", (rng.random((8, 8)) * 255).astype(np.uint8)
            )
    ts = load_texture_set(tmp_path / "cat")
    assert sorted(t.label for t in ts) == ["stone", "stone", "wood", "wood"]
    flat = tmp_path / "flat"
    flat.mkdir()
    for i in range(3):
        _write_png(flat / f"t{i}.png", (rng.random((8, 8)) * 255).astype(np.uint8))
    (flat / "labels.csv").write_text("file,label\nt0.png,carpet\nt1.png,carpet\nt2.png,metal\n")
    labels = {t.name: t.label for t in load_texture_set(flat)}
    assert labels == {"t0": "carpet", "t1": "carpet", "t2": "metal"}
    (flat / "labels.csv").write_text("t9.png,carpet\n")
    with pytest.raises(TextureError, match="missing image"):
        load_texture_set(flat)


@pytest.mark.slow
def test_split_is_by_texture_and_deterministic():
    ts = builtin_texture_set(4)
    s1, s2 = split_textures(ts, seed=3), split_textures(ts, seed=3)
    assert s1.names() == s2.names()
    names = s1.names()
    allnames = names["train"] + names["val"] + names["test"]
    assert len(allnames) == len(set(allnames)) == len(ts)
    assert all(names[k] for k in ("train", "val", "test"))


def test_raster_is_band_limited_and_tiles():
    # a texture of pure fine stripes (period 2 px) vanishes when rastered at 4x the pitch
    x = np.arange(256)
    img = np.tile(0.5 + 0.4 * np.cos(np.pi * x), (256, 1)).astype(np.float32)
    t = Texture(img, 1e-3)
    coarse = t.raster(0.0, 0.0, 50, 50, 4e-3)
    assert np.abs(coarse - 0.5).max() < 0.01  # no alias of the stripes survives
    fine = t.raster(0.5e-3, 0.5e-3, 50, 50, 1e-3)  # on pixel centres
    assert np.abs(fine - 0.5).max() > 0.3
    # repetition: a shift by the texture's width is the identity
    ex = t.extent_m[0]
    np.testing.assert_allclose(
        t.raster(0.01, 0.0, 20, 20, 2e-3), t.raster(0.01 + ex, 0.0, 20, 20, 2e-3), atol=1e-6
    )


def test_separable_raster_equals_scipy_map_coordinates():
    """The raster's separable bilinear lookup against scipy's general one (periodic), at
    coordinates that wrap on both sides, with fractional and negative offsets."""
    from scipy import ndimage

    from optics.textures import bilinear_wrap

    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (37, 53)).astype(np.float32)
    row = np.linspace(-41.3, 80.7, 97)
    col = -17.25 + 0.61 * np.arange(211)
    rr, cc = np.meshgrid(row, col, indexing="ij")
    want = ndimage.map_coordinates(img, [rr, cc], order=1, mode="grid-wrap")
    np.testing.assert_allclose(bilinear_wrap(img, row, col), want, rtol=0, atol=2e-6)


def test_mosaic_is_reproducible_and_uses_every_texture():
    ts = [
        Texture(np.full((16, 16), v, dtype=np.float32), 1e-3, name=str(v)) for v in (0.2, 0.5, 0.8)
    ]
    m = TileMosaic(ts, tile_m=0.01, seed=2)
    r = m.raster(-0.2, -0.2, 200, 200, 2e-3)
    assert np.allclose(r, TileMosaic(ts, tile_m=0.01, seed=2).raster(-0.2, -0.2, 200, 200, 2e-3))
    assert set(np.round(r.astype(float), 3).ravel().tolist()) == {0.2, 0.5, 0.8}


def test_texture_index_names_the_texture_each_raster_pixel_shows():
    vals = (0.2, 0.5, 0.8)
    ts = [Texture(np.full((16, 16), v, dtype=np.float32), 1e-3, name=str(v)) for v in vals]
    m = TileMosaic(ts, tile_m=0.01, seed=2)
    pitch = 2e-3
    # pixel centres well inside tiles (the band limit blurs a pixel pitch across tile edges)
    r = m.raster(-0.2, -0.2, 200, 200, pitch, band_limit_cpm=1e4)
    xs, ys = -0.2 + pitch * np.arange(200), -0.2 + pitch * np.arange(200)
    xx, yy = np.meshgrid(xs, ys)
    k = m.texture_index(xx, yy)
    assert k.shape == xx.shape and set(np.unique(k)) == {0, 1, 2}
    inner = (np.abs((xx / 0.01) % 1 - 0.5) < 0.3) & (np.abs((yy / 0.01) % 1 - 0.5) < 0.3)
    np.testing.assert_allclose(r[inner], np.asarray(vals, np.float32)[k[inner]], atol=1e-3)
    # one texture: index 0 everywhere, broadcast like the coordinates
    assert ts[0].texture_index(xx[:3], 0.0).tolist() == np.zeros((3, 200), int).tolist()
    assert m.sources == tuple(ts) and ts[1].sources == (ts[1],)


def test_builtin_names_and_errors():
    assert builtin_texture("fractal-3").name == "fractal-3"
    assert isinstance(resolve_texture("gravel"), Texture)
    with pytest.raises(TextureError, match="unknown built-in"):
        builtin_texture("marble")
    with pytest.raises(TextureError, match=r"\[0, 1\]"):
        Texture(np.full((4, 4), 2.0, dtype=np.float32))


def test_trajectory_csv_npz_round_trip(tmp_path):
    tr = straight_run(0.3, 0.05, 1000.0, 0.06)
    for name in ("t.csv", "t.npz"):
        tr.save(tmp_path / name)
        back = load_trajectory(tmp_path / name)
        np.testing.assert_allclose(back.poses, tr.poses)


@pytest.mark.parametrize(
    "text,match",
    [
        ("t,x,y,yaw\n0,0,0,0\n", r"missing column\(s\) \['h'\]"),
        ("t,x,y,yaw,h\n0,0,0,0,0.06\n0.001,nan,0,0,0.06\n", "non-finite"),
        ("t,x,y,yaw,h\n0,0,0,0,0.06\n0,0,0,0,0.06\n", "not strictly increasing"),
        ("t,x,y,yaw,h\n0,0,0,0,0.06\n0.001,0,0,0,-1\n", "height h must be positive"),
        ("t,x,y,yaw,h\n0,0,0,zero,0.06\n", "not a number"),
    ],
)
def test_bad_trajectory_files(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(TrajectoryError, match=match) as e:
        load_trajectory(p)
    assert "bad.csv" in str(e.value)


def test_trajectory_body_speed():
    tr = Trajectory.from_poses(
        np.stack(
            [
                np.arange(100) / 100,
                np.arange(100) * 0.002,
                np.zeros(100),
                np.zeros(100),
                np.full(100, 0.06),
            ],
            1,
        )
    )
    v, w = tr.body_speed()
    np.testing.assert_allclose(v, 0.2)
    np.testing.assert_allclose(w, 0.0)


def test_band_limit_rounds_down_and_filtered_copies_are_shared():
    """Windows at continuously varying heights ask for continuously varying band limits: they
    share filtered copies on a 1/16-octave lattice, always at or below the limit asked for
    (a cosine just above it is gone, one well inside it passes untouched)."""
    n, k_hi, k_lo = 256, 60, 20  # cycles per texture: on the FFT grid, the filter acts exactly
    lattice = 2.0 ** (125 / 16)  # cycles/m
    b = 1.02 * lattice  # a limit 2 % above a lattice point, 2.3 % below the next
    px = k_hi / (n * 1.001 * b)  # the high cosine sits 0.1 % above the limit
    x = np.arange(n)
    img = 0.5 + 0.2 * np.cos(2 * np.pi * k_hi * x / n) + 0.2 * np.cos(2 * np.pi * k_lo * x / n)
    t = Texture(np.tile(img, (n, 1)).astype(np.float32), px)

    def amplitudes(limit):
        spec = np.abs(np.fft.rfft(t._prefiltered(float(limit))[0].astype(np.float64)))
        return spec[k_hi] / (n / 2), spec[k_lo] / (n / 2)

    hi, lo = amplitudes(b)
    assert hi < 1e-4, hi  # rounded up to the next lattice point, 1.5e-3 would leak
    assert abs(lo - 0.2) < 1e-4, lo  # k_lo is at 0.33 of the limit: flat pass band
    for limit in b * np.linspace(0.8, 1.0, 40):
        assert amplitudes(limit)[0] < 1e-4, limit
    # 0.8..1.0 spans 0.32 octave: at most 7 lattice points, not 40 FFTs
    assert len(t._blur_cache) <= 7
