"""The whole user-facing command, timed as a user runs it: ``triplet-at solve P --method bundle``
(statistics and data snooping, the defaults) and the same with ``--save`` (issue 14); with
``--method triplets`` the triplet strip solution instead (windows, model adjustment, resection).

    .venv/bin/python benchmarks/bench_cli.py                       # strip of 1000 photos and the 20 x 50 block
    .venv/bin/python benchmarks/bench_cli.py --cases strip1000 --runs 9
    .venv/bin/python benchmarks/bench_cli.py --start triplets      # no approximate orientation: triplet start
    .venv/bin/python benchmarks/bench_cli.py --method triplets     # the triplet solution itself

The project files are written once (``core.synthetic_block.make_block``, as ``bench_block.py``
lays out blocks and strips: 60 % forward / 30 % side overlap, alternating flight directions, the
9-point layout plus extra ties, full control on the perimeter and height control inside, 5 um
image noise, surveyed control with noise at its sigma; with ``--start approx``, the default, every
photo has an approximate orientation as from GNSS/INS) into ``--folder`` and reused while they exist.

The package's bytecode is compiled first (``compileall``), as an installed wheel has it. For every case it prints

* the whole process, from outside: several runs after a warm-up, min / median / max of the CPU and
  wall seconds and the peak memory of every finished child (its resource usage; quote the median);
* a breakdown: the import time of the real command (``python -X importtime``, by package), then, in
  a fresh process that does what the command does, step by step, the CPU seconds of: building the
  parser, loading the project, the snapshot ``--save`` compares against, the triplet strip solution
  that starts the bundle (with ``--start triplets``), the adjustment alone (no
  statistics), the statistics (a solve without snooping minus the adjustment), the snooping (the full
  solve minus the one without snooping), the printed report, and ``--save`` (the summary and the
  locked read-compare-write of the project file).

With ``--method triplets`` the breakdown is: imports, load, the solve (of which the windows, the
model adjustment and the resection), the printed report.

Goals (issue 14): bundle, the 1000-photo strip <= 1 s, the 20 x 50 block <= 5 s, for the whole command;
triplets, the strip <= 0.3 s and the block <= 1 s end-to-end (windows, model adjustment, resection).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CASES = {  # name -> make_block keywords (bench_block's layout: strips with control every 10 photos)
    "strip1000": dict(n_strips=1, n_photos=1000, perimeter_every=10, height_every=10),
    "strip300": dict(n_strips=1, n_photos=300, perimeter_every=10, height_every=10),
    "4x25": dict(n_strips=4, n_photos=25),
    "20x50": dict(n_strips=20, n_photos=50),
}
GOALS_S = {"bundle": {"strip1000": 1.0, "20x50": 5.0}, "triplets": {"strip1000": 0.3, "20x50": 1.0}}


def project_file(folder: Path, name: str, seed: int, start: str, rewrite: bool) -> Path:
    """The project file of case ``name`` in ``folder``, written (once) from ``make_block``."""
    path = folder / f"{name}-seed{seed}-{start}.tat"
    if path.exists() and not rewrite:
        return path
    sys.path.insert(0, str(ROOT))
    from triplet_at.core.project_file import save_project
    from triplet_at.core.synthetic_block import make_block

    block, layout = make_block(seed=seed, control_noise=True, with_approximations=(start == "approx"), **CASES[name])
    folder.mkdir(parents=True, exist_ok=True)
    save_project(block.project, path, keep_backup=False)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB): {layout.line()}")
    return path


def cli_command(path: Path, save: bool, method: str = "bundle") -> list[str]:
    return [sys.executable, "-m", "triplet_at", "solve", str(path), "--method", method] + (["--save"] if save else [])


def whole_process(command: list[str], runs: int) -> list[str]:
    """The command's own accounting of ``runs`` whole-process runs after one warm-up (the file cache): CPU
    (user + system) and wall seconds and peak memory of each finished child (``os.wait4``), min / median / max."""
    cpu, wall, peak = [], [], []
    subprocess.run(command, capture_output=True, cwd=ROOT)
    for _ in range(runs):
        t = time.perf_counter()
        p = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
        err = p.stderr.read()
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
        wall.append(time.perf_counter() - t)
        cpu.append(usage.ru_utime + usage.ru_stime)
        peak.append(usage.ru_maxrss / 1024)  # kB on Linux
        if p.returncode not in (0, 1):
            return [f"exit {p.returncode}: {err.decode()[-300:]}"]
    return [f"{'':<10s}{'min':>8s}{'median':>8s}{'max':>8s}   ({runs} runs after a warm-up; quote the median)",
            *(f"{name:<10s}" + "".join(f"{f(v):8.3f}" for f in (min, statistics.median, max))
              for name, v in (("cpu s", cpu), ("wall s", wall), ("peak MiB", peak)))]


def import_breakdown(command: list[str]) -> list[str]:
    """``python -X importtime`` of the real command: the total and the largest packages (self times summed)."""
    p = subprocess.run([command[0], "-X", "importtime", *command[1:]], capture_output=True, text=True, cwd=ROOT)
    per_package: dict[str, int] = {}
    for line in p.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+\d+ \|(\s*)(\S+)", line)
        if not m:
            continue
        name = m.group(3)
        top = name.split(".")[0]
        key = ".".join(name.split(".")[:3]) if top == "triplet_at" else ".".join(name.split(".")[:2]) \
            if top == "scipy" else top
        per_package[key] = per_package.get(key, 0) + int(m.group(1))
    total = sum(per_package.values()) / 1e6
    top = sorted(per_package.items(), key=lambda kv: -kv[1])[:10]
    return [f"imports (-X importtime, one run, wall): {total:.3f} s; largest: "
            + ", ".join(f"{k} {v / 1e6:.3f}" for k, v in top)]


def _command_imports() -> None:
    """What ``solve`` does and loads before it reads the project: the memory settings of main(), then the
    command line and the solvers (the strip solution imports the bundle too), so that the steps pay them."""
    from triplet_at.app.view.allocator import tune_allocator

    tune_allocator()
    import triplet_at.app.cli.main  # noqa: F401
    import triplet_at.core.bundle  # noqa: F401
    import triplet_at.core.solve  # noqa: F401


class _Steps(dict):
    """CPU seconds of the steps of a child, each from the end of the one before: ``lap(name)``."""

    def __init__(self):
        super().__init__()
        self.t = time.process_time()

    def lap(self, name: str) -> None:
        now = time.process_time()
        self[name] = now - self.t
        self.t = now


def child_breakdown(path: str, save_copy: str) -> None:
    """In a fresh process: the steps of ``solve --method bundle --save``, one by one (CPU s; JSON on stdout)."""
    clock = time.process_time
    steps = _Steps()
    _command_imports()
    from triplet_at.app.cli.guard import store_results
    from triplet_at.app.cli.main import _test_lines, build_parser
    from triplet_at.core.project_file import content_without_results, load_project_with_fingerprint
    from triplet_at.core.solve import config_from_settings, solve_project

    steps.lap("imports")
    build_parser("solve").parse_args(["solve", path, "--method", "bundle"])  # as main() builds it
    steps.lap("parser")
    project, fingerprint = load_project_with_fingerprint(path)
    steps.lap("load")
    loaded = content_without_results(project)
    steps.lap("--save snapshot")
    cfg = config_from_settings(project, "bundle")
    start = None
    if cfg.initial == "auto" and any(ph.approx_eo is None for ph in project.photos):
        from triplet_at.core.bundle import blas_threads

        t = clock()  # the bundle's automatic start: the triplet strip solution, timed once, given to the three
        with blas_threads(cfg.blas_threads):  # as inside the bundle's stage
            start = solve_project(project, "triplets")
        steps["start (triplets)"] = clock() - t
    times = {}
    for name, change in (("adjustment", dict(statistics=False)), ("statistics", dict(snooping=False)), ("full", {})):
        c = config_from_settings(project, "bundle")
        for k, v in change.items():
            setattr(c, k, v)
        if start is not None:
            c.initial_eo, c.initial_points = dict(start.photos), dict(start.points)
        t = clock()
        report = solve_project(project, "bundle", c)
        times[name] = clock() - t
    steps["adjustment"] = times["adjustment"]
    steps["statistics"] = times["statistics"] - times["adjustment"]
    steps["snooping"] = times["full"] - times["statistics"]
    steps.t = clock()
    report.brief()
    _test_lines(report)
    steps.lap("report")
    store_results(save_copy, loaded, "bundle", report.summary(), settings=project.settings,
                  solved=(fingerprint, project))
    steps.lap("--save")
    snooping = report.snooping or {}
    print(json.dumps({"steps": steps, "removed": snooping.get("removed"), "statistics_computed":
                      snooping.get("statistics_computed"), "iterations": report.iterations,
                      "photos": len(project.photos), "config": str(cfg.initial)}))


def child_breakdown_triplets(path: str) -> None:
    """In a fresh process: the steps of ``solve --method triplets`` (CPU s; JSON on stdout)."""
    clock = time.process_time
    steps = _Steps()
    _command_imports()
    from triplet_at.app.cli.main import _test_lines
    from triplet_at.core import model_adjustment, strip
    from triplet_at.core.project_file import load_project_with_fingerprint
    from triplet_at.core.solve import solve_project

    steps.lap("imports")
    project, _ = load_project_with_fingerprint(path)
    steps.lap("load")
    stages = {"windows": (strip, "orient_windows"), "model adjustment": (model_adjustment, "solve_models"),
              "resection": (strip, "resect")}
    spent = dict.fromkeys(stages, 0.0)

    def timed(label, function):
        def run(*args, **kwargs):
            t0 = clock()
            try:
                return function(*args, **kwargs)
            finally:
                spent[label] += clock() - t0
        return run

    for label, (module, name) in stages.items():
        setattr(module, name, timed(label, getattr(module, name)))
    steps.t = clock()
    report = solve_project(project, "triplets")
    steps.lap("solve")
    report.brief()
    _test_lines(report)
    steps.lap("report")
    spent["model adjustment"] -= spent["resection"]  # the resection runs inside it: counted once
    print(json.dumps({"steps": steps, "of the solve": spent, "iterations": report.iterations,
                      "photos": len(project.photos)}))


def breakdown(path: Path, method: str = "bundle") -> list[str]:
    with tempfile.TemporaryDirectory() as d:
        copy = Path(d) / path.name
        shutil.copy(path, copy)
        env = dict(os.environ)
        env.setdefault("OPENBLAS_NUM_THREADS", "1")  # as solve sets it before numpy is imported
        child = ["--child", str(path), str(copy)] if method == "bundle" else ["--child-triplets", str(path)]
        p = subprocess.run([sys.executable, __file__, *child], capture_output=True, text=True, cwd=ROOT, env=env)
    if p.returncode:
        return [f"breakdown failed: {p.stderr.strip()[-500:]}"]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    steps = out["steps"]
    total = sum(steps.values())
    if method == "triplets":
        return [f"steps in one process (CPU s; {out['iterations']} iterations): "
                + ", ".join(f"{k} {v:.3f}" for k, v in steps.items()) + f"; sum {total:.3f}; of the solve: "
                + ", ".join(f"{k} {v:.3f}" for k, v in out["of the solve"].items())]
    return [f"steps in one process (CPU s; {out['iterations']} iterations, {out['removed']} removed by snooping, "
            f"statistics computed {out['statistics_computed']} x): "
            + ", ".join(f"{k} {v:.3f}" for k, v in steps.items()) + f"; sum {total:.3f}"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default="strip1000,20x50", help=f"comma separated, of {', '.join(CASES)}")
    ap.add_argument("--runs", type=int, default=5, help="whole-process runs per command")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--start", choices=["approx", "triplets"], default="approx",
                    help="approx: photos with an approximate orientation (GNSS/INS); triplets: none, the bundle "
                         "starts from the triplet solution")
    ap.add_argument("--folder", default=os.path.join(tempfile.gettempdir(), "triplet_at_bench_cli"),
                    help="where the project files are written once")
    ap.add_argument("--rewrite", action="store_true", help="write the project files again")
    ap.add_argument("--no-save", action="store_true", help="skip the --save command")
    ap.add_argument("--no-breakdown", action="store_true")
    ap.add_argument("--method", choices=["bundle", "triplets"], default="bundle")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--child-triplets", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child_breakdown(*args.child)
    if args.child_triplets:
        return child_breakdown_triplets(args.child_triplets)
    names = [c for c in args.cases.split(",") if c]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)} (one of {', '.join(CASES)})")
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "1 (the command's choice for the bundle)")
    method = args.method
    # the program's bytecode, as pip writes it when it installs the wheel: where PYTHONDONTWRITEBYTECODE is set
    # (this workplace) an editable tree would otherwise be compiled again by every run (0.1-0.3 s of each)
    subprocess.run([sys.executable, "-m", "compileall", "-q", *(str(ROOT / d) for d in ("core", "app", "triplet_at"))],
                   check=True)
    print(f"triplet-at solve --method {method}, whole process; start {args.start}; OpenBLAS threads {threads}")
    for name in names:
        path = project_file(Path(args.folder), name, args.seed, args.start, args.rewrite)
        goal = f" (goal <= {GOALS_S[method][name]:g} s)" if name in GOALS_S[method] else ""
        print(f"\n{name}{goal}: solve {path.name} --method {method}")
        for line in whole_process(cli_command(path, False, method), args.runs):
            print("  " + line)
        if not args.no_save:
            with tempfile.TemporaryDirectory() as d:
                copy = Path(d) / path.name
                shutil.copy(path, copy)
                print("  with --save (on a copy):")
                for line in whole_process(cli_command(copy, True, method), args.runs):
                    print("  " + line)
        if not args.no_breakdown:
            for line in import_breakdown(cli_command(path, False, method)) + breakdown(path, method):
                print("  " + line)


if __name__ == "__main__":
    main()
