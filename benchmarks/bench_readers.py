"""Readers are linear in the input size: a large file of every input format, read as the
program reads it (through the importer, with the loader's validation), with the seconds
and MB/s printed. A quadratic reader shows as a falling MB/s between the two sizes.

    python benchmarks/bench_readers.py [--mb 200] [--small-mb 20] [--only patb-im,csv-obs]

The PAT-B .im has 40 000 points a photo (the case that took 102 s before the fix); the CSV
observations have 2 000 photos (import-csv was quadratic in photos x observations).
"""
from __future__ import annotations

import argparse
import gc
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from triplet_at.core.formats.csv_import import import_csv  # noqa: E402
from triplet_at.core.formats.registry import importer  # noqa: E402
from triplet_at.core.model import Photo, Project  # noqa: E402
from triplet_at.core.project_file import load_project  # noqa: E402


def _fill(path: Path, header: list[str], line, target_bytes: int, footer: list[str] = ()) -> int:
    """Write ``header``, then ``line(k)`` for k = 0.. until ``target_bytes``; the count of lines."""
    with open(path, "w", encoding="utf-8") as fh:
        size = 0
        for h in header:
            fh.write(h + "\n")
        k = 0
        chunk = []
        while size < target_bytes:
            text = line(k) + "\n"
            chunk.append(text)
            size += len(text)
            k += 1
            if len(chunk) >= 10_000:
                fh.write("".join(chunk))
                chunk = []
        fh.write("".join(chunk))
        for f in footer:
            fh.write(f + "\n")
    return k


def make_patb_im(folder: Path, nbytes: int) -> tuple[Path, dict]:
    per_photo = 40_000

    def line(k):
        photo, j = divmod(k, per_photo + 2)
        if j == 0:
            return f"{photo + 1:>8d} {153.0:14.6f}"
        if j == per_photo + 1:
            return f"{'-99':>8s}"
        return f"{j:>12d} {(j % 200) * 0.5 - 50:16.6f} {(j // 200) * 0.5 - 50:16.6f}"

    n = _fill(folder / "big.im", [], line, nbytes)
    rest = n % (per_photo + 2)
    if rest:
        with open(folder / "big.im", "a") as fh:
            fh.write(f"{'-99':>8s}\n")
    return folder / "big.im", {}


def make_patb_con(folder, nbytes):
    _fill(folder / "big.con", [], lambda k: f"{k + 1:>12d} {1000 + k * 0.1:16.4f} {2000 + k * 0.1:16.4f} "
                                            f"{300.0:16.4f} {3:3d}", nbytes, ["-99"])
    return folder / "big.con", {}


def make_patb_ori(folder, nbytes):
    def line(k):
        photo, j = divmod(k, 3)
        if j == 0:
            return f"{photo + 1:>16d}{'':16s}{1000.0 + photo:16.5f}{2000.0:16.5f}{1500.0:16.5f}"
        if j == 1:
            return "".join(f"{v:16.12f}" for v in (1, 0, 0, 0, 1))
        return "".join(f"{v:16.12f}" for v in (0, 0, 0, 1))

    n = _fill(folder / "big.ori", [], line, nbytes)
    with open(folder / "big.ori", "a") as fh:
        for k in range(n, n + (3 - n % 3) % 3):
            fh.write(line(k) + "\n")
    return folder / "big.ori", {}


def _photos(n) -> Project:
    p = Project()
    from triplet_at.core.model import Camera

    p.cameras["c"] = Camera(id="c", focal_mm=100.0, pixel_size_mm=0.01, image_size_px=(4000, 3000))
    for k in range(n):
        p.photos.append(Photo(id=f"img{k}", camera_id="c", position=k))
    return p


def make_opk(folder, nbytes):
    n = _fill(folder / "big_opk.txt", ["# PhotoID, X, Y, Z, Omega, Phi, Kappa"],
              lambda k: f"img{k},{1000.0 + k:.4f},2000.0000,1500.0000,0.10000000,0.20000000,{k % 360:.8f}", nbytes)
    return folder / "big_opk.txt", {"into": _photos(n)}


def make_control_odm(folder, nbytes):
    n_photos = 2000
    _fill(folder / "gcp_list.txt", ["EPSG:32632"],
          lambda k: f"{500000 + (k // 20) * 0.5:.3f} {5000000 + (k // 20) * 0.25:.3f} 300.000 "
                    f"{100 + k % 1000:.2f} {200 + k % 700:.2f} img{k % n_photos}.jpg gcp{k // 20}", nbytes)
    p = _photos(n_photos)
    for ph in p.photos:
        ph.image = f"{ph.id}.jpg"
    return folder / "gcp_list.txt", {"into": p}


def make_control_metashape(folder, nbytes):
    _fill(folder / "reference.csv", ["# CRS: EPSG:2056", "#Label,X,Y,Z,X_acc,Y_acc,Z_acc"],
          lambda k: f"p{k},{2600000 + k * 0.1:.3f},{1200000 + k * 0.1:.3f},500.000,0.010,0.010,0.020", nbytes)
    return folder / "reference.csv", {"into": Project()}


