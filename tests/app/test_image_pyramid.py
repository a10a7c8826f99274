"""The image pyramid's builders and readers (app.view.image_pyramid), without Qt.

Both builders (libvips and the Pillow fallback) must give the same pyramid; a tiled TIFF,
8 or 16 bits, BigTIFF or not, is read in place without a build; 16-bit samples reach image
matching at their full range while the display gets an 8-bit view.
"""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import tifffile
from PIL import Image
from scipy import ndimage

from triplet_at.app.view import image_pyramid
from triplet_at.app.view.image_pyramid import ImagePyramid, ImagePyramidError, TileCache

HAVE_PYVIPS = image_pyramid._import_pyvips() is not None
needs_pyvips = pytest.mark.skipif(not HAVE_PYVIPS, reason="pyvips (libvips) is not installed")


@pytest.fixture(autouse=True)
def isolated_cache(tmp_path, monkeypatch):
    """Every test gets its own pyramid cache and a fresh registry of open pyramids."""
    monkeypatch.setenv("TRIPLET_AT_CACHE_DIR", str(tmp_path / "cache"))
    ImagePyramid.forget_open()
    yield tmp_path / "cache"
    ImagePyramid.forget_open()


def _test_image(w: int, h: int, rgb: bool = True) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    r = (x * 7 + y * 3) % 256
    g = (x ^ y) % 256
    b = (np.hypot(x - w / 2, y - h / 2) * 2) % 256
    return (np.stack([r, g, b], axis=2) if rgb else r).astype(np.uint8)


def _levels(pyr: ImagePyramid) -> list[np.ndarray]:
    return [pyr.region(k, 0, 0, *pyr.level_size(k)) for k in range(pyr.n_levels)]


def _open(path, backend, tmp_path, tile_size):
    ImagePyramid.forget_open()
    return ImagePyramid.open(path, cache_dir=tmp_path / f"cache-{backend}", tile_size=tile_size,
                             tile_cache=TileCache(), background=False, backend=backend)


