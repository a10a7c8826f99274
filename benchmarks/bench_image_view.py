"""Benchmark of the measurement view on a real scan (8858 x 12996 px Strasbourg JPEG).

Run on demand (not part of the tests):
``QT_QPA_PLATFORM=offscreen .venv/bin/python benchmarks/bench_image_view.py [IMAGE]``

Prints
* time to first display, cold (no pyramid cached: JPEG draft overview) and warm (the
  pyramid read from the disk cache), each from ``set_image`` to a painted frame;
* how long the background build of the pyramid takes, and the size of the cache entry;
* memory: resident set before, after the first display, peak during the build (VmHWM),
  and after panning over the whole photo at full resolution (bounded by the tile cache);
* time per redraw while panning and zooming, at full resolution (zoom 1 and 4), at
  zoom 0.3 and at fit, with the tile cache cold (tiles decompressed as they come) and warm.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6.QtCore import QPointF  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from triplet_at.app.view.image_pyramid import ImagePyramid, shared_tile_cache  # noqa: E402
from triplet_at.app.gui.photo_view import PhotoView  # noqa: E402

DEFAULT_IMAGE = ROOT / "resources" / "strasbourg" / "images" / "8937.jpg"


def rss_mb(field: str = "VmRSS") -> float:
    """Resident memory of this process (Linux /proc), MB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def first_display(app: QApplication, view: PhotoView, path: str) -> float:
    t0 = time.perf_counter()
    view.set_image(path)
    view.repaint()  # synchronous paint of the first frame
    app.processEvents()
    return time.perf_counter() - t0


def redraws(app: QApplication, view: PhotoView, zoom: float, steps: int, step_px: float) -> list[float]:
    """Per-frame times (ms) of a pan across the photo at ``zoom``, then of zooming in and out."""
    w, h = view.image_size
    times = []
    view.centre_on(w * 0.2, h * 0.2, zoom)
    app.processEvents()
    for k in range(steps):
        view.centre_on(w * 0.2 + k * step_px / zoom, h * 0.2 + k * 0.6 * step_px / zoom)
        t0 = time.perf_counter()
        view.repaint()
        times.append((time.perf_counter() - t0) * 1e3)
    for k in range(steps // 4):
        view.zoom_at(QPointF(view.width() / 2 + 17, view.height() / 2 - 11), 1.25 if k % 2 == 0 else 0.8)
        t0 = time.perf_counter()
        view.repaint()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def summary(times: list[float]) -> str:
    return (f"median {statistics.median(times):6.1f} ms, mean {statistics.fmean(times):6.1f} ms, "
            f"max {max(times):6.1f} ms over {len(times)} frames")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("image", nargs="?", default=str(DEFAULT_IMAGE))
    ap.add_argument("--width", type=int, default=1600, help="view width (px)")
    ap.add_argument("--height", type=int, default=1000, help="view height (px)")
    args = ap.parse_args()
    cache = tempfile.mkdtemp(prefix="tat-bench-pyramids-")
    os.environ["TRIPLET_AT_CACHE_DIR"] = cache

    app = QApplication.instance() or QApplication([])
    view = PhotoView()
    view.resize(args.width, args.height)
    view.show()
    app.processEvents()
    from PIL import Image

    with Image.open(args.image) as im:
        print(f"image {args.image}: {im.size[0]} x {im.size[1]} px {im.mode}, "
              f"{Path(args.image).stat().st_size / 1e6:.1f} MB file; view {args.width} x {args.height} px")
    rss0 = rss_mb()

    cold = first_display(app, view, args.image)
    rss_first = rss_mb()
    pyr = view.pyramid
    print(f"first display, cold (draft overview, level {pyr.finest_available}): {cold * 1e3:7.1f} ms")
    t0 = time.perf_counter()
    pyr.wait()
    print(f"pyramid build in the background:            {pyr.build_seconds:7.2f} s "
          f"({pyr.n_levels} levels, {pyr.tile_size} px tiles; waited {time.perf_counter() - t0:.2f} s)")
    size = sum(f.stat().st_size for f in Path(pyr.entry_dir).iterdir())
    print(f"disk cache entry:                           {size / 1e6:7.1f} MB (zlib tiles, lossless)")
    peak = rss_mb("VmHWM")
    app.processEvents()

    ImagePyramid.forget_open()
    shared_tile_cache().clear()
    warm = first_display(app, view, args.image)
    print(f"first display, warm (pyramid from disk):    {warm * 1e3:7.1f} ms")

    print(f"memory: RSS {rss0:.0f} MB before, {rss_first:.0f} MB after the first display "
          f"(+{rss_first - rss0:.0f}), peak {peak:.0f} MB during the build")

    for zoom, label in ((1.0, "zoom 1 (level 0)"), (4.0, "zoom 4 (level 0)"), (0.3, "zoom 0.3 (level 1)")):
        shared_tile_cache().clear()
        cold_t = redraws(app, view, zoom, 40, 80.0)
        warm_t = redraws(app, view, zoom, 40, 80.0)
        print(f"pan/zoom redraw at {label:20s} cold tiles: {summary(cold_t)}")
        print(f"{'':39s} warm tiles: {summary(warm_t)}")
    view.fit()
    fit_t = []
    for k in range(20):
        view.zoom_at(QPointF(view.width() / 2, view.height() / 2), 1.1 if k % 2 == 0 else 1 / 1.1)
        t0 = time.perf_counter()
        view.repaint()
        fit_t.append((time.perf_counter() - t0) * 1e3)
    print(f"zoom about fit ({view.scale:.3f}):{'':16s}            {summary(fit_t)}")

    # a crosshair/loupe move repaints the overlays only (the photo is cached)
    view.set_mode("measure")
    view.centre_on(4000, 6000, 2.0)
    view.loupe.enabled = True
    view.repaint()
    over = []
    for k in range(40):
        view._cursor = QPointF(200 + 7 * k, 300 + 3 * k)  # as mouseMoveEvent sets it
        t0 = time.perf_counter()
        view.repaint()
        over.append((time.perf_counter() - t0) * 1e3)
    print(f"cursor move with the loupe on:{'':22s}{summary(over)}")

    # pan over the whole photo at full resolution: memory stays bounded by the tile cache
    w, h = view.image_size
    view.loupe.enabled = False
    for yy in range(0, h, 1000):
        for xx in range(0, w, 1500):
            view.centre_on(xx, yy, 1.0)
            view.repaint()
    cache_mb = shared_tile_cache().nbytes / 2**20
    print(f"after panning over the whole photo at zoom 1: RSS {rss_mb():.0f} MB "
          f"(tile cache {cache_mb:.0f} MB of {shared_tile_cache().max_bytes / 2**20:.0f} MB)")
    import shutil

    shutil.rmtree(cache, ignore_errors=True)


if __name__ == "__main__":
    main()
