"""The `triplet-at` command line: thin wrappers that call the core's stages.

    triplet-at                       the GUI on the bundled sample project
    triplet-at gui [PROJECT] [--photo ID] [--triplet] [--solve METHOD] [--screenshot FILE.png]
    triplet-at import-csv --observations OBS.csv --control CONTROL.csv --camera CAMERA.json
                          [--strip-order ORDER.txt] [--image-sigma-um 5] -o PROJECT
    triplet-at info PROJECT
    triplet-at solve PROJECT --method {pairs,triplets,quads,bundle} [--export DIR] [--save] [--json]
                     [--image-sigma-um S] [--alpha A] [--test {w,tau}] [--no-snooping]
                     [--robust {huber,danish}] [--start {auto,triplets,similarity,approximate}]
                     [--check-points {ties,independent}]

Exit code 0 on success; otherwise 1 (or 2 for bad usage) with a one-line reason on stderr.
Qt is imported only by the `gui` command.
"""
from __future__ import annotations

import argparse
import gc
import json
import logging
import os
import sys
from pathlib import Path
from typing import Optional

from triplet_at.core.errors import TripletError
from triplet_at.core.methods import METHODS
from triplet_at.core.model import number_list

EXTRA_COMMANDS = []  # modules with add_commands(subparsers): registered below when present
OWN_COMMANDS = ("gui", "info", "import-csv", "solve")  # the commands of this module


class CliError(TripletError):
    """A failure to report as one line and exit 1."""


def refuse_overwrite(out: Path, force: bool) -> None:
    """An existing project file is overwritten only with --force (``force``)."""
    if out.exists() and not force:
        raise CliError(f"{out} exists (use --force to overwrite it)")


def save_and_describe(project, out: Path, photos_note: str = "") -> None:
    """Save ``project`` to ``out`` and print one line of what it holds (``photos_note`` follows the photo count)."""
    from triplet_at.core.project_file import save_project

    save_project(project, out)
    c = project.counts()
    print(f"wrote {out}: {c['photos']} photos{photos_note}, {c['points']} points, {c['measurements']} measurements, "
          f"{c['control']} control, {c['check']} check")


def _cmd_info(args) -> int:
    from triplet_at.core.project_file import load_project

    project = load_project(args.project)
    c = project.counts()
    from triplet_at.core.solve_state import describe, result_states

    if args.json:
        c["stored_results_stale"] = result_states(project)  # method -> true (stale), false, null (unknown)
        print(json.dumps(c, indent=1))
        return 0
    print(f"project: {project.name}")
    print(f"photos: {c['photos']} in {c['strips']} strip(s)")
    print(f"points: {c['points']}  (control {c['control']}, check {c['check']})")
    print(f"image measurements: {c['measurements']}  (fiducials {c['fiducial_measurements']})")
    print(f"control CRS: {project.control_crs or 'local'}")
    for line in describe(project):
        print(f"stored solve {line}")
    from triplet_at.core.project_file import images_outside_folder, outside_images_message

    outside = images_outside_folder(project, args.project)
    if outside:
        print(f"note: {outside_images_message(outside)}")
    print("measurements per photo (strips and photos counted from 1, as the GUI shows them):")
    for strip in project.strips():
        for p in strip:
            print(f"  strip {p.strip + 1} #{p.position + 1:<3d} {p.id:<12s} {c['measurements_per_photo'][p.id]:5d}")
    return 0


def _cmd_import_csv(args) -> int:
    from triplet_at.core.formats.csv_import import import_csv

    out = Path(args.output)
    refuse_overwrite(out, args.force)
    project = import_csv(args.observations, args.control, args.camera, args.strip_order, args.image_sigma_um,
                         name=out.stem)
    save_and_describe(project, out)
    return 0


def apply_solve_options(project, args) -> list[str]:
    """The expert options of ``solve`` into the project's settings (for this solve, and stored with
    ``--save``); returns what was changed, as ``name=value`` texts."""
    s = project.settings
    changes = []
    for option, name in (("image_sigma_um", "image_sigma_um"), ("alpha", "snooping_alpha"), ("test", "snooping_test"),
                         ("robust", "robust"), ("start", "start"), ("check_points", "check_points")):
        value = getattr(args, option, None)
        if value is not None:
            setattr(s, name, value)
            changes.append(f"{name}={value}")
    if getattr(args, "no_snooping", False):
        s.snooping = False
        changes.append("snooping=False")
    if getattr(args, "self_calibrate", None):
        s.interior, s.calibrate = "self-calibration", args.self_calibrate
        changes += ["interior=self-calibration", f"calibrate={args.self_calibrate}"]
    for option, name in (("camera_model", "camera_model"), ("prior_eo_sigma", "prior_eo_sigma"),
                         ("lever_arm", "gnss_lever_arm_m"), ("gnss_drift", "gnss_drift")):
        value = getattr(args, option, None)
        if value is not None:
            setattr(s, name, value)
            changes.append(f"{name}={value}")
    for option, name, sizes, non_negative in (("prior_eo_sigma", "--prior-eo-sigma", (3, 6), True),
                                              ("lever_arm", "--lever-arm", (3,), False)):
        if getattr(args, option, None) is not None:
            try:
                number_list(getattr(args, option), sizes, name, non_negative)
            except ValueError as exc:
                raise CliError(str(exc)) from None
    if args.image_sigma_um is not None and args.image_sigma_um <= 0:
        raise CliError(f"--image-sigma-um {args.image_sigma_um:g}: must be positive")
    if args.alpha is not None and not 0 < args.alpha < 1:
        raise CliError(f"--alpha {args.alpha:g}: must lie between 0 and 1")
    return changes


