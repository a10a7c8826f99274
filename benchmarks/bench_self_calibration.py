"""Benchmark of self-calibration and GNSS in the grand adjustment (issue 15): the cost of the cameras'
parameters as unknowns (the bordered reduced camera system) against the fixed-camera bundle.

Run on demand (not part of the tests), one BLAS thread:

    .venv/bin/python benchmarks/bench_self_calibration.py                  # a 20 x 50 block (1000 photos)
    .venv/bin/python benchmarks/bench_self_calibration.py --blocks 4x25,10x50 --repeat 3

Data: ``core.synthetic_block.make_block`` (full control on the perimeter, heights inside, 5 um image
noise) re-imaged with a camera error (c + 20 um, principal point (10, -15) um, K1 -4e-9 mm^-2,
``with_camera_error``); the photos' approx_eo are GNSS antenna positions with 5 cm noise. Every run
starts from the same approximate orientation (``initial="approx"``), without snooping, so the figures
are the cost of the adjustment and its statistics. Cases, each fixed vs self-calibrating
(c, pp, k1, k2, p1, p2):

* ``control``: control points only -- c and the principal point are not determinable and held
  (the determinability test at the start is part of the cost);
* ``gnss``: with the GNSS centres (sigma 5 cm) -- every parameter estimated.

Printed: the process's CPU time (the fair figure on a shared machine; best of ``--repeat``), wall
time, iterations, sigma0, check RMSE and the ratio self-calibration / fixed.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")


def make_case(n_strips: int, n_photos: int, seed: int):
    import numpy as np

    from triplet_at.core.geometry import rotation_matrix  # noqa: F401 - the same convention as the tests
    from triplet_at.core.model import ExteriorOrientation
    from triplet_at.core.synthetic_block import make_block, with_camera_error

    s, layout = make_block(n_strips, n_photos, seed=seed, with_fiducials=False)
    rng = np.random.default_rng(seed + 100)
    for p in s.project.photos:
        e = s.truth_eo[p.id]
        d = rng.normal(0.0, 0.05, 3)
        p.approx_eo = ExteriorOrientation(e.X0 + d[0], e.Y0 + d[1], e.Z0 + d[2], e.omega_deg + 0.3, e.phi_deg - 0.3,
                                          e.kappa_deg + 0.5)
    with_camera_error(s, 0.020, (0.010, -0.015), k1=-4e-9)
    return s, layout


def timed(project, cfg, repeat: int):
    from triplet_at.core.bundle import run

    best = None
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        rep = run(project, cfg)
        c1, w1 = time.process_time(), time.perf_counter()
        if best is None or c1 - c0 < best[0]:
            best = (c1 - c0, w1 - w0, rep)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--blocks", default="20x50", help="k strips x n photos, comma separated")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each case (the best CPU time counts)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--parameters", default="c,pp,k1,k2,p1,p2")
    ap.add_argument("--no-statistics", action="store_true", help="the adjustment only (no covariance)")
    args = ap.parse_args()
    from triplet_at.core.bundle import BundleConfig

    calibrate = tuple(args.parameters.split(","))
    print(f"self-calibration ({args.parameters}) vs fixed camera; CPU seconds, best of {args.repeat}; "
          f"statistics {'off' if args.no_statistics else 'on'}, no snooping, start: approx_eo")
    print(f"{'block':>8} {'case':>8} {'interior':>17} {'cpu s':>8} {'wall s':>8} {'iter':>4} {'sigma0':>7} "
          f"{'check RMSE X/Y/Z (m)':>22} {'ratio':>6}")
    for spec in [b for b in args.blocks.split(",") if b]:
        k, n = (int(v) for v in spec.split("x"))
        s, layout = make_case(k, n, args.seed)
        for case, prior in (("control", None), ("gnss", (0.05, 0.05, 0.05))):
            base = None
            for interior in ("fixed", "self-calibration"):
                cfg = BundleConfig(interior=interior, calibrate=calibrate, prior_eo_sigma=prior, initial="approx",
                                   snooping=False, statistics=not args.no_statistics)
                cpu, wall, rep = timed(s.project, cfg, args.repeat)
                ratio = "" if base is None else f"{cpu / base:6.2f}"
                base = cpu if base is None else base
                rmse = "/".join(f"{v:.3f}" for v in rep.check_rmse_m)
                print(f"{spec:>8} {case:>8} {interior:>17} {cpu:8.2f} {wall:8.2f} {rep.iterations:4d} "
                      f"{rep.sigma0:7.3f} {rmse:>22} {ratio:>6}")
                for cam in rep.cameras:
                    held = f" held: {', '.join(cam.held)}" if cam.held else ""
                    print(" " * 10 + "estimated " + ", ".join(
                        f"{n} {cam.value(n):.6g}+-{cam.sigma(n):.2g}" for n in cam.estimated) + held)


if __name__ == "__main__":
    main()
