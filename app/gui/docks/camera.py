"""The camera: focal length, principal point, pixel size, fiducials and distortion.

After a self-calibrating bundle (this session's report) the estimated camera of the current
camera id is shown first, under the camera's name: a table of parameter, value, sigma, unit, change from the
given value and its t-test, the parameters held (not determinable by the block, with what they
depend on, said under the table with the correlations above 95 % and the notes); with a button that writes
it into the project (one undoable command), greyed while the project's camera is the estimate.

Each field is validated when it is left (Enter or focus out) and changed through a
``SetAttributes`` command on ``camera:<id>``, so camera edits are undoable like any
other. Fiducial coordinates (calibrated, mm in the fiducial frame) are edited in
their own table.
"""
from __future__ import annotations

import math
from dataclasses import replace

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QFormLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QWidget,
)

from triplet_at.core.commands import SetAttributes
from triplet_at.core.self_calibration import write_back_keeping_results

from triplet_at.app.gui.camera_editor import principal_point_problem
from triplet_at.app.view.numeric_entry import EntryError, parse_number, parse_point_id
from triplet_at.app.gui.widgets import RefreshLater, button_row, compact_table, panel_layout, problem_label

# field label, getter, setter -> values dict for SetAttributes, positive?
_FIELDS = [
    ("focal", "Focal length (mm)"),
    ("ppx", "Principal point x (mm)"),
    ("ppy", "Principal point y (mm)"),
    ("pixel", "Pixel size (µm)"),  # as the camera editor and the certificates give it (the document keeps mm)
    ("k1", "K1 (mm⁻²)"),
    ("k2", "K2 (mm⁻⁴)"),
    ("k3", "K3 (mm⁻⁶)"),
    ("p1", "P1"),
    ("p2", "P2"),
]


ESTIMATE_COLUMNS = [  # the estimated camera's table: title, tooltip
    ("parameter", "the camera model's parameter"),
    ("value", "estimated (or held) value"),
    ("σ", "a-posteriori standard deviation"),
    ("unit", ""),
    ("change", "estimate minus the given value"),
    ("t", "the change divided by its σ"),
    ("test", "t-test of the change against its critical value (the row's tooltip gives it); held: requested "
             "but not determinable by this block (said under the table)"),
]


def estimate_rows(est) -> list[tuple[tuple[str, ...], str]]:
    """The table of an ``EstimatedCamera``: one row per estimated or held parameter, (text cells, the
    row's explanation: its t-test, or why it is held)."""
    tests = {t.name: t for t in est.tests}
    rows = []
    for n, u, v, s in zip(est.names, est.units, est.values, est.sigmas):
        if n in est.estimated:
            t = tests[n]
            rows.append(((n, f"{v:.6g}", f"{s:.3g}", u, f"{t.value:+.3g}", f"{t.t:.2f}",
                          "significant" if t.significant else "not significant"), t.line()))
        elif n in est.held:
            rows.append(((n, f"{v:.6g}", "—", u, "—", "—", "held"), held_reason(est, n)))
    return rows


def held_reason(est, name: str) -> str:
    """Why a requested parameter is held: the block does not determine it (and what it depends on)."""
    d = next((d for d in est.determinability if d.name == name), None)
    return (d.line() if d is not None else f"{name}: not determinable by this block") + "; held at its given value"


def _principal_point_text(problem: tuple[int, str]) -> str:
    return f"principal point {'xy'[problem[0]]}: {problem[1]}"


