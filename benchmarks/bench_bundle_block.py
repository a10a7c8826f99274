"""The bundle at the scale of real jobs: blocks and long strips, with statistics and data snooping.

For each case (k strips x n photos, 60 % forward / 30 % side overlap, alternating flight
directions, the 9-point layout plus extra ties, 5 um noise, approximate orientations as from
GNSS/INS; control with N(0, sigma) survey noise: full control on the block's perimeter every ~``--every`` photos and height
control inside, or on a long strip full control every ~``--every`` photos) it prints:

- ``cli s``: wall time of ``python -m triplet_at solve P --method bundle`` (statistics and snooping,
  the defaults), and its peak memory (max RSS of the process);
- in-process times of the same solve: the adjustment alone (no statistics), with statistics but
  no snooping, with statistics and snooping, and the ratios (statistics / adjustment, snooping /
  no snooping);
- the same solve with two BLAS threads (threadpoolctl) beside the default one thread;
- sigma0, observations removed, and the check-point RMSE (X, Y, Z) against the truth.

Goals (issue 14): 20 x 50 block <= 5 s from the CLI, 1000-photo strip <= 1 s; statistics at most
2x the adjustment; snooping at most 2x the adjustment without it.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from triplet_at.core.bundle import BundleConfig  # noqa: E402
from triplet_at.core.project_file import save_project  # noqa: E402
from triplet_at.core.solve import solve_project  # noqa: E402
from triplet_at.core.synthetic import CONTROL_SIGMA_M, make_strip  # noqa: E402

CASES = {"4x25": (4, 25), "10x50": (10, 50), "20x50": (20, 50), "strip300": (1, 300), "strip1000": (1, 1000)}


def make_case(n_strips: int, n_photos: int, every: int = 10, seed: int = 1, approximations: bool = True):
    """A synthetic block/strip with control on the perimeter (full) and inside (height), see the module doc."""
    s = make_strip(n_photos, n_strips=n_strips, seed=seed, extra_points=True, with_fiducials=False,
                   with_approximations=approximations, control_noise=True)
    rng = np.random.default_rng(seed + 100)
    width = len(str(n_photos))
    for q, g in s.project.points.items():
        strip, rest = q.split("-", 1)
        column, slot = int(rest[:width]), rest[width:]
        strip = int(strip)
        x, y, z = s.truth_points[q] + rng.normal(0.0, CONTROL_SIGMA_M)  # surveyed: noise at the control sigma
        if slot not in ("U", "C", "L") or column % every != every // 2 or g.role == "control":
            continue
        perimeter = strip in (1, n_strips) and (slot == ("L" if strip == 1 else "U") or n_strips == 1)
        if n_strips == 1 and slot != "C":
            continue
        if perimeter:
            g.role, g.X, g.Y, g.Z, g.sigma_m = "control", x, y, z, CONTROL_SIGMA_M
        elif slot == "C" and strip % 2 == 0:
            g.role, g.X, g.Y, g.Z, g.sigma_m = "vertical", None, None, z, (None, None, CONTROL_SIGMA_M[2])
    return s


def timed(func, repeat: int = 1):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = func()
        best = min(best, time.perf_counter() - t)
    return best, out


_CLI_WITH_PEAK = (
    "import resource, runpy, sys\n"
    "sys.argv = ['triplet_at.app.cli.main'] + sys.argv[1:]\n"
    "try:\n"
    "    runpy.run_module('triplet_at.app.cli.main', run_name='__main__')\n"
    "finally:\n"
    "    hwm = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')]\n"
    "    print('PEAK_KB', hwm[0] if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n")


def cli_run(path: Path) -> tuple[float, float, str]:
    """Wall time (s) and peak memory (MB: VmHWM of that process; ru_maxrss would carry the parent's over the
    exec) of the CLI solve in a fresh process, and its first output line."""
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", _CLI_WITH_PEAK, "solve", str(path), "--method", "bundle"], cwd=ROOT,
                       env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    peak = [int(x.split()[1]) for x in p.stderr.splitlines() if x.startswith("PEAK_KB")]
    lines = p.stdout.strip().splitlines()
    status = lines[0] if p.returncode == 0 and lines else f"exit {p.returncode}: {p.stderr.strip()[-300:]}"
    return dt, (peak[0] / 1024.0 if peak else float("nan")), status


def rmse_text(rep) -> str:
    return "/".join(f"{v:.3f}" if v is not None else "-" for v in rep.check_rmse_m)


def run_case(name: str, every: int, repeat: int, threads: bool, cli: bool):
    k, n = CASES[name]
    s = make_case(k, n, every)
    p = s.project
    t_adj, _ = timed(lambda: solve_project(p, "bundle", BundleConfig(initial="approx", statistics=False)), repeat)
    t_stat, rep_ns = timed(lambda: solve_project(p, "bundle", BundleConfig(initial="approx", snooping=False)), repeat)
    t_full, rep = timed(lambda: solve_project(p, "bundle", BundleConfig(initial="approx")), repeat)
    t_two = float("nan")
    if threads:
        t_two, _ = timed(lambda: solve_project(p, "bundle", BundleConfig(initial="approx", blas_threads=2)), repeat)
    t_cli, mem, status = float("nan"), float("nan"), ""
    if cli:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / f"{name}.json"
            save_project(p, path, keep_backup=False)
            t_cli, mem, status = cli_run(path)
    print(f"{name:>9} {len(p.photos):>5} {t_cli:>7.2f} {mem:>7.0f} {t_adj:>7.3f} {t_stat:>7.3f} {t_full:>7.3f} "
          f"{t_stat / t_adj:>6.2f} {t_full / t_stat:>6.2f} {t_two:>7.3f} {rep.sigma0:>7.4f} "
          f"{len(rep.details['removed']):>4} {rmse_text(rep):>20}  {rep.snooping.get('test', '')}", flush=True)
    if cli and not status.startswith("bundle"):
        print(f"          CLI: {status}")
    return rep


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=list(CASES), help=f"any of {', '.join(CASES)}")
    ap.add_argument("--every", type=int, default=10, help="control every ~N photos along the perimeter / strip")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--no-threads", action="store_true", help="skip the two-thread run")
    ap.add_argument("--no-cli", action="store_true", help="skip the CLI run (in-process times only)")
    args = ap.parse_args()
    unknown = [c for c in args.cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)} (one of {', '.join(CASES)})")
    print("times in s; cli: python -m triplet_at solve --method bundle (statistics + snooping), MB: its peak RSS;")
    print("adj: adjustment only, stat: + statistics, full: + snooping; 2thr: full with two BLAS threads")
    print(f"{'case':>9} {'photo':>5} {'cli':>7} {'MB':>7} {'adj':>7} {'stat':>7} {'full':>7} {'st/adj':>6} "
          f"{'fu/st':>6} {'2thr':>7} {'sigma0':>7} {'rem':>4} {'check RMSE X/Y/Z m':>20}  test")
    for name in args.cases:
        run_case(name, args.every, args.repeat, not args.no_threads, not args.no_cli)


if __name__ == "__main__":
    main()
