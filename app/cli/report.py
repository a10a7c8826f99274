"""`triplet-at report PROJECT -o report.html [--method M]`: solve, compare the methods and write
the self-contained HTML report (``core.html_report``; its charts are inline SVG).

The 3D strip model is rendered off-screen with pyvista (``triplet_at.app.view.scene3d``, through ``triplet_at.app.view.report_export``) and embedded as a
PNG; where no off-screen OpenGL is available the report is written without it
(``--no-3d`` skips it). No Qt is imported.
"""
from __future__ import annotations

import logging
from pathlib import Path

from triplet_at.app.cli.main import CliError
from triplet_at.core.methods import METHODS
from triplet_at.app.view.report_export import write_report

log = logging.getLogger(__name__)


def add_commands(subparsers) -> None:
    r = subparsers.add_parser("report", help="solve and write a self-contained HTML report")
    r.add_argument("project", metavar="PROJECT")
    r.add_argument("-o", "--output", required=True, metavar="REPORT.html")
    r.add_argument("--method", choices=METHODS, default=None,
                   help="the method of the report (default: the project's setting)")
    r.add_argument("--no-comparison", action="store_true", help="do not solve with the other methods")
    r.add_argument("--no-3d", action="store_true", help="no rendering of the 3D strip model")
    r.set_defaults(func=_cmd_report)


def _cmd_report(args) -> int:
    from triplet_at.core.comparison import compare_methods
    from triplet_at.core.project_file import load_project
    from triplet_at.core.solve import solve_project

    project = load_project(args.project)
    out = Path(args.output)
    if not out.parent.exists():
        raise CliError(f"{out.parent}: no such folder")
    report = solve_project(project, args.method)
    print(report.brief())
    comparison = None if args.no_comparison else compare_methods(project)
    if comparison:
        for r in comparison:
            rm = r.check_rmse_3d_m
            print(f"  {r.method:9s} {'ok' if r.ok else 'failed':6s} "
                  + (f"sigma0 {r.sigma0:.3f}  " if r.sigma0 is not None else "")
                  + (f"check RMSE {rm:.3f} m  " if rm is not None else "")
                  + f"{(r.seconds or 0) * 1e3:.0f} ms" + ("" if r.ok else f"  ({r.message})"))
    write_report(project, report, out, comparison, with_3d=not args.no_3d)
    print(f"wrote {out}")
    return 0 if report.usable else 1
