"""The strip methods' statistics and data snooping at scale (issue 12): the same strip solved with and
without snooping, with planted image blunders and a control blunder, for pairs, triplets and quads.

    python benchmarks/bench_strip_snooping.py [N_PHOTOS] [N_BLUNDERS] [w|tau]

Prints, per method: the time without snooping, with snooping, their ratio, the rounds' removals and
how many planted blunders were found. The windows are re-solved only where an observation was removed,
from their current solution, several windows a round; the control is tested in the strip fit.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from triplet_at.core.solve import solve_project  # noqa: E402
from triplet_at.core.strip import METHOD_K, StripConfig  # noqa: E402
from triplet_at.core.synthetic import make_strip  # noqa: E402


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    nb = int(sys.argv[2]) if len(sys.argv) > 2 else 30
    s = make_strip(n, seed=7, n_blunders=nb, blunder_um=60.0, extra_points=True)
    ctrl = sorted(q for q, g in s.project.points.items() if g.role == "control")
    s.project.points[ctrl[0]].Z += 1000.0
    planted = {q for _, q, _, _ in s.blunders}  # by point: with two or three rays the photo at fault may differ
    n_img = sum(1 for ph in s.project.photos for m in ph.measurements if m.kind != "fiducial")
    print(f"{n} photos, {n_img} image points, {nb} image blunders of 60 um, control {ctrl[0]} Z off by 1000 m")
    test = sys.argv[3] if len(sys.argv) > 3 else "w"
    print(f"snooping test: {test}")
    for method, k in METHOD_K.items():
        times = {}
        for snoop in (False, True):
            cfg = StripConfig.from_project(s.project, k)
            cfg.window.snooping = snoop
            cfg.window.test = test
            best = None
            for _ in range(2):
                t = time.perf_counter()
                rep = solve_project(s.project, method, cfg)
                dt = time.perf_counter() - t
                best = dt if best is None else min(best, dt)
            times[snoop] = (best, rep)
        rep = times[True][1]
        found = {q for _, q, _ in rep.residuals.flagged_axes}
        print(f"{method:9s} without snooping {times[False][0]:.3f} s, with {times[True][0]:.3f} s "
              f"(x{times[True][0] / times[False][0]:.2f}); removed {rep.snooping['removed_images']} image points "
              f"at {len(found)} points, {len(found & planted)} of the {len(planted)} planted), control {rep.flagged_control}; "
              f"sigma0 {rep.sigma0:.3f}, global test {'passed' if rep.global_test.passed else 'rejected'}")


if __name__ == "__main__":
    main()
