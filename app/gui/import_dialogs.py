"""Bringing control and approximate orientation into the project from the GUI.

``ControlImportDialog``: a control CSV (``core.formats.control_csv``: OpenDroneMap's
gcp_list.txt, Metashape's reference CSV or DBAT's / PhotoModeler's control list
``id, name, X, Y, Z[, sX, sY, sZ]``, which "detect" falls back to) with the CRS chosen by EPSG code or name
(``app.crs_picker``) for files that do not name one, and the sigma for control the
file gives none. Preview shows what the file holds before anything changes; OK makes
the import one undo step (``ReplaceContent`` with the importer's merged copy).
``import_opk(controller, path)``: an omega-phi-kappa file (GNSS/INS, Pix4D, Metashape)
as the photos' approximate orientation, one undo step. Problems of a file are said in
the dialog (file:line: message), never by a crash.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

from PySide6.QtWidgets import (
    QComboBox,
    QDialog,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QHeaderView,
    QLineEdit,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from triplet_at.core.commands import ReplaceContent
from triplet_at.core.formats import FormatError
from triplet_at.core.formats.registry import importer
from triplet_at.core.model import Project

from triplet_at.app.gui.crs_picker import CrsPicker
from triplet_at.app.gui.form_fields import number_field, values_of
from triplet_at.app.gui.widgets import compact_table, problem_label, ok_cancel_layout

PREVIEW_COLUMNS = ["Point", "Name", "Role", "X", "Y", "Z", "σ (m)"]


DBAT = "dbat"  # DBAT's / PhotoModeler's control list (core.formats.control_csv's "dbat" flavour: it has a name column)


def read_control(project: Project, path, flavour: str = "auto", sigma_m=None, crs: str = "") -> Project:
    """The project with the file's control merged; ``crs`` for a file that names none (FormatError if they differ).
    ``auto``: control-csv's detection (a file neither gcp_list nor Metashape reads as a DBAT list when it is one)."""
    new = importer("control-csv").read(str(path), into=project, flavour=flavour,
                                       **({"sigma_m": tuple(sigma_m)} if sigma_m is not None else {}))
    file_crs = _file_crs(project, new)
    if crs:
        if file_crs and file_crs != crs:
            raise FormatError(f"{path}: the file gives the CRS {file_crs}, not the chosen {crs}")
        if project.control_crs and project.control_crs != crs:
            raise FormatError(f"the project's control is in {project.control_crs}, not the chosen {crs}")
        new.control_crs = crs
    return new


def _file_crs(before: Project, after: Project) -> Optional[str]:
    return after.control_crs if after.control_crs != before.control_crs else None