def _cmd_solve(args) -> int:
    from triplet_at.core.project_file import load_project_with_fingerprint

    project, fingerprint = load_project_with_fingerprint(args.project, fingerprint=args.save)
    args.method = args.method or project.settings.method
    if "numpy" not in sys.modules:
        # every method runs on one BLAS thread (BundleConfig.blas_threads, StripConfig.blas_threads): said before
        # numpy and scipy load their OpenBLAS, neither starts a pool of threads (a few tens of ms of every start-up)
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    # the document lives as long as the command: the collector's passes (a third of a second on a large
    # block) need not walk its objects again and again
    gc.freeze()
    try:
        return _solve_loaded(args, project, fingerprint)
    finally:
        gc.unfreeze()


def _solve_loaded(args, project, fingerprint) -> int:
    from triplet_at.core.project_file import content_without_results
    from triplet_at.core.solve import solve_project

    from triplet_at.app.cli.guard import SolveTimeout, store_results, time_limit

    loaded = content_without_results(project) if args.save else None  # --save: compare-and-swap
    changes = apply_solve_options(project, args)
    notes = []
    if args.robust and args.method != "bundle":
        notes.append(f"--robust {args.robust} applies to the bundle only; the {args.method} solve ignores it")
    if args.start and args.start != "auto" and args.method != "bundle":
        notes.append(f"--start {args.start} applies to the bundle only")
    from triplet_at.core.resources import parse_size

    try:
        max_memory = parse_size(args.max_memory) if args.max_memory is not None else None
    except ValueError as exc:
        raise CliError(f"--max-memory: {exc}") from None
    try:
        with time_limit(args.max_seconds) as cancelled:
            config = None
            if args.gnss_opk:
                if args.method != "bundle":
                    raise CliError("--gnss-opk applies to the bundle only (--method bundle)")
                from triplet_at.core.solve import config_from_settings

                config = config_from_settings(project, "bundle")
                config.gnss_opk = args.gnss_opk
            report = solve_project(project, args.method, config=config, cancelled=cancelled,
                                    max_memory_bytes=max_memory)
    except SolveTimeout as exc:
        raise CliError(str(exc)) from None
    out = sys.stderr if args.json else sys.stdout
    if changes:
        print(f"settings for this solve: {', '.join(changes)}", file=out)
    for n in notes:
        print(f"note: {n}", file=out)
    summary = None
    if args.json or args.save:
        from triplet_at.core.self_calibration import calibrated_project
        from triplet_at.core.solve_state import stamp

        # with the input digest of what was solved, as the GUI stores it: 'info' and the GUI tell current from
        # stale; a self-calibration's cameras are written back with the results, so its digest is of the project
        # with them
        summary = stamp(calibrated_project(project, report), report.summary()) if args.save else report.summary()
    if args.json:
        json.dump(summary, sys.stdout, indent=1)
        print()
    else:
        print(report.brief())
        print(_test_lines(report))
    if args.export:
        from triplet_at.core.export import export_solution

        from triplet_at.core.self_calibration import calibrated_project

        written = export_solution(calibrated_project(project, report), report, args.export)
        print(f"exported {', '.join(p.name for p in written)} to {args.export}", file=out)
    if args.save:
        # the settings of this solve go with its results (compare-and-swap against the file as loaded)
        from triplet_at.core.self_calibration import write_back_command

        write_back = write_back_command(report)  # self-calibration: the estimated cameras go into the project
        store_results(args.project, loaded, args.method, summary, settings=project.settings,
                      commands=[write_back] if write_back else [], solved=(fingerprint, project))
        print(f"saved the results in {args.project}" + (f" ({write_back.text})" if write_back else ""), file=out)
    return 0 if report.usable else 1


