"""Benchmark of the strip methods on blocks and long strips (issue 14): the simultaneous model
adjustment against the paper's cantilever chain and the bundle.

Run on demand (not part of the tests), one BLAS thread by default:

    .venv/bin/python benchmarks/bench_block.py                       # 4x25, 10x50, 20x50, strips 300, 1000
    .venv/bin/python benchmarks/bench_block.py --blocks 4x25 --strips 300 --memory
    .venv/bin/python benchmarks/bench_block.py --blocks "" --strips "" --memory-strip 3000

Data: ``core.synthetic_block.make_block`` -- 60 % forward overlap, side overlap ``--sidelap``,
alternating flight directions (``--same-direction`` to fly all strips the same way), the paper's
9-point layout plus extra ties, full control on the perimeter (every 4 photos on blocks, every
10 on strips) and height control inside, 5 um image noise, check points against the truth.

For every case and method (pairs, triplets, quads) with ``fit`` = models (the simultaneous
adjustment, the default) and cantilever (the C&GS chain + polynomial, ``--cantilever``): the time
of the whole stage (refinement, windows, models -> ground, resection, report; wall clock and the
process's CPU time, the fairer figure on a shared machine), sigma0, the check
RMSE X/Y/Z and its ratio to the bundle's; ``--memory`` repeats each run under tracemalloc for the
peak. The bundle (``core.bundle``, no snooping, no statistics) starts from the triplet solution.
Ceres (pycolmap's bundle adjuster, ``pip install .[bench]``; skipped with a message when it is
missing) starts from the same triplet solution on the same image observations, one thread, the
full control points held fixed (our bundle weights them), height control and check points as
ties; its time is that of ``BundleAdjuster.solve`` (``benchmarks/bench_bundle.py``), and the
column "/ Ceres" is every method's CPU time divided by it.

``--blunders N`` plants N gross errors of ``--blunder-um`` (default 100 um) in image x -- the
x-parallax, along the flight -- on random tie and check images (one a photo), and adds a table of
what each method's data snooping did with them (``--snoop-bundle``: the bundle with snooping too):
planted errors named (the image rejected in x), wrong rejections (images rejected that were not
planted; "same pt": of those, images of a planted point on another photo -- with three rays an
x-parallax error shows equally on all three; "not loc": errors detected but not located on one image,
whose tie point's images in that window were removed together), model points and control removed by the model stage (and how many of those model points
carry a planted image), and the check RMSE after snooping beside that of the same block without
the errors.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _limit_threads(n: int):
    os.environ.setdefault("OPENBLAS_NUM_THREADS", str(n))
    os.environ.setdefault("OMP_NUM_THREADS", str(n))
    try:
        from threadpoolctl import threadpool_limits

        return threadpool_limits(n)
    except ImportError:
        return None


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--blocks", default="4x25,10x50,20x50", help="k strips x n photos, comma separated")
    ap.add_argument("--strips", default="300,1000", help="long strips (photos), comma separated")
    ap.add_argument("--methods", default="pairs,triplets,quads")
    ap.add_argument("--cantilever", action="store_true", help="also the paper's chain + polynomial")
    ap.add_argument("--no-bundle", action="store_true")
    ap.add_argument("--memory", action="store_true", help="repeat every run under tracemalloc for its peak")
    ap.add_argument("--memory-strip", type=int, default=0, help="peak memory of triplets on a strip of N photos")
    ap.add_argument("--sidelap", type=float, default=0.3)
    ap.add_argument("--same-direction", action="store_true")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--blunders", type=int, default=0, help="plant this many gross errors in image x (along the flight)")
    ap.add_argument("--blunder-um", type=float, default=100.0)
    ap.add_argument("--snoop-bundle", action="store_true", help="with --blunders: the bundle with data snooping too")
    ap.add_argument("--no-ceres", action="store_true")
    args = ap.parse_args()
    _limit_threads(args.threads)
    from triplet_at.app.view.allocator import tune_allocator

    tune_allocator()  # the memory settings the command starts with
    import numpy as np  # noqa: F401  (after the thread limit)

    cases = []
    for b in filter(None, args.blocks.split(",")):
        k, n = (int(v) for v in b.lower().split("x"))
        cases.append((f"{k} x {n}", dict(n_strips=k, n_photos=n)))
    for n in filter(None, args.strips.split(",")):
        cases.append((f"strip {n}", dict(n_strips=1, n_photos=int(n), perimeter_every=10, height_every=10)))
    methods = [m for m in args.methods.split(",") if m]
    fits = ["models"] + (["cantilever"] if args.cantilever else [])
    _warm_up()
    print(f"threads {args.threads}; sidelap {args.sidelap}; {args.blunders} x-blunders of {args.blunder_um:g} um; "
          f"{'same direction' if args.same_direction else 'alternating directions'}; seed {args.seed}")
    head = (f"{'case':<12s} {'method':<9s} {'fit':<10s} {'s':>7s} {'cpu s':>7s} {'MB':>7s} {'sigma0':>7s} "
            f"{'check RMSE X/Y/Z (m)':>22s} {'/ bundle X/Y/Z':>17s} {'/ Ceres':>7s}  note")
    for name, kw in cases:
        block, layout = _block(kw, args)
        print(f"\n{name}: {layout.line()}")
        print(head)
        rows, start = [], None
        for m in methods:
            for fit in fits:
                r = _run_strip(block.project, m, fit, args.memory)
                rows.append((m, fit, r))
                if m == "triplets" and fit == "models" and r.get("report") is not None:
                    start = r["report"]
        bundle = None
        if not args.no_bundle:
            bundle = _run_bundle(block.project, start, args.memory)
            rows.append(("bundle", "-", bundle))
        ceres = None
        if not args.no_ceres and start is not None:
            ceres = _run_ceres(block.project, start)
            if "error" not in ceres:
                rows.append(("Ceres", "-", ceres))
        for m, fit, r in rows:
            print(_line(name, m, fit, r, bundle, ceres))
        if ceres is not None and "error" in ceres:
            print(f"Ceres: {ceres['error']}")
        if args.blunders:
            clean, _ = make_clean_block(kw, args)
            _blunder_table(name, block, clean, methods, args)
    if args.memory_strip:
        block, layout = _block(dict(n_strips=1, n_photos=args.memory_strip, perimeter_every=10, height_every=10), args)
        print(f"\nstrip {args.memory_strip}: {layout.line()}")
        print(head)
        r = _run_strip(block.project, "triplets", "models", True)
        print(_line(f"strip {args.memory_strip}", "triplets", "models", r, None, None))


def make_clean_block(kw, args):
    from triplet_at.core.synthetic_block import make_block

    return make_block(seed=args.seed, sidelap=args.sidelap, alternate_directions=not args.same_direction, **kw)


def _block(kw, args):
    import numpy as np

    block, layout = make_clean_block(kw, args)
    if args.blunders:  # x-parallax errors: along the flight (photo x), on random tie/check images
        rng = np.random.default_rng(1000 + args.seed)
        photos = block.project.photos
        for ph in rng.choice(photos, args.blunders, replace=False):
            meas = [m for m in ph.points() if block.project.point_role(m.point_id) in ("tie", "check")]
            m = meas[rng.integers(len(meas))]
            m.x += args.blunder_um * 1e-3 * rng.choice([-1, 1])
            block.blunders.append((ph.id, m.point_id, "x", args.blunder_um))
    return block, layout


def _blunder_table(name, block, clean, methods, args):
    """What every method's data snooping did with the planted x-errors (one row a method)."""
    import numpy as np

    from triplet_at.core.bundle import BundleConfig
    from triplet_at.core.report import SolveError
    from triplet_at.core.solve import solve_project

    planted = {(ph, pt) for ph, pt, _, _ in block.blunders}
    planted_points = {pt for _, pt in planted}
    print(f"\n{name}: {len(planted)} planted errors of {args.blunder_um:g} um in image x (along the flight)")
    print(f"{'method':<9s} {'named':>6s} {'other axis':>10s} {'wrong':>6s} {'same pt':>7s} {'not loc':>7s} "
          f"{'model pts':>9s} {'of planted':>10s} {'control':>7s} {'check RMSE X/Y/Z (m)':>22s} "
          f"{'clean X/Y/Z (m)':>22s} {'unplanted checks X/Y/Z':>23s}")
    runs = list(methods) + (["bundle"] if args.snoop_bundle else [])
    for m in runs:
        cfg = BundleConfig() if m == "bundle" else None  # the bundle: statistics and snooping as the user gets them
        try:
            rep = solve_project(block.project, m, cfg)
            ref = solve_project(clean.project, m, BundleConfig() if m == "bundle" else None)
        except SolveError as exc:
            print(f"{m:<9s} failed: {str(exc)[:80]}")
            continue
        flagged = {(ph, pt): ax for ph, pt, ax in rep.residuals.flagged_axes}
        named = sum(1 for key in planted if flagged.get(key) == "x")
        other = sum(1 for key in planted if key in flagged and flagged[key] != "x")
        wrong = sum(1 for key in flagged if key not in planted)
        same_point = sum(1 for key in flagged if key not in planted and key[1] in planted_points)
        ma = rep.details.get("model_adjustment") or {}
        removed = ma.get("rejected", [])
        model_pts = [r_ for r_ in removed if r_["kind"] == "model"]
        on_planted = sum(1 for r_ in model_pts if r_["point"] in planted_points)
        n_control = sum(1 for r_ in removed if r_["kind"] == "control") if ma else len(rep.flagged_control)
        rm, rc = rep.check_rmse_m, ref.check_rmse_m
        # the check points without a planted image: the orientation's accuracy (a planted check image is
        # never snooped -- check points stay out of the windows -- and spoils its own point whatever happens)
        d = np.array([(c.dX, c.dY, c.dZ) for c in rep.check_residuals if c.point_id not in planted_points], float)
        ru = np.sqrt(np.nanmean(d ** 2, axis=0)) if len(d) else np.full(3, np.nan)
        not_loc = rep.counts.get("not_located_removed", 0) + rep.counts.get("not_located_kept", 0)
        print(f"{m:<9s} {named:>6d} {other:>10d} {wrong:>6d} {same_point:>7d} {not_loc:>7d} {len(model_pts):>9d} "
              f"{on_planted:>10d} {n_control:>7d} "
              f"{rm[0]:8.3f}/{rm[1]:6.3f}/{rm[2]:6.3f} {rc[0]:8.3f}/{rc[1]:6.3f}/{rc[2]:6.3f} "
              f"{ru[0]:9.3f}/{ru[1]:6.3f}/{ru[2]:6.3f}")


