"""The Export menu: the current solution in every format the command line writes.

Built from ``core.formats.registry.EXPORTERS`` (PAT-B, OPK, COLMAP, control CSV,
PhotoModeler marks) plus the ``solve --export`` CSVs (``core.export.export_solution``),
so a format added to the registry appears here. The orientation written is the
session's last solve (``controller.report``); without one the photos' approximate
orientation is written and the message says so.
"""
from __future__ import annotations

import logging
from pathlib import Path

from PySide6.QtWidgets import QFileDialog, QMenu

log = logging.getLogger(__name__)

SOLUTION_CSV = "solution-csv"


def build_export_menu(window, menu: QMenu) -> QMenu:
    from triplet_at.core.formats.registry import EXPORTERS

    a = menu.addAction("Solution CSVs (photos, points, residuals, summary)…")
    a.setObjectName(f"export_{SOLUTION_CSV}")
    a.triggered.connect(lambda _=False: export(window, SOLUTION_CSV))
    menu.addSeparator()
    for name, entry in EXPORTERS.items():
        a = menu.addAction(entry.description + "…")
        a.setObjectName(f"export_{name}")
        a.triggered.connect(lambda _=False, n=name: export(window, n))
    return menu


def export(window, name: str, out=None) -> list[Path]:
    """Write format ``name`` to ``out`` (asked with a file dialog when None); the files written."""
    from triplet_at.core.formats import FormatError
    from triplet_at.core.formats.registry import EXPORTERS

    c = window.controller
    report = c.report
    folder_kind = name == SOLUTION_CSV or EXPORTERS[name].source == "folder"
    if out is None:
        start = str(c.project_folder())
        if folder_kind:
            out = QFileDialog.getExistingDirectory(window, "Export to folder", start)
        else:
            out, _ = QFileDialog.getSaveFileName(window, f"Export {name}", start, EXPORTERS[name].file_filter)
        if not out:
            return []
    try:
        if name == SOLUTION_CSV:
            if report is None:
                window.show_message("error", "Export solution: no solve in this session yet (Solve, F5)")
                return []
            from triplet_at.core.export import export_solution

            Path(out).mkdir(parents=True, exist_ok=True)
            written = export_solution(c.project, report, out)
        else:
            written = EXPORTERS[name].write(c.project, report, out)
    except (FormatError, OSError, ValueError) as exc:
        window.show_message("error", f"Export {name} to {out}: {exc}")
        return []
    what = f"the {report.method} solve" if report is not None else "the approximate orientation (no solve yet)"
    window.show_message("info", f"exported {what} as {name}: {', '.join(Path(p).name for p in written)}")
    return [Path(p) for p in written]
