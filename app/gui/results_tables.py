"""The solution as tables: adjusted ground points and photo orientations, with their standard deviations.

``SolutionTables`` (the "Solution" dock) shows the last solve (``controller.report``):

* Adjusted points: id, role, X, Y, Z (m, the control CRS or the local frame) and σX, σY, σZ (m,
  a-posteriori, where the method gives them: the bundle adjustment; the strip methods leave them empty).
* Photo orientation: X0, Y0, Z0 (m), omega, phi, kappa (degrees) and their σ (m; degrees).

Sorted by clicking a header; a double-click on a point or photo makes it current (every view follows).
Without a solve in this session the tables show the solution stored in the project, when there is one.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QHeaderView, QLabel, QTabWidget, QTableWidget, QTableWidgetItem, QWidget

from triplet_at.core.report import stored_solution

from triplet_at.app.gui.widgets import RefreshLater, compact_table, panel_layout

POINT_COLUMNS = ["point", "role", "X m", "Y m", "Z m", "σX m", "σY m", "σZ m"]
PHOTO_COLUMNS = ["photo", "X0 m", "Y0 m", "Z0 m", "ω °", "φ °", "κ °", "σX0 m", "σY0 m", "σZ0 m", "σω °", "σφ °", "σκ °"]


class _NumberItem(QTableWidgetItem):
    """A cell that sorts by its number (empty cells last)."""

    def __init__(self, value: Optional[float], digits: int):
        ok = value is not None and math.isfinite(float(value))
        super().__init__(f"{value:.{digits}f}" if ok else "")
        self.value = float(value) if ok else math.inf
        self.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)

    def __lt__(self, other):  # noqa: D105
        return self.value < getattr(other, "value", math.inf)


def _table(columns: list[str]) -> QTableWidget:
    t = QTableWidget(0, len(columns))
    t.setHorizontalHeaderLabels(columns)
    compact_table(t, QHeaderView.ResizeMode.ResizeToContents)
    t.horizontalHeader().setStretchLastSection(False)
    t.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
    # no column sorted until the operator clicks one (Qt's default indicator, the first column descending,
    # would list the points Z to A and the photos against the flight order)
    t.horizontalHeader().setSortIndicator(-1, Qt.SortOrder.AscendingOrder)
    t.setSortingEnabled(True)
    return t


class SolutionTables(QWidget):
    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.note = QLabel()
        self.points = _table(POINT_COLUMNS)
        self.points.setObjectName("adjustedPoints")
        self.photos = _table(PHOTO_COLUMNS)
        self.photos.setObjectName("photoOrientation")
        self.tabs = QTabWidget()
        self.tabs.addTab(self.points, "Adjusted points")
        self.tabs.addTab(self.photos, "Photo orientation")
        lay = panel_layout(self)
        lay.addWidget(self.note)
        lay.addWidget(self.tabs, 1)
        self.points.cellDoubleClicked.connect(lambda r, _c: controller.set_current_point(self.points.item(r, 0).text()))
        self.photos.cellDoubleClicked.connect(lambda r, _c: controller.set_current_photo(self.photos.item(r, 0).text()))
        self._later = RefreshLater(self.refresh, self)
        controller.report_changed.connect(self._later)
        controller.project_replaced.connect(self._later)
        controller.document_changed.connect(lambda ch: ch.what == "results_changed" and self._later())
        self.refresh()

    def refresh(self) -> None:
        c = self.controller
        rep = c.report
        if rep is not None:
            method, photos, points = rep.method, rep.photos, rep.points
            photo_sig, point_sig = rep.photo_sigmas or {}, rep.point_sigmas or {}
            self.note.setText(f"{method} solve of this session, σ0 {rep.sigma0:.3f}"
                              + ("" if point_sig else "; standard deviations: the bundle adjustment gives them"))
        else:
            method, photos, points = stored_solution(c.project.results)
            photo_sig, point_sig = {}, {}
            self.note.setText(f"the {method} solution stored in the project (solve for the standard deviations)"
                              if method else "No solution yet: solve (F5).")
        self._fill_points(points, point_sig)
        self._fill_photos(photos, photo_sig)

    def _fill_points(self, points: dict, sigmas: dict) -> None:
        t = self.points
        t.setSortingEnabled(False)
        t.setRowCount(0)
        project = self.controller.project
        for pid in sorted(points):
            xyz = np.asarray(points[pid], float)
            s = sigmas.get(pid)
            r = t.rowCount()
            t.insertRow(r)
            t.setItem(r, 0, QTableWidgetItem(pid))
            t.setItem(r, 1, QTableWidgetItem(project.point_role(pid)))
            for k in range(3):
                t.setItem(r, 2 + k, _NumberItem(xyz[k], 3))
                t.setItem(r, 5 + k, _NumberItem(None if s is None else float(s[k]), 3))
        t.setSortingEnabled(True)

    def _fill_photos(self, photos: dict, sigmas: dict) -> None:
        t = self.photos
        t.setSortingEnabled(False)
        t.setRowCount(0)
        order = [p.id for strip in self.controller.project.strips() for p in strip]
        for pid in sorted(photos, key=lambda p: order.index(p) if p in order else len(order)):
            e = photos[pid]
            s = sigmas.get(pid)
            r = t.rowCount()
            t.insertRow(r)
            t.setItem(r, 0, QTableWidgetItem(pid))
            for k, v in enumerate(e.as_tuple()):
                t.setItem(r, 1 + k, _NumberItem(v, 3 if k < 3 else 5))
                t.setItem(r, 7 + k, _NumberItem(None if s is None else float(s[k]), 3 if k < 3 else 5))
        t.setSortingEnabled(True)
