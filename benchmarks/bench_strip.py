"""Benchmark of the strip methods: accuracy of pairs / triplets / quads / bundle, and speed.

Run on demand (not part of the tests):  ``.venv/bin/python benchmarks/bench_strip.py``

1. Accuracy: synthetic strips of 10 and 30 photos (5 um image noise, 1:9900, control at
   both ends only, check points elsewhere), several seeds; the check-point RMSE (X, Y, Z)
   of each method, and its solve time, averaged over the seeds.
2. Speed: orienting all windows of a 1000-photo strip, chaining and fitting to control
   (the whole `solve_project` stage, resection included), best of a few runs.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from triplet_at.core.report import SolveError  # noqa: E402
from triplet_at.core.solve import solve_project  # noqa: E402
from triplet_at.core.synthetic import make_strip  # noqa: E402

METHODS = ("pairs", "triplets", "quads", "bundle")


def accuracy(sizes=(10, 30), seeds=range(5), degree=2, blunders=0, blunder_um=40.0):
    what = f", {blunders} gross errors of {blunder_um:.0f} um in x per strip" if blunders else ""
    print(f"\ncheck-point RMSE (m), control at the ends, 5 um noise{what}, polynomial degree {degree}, "
          f"mean over {len(seeds)} seeds;\n'found' = planted errors: point flagged (on some photo) / flagged on the right photo / planted")
    print(f"{'N':>5s} {'method':>9s} {'X':>7s} {'Y':>7s} {'Z':>7s} {'ms':>8s} {'sigma0':>7s} {'found':>9s}")
    for n in sizes:
        for m in METHODS:
            rmse, times, s0, found, detected, planted = [], [], [], 0, 0, 0
            for seed in seeds:
                s = make_strip(n, seed=seed)
                rng = np.random.default_rng(1000 + seed)
                for ph in rng.choice(s.project.photos[1:-1], blunders, replace=False):
                    meas = ph.points()[rng.integers(len(ph.points()))]
                    meas.x += blunder_um * 1e-3 * rng.choice([-1, 1])
                    planted += 1
                    s.blunders.append((ph.id, meas.point_id, "x", blunder_um))
                s.project.settings.strip_polynomial_degree = degree
                t = time.perf_counter()
                try:
                    rep = solve_project(s.project, m)
                except SolveError as exc:
                    print(f"{n:5d} {m:>9s}  failed: {exc}")
                    continue
                times.append(time.perf_counter() - t)
                rmse.append(rep.check_rmse_m)
                s0.append(rep.sigma0)
                flagged = {(a, b) for a, b, _ in rep.residuals.flagged_axes}
                flagged_points = {b for _, b, _ in rep.residuals.flagged_axes}
                if blunders:
                    found += sum((ph, q) in flagged for ph, q, _, _ in s.blunders[-blunders:])
                    detected += sum(q in flagged_points for _, q, _, _ in s.blunders[-blunders:])
            if rmse:
                r = np.mean(rmse, axis=0)
                f = f"{detected}/{found}/{planted}" if blunders else ""
                print(f"{n:5d} {m:>9s} {r[0]:7.3f} {r[1]:7.3f} {r[2]:7.3f} {1e3 * np.median(times):8.1f} "
                      f"{np.mean(s0):7.3f} {f:>9s}")


def speed(n=1000, repeats=3):
    s = make_strip(n, seed=11)
    solve_project(make_strip(10).project, "triplets")  # imports, caches
    print(f"\n{n}-photo strip: whole stage (refine, windows, chain, control fit, resection, report)")
    for m in ("pairs", "triplets", "quads"):
        best, win = 1e9, 0
        for _ in range(repeats):
            t = time.perf_counter()
            rep = solve_project(s.project, m)
            dt = time.perf_counter() - t
            if dt < best:
                best, win = dt, rep.details["window_seconds"]
        print(f"  {m:>9s}: {best:.3f} s (windows alone {win:.3f} s), {rep.counts['windows']} windows, "
              f"sigma0 {rep.sigma0:.3f}, flagged {len(rep.residuals.flagged_axes)}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--degree", type=int, default=2)
    ap.add_argument("--n", type=int, default=1000)
    args = ap.parse_args()
    accuracy(seeds=range(args.seeds), degree=args.degree)
    accuracy(seeds=range(args.seeds), degree=args.degree, blunders=3, blunder_um=40.0)
    accuracy(seeds=range(args.seeds), degree=args.degree, blunders=3, blunder_um=100.0)
    speed(args.n)