def make_photomodeler(folder, nbytes):
    (folder / "camera.json").write_text(json.dumps({"focal_mm": 20.0, "pixel_size_mm": 0.005}))
    n_photos = 200
    _fill(folder / "marks.txt", ["Project Units: meters", "", "Object Point ID,Photo #,X (pixels),Y (pixels)"],
          lambda k: f"{k // n_photos},{k % n_photos + 1},{100 + k % 3000:.6f},{200 + k % 2000:.6f}", nbytes)
    return folder / "marks.txt", {"camera": str(folder / "camera.json")}


def make_csv_obs(folder, nbytes):
    n_photos = 2000
    (folder / "camera.json").write_text(json.dumps({"focal_mm": 152.0, "principal_point_mm": [0, 0]}))
    (folder / "control.csv").write_text("point,X,Y,Z,sX,sY,sZ\np0,1,2,3,0.1,0.1,0.1\n")
    _fill(folder / "obs.csv", ["photo,point,x_mm,y_mm,sigma_um"],
          lambda k: f"ph{k % n_photos},p{k // n_photos},{(k % 997) * 0.1 - 50:.4f},{(k % 991) * 0.1 - 50:.4f},", nbytes)
    return folder / "obs.csv", {}


def make_project(folder, nbytes):
    """A project file of that size (written by the program from a generated block)."""
    from triplet_at.core.model import Measurement
    from triplet_at.core.project_file import save_project

    p = _photos(2000)
    per = 0
    target_meas = nbytes // 150  # about 150 bytes a measurement in the indented JSON
    per = max(1, target_meas // len(p.photos))
    for ph in p.photos:
        ph.measurements = [Measurement(point_id=f"p{j}", x=float(j % 4000), y=float(j % 3000)) for j in range(per)]
    save_project(p, folder / "big.tat", keep_backup=False)
    return folder / "big.tat", {}


CASES = {
    "patb-im": (make_patb_im, lambda f, kw: importer("patb").read(f, focal_mm=153.0)),
    "patb-con": (make_patb_con, lambda f, kw: importer("patb").read(f)),
    "patb-ori": (make_patb_ori, None),
    "opk": (make_opk, lambda f, kw: importer("opk").read(f, into=kw["into"])),
    "control-csv-odm": (make_control_odm, lambda f, kw: importer("control-csv").read(f, into=kw["into"])),
    "control-csv-metashape": (make_control_metashape, lambda f, kw: importer("control-csv").read(f, into=kw["into"])),
    "photomodeler": (make_photomodeler, lambda f, kw: importer("photomodeler").read(f, camera=kw["camera"])),
    "import-csv": (make_csv_obs, lambda f, kw: import_csv(f, f.parent / "control.csv", f.parent / "camera.json")),
    "project file": (make_project, lambda f, kw: load_project(f)),
}


def _read_ori(path, kw):
    """An orientation file alone (the importer wants a project with its photos): read in the guard
    every import runs in (``reader_errors``: the collector paused, as for the other formats)."""
    from triplet_at.core.formats.guard import reader_errors
    from triplet_at.core.formats.patb import read_orientations

    with reader_errors(path):
        return read_orientations(path)


CASES["patb-ori"] = (make_patb_ori, lambda f, kw: _read_ori(f, kw))


def run(name, mb, folder) -> tuple[float, float, float]:
    """(MB, CPU seconds, wall seconds) of reading a file of about ``mb`` MB. The CPU time is the
    figure to compare on a shared machine (the wall time includes waiting for the cores)."""
    make, read = CASES[name]
    path, kw = make(folder, int(mb * 1e6))
    size = path.stat().st_size / 1e6
    gc.collect()
    t0, c0 = time.perf_counter(), time.process_time()
    read(path, kw)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    for f in folder.iterdir():
        f.unlink() if f.is_file() else shutil.rmtree(f)
    return size, cpu, dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=200.0, help="size of the large file of each format (MB)")
    ap.add_argument("--small-mb", type=float, default=20.0, help="size of the small file (MB), for the linearity ratio")
    ap.add_argument("--only", default="", help="comma-separated case names")
    args = ap.parse_args(argv)
    names = [n for n in CASES if not args.only or n in args.only.split(",")]
    print(f"{'format':24s} {'MB':>7s} {'cpu s':>7s} {'MB/s':>7s}   {'MB':>7s} {'cpu s':>7s} {'wall s':>7s} "
          f"{'MB/s':>7s}  ratio")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name in names:
            s_small, t_small, _ = run(name, args.small_mb, folder)
            s_big, t_big, w_big = run(name, args.mb, folder)
            ratio = (t_big / t_small) / (s_big / s_small)
            print(f"{name:24s} {s_small:7.1f} {t_small:7.2f} {s_small / t_small:7.1f}   {s_big:7.1f} {t_big:7.2f} "
                  f"{w_big:7.2f} {s_big / t_big:7.1f}  {ratio:5.2f}", flush=True)
    print("MB/s per CPU second; ratio: (CPU time ratio) / (size ratio): 1 is linear, a quadratic reader shows "
          "about the size ratio (10)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
