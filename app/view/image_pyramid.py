"""Tiled image pyramids of large scanned photos, built once, cached on disk, read lazily.

A scanned aerial photo (8858 x 12996 px for the Strasbourg scans, up to 20000 x 20000 for
film scans) is far too large to decode on every open. :class:`ImagePyramid` therefore

* shows a fast *overview* at once: Pillow's JPEG draft mode decodes at 1/8 scale directly
  from the DCT coefficients (about 0.05 s for a Strasbourg scan);
* builds the pyramid in a background thread into a standard tiled pyramidal TIFF (BigTIFF,
  deflate, one page a level, the reduced ones marked as such): with libvips (``pyvips``),
  which streams the photo and needs a fraction of its decoded size in memory, or with
  Pillow and tifffile when pyvips is not installed. Level ``k`` is the photo reduced by
  ``2**k`` with a 2 x 2 box filter (level 0 is the full resolution);
* reads an already tiled TIFF (a scanner's, a BigTIFF, 8 or 16 bits) in place with tifffile,
  its own reduced pages as the coarse levels, without any build (a large one without
  reduced pages gets only those built; its level 0 is never copied);
* caches a built pyramid on disk under the user cache directory (``platformdirs``), keyed by
  the file's absolute path, modification time and size, so the next open reads only the
  tiles it shows;
* keeps decoded tiles in an LRU :class:`TileCache` bounded in bytes (shared by all
  pyramids), so memory stays bounded however far the operator pans.

Pixel values: the pyramid keeps the photo's own samples, 8 or 16 bits. ``region`` and
``tile`` give the display an 8-bit view (a 16-bit scan stretched linearly from 0 to its
maximum, or for a TIFF read in place the maximum of its coarsest page);
``read_full_resolution`` gives image matching the stored values, so a 16-bit
scan keeps its full range for least-squares matching. Other sample types (32-bit integers,
floats) are stretched to 8 bits when the pyramid is built.

Pixel convention (the one of ``core/model.py``): image pixel ``(c, r)`` (column, row)
covers ``[c, c+1) x [r, r+1)`` in image coordinates whose origin is the top-left corner
of the image, x right, row down; the centre of the top-left pixel is ``(0.5, 0.5)``.
A level-``k`` pixel ``(c, r)`` covers level-0 ``[c*2**k, (c+1)*2**k) x [r*2**k, (r+1)*2**k)``.
A built level has ``ceil(size / 2**k)`` pixels: the photo is extended by copies of its last
column and row to a multiple of ``2**(levels-1)`` before reduction, so a partial edge
pixel averages the photo's edge with its copies (both builders give the same pixels).

This module is Qt-free (numpy, Pillow, tifffile, optionally pyvips, threads); the Qt side
lives in ``app/gui/photo_view.py``.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import threading
import time
from collections import OrderedDict
from pathlib import Path
from typing import Callable, Iterator, Optional

import numpy as np
import tifffile
from PIL import Image
from triplet_at.core.errors import TripletError

log = logging.getLogger(__name__)

# The photos opened here are the operator's own scans, trusted files that are routinely
# larger than Pillow's decompression-bomb guard (89 Mpx; a Strasbourg scan is 115 Mpx, a
# 20000 x 20000 film scan 400 Mpx). Raise the guard deliberately to 1 Gpx rather than
# disabling it, so a truly absurd header still fails with a clear error.
MAX_IMAGE_PIXELS = 1_000_000_000
if Image.MAX_IMAGE_PIXELS is not None and Image.MAX_IMAGE_PIXELS < MAX_IMAGE_PIXELS:
    Image.MAX_IMAGE_PIXELS = MAX_IMAGE_PIXELS

CACHE_FORMAT_VERSION = 2  # 1: zlib tiles in a pack file; 2: a tiled pyramidal TIFF
PYRAMID_FILE = "pyramid.tif"  # the pyramid in a cache entry, next to its meta.json
DEFAULT_TILE_SIZE = 512  # px, square tiles of every built level (a TIFF read in place keeps its own)
DEFAULT_TILE_CACHE_MB = 256  # decoded tiles kept in memory, all pyramids together
DEFAULT_DISK_CACHE_MB = 4096  # pyramids kept on disk before the least recently used go
OVERVIEW_REDUCTION = 8  # JPEG draft scale of the first display (1/8 is libjpeg's smallest)
DEFLATE_LEVEL = 1  # lossless and fast: a build is bound by compression (41 MB for a Strasbourg scan)
# a tiled TIFF's coarser levels it lacks are reduced in memory, at open, from a page this small
# (about 30 ms); from a larger one they are built in the background like a pyramid
SMALL_LEVEL_PIXELS = 2**22
BACKENDS = ("pyvips", "pillow")  # the builders, best first


def default_cache_dir() -> Path:
    """Where pyramids are cached: ``pyramids/`` in the one cache folder of ``app.view.paths``
    (``$TRIPLET_AT_CACHE_DIR`` or the user cache directory)."""
    from triplet_at.app.view.paths import cache_dir

    return cache_dir() / "pyramids"


def _import_pyvips():
    """The ``pyvips`` module, or None when it or its libvips cannot be loaded."""
    try:
        import pyvips
    except (ImportError, OSError):
        return None
    return pyvips


def choose_backend(requested: str | None = None) -> str:
    """The builder to use: ``requested`` ("pyvips" or "pillow"), or None for the best installed."""
    if requested not in (None, *BACKENDS):
        raise ValueError(f"unknown pyramid backend {requested!r}: expected one of {', '.join(BACKENDS)}")
    if requested == "pillow":
        return "pillow"
    if _import_pyvips() is not None:
        return "pyvips"
    if requested == "pyvips":
        raise ImagePyramidError("the pyvips pyramid builder is not available (pip install pyvips pyvips-binary)")
    return "pillow"


class TileCache:
    """A thread-safe LRU cache of decoded tiles, bounded in bytes."""

    def __init__(self, max_bytes: int = DEFAULT_TILE_CACHE_MB * 2**20) -> None:
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    @property
    def nbytes(self) -> int:
        return self._bytes

    def get(self, key: tuple) -> Optional[np.ndarray]:
        with self._lock:
            arr = self._items.get(key)
            if arr is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return arr

    def put(self, key: tuple, arr: np.ndarray) -> None:
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self._bytes -= old.nbytes
            self._items[key] = arr
            self._bytes += arr.nbytes
            while self._bytes > self.max_bytes and len(self._items) > 1:
                _, dropped = self._items.popitem(last=False)
                self._bytes -= dropped.nbytes

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0


_shared_tile_cache = TileCache()
_build_slot = threading.Semaphore(1)


def shared_tile_cache() -> TileCache:
    """The process-wide tile cache used unless a pyramid is given its own."""
    return _shared_tile_cache


def n_levels_for(width: int, height: int, tile_size: int) -> int:
    """Levels down to the first one that fits in a single tile."""
    n = 1
    while max(width, height) > tile_size * 2 ** (n - 1):
        n += 1
    return n


def level_size(width: int, height: int, level: int) -> tuple[int, int]:
    """Size of level ``level``: ceil(size / 2**level) (the box filter keeps a partial edge)."""
    f = 2**level
    return (-(-width // f), -(-height // f))


# -- pixel values --------------------------------------------------------------------
def _to_display(arr: np.ndarray, display_max: float) -> np.ndarray:
    """The 8-bit view of stored samples: 8-bit as they are, deeper ones stretched from 0 to ``display_max``."""
    if arr.dtype == np.uint8:
        return arr
    scaled = arr.astype(np.float32) * np.float32(255.0 / display_max) + np.float32(0.5)
    return np.clip(scaled, 0, 255).astype(np.uint8)


def _pillow_samples(img: Image.Image) -> tuple[Image.Image, np.dtype, float]:
    """Bring a Pillow image to what the pyramid stores: ``(image, sample type, display maximum)``.

    "L" and "RGB" stay 8-bit; 16-bit grey ("I;16*") is kept as 16-bit values in an "I" image
    (Pillow reduces "I", not "I;16"); 32-bit integers and floats are stretched to 8 bits
    between 0 and their maximum; the other modes are converted to "L" or "RGB".
    """
    if img.mode in ("L", "RGB"):
        return img, np.dtype(np.uint8), 255.0
    if img.mode.startswith("I;16"):
        deep = img.convert("I")
        return deep, np.dtype(np.uint16), float(deep.getextrema()[1]) or 1.0
    if img.mode in ("I", "F"):
        arr = np.asarray(img, dtype=np.float32)
        top = float(arr.max()) or 1.0
        return Image.fromarray(np.clip(arr * (255.0 / top), 0, 255).astype(np.uint8), "L"), np.dtype(np.uint8), 255.0
    if img.mode in ("1", "LA", "La"):
        return img.convert("L"), np.dtype(np.uint8), 255.0
    if img.mode == "P":
        rgb = img.convert("RGBA").convert("RGB") if "transparency" in img.info else img.convert("RGB")
        return rgb, np.dtype(np.uint8), 255.0
    return img.convert("RGB"), np.dtype(np.uint8), 255.0


def _normalise_mode(img: Image.Image) -> Image.Image:
    """Bring any Pillow mode to 8-bit "L" or "RGB" for display."""
    out, dtype, top = _pillow_samples(img)
    if dtype == np.uint8:
        return out
    return Image.fromarray(_to_display(np.asarray(out), top), "L")


def _halve_array(arr: np.ndarray) -> np.ndarray:
    """The 2 x 2 box mean of ``arr`` (rounded), an odd last row or column averaged with its copy."""
    h, w = arr.shape[:2]
    pad = ((0, h % 2), (0, w % 2)) + ((0, 0),) * (arr.ndim - 2)
    a = np.pad(arr, pad, mode="edge").astype(np.uint32)
    s = a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]
    return ((s + 2) // 4).astype(arr.dtype)


# -- levels served from tiles ------------------------------------------------------------
class _TiledTiff:
    """An open tiled TIFF whose tiles are read one by one (tifffile), from any thread."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.file = tifffile.TiffFile(path)
        self._lock = threading.Lock()

    def read(self, offset: int, length: int) -> bytes:
        with self._lock:
            fh = self.file.filehandle
            fh.seek(offset)
            return fh.read(length)

    def close(self) -> None:
        with self._lock:
            self.file.close()