class ControlImportPanel(QWidget):
    """File, flavour, sigmas, CRS and the preview; ``apply()`` pushes the import (True when done or nothing to do)."""

    def __init__(self, controller, parent=None, path: str = ""):
        super().__init__(parent)
        self.controller = controller
        self.result_project: Optional[Project] = None
        self.path_edit = QLineEdit(path)
        self.path_edit.setObjectName("controlFile")
        browse = QPushButton("Browse…")
        browse.clicked.connect(self._browse)
        self.flavour = QComboBox()
        self.flavour.addItem("detect from the file", "auto")
        self.flavour.addItem("OpenDroneMap gcp_list.txt", "odm")
        self.flavour.addItem("Metashape reference CSV", "metashape")
        self.flavour.addItem("DBAT / PhotoModeler control list (id, name, X, Y, Z[, sX, sY, sZ])", DBAT)
        self.sigma = [number_field(f"sigma_{a}", f"sigma {a}", "m", allow_empty=True, positive=False)
                      for a in ("X", "Y", "Z")]
        self.crs = CrsPicker(controller.project.control_crs or "")
        self.preview = QTableWidget(0, len(PREVIEW_COLUMNS))
        self.preview.setObjectName("controlPreview")
        self.preview.setHorizontalHeaderLabels(PREVIEW_COLUMNS)
        compact_table(self.preview, QHeaderView.ResizeMode.ResizeToContents)
        self.problem = problem_label()
        preview_button = QPushButton("Preview")
        preview_button.clicked.connect(self.run_preview)
        file_row = QHBoxLayout()
        file_row.addWidget(self.path_edit, 1)
        file_row.addWidget(browse)
        sig_row = QWidget()
        sl = QHBoxLayout(sig_row)
        sl.setContentsMargins(0, 0, 0, 0)
        for f in self.sigma:
            sl.addWidget(f)
        form = QFormLayout()
        form.addRow("File", file_row)
        form.addRow("Flavour", self.flavour)
        form.addRow("σ X, Y, Z (files without)", sig_row)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addLayout(form)
        lay.addWidget(self.crs)
        lay.addWidget(preview_button)
        lay.addWidget(self.preview, 1)
        lay.addWidget(self.problem)
        if path:
            self.run_preview()

    def _browse(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Control file", str(self.controller.project_folder()),
                                              importer("control-csv").file_filter + ";;All files (*)")
        if path:
            self.path_edit.setText(path)
            self.run_preview()

    def _read(self) -> Optional[Project]:
        path = self.path_edit.text().strip()
        if not path:
            self.problem.setText("choose a control file")
            return None
        if not Path(path).is_file():
            self.problem.setText(f"{path}: no such file")
            return None
        v = values_of(self.sigma)
        if v is None:
            return None
        sig = [v[f"sigma_{a}"] for a in ("X", "Y", "Z")]
        if any(s is not None and s < 0 for s in sig):
            self.problem.setText("a sigma cannot be negative")
            return None
        sigma = None if all(s is None for s in sig) else tuple(0.0 if s is None else s for s in sig)
        try:
            new = read_control(self.controller.project, path, self.flavour.currentData(), sigma, self.crs.crs())
        except FormatError as exc:
            self.problem.setText("\n".join(exc.problems[:6]))
            return None
        except OSError as exc:
            self.problem.setText(str(exc))
            return None
        if new.control_crs and new.control_crs != self.crs.crs():
            self.crs.set_crs(new.control_crs)  # the file says which
        self.problem.clear()
        return new

    def run_preview(self) -> Optional[Project]:
        new = self._read()
        self.preview.setRowCount(0)
        if new is None:
            return None
        old = self.controller.project.points
        for pid, g in new.points.items():
            if old.get(pid) == g:
                continue
            r = self.preview.rowCount()
            self.preview.insertRow(r)
            sig = ", ".join("—" if s is None else f"{s:g}" for s in g.sigma_m)
            for c, text in enumerate((pid, g.name, g.role, _f(g.X), _f(g.Y), _f(g.Z), sig)):
                self.preview.setItem(r, c, QTableWidgetItem(text))
        return new

    def apply(self, optional: bool = False) -> bool:
        """Import the file as one undo step; with ``optional`` an empty file name is fine (nothing imported)."""
        if optional and not self.path_edit.text().strip():
            return True
        new = self._read()
        if new is None:
            return False
        n = sum(1 for pid, g in new.points.items() if self.controller.project.points.get(pid) != g)
        label = f"import control {Path(self.path_edit.text()).name} ({n} points)"
        if self.controller.push(ReplaceContent(new, label)):
            self.result_project = new
            self.path_edit.clear()
            return True
        self.problem.setText(self.controller.last_refusal)
        return False


class ControlImportDialog(QDialog):
    """Project -> Import control…"""

    def __init__(self, controller, parent=None, path: str = ""):
        super().__init__(parent)
        self.setWindowTitle("Import control")
        self.panel = ControlImportPanel(controller, self, path)
        ok_cancel_layout(self, self.panel, lambda: self.panel.apply() and self.accept())
        self.resize(760, 640)


def _f(v) -> str:
    return "—" if v is None else f"{v:.3f}"


def import_opk(controller, path) -> tuple[bool, str]:
    """The photos' approximate orientation from an omega-phi-kappa file, one undo step: (ok, message)."""
    try:
        new = importer("opk").read(str(path), into=controller.project)
    except (FormatError, OSError) as exc:
        problems = getattr(exc, "problems", [str(exc)])
        return False, "\n".join(problems[:6])
    n = sum(1 for p, q in zip(controller.project.photos, new.photos) if p.approx_eo != q.approx_eo)
    ok = controller.push(ReplaceContent(new, f"import orientation {Path(path).name} ({n} photos)"))
    return ok, (f"approximate orientation of {n} photo(s) from {Path(path).name}" if ok else controller.last_refusal)
