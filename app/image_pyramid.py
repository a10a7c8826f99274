"""Tiled image pyramids of large scanned photos, built once, cached on disk, read lazily.

A scanned aerial photo (8858 x 12996 px for the Strasbourg scans, up to 20000 x 20000 for
film scans) is far too large to decode on every open. :class:`ImagePyramid` therefore

* shows a fast *overview* at once: Pillow's JPEG draft mode decodes at 1/8 scale directly
  from the DCT coefficients (about 0.05 s for a Strasbourg scan);
* builds the full pyramid in a background thread: level ``k`` is the photo reduced by
  ``2**k`` with a box filter (level 0 is the full resolution), cut into square tiles,
  each tile compressed with zlib (level 1: lossless, fast) into one pack file;
* caches the pack on disk under the user cache directory, keyed by the file's absolute
  path, modification time and size, so the next open reads only the tiles it shows;
* keeps decoded tiles in an LRU :class:`TileCache` bounded in bytes (shared by all
  pyramids), so memory stays bounded however far the operator pans.

Pixel convention (the one of ``core/model.py``): image pixel ``(c, r)`` (column, row)
covers ``[c, c+1) x [r, r+1)`` in image coordinates whose origin is the top-left corner
of the image, x right, row down; the centre of the top-left pixel is ``(0.5, 0.5)``.
A level-``k`` pixel ``(c, r)`` covers level-0 ``[c*2**k, (c+1)*2**k) x [r*2**k, (r+1)*2**k)``.

This module is Qt-free (numpy, Pillow, threads); the Qt side lives in ``app/photo_view.py``.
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
import zlib
from collections import OrderedDict
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from PIL import Image

log = logging.getLogger(__name__)

# The photos opened here are the operator's own scans, trusted files that are routinely
# larger than Pillow's decompression-bomb guard (89 Mpx; a Strasbourg scan is 115 Mpx, a
# 20000 x 20000 film scan 400 Mpx). Raise the guard deliberately to 1 Gpx rather than
# disabling it, so a truly absurd header still fails with a clear error.
MAX_IMAGE_PIXELS = 1_000_000_000
if Image.MAX_IMAGE_PIXELS is not None and Image.MAX_IMAGE_PIXELS < MAX_IMAGE_PIXELS:
    Image.MAX_IMAGE_PIXELS = MAX_IMAGE_PIXELS

CACHE_FORMAT_VERSION = 1
DEFAULT_TILE_SIZE = 512  # px, square tiles of every level
DEFAULT_TILE_CACHE_MB = 256  # decoded tiles kept in memory, all pyramids together
DEFAULT_DISK_CACHE_MB = 4096  # pyramids kept on disk before the least recently used go
OVERVIEW_REDUCTION = 8  # JPEG draft scale of the first display (1/8 is libjpeg's smallest)


def default_cache_dir() -> Path:
    """Where pyramids are cached: ``$TRIPLET_AT_CACHE_DIR`` or the user cache directory."""
    env = os.environ.get("TRIPLET_AT_CACHE_DIR")
    if env:
        return Path(env)
    try:
        import platformdirs

        base = Path(platformdirs.user_cache_dir("triplet-at", appauthor=False))
    except ImportError:  # platformdirs is optional: follow XDG on its absence
        base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "triplet-at"
    return base / "pyramids"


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


def _normalise_mode(img: Image.Image) -> Image.Image:
    """Bring any Pillow mode to 8-bit "L" or "RGB" for display."""
    if img.mode in ("L", "RGB"):
        return img
    if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        # 16-bit and float scans: stretch linearly to 8 bits between 0 and the maximum
        arr = np.asarray(img, dtype=np.float32)
        top = float(arr.max()) or 1.0
        return Image.fromarray(np.clip(arr * (255.0 / top), 0, 255).astype(np.uint8), "L")
    if img.mode in ("1", "LA", "La"):
        return img.convert("L")
    if img.mode == "P":
        return img.convert("RGB") if "transparency" not in img.info else img.convert("RGBA").convert("RGB")
    return img.convert("RGB")


def _cache_key(path: Path, tile_size: int) -> str:
    st = path.stat()
    ident = f"{path.resolve()}|{st.st_mtime_ns}|{st.st_size}|{tile_size}|v{CACHE_FORMAT_VERSION}"
    return hashlib.sha1(ident.encode("utf-8")).hexdigest()[:24]


class ImagePyramidError(Exception):
    """An image that cannot be read or a pyramid that cannot be built (the message names the file)."""


class ImagePyramid:
    """A lazily read, disk-cached, tiled pyramid of one image (see the module docstring).

    Use :meth:`open`. ``level_size(k)`` gives the size of level k; ``region(k, x0, y0, x1, y1)``
    the pixels of level k in ``[x0, x1) x [y0, y1)`` (level-k pixel indices) as a uint8 array
    ``(rows, cols)`` or ``(rows, cols, 3)``. While the pyramid is being built only the
    overview levels (``finest_available`` and coarser) are served; ``add_listener`` is told
    (from the worker thread) when the build completes or fails.
    """

    _open: "OrderedDict[tuple, ImagePyramid]" = OrderedDict()
    _open_lock = threading.Lock()
    MAX_OPEN = 8  # pyramids kept open per process (their overviews stay in memory)

    def __init__(self, path: Path, *, cache_dir: Path, tile_size: int, tile_cache: TileCache,
                 disk_cache_mb: float = DEFAULT_DISK_CACHE_MB) -> None:
        self.path = path
        self.cache_dir = cache_dir
        self.tile_size = tile_size
        self.tile_cache = tile_cache
        self.disk_cache_mb = disk_cache_mb
        self.key = _cache_key(path, tile_size)
        self.entry_dir = cache_dir / self.key
        self.width = 0
        self.height = 0
        self.mode = "L"
        self.n_levels = 1
        self.error: Optional[str] = None
        self.build_seconds: Optional[float] = None
        self.from_cache = False
        self._index: Optional[list[list[tuple[int, int]]]] = None  # per level, per tile (offset, length)
        self._pack = None
        self._pack_lock = threading.Lock()
        self._memory_levels: dict[int, np.ndarray] = {}
        self._listeners: list[Callable[["ImagePyramid"], None]] = []
        self._done = threading.Event()
        self._thread: Optional[threading.Thread] = None

    # -- opening ---------------------------------------------------------------
    @classmethod
    def open(cls, path: str | os.PathLike, *, cache_dir: str | os.PathLike | None = None,
             tile_size: int = DEFAULT_TILE_SIZE, tile_cache: TileCache | None = None,
             background: bool = True, disk_cache_mb: float = DEFAULT_DISK_CACHE_MB) -> "ImagePyramid":
        """Open ``path``: from the disk cache if it is there, else overview now and build.

        ``background=False`` builds in the calling thread (tests, command line).
        Raises :class:`ImagePyramidError` for a missing or unreadable file.
        """
        p = Path(path)
        if not _is_file(p):
            raise ImagePyramidError(f"image file not found: {p}")
        cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        key = (str(p.resolve()), p.stat().st_mtime_ns, p.stat().st_size, str(cdir), tile_size)
        with cls._open_lock:
            pyr = cls._open.get(key)
            if pyr is not None and pyr.error is None:
                cls._open.move_to_end(key)
                return pyr
        pyr = cls(p, cache_dir=cdir, tile_size=tile_size, tile_cache=tile_cache or shared_tile_cache(),
                  disk_cache_mb=disk_cache_mb)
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

    def _load_cached(self) -> bool:
        meta_path = self.entry_dir / "meta.json"
        if not meta_path.is_file():
            return False
        try:
            meta = json.loads(meta_path.read_text())
            if meta.get("version") != CACHE_FORMAT_VERSION:
                return False
            index = [[tuple(t) for t in lvl] for lvl in meta["index"]]
            if len(index) != meta["levels"] or meta["tile_size"] != self.tile_size:
                raise ValueError("inconsistent index")
            self.width, self.height = meta["size"]
            self.mode = meta["mode"]
            self.n_levels = meta["levels"]
            self._pack = open(self.entry_dir / "tiles.bin", "rb")
            self._index = index  # last: another thread serves tiles as soon as it is set
            os.utime(meta_path)  # the disk cache evicts the least recently used
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("ignoring a damaged pyramid cache %s: %s", self.entry_dir, exc)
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
            raise ImagePyramidError(f"cannot read image {self.path}: {exc}") from exc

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
            # one build at a time per process: a build holds the whole decoded photo in memory
            # (4 bytes a pixel for RGB: 460 MB for a Strasbourg scan), and the machine's cores are few
            with _build_slot:
                self._build()
            self.build_seconds = time.perf_counter() - t0
            log.info("pyramid of %s built in %.2f s", self.path.name, self.build_seconds)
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

    def _build(self) -> None:
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{self.key}-", dir=self.cache_dir))
        try:
            src = Image.open(self.path)
            src.load()
            img = _normalise_mode(src)  # no copy when already "L" or "RGB": memory is the limit here
            if img is not src:
                src.close()
            self.mode = img.mode
            index: list[list[tuple[int, int]]] = []
            T = self.tile_size
            offset = 0
            with open(tmp / "tiles.bin", "wb") as pack:
                for k in range(self.n_levels):
                    w, h = img.size
                    entries = []
                    for ty in range(-(-h // T)):
                        for tx in range(-(-w // T)):
                            box = (tx * T, ty * T, min(w, (tx + 1) * T), min(h, (ty + 1) * T))
                            data = zlib.compress(img.crop(box).tobytes(), 1)
                            pack.write(data)
                            entries.append((offset, len(data)))
                            offset += len(data)
                    index.append(entries)
                    if k + 1 < self.n_levels:
                        nxt = img.reduce(2)
                        img.close()
                        img = nxt
                        if k + 1 >= 3 and not self._memory_levels:
                            # no JPEG overview: publish the coarse levels as soon as we have them
                            self._set_overview(k + 1, img)
                img.close()
            meta = {"version": CACHE_FORMAT_VERSION, "source": str(self.path.resolve()),
                    "size": [self.width, self.height], "mode": self.mode, "levels": self.n_levels,
                    "tile_size": T, "index": index}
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
        return self._index is not None

    @property
    def finest_available(self) -> Optional[int]:
        """The finest level that can be served now (0 once built), None before any."""
        if self._index is not None:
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
        return level_size(self.width, self.height, level)

    def level_for_scale(self, scale: float) -> int:
        """The coarsest level still at least as fine as the screen at ``scale`` (screen px per image px)."""
        if scale >= 1.0:
            return 0
        k = int(np.floor(np.log2(1.0 / scale) + 1e-9))
        return max(0, min(self.n_levels - 1, k))

    # -- pixels ------------------------------------------------------------------
    def tile(self, level: int, tx: int, ty: int) -> np.ndarray:
        """Tile ``(tx, ty)`` of ``level`` from the built pyramid (LRU cached)."""
        if self._index is None:
            raise ImagePyramidError(f"the pyramid of {self.path} is not built yet")
        key = (self.key, level, tx, ty)
        arr = self.tile_cache.get(key)
        if arr is not None:
            return arr
        w, h = self.level_size(level)
        T = self.tile_size
        ntx = -(-w // T)
        if not (0 <= level < self.n_levels and 0 <= tx < ntx and 0 <= ty * T < h):
            raise IndexError(f"tile ({tx}, {ty}) of level {level} is outside {self.path.name}")
        offset, length = self._index[level][ty * ntx + tx]
        with self._pack_lock:
            self._pack.seek(offset)
            data = self._pack.read(length)
        tw, th = min(T, w - tx * T), min(T, h - ty * T)
        shape = (th, tw, 3) if self.mode == "RGB" else (th, tw)
        arr = np.frombuffer(zlib.decompress(data), dtype=np.uint8).reshape(shape)
        self.tile_cache.put(key, arr)
        return arr

    def region(self, level: int, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """Pixels of ``level`` in ``[x0, x1) x [y0, y1)`` (level-k indices, clipped to the level).

        Serves level ``level`` itself when it is available; raises ImagePyramidError when it
        is not (ask ``finest_available`` first).
        """
        w, h = self.level_size(level)
        x0, y0 = max(0, int(x0)), max(0, int(y0))
        x1, y1 = min(w, int(x1)), min(h, int(y1))
        shape = (max(0, y1 - y0), max(0, x1 - x0)) + ((3,) if self.mode == "RGB" else ())
        if shape[0] == 0 or shape[1] == 0:
            return np.zeros(shape, np.uint8)
        if self._index is None:
            mem = self._memory_levels.get(level)
            if mem is None:
                raise ImagePyramidError(f"level {level} of {self.path.name} is not available yet")
            return mem[y0:y1, x0:x1]
        T = self.tile_size
        out = np.empty(shape, np.uint8)
        for ty in range(y0 // T, (y1 - 1) // T + 1):
            for tx in range(x0 // T, (x1 - 1) // T + 1):
                t = self.tile(level, tx, ty)
                ax0, ay0 = max(x0, tx * T), max(y0, ty * T)
                ax1, ay1 = min(x1, tx * T + t.shape[1]), min(y1, ty * T + t.shape[0])
                out[ay0 - y0:ay1 - y0, ax0 - x0:ax1 - x0] = t[ay0 - ty * T:ay1 - ty * T, ax0 - tx * T:ax1 - tx * T]
        return out

    def read_full_resolution(self, x0: int, y0: int, x1: int, y1: int, gray: bool = True) -> np.ndarray:
        """Level-0 pixels of ``[x0, x1) x [y0, y1)`` for image matching: float64, grey by default.

        Waits for the build if it is still running (matching needs the full resolution).
        """
        if not self.is_complete:
            self.wait()
            if self.error:
                raise ImagePyramidError(self.error)
        arr = self.region(0, x0, y0, x1, y1).astype(np.float64)
        if gray and arr.ndim == 3:
            arr = arr @ np.array([0.299, 0.587, 0.114])
        return arr

    def close(self) -> None:
        with self._pack_lock:
            if self._pack is not None:
                self._pack.close()
                self._pack = None


def _is_file(p: Path) -> bool:
    try:
        return p.is_file()
    except (OSError, ValueError):  # a name too long for the file system: not found
        return False