def _warm_up():
    """Imports and first-call costs out of the timings."""
    from triplet_at.core.bundle import BundleConfig
    from triplet_at.core.reliability import global_test
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic_block import make_block

    global_test(1.0, 10)
    s, _ = make_block(2, 6, seed=0)
    solve_project(s.project, "triplets")
    solve_project(s.project, "bundle", BundleConfig(snooping=False, statistics=False))


def _measure(func, memory: bool):
    import gc

    gc.collect()
    t, c = time.perf_counter(), time.process_time()
    out = func()
    seconds = time.perf_counter() - t
    cpu = time.process_time() - c
    peak = None
    if memory:
        gc.collect()
        tracemalloc.start()
        func()
        peak = tracemalloc.get_traced_memory()[1] / 1e6
        tracemalloc.stop()
    return out, seconds, peak, cpu


def _run_strip(project, method, fit, memory):
    from triplet_at.core.report import SolveError
    from triplet_at.core.solve import solve_project
    from triplet_at.core.strip import METHOD_K, StripConfig

    cfg = StripConfig.from_project(project, METHOD_K[method])
    cfg.fit = fit
    try:
        rep, sec, peak, cpu = _measure(lambda: solve_project(project, method, cfg), memory)
    except SolveError as exc:
        return {"error": str(exc)[:80]}
    note = ""
    ma = rep.details.get("model_adjustment")
    if ma:
        note = (f"{ma['models']} models, adjustment {ma['seconds']:.2f} s, {ma['levels']} levels "
                f"(<= {ma['largest_level_models']} models), {len(ma['rejected'])} rejected")
    return {"report": rep, "seconds": sec, "cpu": cpu, "peak": peak, "sigma0": rep.sigma0, "rmse": rep.check_rmse_m,
            "note": note}


