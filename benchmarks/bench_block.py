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
Ceres is not run here (``benchmarks/bench_bundle.py`` compares the bundle with it on strips).
``--blunders N`` plants N gross errors in image x (the x-parallax) on tie and check images.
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
    ap.add_argument("--blunder-um", type=float, default=40.0)
    args = ap.parse_args()
    _limit_threads(args.threads)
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
            f"{'check RMSE X/Y/Z (m)':>22s} {'/ bundle X/Y/Z':>17s}  note")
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
        for m, fit, r in rows:
            print(_line(name, m, fit, r, bundle))
    if args.memory_strip:
        block, layout = _block(dict(n_strips=1, n_photos=args.memory_strip, perimeter_every=10, height_every=10), args)
        print(f"\nstrip {args.memory_strip}: {layout.line()}")
        print(head)
        r = _run_strip(block.project, "triplets", "models", True)
        print(_line(f"strip {args.memory_strip}", "triplets", "models", r, None))


def _block(kw, args):
    import numpy as np

    from triplet_at.core.synthetic_block import make_block

    block, layout = make_block(seed=args.seed, sidelap=args.sidelap, alternate_directions=not args.same_direction, **kw)
    if args.blunders:  # x-parallax errors: along the flight (photo x), on random tie/check images
        rng = np.random.default_rng(1000 + args.seed)
        photos = block.project.photos
        for ph in rng.choice(photos, args.blunders, replace=False):
            meas = [m for m in ph.points() if block.project.point_role(m.point_id) in ("tie", "check")]
            m = meas[rng.integers(len(meas))]
            m.x += args.blunder_um * 1e-3 * rng.choice([-1, 1])
            block.blunders.append((ph.id, m.point_id, "x", args.blunder_um))
    return block, layout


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


def _line(name, method, fit, r, bundle):
    if "error" in r:
        return f"{name:<12s} {method:<9s} {fit:<10s} failed: {r['error']}"
    rm = r["rmse"]
    ratio = "" if bundle is None or "rmse" not in bundle or method == "bundle" else \
        "/".join(f"{a / b:.2f}" for a, b in zip(rm, bundle["rmse"]))
    peak = f"{r['peak']:7.0f}" if r.get("peak") is not None else f"{'-':>7s}"
    return (f"{name:<12s} {method:<9s} {fit:<10s} {r['seconds']:7.2f} {r['cpu']:7.2f} {peak} {r['sigma0']:7.3f} "
            f"{rm[0]:7.3f}/{rm[1]:6.3f}/{rm[2]:6.3f} {ratio:>17s}  {r['note']}")


if __name__ == "__main__":
    main()
