"""Benchmark and measured accuracy of automatic measurement (core.auto). Prints figures; asserts nothing.

    python benchmarks/bench_auto.py [--skip-synthetic] [--skip-strasbourg] [--detect-max-px 2600]

1. Synthetic strip (resources/synthetic, known truth): automatic fiducials against the
   noise-free truth (hand fiducials kept on the first photo only, as the template); automatic
   tie points against the truth (each ray's ground point traced from the reference ray
   through the true orientation and terrain, projected into the other photos); triplets
   solved with the automatic ties (control and check kept) versus the hand 9-point layout.
2. Strasbourg (five 8858 x 12996 scans): automatic tie points per scan (time, peak memory,
   points per photo, per pair and per photo set of three or more), at the default density and
   at a production one (``--per-area``, ``--max-per-photo``), each followed by the bundle with
   the automatic ties plus the control marks (image residuals of both kinds, sigma0, projection
   centres compared with DBAT's published weighted result); and the automatic
   fiducials timed on a full-size scan with eight drawn marks pasted into the margin
   (the Strasbourg scans are cropped inside their fiducials).
Run from the repository root (the current directory must hold core/ and app/).
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from triplet_at.core.auto.fiducials import FiducialConfig, fiducial_commands, measure_fiducials, measure_photo_fiducials  # noqa: E402
from triplet_at.core.auto.hand_check import check_hand_measurements  # noqa: E402
from triplet_at.core.auto.images import ArrayImage  # noqa: E402
from triplet_at.core.auto.templates import draw_template  # noqa: E402
from triplet_at.core.auto.ties import TieConfig, find_tie_points, tie_commands  # noqa: E402
from triplet_at.core.project_file import load_project  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SYN = ROOT / "resources" / "synthetic"


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def tie_truth_errors(run, strip) -> np.ndarray:
    """(n, 2) px errors of every matched (non-reference) ray against the synthetic truth."""
    from triplet_at.core.geometry import project as collinear
    from triplet_at.core.synthetic import _ray_to_terrain, _rotation

    cam = strip.camera
    pp = np.array(cam.principal_point_mm)
    out = []
    for t in run.points:
        eo = strip.truth_eo[t.reference]
        xy = strip.image_to_fiducial_mm(t.reference, t.rays[t.reference])[0] - pp
        X, Y = _ray_to_terrain(strip.terrain, np.array(eo.as_tuple()[:3]), _rotation(eo), np.array([xy[0]]),
                               np.array([xy[1]]), cam.focal_mm)
        P = np.array([[X[0], Y[0], strip.terrain.height(X, Y)[0]]])
        for pid, (x, y) in t.rays.items():
            if pid == t.reference:
                continue
            e = strip.truth_eo[pid]
            mm = collinear(P, np.array(e.as_tuple()[:3]), np.radians([e.omega_deg, e.phi_deg, e.kappa_deg]),
                           cam.focal_mm)[0] + pp
            tx, ty = strip.fiducial_mm_to_image(pid, mm)[0]
            out.append((x - tx, y - ty))
    return np.array(out)


def target_errors(run, truth: dict) -> np.ndarray:
    """(n, 2) px errors of the automatic rays (reference rays too) that fall on a rendered target."""
    out = []
    for t in run.points:
        for pid, (x, y) in t.rays.items():
            for key, (tx, ty) in truth.items():
                if key.startswith(pid + "/") and abs(x - tx) < 1.5 and abs(y - ty) < 1.5:
                    out.append((x - tx, y - ty))
    return np.array(out)


def duplicate_rays(run, tol_px: float = 0.5) -> int:
    """How many pairs of automatic points have rays within ``tol_px`` of each other on one photo."""
    by_photo: dict[str, list] = {}
    for t in run.points:
        for pid, xy in t.rays.items():
            by_photo.setdefault(pid, []).append(xy)
    n = 0
    for xy in by_photo.values():
        a = np.array(xy)
        d = np.hypot(a[:, None, 0] - a[None, :, 0], a[:, None, 1] - a[None, :, 1])
        n += int((d[np.triu_indices(len(a), 1)] < tol_px).sum())
    return n


def synthetic(cfg: TieConfig) -> None:
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic import sample_strip

    print("== synthetic strip (10 photos 2420 x 2420 px, 0.1 mm) ==")
    project = load_project(SYN / "synthetic-strip.tat")
    truth = json.loads((SYN / "truth.json").read_text())["images"]
    images = {p.id: ArrayImage.from_file(SYN / p.image) for p in project.photos}
    auto = project.copy()
    for ph in auto.photos[1:]:
        ph.measurements = [m for m in ph.measurements if m.kind != "fiducial"]
    t0 = time.perf_counter()
    run = measure_fiducials(auto, lambda ph: images[ph.id], auto.photo_ids()[1:])
    dt = time.perf_counter() - t0
    err = [np.hypot(m.x - truth[f"{r.photo_id}/{f}"][0], m.y - truth[f"{r.photo_id}/{f}"][1])
           for r in run.photos for f, m in r.matches.items()]
    print(f"fiducials: {run.brief()}")
    dxy = np.array([(m.x - truth[f"{r.photo_id}/{f}"][0], m.y - truth[f"{r.photo_id}/{f}"][1])
                    for r in run.photos for f, m in r.matches.items()])
    print(f"  error vs truth over {len(err)} marks: rms {np.sqrt(np.mean(np.square(err))):.3f} px, "
          f"max {max(err):.3f} px, bias x {dxy[:, 0].mean():+.3f} y {dxy[:, 1].mean():+.3f} px; "
          f"{dt / len(run.photos):.2f} s a photo")
    fiducial_commands(auto, run).do(auto)
    # ties: keep control and check (hand), drop the hand ties
    hand_ties = {pid for pid, g in auto.points.items() if g.role == "tie"} | {
        m.point_id for _, m in auto.iter_measurements() if auto.point_role(m.point_id) == "tie"}
    for ph in auto.photos:
        ph.measurements = [m for m in ph.measurements if m.kind == "fiducial" or m.point_id not in hand_ties]
    t0 = time.perf_counter()
    ties = find_tie_points(auto, lambda ph: images[ph.id], cfg)
    dt = time.perf_counter() - t0
    e = tie_truth_errors(ties, sample_strip())
    d = np.hypot(e[:, 0], e[:, 1])
    print(f"ties: {ties.brief()}; {dt:.1f} s ({ties.seconds})")
    print(f"  error vs truth over {len(d)} matched rays: rms {np.sqrt((d ** 2).mean()):.3f} px "
          f"(x {np.sqrt((e[:, 0] ** 2).mean()):.3f}, y {np.sqrt((e[:, 1] ** 2).mean()):.3f}), max {d.max():.3f} px")
    on_targets = target_errors(ties, truth)
    if len(on_targets):
        print(f"  automatic rays on a target ({len(on_targets)}, within 1.5 px of its rendered centre): bias "
              f"x {on_targets[:, 0].mean():+.3f} y {on_targets[:, 1].mean():+.3f} px, rms "
              f"{np.sqrt((on_targets ** 2).sum(axis=1).mean()):.3f} px (reference rays included)")
    dup = duplicate_rays(ties)
    print(f"  rays of two automatic points within 0.5 px of each other on one photo: {dup}")
    ids = auto.photo_ids()
    per_triplet = [sum(1 for t in ties.points if set(ids[i:i + 3]) <= set(t.rays)) for i in range(len(ids) - 2)]
    print(f"  points per photo: {ties.per_photo()}; three-ray points per triplet: {per_triplet}")
    tie_commands(auto, ties).do(auto)
    blunders = json.loads((SYN / "truth.json").read_text())["blunders"]
    check = check_hand_measurements(project, lambda ph: images[ph.id])
    print(f"  {check.brief()} (planted: " + ", ".join(f"{b['point']} on {b['photo']} {b['axis']} {b['size_um']:+.0f} um"
                                                    for b in blunders) + ")")
    off_planted = [(b["photo"], b["point"]) for b in blunders]
    off_checked = [(r.photo_id, r.point_id) for r in check.suspects]
    for method in ("triplets", "bundle"):
        for case, off in (("with the 2 hand blunders", []), ("the 2 planted blunders switched off", off_planted),
                          ("the rays the hand check names switched off", off_checked)):
            h_proj, a_proj = project.copy(), auto.copy()
            for photo, point in off:
                for q in (h_proj, a_proj):
                    m = q.photo(photo).find(point)
                    if m is not None:  # a blunder on a hand tie point is gone with the hand ties
                        m.active = False
            hand = solve_project(h_proj, method)
            mine = solve_project(a_proj, method)
            print(f"  {method}, {case}:")
            for name, rep in (("hand 9-point layout", hand), ("automatic ties", mine)):
                rm = rep.check_rmse_m
                res = rep.residuals
                n_act = int(sum(1 for f in res.flags if f != "inactive"))
                checked = f", checked in x (r >= 0.001) {n_act - rep.counts['unchecked_x']}" if "unchecked_x" in rep.counts else ""
                auto_ids = {t.point_id for t in ties.points}
                hand_rej = [f"{res.point_ids[i]} on {res.photo_ids[i]} (v {res.v_um[i, 0]:+.0f} {res.v_um[i, 1]:+.0f} um)"
                            for i in range(len(res)) if res.flags[i] == "blunder" and res.point_ids[i] not in auto_ids]
                print(f"    {name}: sigma0 {rep.sigma0:.3f}, check RMSE X {rm[0]:.3f} Y {rm[1]:.3f} Z {rm[2]:.3f} m, "
                      f"image points {n_act}{checked}, flagged {len(res.flagged_axes)}; hand rays rejected: "
                      f"{', '.join(hand_rej) or 'none'}; control coordinates rejected: "
                      f"{', '.join(f'{p} {a}' for p, a in rep.flagged_control) or 'none'}")
            h3 = np.sqrt(np.nansum(np.square(hand.check_rmse_m)))
            a3 = np.sqrt(np.nansum(np.square(mine.check_rmse_m)))
            print(f"    check RMSE 3D: hand {h3:.3f} m, automatic {a3:.3f} m, ratio automatic/hand {a3 / h3:.2f}")


def strasbourg(cfg: TieConfig) -> None:
    from triplet_at.app.view.image_pyramid import ImagePyramid
    from triplet_at.core.samples import RESOURCES, strasbourg_project
    from triplet_at.core.solve import solve_project

    sys.path.insert(0, str(ROOT))
    from tests.core.test_bundle import PHOTOS, SHIFT, parse_dbat

    print(f"== Strasbourg (5 scans 8858 x 12996 px, 6 um; {cfg.areas[0]} x {cfg.areas[1]} areas, up to "
          f"{cfg.per_area} points each, {cfg.max_per_photo} a photo) ==")
    base = RESOURCES / "strasbourg"
    project = strasbourg_project("op0", "weighted")
    t0 = time.perf_counter()
    for ph in project.photos:
        ImagePyramid.open(base / ph.image, background=False)
    print(f"pyramids opened (built once, then cached on disk): {time.perf_counter() - t0:.1f} s for 5 scans")
    t0, c0 = time.perf_counter(), time.process_time()
    run = find_tie_points(project, lambda ph: ImagePyramid.open(base / ph.image, background=False), cfg)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    print(f"ties: {run.brief()}")
    print(f"  {dt:.1f} s wall, {dc:.1f} s CPU for 5 scans = {dc / 5:.1f} s CPU a scan "
          f"({', '.join(f'{k} {v:.1f} s' for k, v in run.seconds.items())}); detection level "
          f"{sorted(set(run.detection_level.values()))}; peak memory {peak_mb():.0f} MB; rays rejected by LSM "
          f"{run.rejected_why}")
    print("  per photo: " + ", ".join(f"{k} {v}" for k, v in run.per_photo().items()))
    ids = [p.id for p in project.photos]
    pairs = {f"{a}-{b}": sum(1 for t in run.points if {a, b} <= set(t.rays)) for i, a in enumerate(ids)
             for b in ids[i + 1:]}
    print("  points on both photos of a pair: " + ", ".join(f"{k} {v}" for k, v in pairs.items() if v))
    triplets = {}
    for t in run.points:
        if t.n_rays >= 3:
            key = "-".join(sorted(t.rays))
            triplets[key] = triplets.get(key, 0) + 1
    print(f"  points by their photos (3 or more): {dict(sorted(triplets.items(), key=lambda kv: -kv[1]))}; "
          f"on >= 3 photos in all: {run.three_ray_points()}")
    tie_commands(project, run).do(project)
    sigma0, redundancy, n_params, ref, _ = parse_dbat(base / "reference" / "weighted-op0-dbatreport.txt")
    rep = solve_project(project, "bundle")
    print(f"bundle with automatic ties + the control marks: {rep.message if not rep.usable else 'usable'}; sigma0 "
          f"{rep.sigma0:.4f} (DBAT, control marks only: {sigma0:.4f}), redundancy {rep.redundancy} ({redundancy}), "
          f"snooping flagged {len(rep.residuals.flagged_axes)}")
    res = rep.residuals
    auto_ids = {t.point_id for t in run.points}
    for label, sel in (("automatic ties", [i for i in range(len(res)) if res.point_ids[i] in auto_ids]),
                       ("control marks", [i for i in range(len(res)) if res.point_ids[i] not in auto_ids])):
        ok = [i for i in sel if res.flags[i] == ""]
        v = res.v_um[ok] / 6.0
        print(f"  image residuals of the {label} ({len(ok)} rays kept of {len(sel)}): rms x {np.sqrt(np.mean(v[:, 0] ** 2)):.2f}"
              f" y {np.sqrt(np.mean(v[:, 1] ** 2)):.2f} px, max {np.abs(v).max():.2f} px")
    print("  projection centres minus DBAT's (mm), and DBAT's standard deviations (mm):")
    for pid in PHOTOS:
        value, dev = ref[pid]
        e = rep.photos[pid]
        d = (np.array([e.X0, e.Y0, e.Z0]) - (value[:3] + SHIFT)) * 1000
        ours = rep.photo_sigmas[pid][:3] * 1000
        print(f"    {pid}: dX {d[0]:7.1f} dY {d[1]:7.1f} dZ {d[2]:7.1f}   DBAT sd {dev[0] * 1e3:5.1f} {dev[1] * 1e3:5.1f} "
              f"{dev[2] * 1e3:5.1f}   ours sd {ours[0]:5.1f} {ours[1]:5.1f} {ours[2]:5.1f}"
              f"   |d|/sd_DBAT max {np.max(np.abs(d) / (dev[:3] * 1e3)):.1f}")


def strasbourg_fiducials() -> None:
    """Fiducials on a full-size scan: eight drawn crosses pasted into a Strasbourg scan (cropped inside its own)."""
    from triplet_at.app.view.image_pyramid import ImagePyramid
    from triplet_at.core.model import Camera, Photo
    from triplet_at.core.samples import RESOURCES

    base = RESOURCES / "strasbourg"

    src = ImagePyramid.open(base / "images" / "8937.jpg", background=False)
    img = src.read_full_resolution(0, 0, 8858, 12996).astype(np.float32)
    fids = {"1": (-25.0, 37.5), "2": (25.0, 37.5), "3": (25.0, -37.5), "4": (-25.0, -37.5),
            "5": (0.0, 37.5), "6": (25.0, 0.0), "7": (0.0, -37.5), "8": (-25.0, 0.0)}
    cam = Camera("fid", 123.939, pixel_size_mm=0.006, image_size_px=(8858, 12996), fiducials_mm=fids,
                 format_mm=(53.148, 77.976))
    mark = draw_template("cross", 0.006, 1.2, line_mm=0.03, dot_mm=0.12)
    n = mark.half_size_px
    truth = {}
    for k, (fid, (x, y)) in enumerate(fids.items()):
        c = 4429 + x / 0.006 + 7.3 + 0.37 * k  # a shift of the scan and sub-pixel positions
        r = 6498 - y / 0.006 - 4.1 + 0.21 * k
        ci, ri = int(np.floor(c)), int(np.floor(r))
        from scipy import ndimage

        shifted = ndimage.shift(mark.image, (r - ri - 0.5, c - ci - 0.5), order=3, mode="constant")
        img[ri - n:ri + n + 1, ci - n:ci + n + 1] = 30 + 200 * shifted
        truth[fid] = (c, r)
    import tempfile

    from PIL import Image

    photo = Photo("8937-with-marks", "fid")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "8937-with-marks.jpg"
        Image.fromarray(np.clip(np.rint(img), 0, 255).astype(np.uint8)).save(path, quality=95)
        del img
        t0 = time.perf_counter()
        scan = ImagePyramid.open(path, cache_dir=Path(tmp) / "cache", background=False)
        build = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = measure_photo_fiducials(photo, cam, scan, {f: mark for f in fids}, "affine", 15.0,
                                      FiducialConfig(search_radius_mm=1.0))
        dt = time.perf_counter() - t0
        scan.close()
    err = [np.hypot(m.x - truth[f][0], m.y - truth[f][1]) for f, m in res.matches.items()]
    print(f"fiducials on a full-size scan (JPEG 95, through the image pyramid; its one-off build {build:.1f} s): "
          f"{dt:.2f} s; {res.line()}; max error vs the pasted positions {max(err):.3f} px; "
          f"process peak memory so far {peak_mb():.0f} MB")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--skip-strasbourg", action="store_true")
    ap.add_argument("--detect-max-px", type=int, default=TieConfig.detect_max_px)
    ap.add_argument("--per-area", type=int, default=40,
                    help="Strasbourg's second run, a production density: points per von Gruber area (the first run "
                         "has the default density)")
    ap.add_argument("--max-per-photo", type=int, default=400, help="Strasbourg's second run: points per photo")
    args = ap.parse_args()
    cfg = TieConfig(detect_max_px=args.detect_max_px)
    if not args.skip_synthetic:
        synthetic(cfg)
    if not args.skip_strasbourg:
        strasbourg(cfg)
        strasbourg(replace(cfg, per_area=args.per_area, max_per_photo=args.max_per_photo))
        strasbourg_fiducials()


if __name__ == "__main__":
    main()