class _TiffLevel:
    """One level served from one tiled page of a TIFF, ``width x height`` px of it (the page may be larger)."""

    def __init__(self, tiff: _TiledTiff, page, width: int, height: int) -> None:
        self.tiff, self.page = tiff, page
        self.width, self.height = int(width), int(height)
        self.tile_width, self.tile_height = int(page.tilewidth), int(page.tilelength)
        self._across = -(-int(page.imagewidth) // self.tile_width)
        self._samples = int(page.samplesperpixel)

    def read_tile(self, tx: int, ty: int) -> np.ndarray:
        """Tile ``(tx, ty)``, cut to the level, as ``(rows, cols)`` or ``(rows, cols, 3)`` native samples."""
        th = min(self.tile_height, self.height - ty * self.tile_height)
        tw = min(self.tile_width, self.width - tx * self.tile_width)
        i = ty * self._across + tx
        length = int(self.page.databytecounts[i])
        if length == 0:  # a sparse tile: never written, all zero
            seg = np.zeros((self.tile_height, self.tile_width, self._samples), self.page.dtype)
        else:
            data = self.tiff.read(int(self.page.dataoffsets[i]), length)
            seg, _, _ = self.page.decode(data, i, jpegtables=self.page.jpegtables)
            seg = seg.reshape(self.tile_height, self.tile_width, self._samples)
        arr = seg[:th, :tw, 0] if self._samples == 1 else seg[:th, :tw]
        if not arr.dtype.isnative:
            arr = arr.astype(arr.dtype.newbyteorder("="))
        return np.ascontiguousarray(arr)


class _ArrayLevel:
    """A small level held in memory, cut into tiles of ``tile`` px."""

    def __init__(self, arr: np.ndarray, tile: int) -> None:
        self.arr = arr
        self.height, self.width = arr.shape[:2]
        self.tile_width = self.tile_height = int(tile)

    def read_tile(self, tx: int, ty: int) -> np.ndarray:
        t = self.tile_width
        return self.arr[ty * t:(ty + 1) * t, tx * t:(tx + 1) * t]


def _servable(page) -> bool:
    """Whether tifffile can serve ``page`` tile by tile as grey or RGB, 8 or 16 bits.

    (Whether it decodes the compression is tried on a tile: LZW and JPEG need imagecodecs;
    JPEG's YCbCr comes out as RGB.)
    """
    colour = {tifffile.PHOTOMETRIC.MINISBLACK, tifffile.PHOTOMETRIC.RGB}
    if page.compression == tifffile.COMPRESSION.JPEG:
        colour.add(tifffile.PHOTOMETRIC.YCBCR)
    return (page.is_tiled and page.imagedepth == 1 and page.dtype in (np.uint8, np.uint16)
            and page.samplesperpixel in (1, 3) and (page.samplesperpixel == 1 or page.planarconfig == 1)
            and page.photometric in colour)


def _tiled_tiff_levels(path: Path) -> Optional[tuple[_TiledTiff, list[_TiffLevel]]]:
    """The levels of ``path`` if it is a tiled TIFF that can be read in place, else None.

    Level 0 is the first page; its reduced pages (or SubIFDs) follow as levels 1, 2, ...
    as long as each is 1/2**k of it (rounded down or up) with the same samples.
    """
    if path.suffix.lower() not in (".tif", ".tiff"):
        return None
    try:
        tiff = _TiledTiff(path)
    except Exception:  # noqa: BLE001 - not a TIFF tifffile reads: build it like any other image
        return None
    try:
        series = tiff.file.series[0]
        base = series.levels[0].keyframe
        if not _servable(base) or tuple(series.shape) != tuple(base.shape):
            raise ValueError("not one tiled grey or RGB page of 8 or 16 bits")
        width, height = int(base.imagewidth), int(base.imagelength)
        levels = [_TiffLevel(tiff, base, width, height)]
        for k, sub in enumerate(series.levels[1:], start=1):
            page = sub.keyframe
            w, h = int(page.imagewidth), int(page.imagelength)
            ok_size = width >> k <= w <= -(-width // 2**k) and height >> k <= h <= -(-height // 2**k)
            if not (ok_size and _servable(page) and page.dtype == base.dtype
                    and page.samplesperpixel == base.samplesperpixel):
                break
            levels.append(_TiffLevel(tiff, page, w, h))
        for lvl in (levels[0], levels[-1]):
            lvl.read_tile(0, 0)  # its compression decodes here (JPEG-in-TIFF needs imagecodecs)
    except Exception as exc:  # noqa: BLE001 - any doubt: build the pyramid instead
        log.info("%s is not read in place (%s): a pyramid is built", path.name, exc)
        tiff.close()
        return None
    return tiff, levels


# -- builders ----------------------------------------------------------------------------
def _vips_samples(img):
    """A libvips image brought to what the pyramid stores: ``(image, mode, sample type, display maximum)``."""
    if img.interpretation == "cmyk":
        img = img.colourspace("srgb")
    if img.bands == 2:  # grey and alpha
        img = img.extract_band(0)
    elif img.bands > 3:  # colour and alpha
        img = img.extract_band(0, n=3)
    mode = "RGB" if img.bands == 3 else "L"
    if img.format == "uchar":
        return img.copy(interpretation="srgb" if mode == "RGB" else "b-w"), mode, np.dtype(np.uint8), 255.0
    top = float(img.max()) or 1.0  # one pass over the photo (never a JPEG here)
    if img.format == "ushort":
        return img.copy(interpretation="rgb16" if mode == "RGB" else "grey16"), mode, np.dtype(np.uint16), top
    img = (img * (255.0 / top)).cast("uchar")  # 32-bit integers and floats: stretched to 8 bits
    return img.copy(interpretation="srgb" if mode == "RGB" else "b-w"), mode, np.dtype(np.uint8), 255.0


def _build_with_vips(path: Path, out: Path, tile: int, n_levels: int, on_overview=None, first_level: int = 0) -> dict:
    """Write levels ``first_level`` .. ``n_levels - 1`` of ``path`` to ``out`` with libvips: streamed,
    so memory stays small (``first_level`` 1: level 0 is the tiled source itself).

    libvips halves each level with a 2 x 2 box into whole pixels, so the photo is first
    extended by copies of its edge to a multiple of ``2**(n_levels-1)``; the served levels
    are the first ``ceil(size / 2**k)`` pixels of each page.
    """
    pyvips = _import_pyvips()
    # no operation cache: nothing is computed twice here, and a cached load would keep the
    # photo's file (and a random-access decode of it) open after the build
    pyvips.cache_set_max(0)
    head = pyvips.Image.new_from_file(str(path))  # the header only, pixels on demand
    if head.format == "uchar":  # one sequential pass: decode, reduce and write as the rows come
        head = pyvips.Image.new_from_file(str(path), access="sequential")
    img, mode, dtype, display_max = _vips_samples(head)
    f = 2 ** (n_levels - 1)
    width, height = -(-img.width // f) * f, -(-img.height // f) * f
    if (width, height) != (img.width, img.height):
        img = img.embed(0, 0, width, height, extend="copy")
    if first_level:
        img = img.shrink(2**first_level, 2**first_level)  # the same 2 x 2 box means, whole pixels
    img.tiffsave(str(out), tile=True, tile_width=tile, tile_height=tile, pyramid=True, bigtiff=True,
                 compression="deflate", level=DEFLATE_LEVEL, predictor="none", strip=True)
    return {"mode": mode, "dtype": dtype.name, "display_max": display_max}


def _pillow_tiles(img: Image.Image, tile: int, dtype: np.dtype) -> Iterator[np.ndarray]:
    """The tiles of ``img`` row by row, the edge ones padded with zeros to full size."""
    w, h = img.size
    for ty in range(-(-h // tile)):
        for tx in range(-(-w // tile)):
            box = (tx * tile, ty * tile, (tx + 1) * tile, (ty + 1) * tile)
            yield np.asarray(img.crop(box)).astype(dtype, copy=False)


def _line(img: Image.Image, box, extra, size) -> Image.Image:
    """``img.crop(box)`` extended to ``size`` by the pixel ``extra`` (for the edge lines of the Pillow build)."""
    line = img.crop(box)
    if line.size != size:
        longer = Image.new(img.mode, size)
        longer.paste(line, (0, 0))
        longer.putpixel((size[0] - 1, size[1] - 1), extra)
        line = longer
    return line


def _halve_pillow(img: Image.Image, right: Image.Image, bottom: Image.Image, corner, first: bool):
    """The next level, the same pixels as the libvips build.

    libvips reduces the photo extended by copies of its last column (``right``), last row
    (``bottom``) and corner; here only the edge lines are carried from level to level and
    an odd level is extended by one column or row of them before Pillow's box reduction.
    Level 0 needs no copy: there the extension is the edge itself, which ``reduce`` averages
    alone.
    """
    w, h = img.size
    src = img
    if not first and (w % 2 or h % 2):
        src = Image.new(img.mode, (w + w % 2, h + h % 2))
        src.paste(img, (0, 0))
        if w % 2:
            src.paste(right, (w, 0))
        if h % 2:
            src.paste(bottom, (0, h))
        if w % 2 and h % 2:
            src.putpixel((w, h), corner)
    half = src.reduce(2)
    if src is not img:
        src.close()
    right = _line(right, (0, 0, 1, h), corner, (1, h + h % 2)).reduce((1, 2))
    bottom = _line(bottom, (0, 0, w, 1), corner, (w + w % 2, 1)).reduce((2, 1))
    return half, right, bottom


def _open_with_pillow(path: Path) -> Image.Image:
    """The decoded photo as a Pillow image; a TIFF Pillow does not read (a BigTIFF) through tifffile."""
    try:
        src = Image.open(path)
        src.load()
        return src
    except (OSError, ValueError) as exc:
        if path.suffix.lower() not in (".tif", ".tiff"):
            raise
        try:
            arr = tifffile.imread(path, key=0)
        except Exception:  # noqa: BLE001 - report Pillow's reason, the first one
            raise exc from None
        if arr.dtype == np.uint16 and arr.ndim == 3:  # Pillow has no 16-bit colour: keep the top 8 bits
            arr = (arr >> 8).astype(np.uint8)
        return Image.fromarray(arr)


def _build_with_pillow(path: Path, out: Path, tile: int, n_levels: int, on_overview=None,
                       first_level: int = 0) -> dict:
    """Write levels ``first_level`` .. ``n_levels - 1`` of ``path`` to ``out`` with Pillow (decodes
    the whole photo) and tifffile.

    ``on_overview(level, image)`` is given the first coarse level (an 8-bit image) as soon
    as it is made, for a display while the finer ones are still written.
    """
    src = _open_with_pillow(path)
    img, dtype, display_max = _pillow_samples(src)  # no copy when already "L" or "RGB": memory is the limit
    if img is not src:
        src.close()
    mode = "RGB" if img.mode == "RGB" else "L"
    w, h = img.size
    right, bottom = img.crop((w - 1, 0, w, h)), img.crop((0, h - 1, w, h))
    corner = img.getpixel((w - 1, h - 1))
    photometric = "rgb" if mode == "RGB" else "minisblack"
    with tifffile.TiffWriter(out, bigtiff=True) as tif:
        for k in range(n_levels):
            w, h = img.size
            shape = (h, w, 3) if mode == "RGB" else (h, w)
            if k >= first_level:
                tif.write(_pillow_tiles(img, tile, dtype), shape=shape, dtype=dtype, tile=(tile, tile),
                          photometric=photometric, compression="zlib", compressionargs={"level": DEFLATE_LEVEL},
                          subfiletype=1 if k else 0, metadata=None)
            if k + 1 < n_levels:
                nxt, right, bottom = _halve_pillow(img, right, bottom, corner, first=k == 0)
                img.close()
                img = nxt
                if on_overview is not None and k + 1 >= 3:
                    shown = img if dtype == np.uint8 else Image.fromarray(_to_display(np.asarray(img), display_max))
                    on_overview(k + 1, shown)
        img.close()
    return {"mode": mode, "dtype": dtype.name, "display_max": display_max}


_BUILDERS = {"pyvips": _build_with_vips, "pillow": _build_with_pillow}


def _cache_key(path: Path, tile_size: int) -> str:
    st = path.stat()
    ident = f"{path.resolve()}|{st.st_mtime_ns}|{st.st_size}|{tile_size}|v{CACHE_FORMAT_VERSION}"
    return hashlib.sha1(ident.encode("utf-8")).hexdigest()[:24]


class ImagePyramidError(TripletError):
    """An image that cannot be read or a pyramid that cannot be built (the message names the file)."""


class ImagePyramid:
    """A lazily read, disk-cached, tiled pyramid of one image (see the module docstring).

    Use :meth:`open`. ``level_size(k)`` gives the size of level k; ``region(k, x0, y0, x1, y1)``
    the pixels of level k in ``[x0, x1) x [y0, y1)`` (level-k pixel indices) as a uint8 array
    ``(rows, cols)`` or ``(rows, cols, 3)`` for the display; ``read_full_resolution`` the
    stored level-0 values for matching. While the pyramid is being built only the overview
    levels (``finest_available`` and coarser) are served; ``add_listener`` is told (from the
    worker thread) when the build completes or fails.
    """

    _open: "OrderedDict[tuple, ImagePyramid]" = OrderedDict()
    _open_lock = threading.Lock()
    MAX_OPEN = 8  # pyramids kept open per process (their overviews stay in memory)

    def __init__(self, path: Path, *, cache_dir: Path, tile_size: int, tile_cache: TileCache,
                 disk_cache_mb: float = DEFAULT_DISK_CACHE_MB, backend: str | None = None) -> None:
        self.path = path
        self.cache_dir = cache_dir
        self.tile_size = tile_size
        self.tile_cache = tile_cache
        self.disk_cache_mb = disk_cache_mb
        self.requested_backend = backend
        self.key = _cache_key(path, tile_size)
        self.entry_dir = cache_dir / self.key
        self.width = 0
        self.height = 0
        self.mode = "L"
        self.dtype = np.dtype(np.uint8)  # the stored samples: uint8 or uint16
        self.display_max = 255.0  # the stored value shown as white
        self.n_levels = 1
        self.error: Optional[str] = None
        self.build_seconds: Optional[float] = None
        self.backend: Optional[str] = None  # the builder that made the pyramid (None: a TIFF read in place)
        self.from_cache = False
        self.in_place = False  # a tiled TIFF read as it is, without a build
        self._levels: Optional[list] = None  # once complete: _TiffLevel or _ArrayLevel per level
        self._tiff: Optional[_TiledTiff] = None  # the cached pyramid's TIFF
        self._source: Optional[_TiffLevel] = None  # level 0 of a tiled TIFF read in place
        self._memory_levels: dict[int, np.ndarray] = {}
        self._listeners: list[Callable[["ImagePyramid"], None]] = []
        self._done = threading.Event()
        self._thread: Optional[threading.Thread] = None

    # -- opening ---------------------------------------------------------------
    @classmethod
    def open(cls, path: str | os.PathLike, *, cache_dir: str | os.PathLike | None = None,
             tile_size: int = DEFAULT_TILE_SIZE, tile_cache: TileCache | None = None,
             background: bool = True, disk_cache_mb: float = DEFAULT_DISK_CACHE_MB,
             backend: str | None = None) -> "ImagePyramid":
        """Open ``path``: in place if it is a tiled TIFF, else from the disk cache, else overview now and build.

        ``background=False`` builds in the calling thread (tests, command line). ``backend``
        picks the builder ("pyvips" or "pillow"; None: pyvips when installed).
        Raises :class:`ImagePyramidError` for a missing or unreadable file.
        """
        p = Path(path)
        if not _is_file(p):
            raise ImagePyramidError(f"image file not found: {p}")
        choose_backend(backend)  # an unknown or missing one fails here, not in the worker
        cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        key = (str(p.resolve()), p.stat().st_mtime_ns, p.stat().st_size, str(cdir), tile_size, backend)
        with cls._open_lock:
            pyr = cls._open.get(key)
            if pyr is not None and pyr.error is None:
                cls._open.move_to_end(key)
                return pyr
        pyr = cls(p, cache_dir=cdir, tile_size=tile_size, tile_cache=tile_cache or shared_tile_cache(),
                  disk_cache_mb=disk_cache_mb, backend=backend)
        pyr._start(background)
        with cls._open_lock:
            cls._open[key] = pyr
            while len(cls._open) > cls.MAX_OPEN:
                _, old = cls._open.popitem(last=False)
                old._drop_memory()
        return pyr

    @classmethod
    def forget_open(cls) -> None:
        """Drop the per-process registry of open pyramids (tests)."""
        with cls._open_lock:
            cls._open.clear()

    def _start(self, background: bool) -> None:
        if self._open_in_place():
            self._done.set()
            return
        if self._load_cached():
            self.from_cache = True
            self._done.set()
            return
        self._read_overview()
        if background:
            self._thread = threading.Thread(target=self._build_safely, name=f"pyramid {self.path.name}",
                                            daemon=True)
            self._thread.start()
        else:
            self._build_safely()
            if self.error:
                raise ImagePyramidError(self.error)

    def _open_in_place(self) -> bool:
        """Serve a tiled TIFF from its own tiles and reduced pages; coarser levels it lacks are
        reduced in memory from its coarsest one when that is small.

        False: a pyramid is needed; for a tiled TIFF whose coarsest page is large (no reduced
        pages) only the reduced levels are built, level 0 stays the file's (``self._source``).
        """
        found = _tiled_tiff_levels(self.path)
        if found is None:
            return False
        tiff, levels = found
        base, coarsest = levels[0], levels[-1]
        n_levels = n_levels_for(base.width, base.height, base.tile_width)
        dtype = np.dtype(base.page.dtype).newbyteorder("=")
        display_max = 255.0
        if len(levels) < n_levels or dtype != np.uint8:
            if coarsest.width * coarsest.height > SMALL_LEVEL_PIXELS:
                log.info("%s is tiled but has too few reduced pages: its reduced levels are built", self.path.name)
                self._source = base
                return False
            arr = coarsest.page.asarray()
            arr = arr.astype(dtype, copy=False)[: coarsest.height, : coarsest.width]
            # the maximum of the coarsest level: the white of the display (box means lower it a little)
            display_max = (float(arr.max()) or 1.0) if dtype != np.uint8 else 255.0
            while len(levels) < n_levels:
                arr = _halve_array(arr)
                levels.append(_ArrayLevel(arr, base.tile_width))
        self.width, self.height = base.width, base.height
        self.mode = "RGB" if base.page.samplesperpixel == 3 else "L"
        self.dtype, self.display_max = dtype, display_max
        self.tile_size, self.n_levels = base.tile_width, len(levels)
        self._tiff = tiff
        self.in_place = True
        self._levels = levels  # last: another thread serves tiles as soon as it is set
        return True

    def _load_cached(self) -> bool:
        meta_path = self.entry_dir / "meta.json"
        if not meta_path.is_file():
            return False
        tiff = None
        try:
            meta = json.loads(meta_path.read_text())
            if meta.get("version") != CACHE_FORMAT_VERSION:
                return False
            sizes = [tuple(s) for s in meta["level_sizes"]]
            if len(sizes) != meta["levels"] or meta["tile_size"] != self.tile_size:
                raise ValueError("inconsistent meta data")
            first = meta.get("first_level", 0)  # 1: level 0 is the tiled source itself
            if first and self._source is None:
                raise ValueError("no tiled source for level 0")
            tiff = _TiledTiff(self.entry_dir / PYRAMID_FILE)
            pages = tiff.file.pages
            if len(pages) < len(sizes) - first:
                raise ValueError(f"{len(pages)} pages for {len(sizes) - first} levels")
            levels = [self._source] if first else []
            levels += [_TiffLevel(tiff, pages[k - first], w, h) for k, (w, h) in enumerate(sizes) if k >= first]
            if any(lvl.page.imagewidth < lvl.width or lvl.page.imagelength < lvl.height for lvl in levels):
                raise ValueError("a page smaller than its level")
            self.width, self.height = meta["size"]
            self.mode = meta["mode"]
            self.dtype = np.dtype(meta["dtype"])
            self.display_max = float(meta["display_max"])
            self.backend = meta.get("backend")
            self.n_levels = meta["levels"]
            self.in_place = bool(first)
            self._tiff = tiff
            self._levels = levels  # last: another thread serves tiles as soon as it is set
            os.utime(meta_path)  # the disk cache evicts the least recently used
        except (OSError, ValueError, KeyError, TypeError, IndexError, tifffile.TiffFileError) as exc:
            log.warning("ignoring a damaged pyramid cache %s: %s", self.entry_dir, exc)
            if tiff is not None:
                tiff.close()
            shutil.rmtree(self.entry_dir, ignore_errors=True)
            return False
        return True

    def _read_overview(self) -> None:
        """Read the header and, for a JPEG, a 1/8 draft overview (fast); else nothing yet."""
        try:
            with Image.open(self.path) as img:
                self.width, self.height = img.size
                self.n_levels = n_levels_for(self.width, self.height, self.tile_size)
                if img.format == "JPEG" and img.mode in ("L", "RGB"):
                    self.mode = img.mode
                    img.draft(img.mode, (self.width // OVERVIEW_REDUCTION, self.height // OVERVIEW_REDUCTION))
                    img.load()
                    reduction = round(self.width / img.size[0])
                    level = int(round(np.log2(reduction))) if reduction >= 1 else 0
                    if 2**level == reduction and level > 0 and img.size == level_size(self.width, self.height, level):
                        self._set_overview(level, img)
                else:
                    self.mode = "L" if img.mode in ("1", "L", "LA", "I;16", "I;16B", "I;16L", "I", "F") else "RGB"
        except (OSError, ValueError, Image.DecompressionBombError) as exc:
            if not self._read_header_otherwise():
                raise ImagePyramidError(f"cannot read image {self.path}: {exc}") from exc

    def _read_header_otherwise(self) -> bool:
        """The size and mode of a file Pillow does not read (a BigTIFF, ...): from tifffile or libvips."""
        size_bands = None
        if self._source is not None:
            size_bands = (self._source.width, self._source.height, self._source._samples)
        elif self.path.suffix.lower() in (".tif", ".tiff"):
            try:
                with tifffile.TiffFile(self.path) as tif:
                    page = tif.pages[0]
                    size_bands = (int(page.imagewidth), int(page.imagelength), int(page.samplesperpixel))
            except Exception:  # noqa: BLE001 - not a TIFF after all: ask libvips
                size_bands = None
        if size_bands is None and choose_backend(self.requested_backend) == "pyvips":
            pyvips = _import_pyvips()
            try:
                head = pyvips.Image.new_from_file(str(self.path))
                size_bands = (head.width, head.height, head.bands)
            except pyvips.Error:
                size_bands = None
        if size_bands is None:
            return False
        self.width, self.height, bands = size_bands
        self.n_levels = n_levels_for(self.width, self.height, self.tile_size)
        self.mode = "L" if bands in (1, 2) else "RGB"
        return True

    def _set_overview(self, level: int, img: Image.Image) -> None:
        """Keep ``img`` as level ``level`` in memory, with the coarser levels reduced from it."""
        levels = {level: np.asarray(_normalise_mode(img))}
        cur = img
        for k in range(level + 1, self.n_levels):
            cur = cur.reduce(2)
            levels[k] = np.asarray(cur)
        self._memory_levels = levels

    # -- building ----------------------------------------------------------------
    def _build_safely(self) -> None:
        t0 = time.perf_counter()
        try:
            # one build at a time per process: the machine's cores are few, and the Pillow
            # builder holds the whole decoded photo in memory (460 MB for a Strasbourg scan)
            with _build_slot:
                self._build()
            self.build_seconds = time.perf_counter() - t0
            log.info("pyramid of %s built with %s in %.2f s", self.path.name, self.backend, self.build_seconds)
        except Exception as exc:  # noqa: BLE001 - reported to the listeners, the view shows it
            self.error = f"cannot build the image pyramid of {self.path}: {exc}"
            log.error(self.error)
        finally:
            self._done.set()
            for cb in list(self._listeners):
                try:
                    cb(self)
                except Exception:  # noqa: BLE001 - a dead listener must not kill the worker
                    log.debug("pyramid listener failed", exc_info=True)

    def _on_build_overview(self, level: int, img: Image.Image) -> None:
        if not self._memory_levels:  # no JPEG overview: publish the coarse levels as soon as we have them
            self._set_overview(level, img)

    def _build(self) -> None:
        backend = choose_backend(self.requested_backend)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{self.key}-", dir=self.cache_dir))
        try:
            first_level = 1 if self._source is not None else 0
            args = (self.path, tmp / PYRAMID_FILE, self.tile_size, self.n_levels, self._on_build_overview, first_level)
            try:
                info = _BUILDERS[backend](*args)
            except Exception as exc:  # noqa: BLE001 - e.g. a format libvips does not read
                if backend != "pyvips" or self.requested_backend is not None:
                    raise
                log.warning("libvips cannot build the pyramid of %s (%s): trying Pillow", self.path.name, exc)
                backend = "pillow"
                info = _build_with_pillow(*args)
            self.backend = backend
            meta = {"version": CACHE_FORMAT_VERSION, "source": str(self.path.resolve()),
                    "size": [self.width, self.height], "levels": self.n_levels, "tile_size": self.tile_size,
                    "level_sizes": [list(self.level_size(k)) for k in range(self.n_levels)],
                    "first_level": first_level, "backend": backend, **info}
            (tmp / "meta.json").write_text(json.dumps(meta))
            if not self.entry_dir.exists():
                try:
                    os.replace(tmp, self.entry_dir)
                except OSError:
                    pass  # another process built it meanwhile: use theirs
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        if not self._load_cached():
            raise ImagePyramidError(f"the pyramid written to {self.entry_dir} cannot be read back")
        self._memory_levels = {}  # the disk tiles serve every level now
        self._prune_disk_cache()

    def _prune_disk_cache(self) -> None:
        """Delete the least recently used cached pyramids beyond ``disk_cache_mb``."""
        entries = []
        for d in self.cache_dir.iterdir():
            meta = d / "meta.json"
            if d.is_dir() and meta.is_file():
                size = sum(f.stat().st_size for f in d.iterdir() if f.is_file())
                entries.append((meta.stat().st_mtime, size, d))
        total = sum(e[1] for e in entries)
        for _, size, d in sorted(entries):
            if total <= self.disk_cache_mb * 2**20 or d == self.entry_dir:
                continue
            shutil.rmtree(d, ignore_errors=True)
            total -= size
            log.info("pyramid cache: removed %s", d.name)

    def _drop_memory(self) -> None:
        if self._done.is_set():
            self._memory_levels = {}

    # -- state -------------------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    @property
    def channels(self) -> int:
        return 3 if self.mode == "RGB" else 1

    @property
    def is_complete(self) -> bool:
        return self._levels is not None

    @property
    def finest_available(self) -> Optional[int]:
        """The finest level that can be served now (0 once built), None before any."""
        if self._levels is not None:
            return 0
        levels = self._memory_levels
        return min(levels) if levels else None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the build has finished (True) or ``timeout`` s passed (False)."""
        return self._done.wait(timeout)

    def add_listener(self, callback: Callable[["ImagePyramid"], None]) -> None:
        """Call ``callback(pyramid)`` when the build finishes (at once if it already has)."""
        if self._done.is_set():
            callback(self)
            return
        self._listeners.append(callback)
        if self._done.is_set() and callback in self._listeners:  # finished meanwhile
            self._listeners.remove(callback)
            callback(self)

    def remove_listener(self, callback: Callable[["ImagePyramid"], None]) -> None:
        if callback in self._listeners:
            self._listeners.remove(callback)

    def level_size(self, level: int) -> tuple[int, int]:
        """Size of level ``level`` (a tiled TIFF read in place may round its reduced pages down)."""
        levels = self._levels
        if levels is not None and 0 <= level < len(levels):
            return (levels[level].width, levels[level].height)
        return level_size(self.width, self.height, level)

    def level_for_scale(self, scale: float) -> int:
        """The coarsest level still at least as fine as the screen at ``scale`` (screen px per image px)."""
        if scale >= 1.0:
            return 0
        k = int(np.floor(np.log2(1.0 / scale) + 1e-9))
        return max(0, min(self.n_levels - 1, k))

    # -- pixels ------------------------------------------------------------------
    def tile(self, level: int, tx: int, ty: int) -> np.ndarray:
        """Tile ``(tx, ty)`` of ``level`` from the built pyramid, 8-bit for the display (LRU cached)."""
        return self._tile(level, tx, ty, stored=False)

    def _tile(self, level: int, tx: int, ty: int, stored: bool) -> np.ndarray:
        """A tile as stored (``stored``: 8 or 16 bits) or as displayed (8 bits)."""
        levels = self._levels
        if levels is None:
            raise ImagePyramidError(f"the pyramid of {self.path} is not built yet")
        if not 0 <= level < len(levels):
            raise IndexError(f"level {level} is outside the {len(levels)} levels of {self.path.name}")
        lvl = levels[level]
        if not (0 <= tx * lvl.tile_width < lvl.width and 0 <= ty * lvl.tile_height < lvl.height):
            raise IndexError(f"tile ({tx}, {ty}) of level {level} is outside {self.path.name}")
        stored = stored or self.dtype == np.uint8  # 8-bit samples are their own display
        key = (self.key, level, tx, ty, stored)
        arr = self.tile_cache.get(key)
        if arr is None:
            arr = lvl.read_tile(tx, ty)
            if not stored:
                arr = _to_display(arr, self.display_max)
            self.tile_cache.put(key, arr)
        return arr

    def region(self, level: int, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """Pixels of ``level`` in ``[x0, x1) x [y0, y1)`` (level-k indices, clipped to the level), 8-bit.

        Serves level ``level`` itself when it is available; raises ImagePyramidError when it
        is not (ask ``finest_available`` first).
        """
        return self._region(level, x0, y0, x1, y1, stored=False)

    def _region(self, level: int, x0: int, y0: int, x1: int, y1: int, stored: bool) -> np.ndarray:
        w, h = self.level_size(level)
        x0, y0 = max(0, int(x0)), max(0, int(y0))
        x1, y1 = min(w, int(x1)), min(h, int(y1))
        shape = (max(0, y1 - y0), max(0, x1 - x0)) + ((3,) if self.mode == "RGB" else ())
        levels = self._levels
        if shape[0] == 0 or shape[1] == 0:
            return np.zeros(shape, self.dtype if stored and levels is not None else np.uint8)
        if levels is None:
            mem = self._memory_levels.get(level)
            if mem is None or stored:
                raise ImagePyramidError(f"level {level} of {self.path.name} is not available yet")
            return mem[y0:y1, x0:x1]
        lvl = levels[level]
        tw, th = lvl.tile_width, lvl.tile_height
        out = None
        for ty in range(y0 // th, (y1 - 1) // th + 1):
            for tx in range(x0 // tw, (x1 - 1) // tw + 1):
                t = self._tile(level, tx, ty, stored)
                if out is None:
                    out = np.empty(shape, t.dtype)
                ax0, ay0 = max(x0, tx * tw), max(y0, ty * th)
                ax1, ay1 = min(x1, tx * tw + t.shape[1]), min(y1, ty * th + t.shape[0])
                out[ay0 - y0:ay1 - y0, ax0 - x0:ax1 - x0] = t[ay0 - ty * th:ay1 - ty * th, ax0 - tx * tw:ax1 - tx * tw]
        return out

    def read_full_resolution(self, x0: int, y0: int, x1: int, y1: int, gray: bool = True) -> np.ndarray:
        """Level-0 values of ``[x0, x1) x [y0, y1)`` for image matching: float64, grey by default.

        The stored samples, not the display's: a 16-bit scan gives values up to 65535.
        Waits for the build if it is still running (matching needs the full resolution).
        """
        if not self.is_complete:
            self.wait()
            if self.error:
                raise ImagePyramidError(self.error)
        arr = self._region(0, x0, y0, x1, y1, stored=True).astype(np.float64)
        if gray and arr.ndim == 3:
            arr = arr @ np.array([0.299, 0.587, 0.114])
        return arr

    def close(self) -> None:
        """Close the TIFF the tiles come from (the pyramid serves no more tiles after this)."""
        for tiff in (self._tiff, self._source.tiff if self._source is not None else None):
            if tiff is not None:
                tiff.close()
        self._tiff = self._source = None


def _is_file(p: Path) -> bool:
    try:
        return p.is_file()
    except (OSError, ValueError):  # a name too long for the file system: not found
        return False
