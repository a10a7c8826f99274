"""Benchmark of the measurement view on a real scan (8858 x 12996 px Strasbourg JPEG).

Run on demand (not part of the tests):
``QT_QPA_PLATFORM=offscreen .venv/bin/python benchmarks/bench_image_view.py [IMAGE]``

Prints
* the pyramid build with each backend (libvips through pyvips, and the Pillow fallback),
  each in a fresh process without Qt: wall time (best of ``--repeat``; the cores may be
  shared), CPU time of all threads, peak memory (VmHWM) over the process's resident set
  before the build, and the size of the cache entry;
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
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

if TYPE_CHECKING:  # Qt is imported only where the view is measured
    from PySide6.QtWidgets import QApplication

    from triplet_at.app.gui.photo_view import PhotoView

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


def cpu_seconds() -> float:
    """User and system time of this process, all its threads (libvips works in several), s."""
    import resource

    use = resource.getrusage(resource.RUSAGE_SELF)
    return use.ru_utime + use.ru_stime


def build_once(image: str, backend: str) -> None:
    """Build the pyramid of ``image`` with ``backend`` here (a fresh process) and print a JSON line."""
    from triplet_at.app.view.image_pyramid import ImagePyramid, TileCache

    cache = tempfile.mkdtemp(prefix=f"tat-bench-{backend}-")
    try:
        base = rss_mb()
        cpu0, t0 = cpu_seconds(), time.perf_counter()
        pyr = ImagePyramid.open(image, cache_dir=cache, background=False, backend=backend, tile_cache=TileCache())
        seconds, cpu = time.perf_counter() - t0, cpu_seconds() - cpu0
        size = sum(f.stat().st_size for f in Path(pyr.entry_dir).iterdir())
        print(json.dumps({"backend": pyr.backend, "seconds": seconds, "cpu_seconds": cpu, "base_mb": base, "peak_mb": rss_mb("VmHWM"),
                          "cache_mb": size / 1e6, "levels": pyr.n_levels}))
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def compare_backends(image: str, repeat: int) -> None:
    """The build with each backend, ``repeat`` times each in a fresh process: best time, its peak memory."""
    from triplet_at.app.view.image_pyramid import BACKENDS, _import_pyvips

    for backend in BACKENDS:
        if backend == "pyvips" and _import_pyvips() is None:
            print(f"build with {backend:7s}: not installed")
            continue
        runs = []
        for _ in range(repeat):
            out = subprocess.run([sys.executable, __file__, image, "--build-only", backend], check=True,
                                 capture_output=True, text=True).stdout
            runs.append(json.loads(out.strip().splitlines()[-1]))
        best = min(runs, key=lambda r: r["seconds"])
        times = ", ".join(f"{r['seconds']:.2f}" for r in runs)
        print(f"build with {backend:7s}: {best['seconds']:5.2f} s (runs: {times} s; CPU {best['cpu_seconds']:.2f} s), peak "
              f"{best['peak_mb'] - best['base_mb']:4.0f} MB over the {best['base_mb']:.0f} MB before "
              f"(VmHWM {max(r['peak_mb'] for r in runs):.0f} MB); cache entry {best['cache_mb']:.1f} MB, "
              f"{best['levels']} levels")


def first_display(app: QApplication, view: PhotoView, path: str) -> float:
    t0 = time.perf_counter()
    view.set_image(path)
    view.repaint()  # synchronous paint of the first frame
    app.processEvents()
    return time.perf_counter() - t0


def redraws(app: QApplication, view: PhotoView, zoom: float, steps: int, step_px: float) -> list[float]:
    """Per-frame times (ms) of a pan across the photo at ``zoom``, then of zooming in and out."""
    from PySide6.QtCore import QPointF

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
    ap.add_argument("--repeat", type=int, default=3, help="builds per backend (the best time is shown)")
    ap.add_argument("--build-only", metavar="BACKEND", help="build once with BACKEND and print JSON (internal)")
    args = ap.parse_args()
    if args.build_only:
        build_once(args.image, args.build_only)
        return
    compare_backends(args.image, args.repeat)

    # the view itself, with the default backend (Qt only from here: the builds above ran without it)
    from PySide6.QtCore import QPointF
    from PySide6.QtWidgets import QApplication

    from triplet_at.app.gui.photo_view import PhotoView
    from triplet_at.app.view.image_pyramid import ImagePyramid, shared_tile_cache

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
    print(f"pyramid build in the background ({pyr.backend}):   {pyr.build_seconds:7.2f} s "
          f"({pyr.n_levels} levels, {pyr.tile_size} px tiles; waited {time.perf_counter() - t0:.2f} s)")
    size = sum(f.stat().st_size for f in Path(pyr.entry_dir).iterdir())
    print(f"disk cache entry:                           {size / 1e6:7.1f} MB (tiled pyramidal TIFF, deflate, lossless)")
    peak = rss_mb("VmHWM")
    app.processEvents()

    ImagePyramid.forget_open()
    shared_tile_cache().clear()
    warm = first_display(app, view, args.image)
    print(f"first display, warm (pyramid from disk):    {warm * 1e3:7.1f} ms")

    print(f"memory: RSS {rss0:.0f} MB before, {rss_first:.0f} MB after the first display "
          f"(+{rss_first - rss0:.0f}), peak {peak:.0f} MB during the build (VmHWM, with Qt)")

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
    shutil.rmtree(cache, ignore_errors=True)


if __name__ == "__main__":
    main()