def _run_bundle(project, start, memory):
    from triplet_at.core.bundle import BundleConfig
    from triplet_at.core.report import SolveError
    from triplet_at.core.solve import solve_project

    cfg = BundleConfig(snooping=False, statistics=False)
    if start is not None:
        cfg.initial_eo = dict(start.photos)
        cfg.initial_points = dict(start.points)
    try:
        rep, sec, peak, cpu = _measure(lambda: solve_project(project, "bundle", cfg), memory)
    except SolveError as exc:
        return {"error": str(exc)[:80]}
    return {"report": rep, "seconds": sec, "cpu": cpu, "peak": peak, "sigma0": rep.sigma0, "rmse": rep.check_rmse_m,
            "note": f"{rep.iterations} iterations from the triplet solution, no statistics"}


def _run_ceres(project, start):
    """pycolmap's bundle adjustment (Ceres) from the triplet solution: solve time, check RMSE."""
    import numpy as np

    try:
        import pycolmap  # noqa: F401
    except ImportError:
        return {"error": "pycolmap is not installed (pip install .[bench]): no Ceres comparison"}
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_bundle import run_ceres

    from triplet_at.core.observations import collect

    obs = collect(project)
    ids = obs.photo_ids
    if any(p not in start.photos for p in ids):
        return {"error": "the triplet solution has no orientation for every photo: no Ceres comparison"}
    eo0 = np.array([[*start.photos[p].as_tuple()[:3], *np.radians(start.photos[p].as_tuple()[3:])] for p in ids])
    X0 = np.array([start.points.get(q, np.full(3, np.nan)) for q in obs.point_ids], float)
    obs = obs.select(obs.active & np.isfinite(X0[obs.point_index]).all(axis=1))
    given = {q: np.array([g.X, g.Y, g.Z], float) for q, g in project.points.items()
             if g.role == "control" and g.has_xyz()}
    is_ctrl = np.array([q in given for q in obs.point_ids])
    for j in np.flatnonzero(is_ctrl):
        X0[j] = given[obs.point_ids[j]]
    seconds, eo, X, setup = run_ceres(obs, is_ctrl, eo0, X0)
    checks = [(j, q) for j, q in enumerate(obs.point_ids) if project.point_role(q) == "check" and project.points[q].has_xyz()]
    d = np.array([X[j] - [project.points[q].X, project.points[q].Y, project.points[q].Z] for j, q in checks])
    rmse = np.sqrt(np.nanmean(d ** 2, axis=0)).tolist()
    return {"seconds": seconds, "cpu": seconds, "peak": None, "sigma0": float("nan"), "rmse": rmse,
            "note": f"solve {seconds:.2f} s (+ {setup:.2f} s building its problem), from the triplet solution, "
                    "control held"}


def _line(name, method, fit, r, bundle, ceres):
    if "error" in r:
        return f"{name:<12s} {method:<9s} {fit:<10s} failed: {r['error']}"
    rm = r["rmse"]
    ratio = "" if bundle is None or "rmse" not in bundle or method == "bundle" else \
        "/".join(f"{a / b:.2f}" for a, b in zip(rm, bundle["rmse"]))
    to_ceres = "" if ceres is None or "error" in ceres or method == "Ceres" else f"{r['cpu'] / ceres['seconds']:7.1f}"
    peak = f"{r['peak']:7.0f}" if r.get("peak") is not None else f"{'-':>7s}"
    return (f"{name:<12s} {method:<9s} {fit:<10s} {r['seconds']:7.2f} {r['cpu']:7.2f} {peak} {r['sigma0']:7.3f} "
            f"{rm[0]:7.3f}/{rm[1]:6.3f}/{rm[2]:6.3f} {ratio:>17s} {to_ceres:>7s}  {r['note']}")


if __name__ == "__main__":
    main()
