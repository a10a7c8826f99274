"""`triplet-at import` and `triplet-at export`: the exchange formats of ``core.formats.registry``.

    triplet-at import FORMAT SOURCE -o PROJECT [--into EXISTING] [--set KEY=VALUE ...] [--force]
    triplet-at export FORMAT PROJECT OUT [--method M] [--set KEY=VALUE ...]

FORMAT is one of patb, opk, colmap (export only), control-csv, photomodeler.
``import`` writes a new project file ``PROJECT``: the file's content alone, or
merged into a copy of ``EXISTING`` (which is not modified). ``export`` writes the
orientation of a fresh solve with ``--method``, else the solution stored in the project
(``solve --save``), else the photos' approximate orientation; it says which. ``--set`` passes a format's options (``--set help`` lists them).
"""
from __future__ import annotations

from pathlib import Path

from triplet_at.app.cli.main import CliError, refuse_overwrite, save_and_describe
from triplet_at.core.methods import METHODS


def add_commands(subparsers) -> None:
    from triplet_at.core.formats.registry import EXPORTERS, IMPORTERS

    i = subparsers.add_parser("import", help="a project from an exchange file (" + ", ".join(IMPORTERS) + ")")
    i.add_argument("format", choices=list(IMPORTERS), metavar="FORMAT", help=", ".join(IMPORTERS))
    i.add_argument("source", metavar="SOURCE", help="the file (for PAT-B: a stem, one of its files or a folder)")
    i.add_argument("-o", "--output", required=True, metavar="PROJECT", help="the project file to write")
    i.add_argument("--into", metavar="EXISTING", help="merge into a copy of this project")
    i.add_argument("--set", dest="options", action="append", default=[], metavar="KEY=VALUE",
                   help="a format option (--set help lists them)")
    i.add_argument("--force", action="store_true", help="overwrite an existing project file")
    i.set_defaults(func=_cmd_import)

    e = subparsers.add_parser("export", help="write a project in an exchange format (" + ", ".join(EXPORTERS) + ")")
    e.add_argument("format", choices=list(EXPORTERS), metavar="FORMAT", help=", ".join(EXPORTERS))
    e.add_argument("project", metavar="PROJECT")
    e.add_argument("out", metavar="OUT", help="the file, stem or folder to write")
    e.add_argument("--method", dest="solve_method", choices=METHODS,
                   help="solve first and export that orientation (default: the solution stored in the project, "
                        "else the approximate orientation)")
    e.add_argument("--set", dest="options", action="append", default=[], metavar="KEY=VALUE",
                   help="a format option (--set help lists them)")
    e.set_defaults(func=_cmd_export)


def _options(entry, pairs: list[str]) -> dict:
    from triplet_at.core.formats.registry import parse_option

    if "help" in pairs:
        listed = "; ".join(f"{k}: {h}" for k, (_, h) in entry.options.items()) or "none"
        raise CliError(f"options of {entry.name}: {listed}")
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise CliError(f"--set {pair!r}: expected KEY=VALUE")
        out[key.strip()] = parse_option(entry, key.strip(), value.strip())
    return out


def _cmd_import(args) -> int:
    from triplet_at.core.formats.registry import importer
    from triplet_at.core.project_file import load_project

    entry = importer(args.format)
    options = _options(entry, args.options)
    out = Path(args.output)
    # merging into the project file itself (--into it) overwrites it as asked
    refuse_overwrite(out, args.force or (args.into is not None and Path(args.into).resolve() == out.resolve()))
    if not Path(args.source).exists() and not (args.format == "patb" and Path(args.source).parent.is_dir()):
        raise CliError(f"{args.source}: no such file")
    into = load_project(args.into) if args.into else None
    project = entry.read(args.source, into=into, **options)
    if into is None:
        project.name = out.stem
    oriented = sum(1 for p in project.photos if p.approx_eo is not None)
    save_and_describe(project, out, f" ({oriented} with orientation)")
    return 0


def stored_report(project):
    """The solution stored in the project (``solve --save``, the GUI's save) as an object with ``photos``
    and ``points`` for the exporters, and the words that say which solve it is; (None, None) without one."""
    from types import SimpleNamespace

    from triplet_at.core.report import stored_solution

    method, photos, points = stored_solution(project.results)
    if method is None or not photos:
        return None, None
    when = (project.results.get(method) or {}).get("solved_at")
    return SimpleNamespace(method=method, photos=photos, points=points), \
        f"the stored {method} solution" + (f" of {when}" if when else "")


def _cmd_export(args) -> int:
    from triplet_at.core.formats.registry import exporter
    from triplet_at.core.project_file import load_project

    entry = exporter(args.format)
    options = _options(entry, args.options)
    project = load_project(args.project)
    report = None
    if args.solve_method:
        from triplet_at.core.solve import solve_project

        report = solve_project(project, args.solve_method)
        if not report.usable:
            raise CliError(f"the {args.solve_method} solve is not usable ({report.message}); nothing exported")
    source = f"the {args.solve_method} solution" if report is not None else None
    if report is None:
        report, source = stored_report(project)
    written = entry.write(project, report, args.out, **options)
    source = source or "the approximate orientation"
    print(f"exported {', '.join(str(p) for p in written)} ({source})")
    return 0
