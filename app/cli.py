"""The `triplet-at` command line: thin wrappers that call the core's stages.

    triplet-at                       the GUI on the bundled sample project
    triplet-at gui [PROJECT] [--photo ID] [--triplet] [--solve METHOD] [--screenshot FILE.png]
    triplet-at import-csv --observations OBS.csv --control CONTROL.csv --camera CAMERA.json
                          [--strip-order ORDER.txt] [--image-sigma-um 5] -o PROJECT
    triplet-at info PROJECT
    triplet-at solve PROJECT --method {pairs,triplets,quads,bundle} [--export DIR] [--save]

Exit code 0 on success; otherwise 1 (or 2 for bad usage) with a one-line reason on stderr.
Qt is imported only by the `gui` command.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

EXTRA_COMMANDS = []  # modules with add_commands(subparsers): registered below when present


class CliError(Exception):
    """A failure to report as one line and exit 1."""


def refuse_overwrite(out: Path, force: bool) -> None:
    """An existing project file is overwritten only with --force (``force``)."""
    if out.exists() and not force:
        raise CliError(f"{out} exists (use --force to overwrite it)")


def save_and_describe(project, out: Path, photos_note: str = "") -> None:
    """Save ``project`` to ``out`` and print one line of what it holds (``photos_note`` follows the photo count)."""
    from core.project_file import save_project

    save_project(project, out)
    c = project.counts()
    print(f"wrote {out}: {c['photos']} photos{photos_note}, {c['points']} points, {c['measurements']} measurements, "
          f"{c['control']} control, {c['check']} check")


def _cmd_info(args) -> int:
    from core.project_file import load_project

    project = load_project(args.project)
    c = project.counts()
    if args.json:
        print(json.dumps(c, indent=1))
        return 0
    print(f"project: {project.name}")
    print(f"photos: {c['photos']} in {c['strips']} strip(s)")
    print(f"points: {c['points']}  (control {c['control']}, check {c['check']})")
    print(f"image measurements: {c['measurements']}  (fiducials {c['fiducial_measurements']})")
    print(f"control CRS: {project.control_crs or 'local'}")
    print("measurements per photo:")
    for strip in project.strips():
        for p in strip:
            print(f"  strip {p.strip} #{p.position:<3d} {p.id:<12s} {c['measurements_per_photo'][p.id]:5d}")
    return 0


def _cmd_import_csv(args) -> int:
    from core.formats.csv_import import import_csv

    out = Path(args.output)
    refuse_overwrite(out, args.force)
    project = import_csv(args.observations, args.control, args.camera, args.strip_order, args.image_sigma_um,
                         name=out.stem)
    save_and_describe(project, out)
    return 0


def _cmd_solve(args) -> int:
    from core.project_file import load_project, save_project
    from core.solve import solve_project

    project = load_project(args.project)
    report = solve_project(project, args.method)
    print(report.brief())
    if args.export:
        from core.export import export_solution

        written = export_solution(project, report, args.export)
        print(f"exported {', '.join(p.name for p in written)} to {args.export}")
    if args.save:
        from core.commands import SetResults

        SetResults(args.method, report.summary()).do(project)
        save_project(project, args.project)
        print(f"saved the results in {args.project}")
    return 0 if report.usable else 1


def _cmd_gui(args) -> int:
    from core.samples import default_sample

    from app.main import run_gui

    project = args.project if args.project else str(default_sample())
    return run_gui(project, screenshot=args.screenshot, solve=args.solve, photo=args.photo, triplet=args.triplet)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="triplet-at", description="Aerotriangulation by triplets (Mikhail 1961).")
    ap.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    sub = ap.add_subparsers(dest="command")

    g = sub.add_parser("gui", help="open the workstation (default: the sample project)")
    g.add_argument("project", nargs="?")
    g.add_argument("--screenshot", metavar="FILE.png",
                   help="render the main window (1600 x 1000) headless to FILE and exit, after --photo, "
                        "--triplet and --solve; the project is not changed")
    g.add_argument("--solve", metavar="METHOD", choices=["pairs", "triplets", "quads", "bundle"],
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
    s.add_argument("--method", choices=["pairs", "triplets", "quads", "bundle"], default=None)
    s.add_argument("--export", metavar="DIR")
    s.add_argument("--save", action="store_true", help="store the results in the project file")
    s.set_defaults(func=_cmd_solve)

    from app import cli_auto, cli_interchange, cli_report  # fiducials, autotie; import / export FORMAT; report

    for module in [*EXTRA_COMMANDS, cli_auto, cli_interchange, cli_report]:
        module.add_commands(sub)
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    args = ap.parse_args(argv or ["gui"])
    if args.command is None:
        args = ap.parse_args(["gui"])
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from core.formats import FormatError
    from core.project_file import ProjectFileError

    try:
        if getattr(args, "method", "unset") is None:
            from core.project_file import load_project

            args.method = load_project(args.project).settings.method
        return args.func(args)
    except (CliError, ProjectFileError, FormatError) as exc:
        print(f"triplet-at: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except Exception as exc:  # a solver's own error types carry a message for the user
        if type(exc).__module__.startswith("core") or isinstance(exc, (OSError, ValueError)):
            print(f"triplet-at: error: {_one_line(exc)}", file=sys.stderr)
            return 1
        raise


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    sys.exit(main())
