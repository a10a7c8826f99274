"""Interior orientation of the current photo: fiducial residuals (um), bad ones highlighted.

Recomputed at once whenever a fiducial is measured, moved or removed
(``core.interior.interior_orientation``). A residual above the project's
``io_warning_um`` is shown in red, so a mis-pointed fiducial stands out.
"""
from __future__ import annotations

import math

from PySide6.QtCore import Qt
from PySide6.QtGui import QBrush, QColor
from PySide6.QtWidgets import QHeaderView, QLabel, QTableWidget, QTableWidgetItem, QWidget

from triplet_at.app.gui.plain_text import plain
from triplet_at.app.gui.widgets import RefreshLater, compact_table, panel_layout

BAD = QColor("#f5b7b1")
ROWS_KEPT = 8  # fiducial rows the table keeps room for (the usual count of a metric camera's fiducials)


class InteriorPanel(QWidget):
    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.summary = plain(QLabel())
        self.summary.setWordWrap(True)
        self.summary.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)  # at the top, table or none
        self.table = QTableWidget(0, 4)
        self.table.setHorizontalHeaderLabels(["Fiducial", "vx (µm)", "vy (µm)", "|v| (µm)"])
        compact_table(self.table, QHeaderView.ResizeMode.Stretch)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        lay = panel_layout(self)
        lay.addWidget(self.summary)
        lay.addWidget(self.table, 1)
        self.result = None
        self.bad: list[str] = []
        self._refresh_later = RefreshLater(self.refresh, self)
        controller.document_changed.connect(self._refresh_later)
        controller.project_replaced.connect(self.refresh)
        controller.current_photo_changed.connect(lambda _p: self.refresh())
        self.refresh()

    def _fit_table(self) -> None:
        """Room for every calibrated fiducial of the current photo's camera (up to ROWS_KEPT rows): the dock's
        default height showed two; no table at all for a camera without fiducials (pixel scans), just the line."""
        c = self.controller
        photo = c.current_photo()
        cam = c.project.cameras.get(photo.camera_id) if photo is not None else None
        n = len(cam.fiducials_mm) if cam is not None else 0
        self.table.setVisible(n > 0)
        if n:
            rows = min(n, ROWS_KEPT)
            header = self.table.horizontalHeader().sizeHint().height()
            self.table.setMinimumHeight(header + rows * self.table.verticalHeader().defaultSectionSize()
                                        + 2 * self.table.frameWidth() + 2)

    def refresh(self) -> None:
        c = self.controller
        self.table.setRowCount(0)
        self.bad = []
        photo_id = c.current_photo_id
        self._fit_table()
        if not photo_id:
            self.summary.setText("no photo")
            self.result = None
            return
        io, reason = c.interior(photo_id)
        self.result = io
        if io is None:
            nxt = c.next_fiducial(photo_id) if photo_id in c.project.photo_ids() else None
            hint = f" Next in fiducial mode: {nxt}." if nxt else ""
            self.summary.setText(f"Photo {photo_id}: no interior orientation — {reason}.{hint}")
            return
        limit = c.project.settings.io_warning_um
        res = dict(io.residuals_um)
        sq = []
        for fid, (vx, vy) in res.items():
            r = self.table.rowCount()
            self.table.insertRow(r)
            norm = math.hypot(vx, vy)
            sq.append(vx * vx + vy * vy)
            for col, text in enumerate((fid, f"{vx:+.1f}", f"{vy:+.1f}", f"{norm:.1f}")):
                item = QTableWidgetItem(text)
                if norm > limit:
                    item.setBackground(QBrush(BAD))
                self.table.setItem(r, col, item)
            if norm > limit:
                self.bad.append(fid)
        rms = math.sqrt(sum(sq) / len(sq)) if sq else float("nan")
        text = (f"Photo {photo_id}: {c.project.settings.io_model} interior orientation from {len(res)} fiducials, "
                f"RMS {rms:.1f} µm")
        if self.bad:
            text += f" — above {limit:g} µm: {', '.join(self.bad)}"
        self.summary.setText(text)
        self.summary.setStyleSheet("color: #c0392b;" if self.bad else "")