@needs_pyvips
@pytest.mark.parametrize("w, h, rgb, tile", [(1000, 701, True, 128), (999, 333, False, 64), (77, 1025, True, 64)])
def test_pyvips_and_pillow_build_the_same_pyramid(tmp_path, w, h, rgb, tile):
    """Odd sizes on purpose: the partial edge pixels of every level agree too."""
    arr = _test_image(w, h, rgb)
    path = tmp_path / "photo.png"
    Image.fromarray(arr).save(path)
    vips, pillow = _open(path, "pyvips", tmp_path, tile), _open(path, "pillow", tmp_path, tile)
    assert (vips.backend, pillow.backend) == ("pyvips", "pillow")
    assert vips.n_levels == pillow.n_levels == image_pyramid.n_levels_for(w, h, tile)
    for k, (a, b) in enumerate(zip(_levels(vips), _levels(pillow))):
        assert a.shape == b.shape and (a.shape[1], a.shape[0]) == image_pyramid.level_size(w, h, k)
        assert np.abs(a.astype(int) - b.astype(int)).max() <= 1, f"level {k}"  # within rounding
    np.testing.assert_array_equal(_levels(vips)[0], arr)  # lossless
    # level 1 is the 2 x 2 box mean
    even = arr[: h // 2 * 2, : w // 2 * 2].astype(float)
    box = even.reshape(h // 2, 2, w // 2, 2, *arr.shape[2:]).mean(axis=(1, 3))
    assert np.abs(_levels(vips)[1][: h // 2, : w // 2] - box).max() <= 0.5 + 1e-9


@pytest.mark.parametrize("backend", ["pyvips", "pillow"])
def test_the_cache_is_a_standard_pyramidal_tiff(tmp_path, backend):
    if backend == "pyvips" and not HAVE_PYVIPS:
        pytest.skip("pyvips (libvips) is not installed")
    Image.fromarray(_test_image(700, 500)).save(tmp_path / "photo.png")
    pyr = _open(tmp_path / "photo.png", backend, tmp_path, 128)
    meta = json.loads((pyr.entry_dir / "meta.json").read_text())
    assert meta["version"] == image_pyramid.CACHE_FORMAT_VERSION and meta["backend"] == backend
    with tifffile.TiffFile(pyr.entry_dir / image_pyramid.PYRAMID_FILE) as tif:
        assert tif.is_bigtiff
        pages = list(tif.pages)
        assert len(pages) == pyr.n_levels == 4
        assert all(p.is_tiled and (p.tilewidth, p.tilelength) == (128, 128) for p in pages)
        assert [p.is_reduced for p in pages] == [False, True, True, True]
        assert pages[0].compression == tifffile.COMPRESSION.ADOBE_DEFLATE
        np.testing.assert_array_equal(pages[0].asarray()[:500, :700], _test_image(700, 500))


def test_pillow_fallback_when_pyvips_is_missing(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyvips", None)  # `import pyvips` raises ImportError
    assert image_pyramid._import_pyvips() is None and image_pyramid.choose_backend() == "pillow"
    arr = _test_image(600, 401)
    Image.fromarray(arr).save(tmp_path / "photo.png")
    pyr = ImagePyramid.open(tmp_path / "photo.png", tile_size=128, background=False)
    assert pyr.backend == "pillow" and pyr.is_complete and pyr.n_levels == 4
    np.testing.assert_array_equal(pyr.region(0, 0, 0, 600, 401), arr)
    assert pyr.region(3, 0, 0, 75, 51).shape == (51, 75, 3)
    with pytest.raises(ImagePyramidError, match="pyvips"):
        ImagePyramid.open(tmp_path / "photo.png", tile_size=64, backend="pyvips")
    with pytest.raises(ValueError, match="unknown pyramid backend"):
        ImagePyramid.open(tmp_path / "photo.png", backend="gdal")


@pytest.mark.parametrize("backend", ["pyvips", "pillow"])
def test_a_16_bit_png_keeps_its_values_for_matching(tmp_path, backend):
    if backend == "pyvips" and not HAVE_PYVIPS:
        pytest.skip("pyvips (libvips) is not installed")
    deep = ((np.arange(300 * 201, dtype=np.uint32).reshape(201, 300) * 37) % 60000).astype(np.uint16)
    Image.fromarray(deep).save(tmp_path / "deep.png")
    pyr = _open(tmp_path / "deep.png", backend, tmp_path, 64)
    assert pyr.dtype == np.uint16 and pyr.display_max == deep.max()
    np.testing.assert_array_equal(pyr.read_full_resolution(0, 0, 300, 201), deep)
    shown = pyr.region(0, 0, 0, 300, 201)
    assert shown.dtype == np.uint8
    np.testing.assert_allclose(shown, deep * (255.0 / deep.max()), atol=0.51)
    assert pyr.region(2, 0, 0, 75, 51).dtype == np.uint8


def _write_tiled_tiff(path, data, tile, levels="pages", compression="zlib", **kwargs):
    """A scanner-like tiled TIFF: level 0, and its reduced levels as pages, as SubIFDs or none."""
    reduced = []
    cur = data
    while levels != "none" and max(cur.shape[:2]) > tile:
        cur = image_pyramid._halve_array(cur)
        reduced.append(cur)
    photometric = "rgb" if data.ndim == 3 else "minisblack"
    opts = dict(tile=(tile, tile), photometric=photometric, compression=compression, metadata=None, **kwargs)
    with tifffile.TiffWriter(path, bigtiff=True) as tif:
        tif.write(data, subifds=len(reduced) if levels == "subifds" else None, **opts)
        for lvl in reduced:
            tif.write(lvl, subfiletype=1, **opts)
    return [data] + reduced


@pytest.mark.parametrize("levels", ["pages", "subifds", "none"])
def test_a_tiled_16_bit_bigtiff_is_read_in_place(tmp_path, isolated_cache, levels):
    rng = np.random.default_rng(7)
    data = (rng.integers(0, 50000, (700, 900)) + np.arange(900) * 10).astype(np.uint16)
    path = tmp_path / "scan.tif"
    written = _write_tiled_tiff(path, data, 256, levels)
    pyr = ImagePyramid.open(path, tile_size=512)
    assert pyr.in_place and pyr.is_complete and not pyr.from_cache and pyr.backend is None
    assert not isolated_cache.exists()  # nothing built, nothing cached
    assert pyr.size == (900, 700) and pyr.mode == "L" and pyr.dtype == np.uint16
    assert pyr.tile_size == 256 and pyr.n_levels == 3  # the file's tiles: 900 -> 450 -> 225
    # the 16-bit values reach matching as they are stored
    np.testing.assert_array_equal(pyr.read_full_resolution(0, 0, 900, 700), data)
    np.testing.assert_array_equal(pyr.read_full_resolution(250, 240, 530, 520), data[240:520, 250:530])
    assert pyr.read_full_resolution(0, 0, 900, 700).max() > 255
    # the display gets an 8-bit view, white at the coarsest level's maximum (no pass over
    # level 0); the coarse levels are the file's own (or reduced from its coarsest)
    assert pyr.region(0, 0, 0, 900, 700).dtype == np.uint8
    assert pyr.display_max == written[-1].max()
    for k in range(1, 3):
        w, h = pyr.level_size(k)
        expected = written[k] if k < len(written) else image_pyramid._halve_array(
            written[-1] if k == len(written) else image_pyramid._halve_array(written[-1]))
        assert (h, w) == expected.shape
        shown = np.minimum(expected * (255.0 / pyr.display_max), 255)
        np.testing.assert_allclose(pyr.region(k, 0, 0, w, h), shown, atol=0.51)


def test_a_tiled_rgb_tiff_is_read_in_place_and_a_striped_one_is_built(tmp_path, isolated_cache):
    arr = _test_image(640, 480)
    _write_tiled_tiff(tmp_path / "tiled.tif", arr, 128, "pages")
    pyr = ImagePyramid.open(tmp_path / "tiled.tif", background=False)
    assert pyr.in_place and pyr.mode == "RGB" and pyr.dtype == np.uint8 and pyr.n_levels == 4
    np.testing.assert_array_equal(pyr.region(0, 0, 0, 640, 480), arr)
    np.testing.assert_array_equal(pyr.tile(0, 4, 3), arr[384:480, 512:640])
    tifffile.imwrite(tmp_path / "strips.tif", arr, photometric="rgb")
    built = ImagePyramid.open(tmp_path / "strips.tif", background=False)
    assert not built.in_place and built.backend in image_pyramid.BACKENDS
    np.testing.assert_array_equal(built.region(0, 0, 0, 640, 480), arr)


def test_16_bit_texture_below_one_grey_level_is_matched_on_the_stored_values(tmp_path):
    """A faint texture (a few 16-bit units on a bright base) is flat in the 8-bit display
    but the least-squares match on the stored 16-bit values finds the known shift."""
    matching = pytest.importorskip("triplet_at.core.matching")
    from triplet_at.app.view.snapping import _window

    rng = np.random.default_rng(3)
    texture = ndimage.gaussian_filter(rng.normal(size=(560, 560)), 2.0)
    field = (30000 + 40 * texture / texture.std()).astype(np.uint16)
    dx, dy = 3, -2  # photo 2 sees the ground of photo 1 moved by (-dx, -dy) px
    _write_tiled_tiff(tmp_path / "one.tif", field[40:540, 40:540], 128)
    _write_tiled_tiff(tmp_path / "two.tif", field[40 + dy:540 + dy, 40 + dx:540 + dx], 128)
    one, two = ImagePyramid.open(tmp_path / "one.tif"), ImagePyramid.open(tmp_path / "two.tif")
    assert one.in_place and two.in_place
    cfg = matching.MatchConfig()
    radius = cfg.half_size_px + cfg.search_radius_px + 8
    xy = (250.5, 260.5)
    img_from, off_from = _window(one, *xy, radius)
    img_to, off_to = _window(two, xy[0] - dx + 1.2, xy[1] - dy - 0.8, radius)  # a click 1.4 px off
    assert img_from.max() > 30000  # the stored values, not the display's
    shown = one.region(0, 200, 200, 300, 300)
    assert len(np.unique(shown)) <= 3  # what the display sees: next to nothing
    result = matching.transfer_point(img_from, xy, img_to, (xy[0] - dx + 1.2, xy[1] - dy - 0.8), cfg,
                                     off_from, off_to)
    assert result.ok, result.message
    assert result.x == pytest.approx(xy[0] - dx, abs=0.05) and result.y == pytest.approx(xy[1] - dy, abs=0.05)


def test_a_damaged_cache_entry_is_rebuilt(tmp_path):
    arr = _test_image(300, 200)
    Image.fromarray(arr).save(tmp_path / "photo.png")
    pyr = ImagePyramid.open(tmp_path / "photo.png", tile_size=64, background=False)
    pyr.close()
    (pyr.entry_dir / image_pyramid.PYRAMID_FILE).write_bytes(b"not a tiff")
    ImagePyramid.forget_open()
    again = ImagePyramid.open(tmp_path / "photo.png", tile_size=64, background=False)
    assert not again.from_cache and again.is_complete
    np.testing.assert_array_equal(again.region(0, 0, 0, 300, 200), arr)


@needs_pyvips
def test_a_format_libvips_does_not_read_is_built_with_pillow(tmp_path):
    arr = _test_image(300, 200)
    Image.fromarray(arr).save(tmp_path / "photo.bmp")  # no BMP loader in the libvips wheel
    pyr = ImagePyramid.open(tmp_path / "photo.bmp", tile_size=64, background=False)
    assert pyr.backend == "pillow"
    np.testing.assert_array_equal(pyr.region(0, 0, 0, 300, 200), arr)
    with pytest.raises(ImagePyramidError, match="cannot build"):  # asked for libvips: no second try
        ImagePyramid.open(tmp_path / "photo.bmp", tile_size=128, background=False, backend="pyvips")


@pytest.mark.parametrize("backend", ["pyvips", "pillow"])
def test_a_tiled_tiff_without_reduced_pages_gets_only_its_reduced_levels_built(tmp_path, monkeypatch, backend):
    """Level 0 of a large tiled TIFF with no overviews stays the file's: only levels 1.. are cached."""
    if backend == "pyvips" and not HAVE_PYVIPS:
        pytest.skip("pyvips (libvips) is not installed")
    monkeypatch.setattr(image_pyramid, "SMALL_LEVEL_PIXELS", 10_000)  # "large" for a test
    rng = np.random.default_rng(11)
    data = rng.integers(1000, 60000, (768, 1024)).astype(np.uint16)
    path = tmp_path / "scan.tif"
    _write_tiled_tiff(path, data, 256, "none")
    pyr = _open(path, backend, tmp_path, 128)
    assert pyr.in_place and pyr.backend == backend and pyr.n_levels == 4 and pyr.dtype == np.uint16
    assert pyr._levels[0].tiff.path == path  # level 0: the scan's own tiles
    np.testing.assert_array_equal(pyr.read_full_resolution(0, 0, 1024, 768), data)
    assert pyr.display_max == data.max()
    with tifffile.TiffFile(pyr.entry_dir / image_pyramid.PYRAMID_FILE) as tif:
        assert [p.shape for p in tif.pages] == [(384, 512), (192, 256), (96, 128)]  # levels 1, 2, 3 only
    expected = data
    for k in range(1, 4):
        expected = image_pyramid._halve_array(expected)
        shown = np.minimum(expected * (255.0 / pyr.display_max), 255)
        np.testing.assert_allclose(pyr.region(k, 0, 0, *pyr.level_size(k)), shown, atol=0.51)
    # the next open finds the reduced levels in the cache and level 0 in the file again
    pyr.close()
    again = _open(path, backend, tmp_path, 128)
    assert again.from_cache and again.in_place
    np.testing.assert_array_equal(again.read_full_resolution(100, 200, 400, 500), data[200:500, 100:400])


@pytest.mark.parametrize("kind", ["lzw", "jpeg", "jpeg-ycbcr"])
def test_scanner_compressions_are_read_in_place(tmp_path, isolated_cache, kind):
    """LZW (16-bit grey) and JPEG (RGB, and YCbCr as libvips writes it) tiled TIFFs, the usual
    scanner outputs, are read in place (tifffile with imagecodecs)."""
    pytest.importorskip("imagecodecs")
    path = tmp_path / "scan.tif"
    if kind == "lzw":
        data = (np.add.outer(np.arange(480), np.arange(640)) * 50).astype(np.uint16)
        _write_tiled_tiff(path, data, 128, "pages", "lzw")
    else:  # smooth colours: JPEG's chroma subsampling would blur the test pattern's fine detail
        y, x = np.mgrid[0:480, 0:640]
        data = np.stack([x * 255 // 639, y * 255 // 479, (x + y) * 255 // 1118], axis=2).astype(np.uint8)
        if kind == "jpeg":
            _write_tiled_tiff(path, data, 128, "pages", "jpeg", compressionargs={"level": 95})
        else:
            if not HAVE_PYVIPS:
                pytest.skip("pyvips (libvips) is not installed")
            import pyvips

            pyvips.Image.new_from_array(data, interpretation="srgb").tiffsave(
                str(path), tile=True, tile_width=128, tile_height=128, pyramid=True, compression="jpeg", Q=75)
    with tifffile.TiffFile(path) as tif:
        assert tif.pages[0].compression == {"lzw": 5}.get(kind, 7)
        if kind == "jpeg-ycbcr":
            assert tif.pages[0].photometric == tifffile.PHOTOMETRIC.YCBCR
    pyr = ImagePyramid.open(path)
    assert pyr.in_place and pyr.n_levels == 4 and not isolated_cache.exists()
    got = pyr.read_full_resolution(0, 0, 640, 480, gray=False)
    if kind == "lzw":
        np.testing.assert_array_equal(got, data)  # lossless, 16 bits
    else:
        assert np.abs(got - data).mean() < 2.0  # JPEG, YCbCr decoded to RGB
        assert pyr.mode == "RGB" and pyr.region(2, 0, 0, 160, 120).shape == (120, 160, 3)