def _test_lines(report) -> str:
    """The statistics a photogrammetrist reads first: the global test, the snooping and its reason, and
    the control coordinates (w or tau, redundancy number, MDB) -- flagged ones first."""
    lines = []
    if report.global_test is None:
        lines.append("  global test: no redundancy")
    sn = report.snooping or {}
    if sn:
        crit = sn.get("critical")
        lines.append(f"  snooping: {sn.get('test', 'w')}-test, alpha {sn.get('alpha', 0):g}"
                     + (f", critical value {crit:.2f}" if isinstance(crit, (int, float)) else "")
                     + f", removed {sn.get('removed', 0)}; {sn.get('reason', '')}")
    name = "tau" if sn.get("test") == "tau" else "w"

    def num(v, fmt, width):
        return f"{v:{width}{fmt}}" if v == v else f"{'-':>{width}s}"

    lines += _tested_table(
        f"control coordinates tested: {len(report.control_tests)}, flagged {len(report.flagged_control)}",
        f"    {'point':<12s}{'axis':>5s}{'v (m)':>11s}{'sigma (m)':>11s}{'r':>7s}{name:>8s}{'MDB (m)':>10s}  flag",
        report.control_tests,
        lambda c: (f"    {c.point_id:<12s}{c.axis:>5s}{c.v_m:11.3f}{c.sigma_m:11.3f}{c.r:7.3f}{num(c.w, '.2f', 8)}"
                   f"{num(c.mdb_m, '.3f', 10)}  "))
    lines += _tested_table(
        f"GNSS/INS observations tested: {len(report.orientation_tests)}, "
        f"flagged {sum(t.flagged for t in report.orientation_tests)}",
        f"    {'photo':<12s}{'element':>12s}{'v':>10s}{'sigma':>9s}{'unit':>5s}{'r':>7s}{name:>8s}{'MDB':>9s}  flag",
        report.orientation_tests,
        lambda t: (f"    {t.photo_id:<12s}{t.element:>12s}{t.v:10.3f}{t.sigma:9.3f}{t.unit:>5s}{num(t.r, '.3f', 7)}"
                   f"{num(t.w, '.2f', 8)}{num(t.mdb, '.3f', 9)}  "))
    return "\n".join(lines)


def _tested_table(title: str, header: str, tests, row, shown: int = 12) -> list[str]:
    """The lines of a table of tested observations (control coordinates, GNSS/INS): flagged ones first, then
    by |w|; ``row(test)`` the text of one, "rejected" appended when flagged."""
    if not tests:
        return []
    ordered = sorted(tests, key=lambda c: (not c.flagged, -abs(c.w) if c.w == c.w else 0.0))
    lines = [f"  {title}", header] + [row(c) + ("rejected" if c.flagged else "") for c in ordered[:shown]]
    if len(ordered) > shown:
        lines.append(f"    ... {len(ordered) - shown} more (summary.json, the report)")
    return lines


def _cmd_gui(args) -> int:
    from triplet_at.core.samples import default_sample

    from triplet_at.app.gui.main import run_gui

    project = args.project if args.project else str(default_sample())
    return run_gui(project, screenshot=args.screenshot, solve=args.solve, photo=args.photo, triplet=args.triplet)


