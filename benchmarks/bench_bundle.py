"""Benchmark of the grand adjustment: ours against COLMAP's Ceres bundle adjuster (pycolmap).

Run on demand (not part of the tests):  ``.venv/bin/python benchmarks/bench_bundle.py [sizes...]``
(``pip install pycolmap pyinstrument`` into the venv first; both are development-only).

For each size a synthetic strip (``core.synthetic.make_strip``, extra points, every
point a tie except the control at the ends, which is held fixed in both solvers) is
adjusted by both from the same perturbed start (centres +-3 m, angles +-0.5 deg,
points +-2 m); both must reach the same RMS of the image residuals. Ceres runs
single-threaded, as our numpy code does; its time is that of ``BundleAdjuster.solve``
alone (first ratio) and with ``create_default_bundle_adjuster``, the building of its
problem (second ratio); ours that of ``bundle_adjust`` (structure, datum check, start,
iterations, result) without the statistics; the column "ours+stats" adds covariance blocks and redundancy numbers
(no data snooping: at alpha 0.001 a 1000-photo strip has ~26 false alarms, each a re-adjustment).
The two solvers run alternately in five blocks, after one warm-up run each, as many times as
fit in about 0.3 s per size (at least ``--repeat``, at most 200); each time is the minimum over
the runs, the usual estimate of a short computation's cost on a shared machine.

Then the paper's claim (Mikhail 1961: pairs + grand adjustment cost about 21 times the
triplet solution) measured on a 10-photo strip with the check-point RMSE of each.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from triplet_at.core.bundle import BundleConfig, ControlObservations, bundle_adjust  # noqa: E402
from triplet_at.core.geometry import rotation_matrix  # noqa: E402
from triplet_at.core.observations import collect  # noqa: E402
from triplet_at.core.synthetic import make_strip  # noqa: E402

PIXEL_MM = 0.005  # the "pixel" of the COLMAP camera (photo coordinates are mm)


def make_problem(n_photos: int, seed: int = 0):
    s = make_strip(n_photos, seed=seed, extra_points=True, with_fiducials=False)
    obs = collect(s.project)
    ids_c, ids_p = obs.photo_ids, obs.point_ids
    truth_eo = np.array([[*s.truth_eo[p].as_tuple()[:3], *np.radians(s.truth_eo[p].as_tuple()[3:])] for p in ids_c])
    truth_X = np.array([s.truth_points[p] for p in ids_p])
    control = ControlObservations.none(len(ids_p))
    is_ctrl = np.array([s.project.point_role(p) == "control" for p in ids_p])
    control.xyz[is_ctrl] = truth_X[is_ctrl]
    control.sigma[is_ctrl] = 0.0  # held fixed: the same datum as Ceres' constant points
    rng = np.random.default_rng(seed + 1)
    eo0 = truth_eo.copy()
    eo0[:, :3] += rng.uniform(-3, 3, (len(ids_c), 3))
    eo0[:, 3:] += np.radians(rng.uniform(-0.5, 0.5, (len(ids_c), 3)))
    X0 = truth_X + rng.uniform(-2, 2, truth_X.shape)
    X0[is_ctrl] = truth_X[is_ctrl]
    return s, obs, control, is_ctrl, eo0, X0


def rms_um(obs, eo, X) -> float:
    from triplet_at.core.geometry import project

    xy = project(X[obs.point_index], eo[obs.photo_index, :3], eo[obs.photo_index, 3:], obs.focal_mm[obs.photo_index])
    return float(np.sqrt(np.mean((obs.xy_mm - xy) ** 2)) * 1e3)


def run_ours(obs, control, eo0, X0, statistics=False):
    cfg = BundleConfig(statistics=statistics, snooping=False, tolerance=1e-10, max_iterations=30)
    t = time.perf_counter()
    res = bundle_adjust(obs, eo0, X0, control, cfg)
    dt = time.perf_counter() - t
    return dt, res


def build_colmap(obs, is_ctrl, eo0, X0):
    """A pycolmap Reconstruction of the same problem: photo (x, y up) mm -> pixels (x, y down)."""
    import pycolmap

    f_px = float(obs.focal_mm[0]) / PIXEL_MM
    size = 60000
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=size, height=size, params=[f_px, size / 2, size / 2],
                          camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    flip = np.diag([1.0, -1.0, -1.0])
    R = rotation_matrix(eo0[:, 3:])
    uv = np.column_stack([obs.xy_mm[:, 0] / PIXEL_MM + size / 2, -obs.xy_mm[:, 1] / PIXEL_MM + size / 2])
    order = np.argsort(obs.photo_index, kind="stable")
    idx_in_image = np.empty(obs.n, dtype=int)
    for k in range(len(obs.photo_ids)):
        sel = order[obs.photo_index[order] == k]
        idx_in_image[sel] = np.arange(len(sel))
        Rc = flip @ R[k]
        t = -Rc @ eo0[k, :3]
        img = pycolmap.Image(name=obs.photo_ids[k], keypoints=uv[sel], camera_id=1, image_id=k + 1)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(np.column_stack([Rc, t])))
    point_ids = {}
    by_point = np.argsort(obs.point_index, kind="stable")
    starts = np.searchsorted(obs.point_index[by_point], np.arange(len(obs.point_ids) + 1))
    for j in range(len(obs.point_ids)):
        rows = by_point[starts[j]:starts[j + 1]]
        if len(rows) == 0:
            continue
        track = pycolmap.Track([pycolmap.TrackElement(int(obs.photo_index[i]) + 1, int(idx_in_image[i])) for i in rows])
        point_ids[j] = rec.add_point3D(X0[j], track)
    for j, pid in point_ids.items():
        for el in rec.point3D(pid).track.elements:
            rec.image(el.image_id).set_point3D_for_point2D(el.point2D_idx, pid)
    config = pycolmap.BundleAdjustmentConfig()
    for k in range(len(obs.photo_ids)):
        config.add_image(k + 1)
    config.set_constant_cam_intrinsics(1)
    for j, pid in point_ids.items():
        if is_ctrl[j]:
            config.add_constant_point(pid)
    return rec, config, point_ids


def run_ceres(obs, is_ctrl, eo0, X0):
    import pycolmap

    rec, config, point_ids = build_colmap(obs, is_ctrl, eo0, X0)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.print_summary = False
    opts.refine_focal_length = False
    opts.refine_principal_point = False
    opts.refine_extra_params = False
    so = opts.ceres.solver_options
    so.num_threads = 1
    so.function_tolerance = 1e-10
    so.gradient_tolerance = 1e-10
    so.parameter_tolerance = 1e-10
    so.max_num_iterations = 100
    t_setup = time.perf_counter()
    adjuster = pycolmap.create_default_bundle_adjuster(opts, config, rec)
    t = time.perf_counter()
    adjuster.solve()
    dt = time.perf_counter() - t
    dt_setup = t - t_setup
    flip = np.diag([1.0, -1.0, -1.0])
    eo = np.empty_like(eo0)
    from triplet_at.core.geometry import angles_from_matrix

    for k in range(len(obs.photo_ids)):
        img = rec.image(k + 1)
        m = img.cam_from_world().matrix()
        Rc, t_ = m[:, :3], m[:, 3]
        eo[k, :3] = -Rc.T @ t_
        eo[k, 3:] = angles_from_matrix(flip @ Rc)
    X = X0.copy()
    for j, pid in point_ids.items():
        X[j] = rec.point3D(pid).xyz
    return dt, eo, X, dt_setup


TIME_BUDGET_S = 0.3  # per size and solver: small problems are timed over more runs (min of all), at most MAX_RUNS
MAX_RUNS = 200


def benchmark(sizes, repeat=3):
    """Both solvers timed alternately (the same load for both), after one warm-up run each; min over the runs."""
    print(f"{'N':>5} {'obs':>6} {'runs':>4} {'ours s':>9} {'ours+stats s':>12} {'Ceres s':>9} {'ratio':>6} "
          f"{'Ceres+setup s':>13} {'ratio':>6} {'RMS ours um':>11} {'RMS Ceres um':>12} {'iter':>4}")
    for n in sizes:
        s, obs, control, is_ctrl, eo0, X0 = make_problem(n)
        t_warm, res = run_ours(obs, control, eo0, X0)
        try:
            ceres = [run_ceres(obs, is_ctrl, eo0, X0)]
        except ImportError:
            ceres = None
        slowest = max(t_warm, ceres[0][0] + ceres[0][3] if ceres else 0.0)
        runs = max(repeat, min(MAX_RUNS, int(TIME_BUDGET_S / max(slowest, 1e-9))))
        t_ours, t_ceres, t_ceres_setup = [], [], []
        block = max(1, runs // 5)  # alternate in blocks: both see the same load, each runs warm
        for start in range(0, runs, block):
            k = min(block, runs - start)
            t_ours += [run_ours(obs, control, eo0, X0)[0] for _ in range(k)]
            for _ in range(k if ceres else 0):
                c = run_ceres(obs, is_ctrl, eo0, X0)
                t_ceres.append(c[0])
                t_ceres_setup.append(c[0] + c[3])
        t_ours = min(t_ours)
        t_stats = min(run_ours(obs, control, eo0, X0, statistics=True)[0] for _ in range(max(1, min(runs, 20))))
        if ceres:
            t_ceres, t_ceres_setup = min(t_ceres), min(t_ceres_setup)
            rms_c = rms_um(obs, ceres[0][1], ceres[0][2])
        else:
            t_ceres, t_ceres_setup, rms_c = float("nan"), float("nan"), float("nan")
        rms_o = rms_um(obs, res.eo, np.where(np.isfinite(res.points), res.points, X0))
        print(f"{n:>5} {obs.n:>6} {runs:>4} {t_ours:>9.4f} {t_stats:>12.4f} {t_ceres:>9.4f} {t_ours / t_ceres:>6.2f} "
              f"{t_ceres_setup:>13.4f} {t_ours / t_ceres_setup:>6.2f} {rms_o:>11.4f} {rms_c:>12.4f} {res.iterations:>4}",
              flush=True)


def paper_comparison(n=10, repeat=3):
    """Time of (pairs + grand adjustment) / time of (triplets), and the check-point RMSE of each."""
    from triplet_at.core.bundle import BundleConfig as BC
    from triplet_at.core.solve import solve_project

    s = make_strip(n, seed=0)
    p = s.project

    def pairs_plus_bundle():
        pr = solve_project(p, "pairs")
        cfg = BC(initial="given", initial_eo=pr.photos, initial_points=pr.points)
        return solve_project(p, "bundle", cfg)

    def triplets():
        return solve_project(p, "triplets")

    def timed(f):
        best, out = float("inf"), None
        for _ in range(repeat):
            t = time.perf_counter()
            out = f()
            best = min(best, time.perf_counter() - t)
        return best, out

    try:
        t_pb, rep_pb = timed(pairs_plus_bundle)
        t_tr, rep_tr = timed(triplets)
    except Exception as exc:  # the strip methods are another module; say what failed
        print(f"paper comparison not available: {type(exc).__name__}: {exc}")
        return
    fmt = lambda r: " ".join(f"{v:.3f}" if v is not None else "-" for v in r.check_rmse_m)  # noqa: E731
    print(f"\npaper comparison on a {n}-photo strip (Mikhail 1961 claims about 21):")
    print(f"  pairs + grand adjustment: {t_pb * 1e3:8.1f} ms   check RMSE X Y Z {fmt(rep_pb)} m")
    print(f"  triplets (no adjustment): {t_tr * 1e3:8.1f} ms   check RMSE X Y Z {fmt(rep_tr)} m")
    print(f"  ratio: {t_pb / t_tr:.2f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[10, 20, 30, 50, 100, 300, 1000])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", type=int, default=0, help="profile our adjustment at this size (pyinstrument)")
    args = ap.parse_args()
    if args.profile:
        from pyinstrument import Profiler

        _, obs, control, _, eo0, X0 = make_problem(args.profile)
        prof = Profiler()
        prof.start()
        run_ours(obs, control, eo0, X0)
        prof.stop()
        print(prof.output_text(unicode=False, color=False))
        return
    benchmark(args.sizes, args.repeat)
    paper_comparison()


if __name__ == "__main__":
    main()
