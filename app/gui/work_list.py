"""What is left to measure: every point predicted on a photo where it is not measured yet.

``missing_measurements(project, report)`` lists, for each point (measured somewhere, or a
ground point with coordinates -- control not yet measured at all), the photos on which
``app.prediction.predict`` puts it inside the frame but that hold no measurement of it: ties
with fewer rays than the photos can give, control not yet measured where it is predicted.
``WorkListPanel`` (the "To measure" dock) shows them, control first; Enter, a double-click (or
Drive to) makes the point current on the first photo missing it and centres every pane.
"""
from __future__ import annotations

from dataclasses import dataclass

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QHeaderView, QLabel, QPushButton, QTableWidget, QTableWidgetItem, QWidget

from triplet_at.app.view.prediction import photo_orientations, predict
from triplet_at.app.gui.widgets import RefreshLater, button_row, compact_table, panel_layout

COLUMNS = ["point", "role", "measured on", "predicted, not measured on"]
ROLE_ORDER = {"control": 0, "horizontal": 0, "vertical": 0, "check": 1, "tie": 2}


@dataclass
class MissingRow:
    point: str
    role: str
    measured: list[str]
    missing: list[str]  # photo ids, flight order


def missing_measurements(project, report=None) -> list[MissingRow]:
    """The work list (see the module docstring); empty without orientations."""
    if not photo_orientations(project, report):
        return []
    measured: dict[str, list[str]] = {}
    for photo in project.photos:
        for m in photo.points():
            measured.setdefault(m.point_id, []).append(photo.id)
    ids = set(measured) | {g.id for g in project.points.values() if g.has_xyz()}
    order = {p.id: i for i, p in enumerate(p for strip in project.strips() for p in strip)}
    rows = []
    for pid in ids:
        try:
            where = predict(project, pid, report)
        except Exception:  # noqa: BLE001 - a point that cannot be predicted is not on the list
            continue
        have = set(measured.get(pid, []))
        missing = sorted((ph for ph in where if ph not in have), key=lambda ph: order.get(ph, 0))
        if missing:
            rows.append(MissingRow(pid, project.point_role(pid), sorted(have, key=lambda ph: order.get(ph, 0)), missing))
    rows.sort(key=lambda r: (ROLE_ORDER.get(r.role, 3), -len(r.missing), r.point))
    return rows


class WorkListPanel(QWidget):
    def __init__(self, controller, measure, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.measure = measure
        self.rows: list[MissingRow] = []
        self.note = QLabel()
        self.note.setWordWrap(True)
        self.table = QTableWidget(0, len(COLUMNS))
        self.table.setObjectName("workList")
        self.table.setHorizontalHeaderLabels(COLUMNS)
        compact_table(self.table, QHeaderView.ResizeMode.ResizeToContents)
        self.table.horizontalHeader().setStretchLastSection(False)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.table.setSelectionBehavior(QTableWidget.SelectionBehavior.SelectRows)
        self.table.activated.connect(lambda index: self.drive_to(index.row()))  # Enter or a double-click
        self.drive_button = QPushButton("Drive to")
        self.drive_button.clicked.connect(lambda: self.drive_to(self.table.currentRow()))
        lay = panel_layout(self)
        lay.addWidget(self.note)
        lay.addWidget(self.table, 1)
        lay.addLayout(button_row(self.drive_button))
        self._later = RefreshLater(self.refresh, self)
        controller.document_changed.connect(lambda _c: self._later())
        controller.report_changed.connect(self._later)
        controller.project_replaced.connect(self._later)
        self.refresh()

    def showEvent(self, event):  # noqa: N802 - a list left out of date while hidden is brought up to date
        super().showEvent(event)
        if getattr(self, "_dirty", False):
            self.refresh()

    def refresh(self, force: bool = False) -> None:
        """Predict every point on every photo (only while the list is shown: it costs a little per edit)."""
        if not force and not self.isVisible():
            self._dirty = True
            return
        self._dirty = False
        c = self.controller
        self.rows = missing_measurements(c.project, c.report)
        self.table.setRowCount(0)
        for r in self.rows:
            i = self.table.rowCount()
            self.table.insertRow(i)
            for col, text in enumerate((r.point, r.role, f"{len(r.measured)}: {', '.join(r.measured)}",
                                        ", ".join(r.missing))):
                item = QTableWidgetItem(text)
                item.setData(Qt.ItemDataRole.UserRole, r.point)
                self.table.setItem(i, col, item)
        n = sum(len(r.missing) for r in self.rows)
        if not photo_orientations(c.project, c.report):
            self.note.setText("Predictions need orientations: solve, or import approximate orientation.")
        else:
            self.note.setText(f"{n} measurement(s) of {len(self.rows)} point(s) predicted but not made."
                              if n else "Nothing left: every point is measured wherever it is predicted.")

    def drive_to(self, row: int) -> bool:
        if not (0 <= row < len(self.rows)):
            return False
        r = self.rows[row]
        c = self.controller
        c.set_current_photo(r.missing[0])
        c.set_current_point(r.point)
        self.measure.drive_to(r.point)
        return True