def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The parser of every command; with ``command``, the one about to run, one of ``OWN_COMMANDS``: the
    parser of this module's commands only (the others' modules, the exchange formats among them, are not
    imported for a ``solve``)."""
    ap = argparse.ArgumentParser(prog="triplet-at", description="Aerotriangulation by triplets (Mikhail 1961).")
    from triplet_at import __version__

    ap.add_argument("--version", action="version", version=f"triplet-at {__version__}")
    ap.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    sub = ap.add_subparsers(dest="command")

    g = sub.add_parser("gui", help="open the workstation (default: the sample project)")
    g.add_argument("project", nargs="?")
    g.add_argument("--screenshot", metavar="FILE.png",
                   help="render the main window (1600 x 1000) headless to FILE and exit, after --photo, "
                        "--triplet and --solve; the project is not changed")
    g.add_argument("--solve", metavar="METHOD", choices=METHODS,
                   help="solve with METHOD once the photos are shown (residual tables and vectors after it)")
    g.add_argument("--photo", metavar="ID", help="make photo ID current")
    g.add_argument("--triplet", action="store_true", default=None,
                   help="show the current photo with its neighbours side by side")
    g.set_defaults(func=_cmd_gui)

    i = sub.add_parser("info", help="counts of a project")
    i.add_argument("project")
    i.add_argument("--json", action="store_true", help="print the counts as JSON")
    i.set_defaults(func=_cmd_info)

    c = sub.add_parser("import-csv", help="a project from CSV observations, control and a camera")
    c.add_argument("--observations", required=True, metavar="OBS.csv")
    c.add_argument("--control", required=True, metavar="CONTROL.csv")
    c.add_argument("--camera", required=True, metavar="CAMERA.json")
    c.add_argument("--strip-order", metavar="ORDER.txt")
    c.add_argument("--image-sigma-um", type=float)
    c.add_argument("-o", "--output", required=True, metavar="PROJECT")
    c.add_argument("--force", action="store_true", help="overwrite an existing project file")
    c.set_defaults(func=_cmd_import_csv)

    s = sub.add_parser("solve", help="orient the photos and adjust")
    s.add_argument("project")
    s.add_argument("--method", choices=METHODS, default=None)
    s.add_argument("--export", metavar="DIR")
    s.add_argument("--save", action="store_true", help="store the results in the project file")
    s.add_argument("--max-seconds", type=float, metavar="S", help="stop a solve still running after S seconds")
    s.add_argument("--max-memory", metavar="SIZE", help="refuse a method whose estimated memory exceeds SIZE "
                   "(e.g. 2G; always: the memory available)")
    s.add_argument("--json", action="store_true", help="print the summary (summary.json) on stdout, the rest on stderr")
    x = s.add_argument_group("expert options (override the project's settings for this solve; kept with --save)")
    x.add_argument("--image-sigma-um", type=float, metavar="S",
                   help="a-priori sigma of an image coordinate without its own sigma (um)")
    x.add_argument("--alpha", type=float, metavar="A", help="significance level of the data snooping (e.g. 0.001)")
    x.add_argument("--test", choices=["auto", "w", "tau"], help="auto (default): w while the global test accepts the a-priori sigma, else tau; data snooping by Baarda's w-test (a-priori sigma) or "
                   "Pope's tau-test (estimated sigma0)")
    x.add_argument("--no-snooping", action="store_true", help="no data snooping: the statistics only")
    x.add_argument("--robust", choices=["huber", "danish"], help="bundle: robust down-weighting before the snooping")
    x.add_argument("--start", choices=["auto", "triplets", "similarity", "approximate"],
                   help="bundle: initial values (auto: approximate orientation if given, else a similarity start)")
    x.add_argument("--self-calibrate", metavar="PARAMS",
                   help="bundle: estimate the camera with the block, e.g. c,pp,k1 (the camera model's names; pp: "
                        "principal point; all)")
    x.add_argument("--camera-model", choices=["brown", "dbat1", "dbat2", "dbat3", "dbat4", "dbat5", "ebner"],
                   help="bundle self-calibration model: brown (the camera's c, x0, y0, k1-k3, p1, p2; default), "
                        "DBAT's backward models dbat1-dbat5, ebner (12 additional parameters)")
    x.add_argument("--prior-eo-sigma", metavar="SX,SY,SZ[,SO,SP,SK]",
                   help="bundle GNSS/INS: the photos' approximate orientation as observations with these sigmas "
                        "(m, deg; nan: not observed); 'none' switches them off")
    x.add_argument("--lever-arm", metavar="X,Y,Z", help="GNSS antenna minus projection centre, image axes (m)")
    x.add_argument("--gnss-drift", choices=["none", "shift", "shift+drift"],
                   help="per-strip GNSS shift (and drift) as unknowns")
    x.add_argument("--gnss-opk", metavar="FILE",
                   help="bundle GNSS/INS: the observed orientations from an omega-phi-kappa file instead of the "
                        "photos' approximate orientation (sigmas: --prior-eo-sigma; not stored with --save)")
    x.add_argument("--check-points", choices=["ties", "independent"],
                   help="check points' images tie the photos (ties) or stay out of the adjustment and are "
                        "intersected afterwards (independent)")
    s.set_defaults(func=_cmd_solve)

    if command in OWN_COMMANDS:
        return ap
    from triplet_at.app.cli import auto, interchange, report  # fiducials, autotie; import / export FORMAT; report

    for module in [*EXTRA_COMMANDS, auto, interchange, report]:
        module.add_commands(sub)
    return ap


def main(argv=None) -> int:
    from triplet_at.app.view.allocator import tune_allocator

    tune_allocator()  # before numpy loads: see the module (first-touch page faults of the solvers' arrays)
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser(next((a for a in argv if not a.startswith("-")), None))
    args = ap.parse_args(argv or ["gui"])
    if args.command is None:
        args = ap.parse_args(["gui"])
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from triplet_at.app.view.log_file import install_log_file

    install_log_file()
    try:
        return _run(args)
    except BrokenPipeError:  # the reader went away (| head): end quietly
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except OSError:
            pass
        return 0


def _run(args) -> int:
    try:
        return args.func(args)
    except BrokenPipeError:
        raise
    except (TripletError, OSError, ValueError) as exc:  # user-facing errors: one line, exit 1
        print(f"triplet-at: error: {_one_line(exc)}", file=sys.stderr)
        return 1


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    sys.exit(main())