class CameraPanel(QWidget):
    edit_requested = Signal(str)  # the camera editor (app.camera_editor) for this camera id

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.edit_button = QPushButton("Edit cameras…")
        self.edit_button.setToolTip("all values of the certificate, new cameras, distortion table")
        self.edit_button.clicked.connect(lambda: self.edit_requested.emit(self.camera_box.currentData() or ""))
        self.camera_box = QComboBox()
        self.camera_box.currentIndexChanged.connect(lambda _i: self.refresh())
        self.edits: dict[str, QLineEdit] = {}
        choice = QFormLayout()
        choice.addRow("Camera", self.camera_box)
        form = QFormLayout()
        self.size_label = QLabel()
        for key, label in _FIELDS:
            e = QLineEdit()
            e.setObjectName(f"camera_{key}")
            e.editingFinished.connect(lambda k=key: self._commit(k))
            self.edits[key] = e
            form.addRow(label, e)
        form.addRow("Image size (px)", self.size_label)
        self.fiducials = QTableWidget(0, 3)
        self.fiducials.setHorizontalHeaderLabels(["Fiducial", "x (mm)", "y (mm)"])
        compact_table(self.fiducials, QHeaderView.ResizeMode.Stretch)
        self.fiducials.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.fiducials.itemChanged.connect(self._fiducial_edited)
        self.add_fid = QPushButton("Add fiducial")
        self.del_fid = QPushButton("Remove")
        self.add_fid.clicked.connect(self.add_fiducial)
        self.del_fid.clicked.connect(self.remove_fiducial)
        self.status = problem_label()
        self.estimated_title = QLabel()  # the self-calibration's estimate of this camera (session report)
        self.estimated = QTableWidget(0, len(ESTIMATE_COLUMNS))
        self.estimated.setObjectName("camera_estimated")
        self.estimated.setHorizontalHeaderLabels([c for c, _tip in ESTIMATE_COLUMNS])
        for i, (_c, tip) in enumerate(ESTIMATE_COLUMNS):
            self.estimated.horizontalHeaderItem(i).setToolTip(tip)
        compact_table(self.estimated, QHeaderView.ResizeMode.Interactive)
        self.estimated.setVerticalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)  # as tall as its rows
        self.estimated.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOn)  # room kept for it
        self.estimated.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.estimated_warnings = problem_label()  # correlations, notes: what the operator should weigh
        self.estimated_warnings.setObjectName("camera_estimated_warnings")
        self.use_estimated = QPushButton("Use the estimated camera")
        self.use_estimated.setToolTip("write the self-calibration's values into this camera (undoable)")
        self.use_estimated.clicked.connect(self.apply_estimate)
        lay = panel_layout(self)
        lay.addLayout(choice)  # the estimate first, under the camera's name: the news of a self-calibrating solve
        lay.addWidget(self.estimated_title)
        lay.addWidget(self.estimated)
        lay.addWidget(self.estimated_warnings)
        lay.addWidget(self.use_estimated)
        lay.addLayout(form)
        lay.addWidget(self.status)  # under the fields it speaks of (at the dock's foot it was scrolled out of sight)
        lay.addWidget(QLabel("Calibrated fiducials"))
        lay.addWidget(self.fiducials, 1)
        lay.addLayout(button_row(self.add_fid, self.del_fid, self.edit_button))
        self._filling = False
        self._refresh_later = RefreshLater(self.refresh, self)
        controller.project_replaced.connect(self.reload_cameras)
        controller.report_changed.connect(self.refresh)
        controller.document_changed.connect(self._on_change)
        self.reload_cameras()

    # ------------------------------------------------------------------ refresh
    def camera(self):
        cid = self.camera_box.currentData()
        return self.controller.project.cameras.get(cid) if cid else None

    def reload_cameras(self) -> None:
        self._filling = True
        self.camera_box.clear()
        for cam in self.controller.project.cameras.values():
            self.camera_box.addItem(f"{cam.id}  {cam.name}".strip(), cam.id)
        self._filling = False
        self.refresh()

    def _on_change(self, change) -> None:
        if change.what == "cameras_changed":
            self.reload_cameras()
        elif change.what == "camera_changed":
            self._refresh_later()

    def refresh(self) -> None:
        cam = self.camera()
        self._filling = True
        values = self._values(cam) if cam else {}
        for key, e in self.edits.items():
            e.setEnabled(cam is not None)
            v = values.get(key)
            e.setText("" if v is None else f"{v:.12g}")
        self.size_label.setText(f"{cam.image_size_px[0]} × {cam.image_size_px[1]}" if cam and cam.image_size_px else "—")
        problem = principal_point_problem(cam) if cam else None
        if problem is not None:  # a camera set so before (or in a file): said whenever it is shown
            self.status.setText(_principal_point_text(problem))
        self.fiducials.setRowCount(0)
        if cam:
            for fid, (x, y) in cam.fiducials_mm.items():
                r = self.fiducials.rowCount()
                self.fiducials.insertRow(r)
                for col, text in enumerate((fid, f"{x:.4f}", f"{y:.4f}")):
                    self.fiducials.setItem(r, col, QTableWidgetItem(text))
        est = self.estimate()
        for w in (self.estimated_title, self.estimated, self.estimated_warnings, self.use_estimated):
            w.setVisible(est is not None)
        if est is not None:
            self._show_estimate(est)
            in_use = est.camera == cam
            self.use_estimated.setEnabled(not in_use)
            self.use_estimated.setToolTip("this camera holds the estimate (undo to go back)" if in_use else
                                          "write the self-calibration's values into this camera (undoable)")
        self._filling = False

    def _show_estimate(self, est) -> None:
        """The table of the estimated camera and its warnings."""
        rows = estimate_rows(est)
        self.estimated_title.setText(f"Self-calibration (last solve), {est.model}:")
        self.estimated.setRowCount(len(rows))
        for r, (cells, tip) in enumerate(rows):
            for c, text in enumerate(cells):
                item = QTableWidgetItem(text)
                item.setToolTip(tip)
                if c in (1, 2, 4, 5):
                    item.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
                self.estimated.setItem(r, c, item)
        self.estimated.resizeColumnsToContents()
        self.estimated.setFixedHeight(self.estimated.horizontalHeader().sizeHint().height()
                                      + self.estimated.verticalHeader().length() + 2 * self.estimated.frameWidth()
                                      + self.estimated.horizontalScrollBar().sizeHint().height())
        warnings = ([held_reason(est, n) for n in est.held] + [c.line() for c in est.correlations]
                    + list(est.notes))
        self.estimated_warnings.setText("\n".join(f"warning: {w}" for w in warnings))
        self.estimated_warnings.setVisible(bool(warnings))

    def estimate(self):
        """The current camera's estimate in this session's self-calibrating report, or None."""
        cam = self.camera()
        report = getattr(self.controller, "report", None)
        if cam is None or report is None:
            return None
        return next((c for c in getattr(report, "cameras", []) if c.camera_id == cam.id), None)

    def apply_estimate(self) -> None:
        cam = self.camera()
        command = (write_back_keeping_results(self.controller.project, self.controller.report, [cam.id])
                   if cam is not None else None)
        if command is not None:
            self.camera_box.setFocus()  # the button is greyed next: the focus (and the dock's scroll) stays here
            self.controller.push(command)

    @staticmethod
    def _values(cam) -> dict:
        d = cam.distortion
        return {"focal": cam.focal_mm, "ppx": cam.principal_point_mm[0], "ppy": cam.principal_point_mm[1],
                "pixel": None if cam.pixel_size_mm is None else cam.pixel_size_mm * 1000.0, "k1": d.k1, "k2": d.k2, "k3": d.k3, "p1": d.p1, "p2": d.p2}

    # ------------------------------------------------------------------ edits
    def _commit(self, key: str) -> None:
        cam = self.camera()
        if cam is None or self._filling:
            return
        label = dict(_FIELDS)[key]
        try:
            v = parse_number(self.edits[key].text(), label, allow_empty=(key == "pixel"),
                             positive=key in ("focal", "pixel"))
        except EntryError as exc:
            self.status.setText(str(exc))
            self.refresh()
            return
        old = self._values(cam)[key]
        if v == old or (v is not None and old is not None and math.isclose(v, old, rel_tol=1e-12)):
            return
        self.status.clear()
        if key == "focal":
            values = {"focal_mm": v}
        elif key in ("ppx", "ppy"):
            pp = list(cam.principal_point_mm)
            pp[0 if key == "ppx" else 1] = v
            values = {"principal_point_mm": tuple(pp)}
            problem = principal_point_problem(replace(cam, principal_point_mm=tuple(pp)))
            if problem is not None:
                self.status.setText(_principal_point_text(problem))
                self.refresh()
                return
        elif key == "pixel":
            values = {"pixel_size_mm": None if v is None else v / 1000.0}
        else:
            values = {"distortion": replace(cam.distortion, **{key: v})}
        self.controller.push(SetAttributes(f"camera:{cam.id}", values))

    def _fiducial_edited(self, item: QTableWidgetItem) -> None:
        if self._filling:
            return
        cam = self.camera()
        if cam is None:
            return
        new = {}
        try:
            for r in range(self.fiducials.rowCount()):
                cells = [self.fiducials.item(r, c).text() if self.fiducials.item(r, c) else "" for c in range(3)]
                fid = parse_point_id(cells[0], f"fiducial row {r + 1}")
                if fid in new:
                    raise EntryError(f"fiducial {fid} is given twice")
                new[fid] = (parse_number(cells[1], f"fiducial {fid} x"), parse_number(cells[2], f"fiducial {fid} y"))
        except EntryError as exc:
            self.status.setText(str(exc))
            QTimer.singleShot(0, self.refresh)
            return
        self.status.clear()
        if new != cam.fiducials_mm:
            self.controller.push(SetAttributes(f"camera:{cam.id}", {"fiducials_mm": new}))

    def add_fiducial(self) -> None:
        cam = self.camera()
        if cam is None:
            return
        n = len(cam.fiducials_mm) + 1
        while str(n) in cam.fiducials_mm:
            n += 1
        new = dict(cam.fiducials_mm)
        new[str(n)] = (0.0, 0.0)
        self.controller.push(SetAttributes(f"camera:{cam.id}", {"fiducials_mm": new}))

    def remove_fiducial(self) -> None:
        cam = self.camera()
        rows = self.fiducials.selectionModel().selectedRows()
        if cam is None or not rows:
            return
        fid = self.fiducials.item(rows[0].row(), 0).text()
        new = {k: v for k, v in cam.fiducials_mm.items() if k != fid}
        self.controller.push(SetAttributes(f"camera:{cam.id}", {"fiducials_mm": new}))
