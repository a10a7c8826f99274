"""The review queue of the automatic points: most doubtful first, each shown as the chips of its rays.

A row is one point with automatic measurements (``Measurement.source == "automatic"``): its
rays, the weakest ray's matching correlation and, after a solve, the largest standardised
residual |w| of its rays (``controller.report``). The queue is sorted most doubtful first:
points with a solve residual by |w| (largest first), then by correlation (lowest first).
The selected point's rays are shown side by side as image chips at one scale, each with a
crosshair on the measured position.

Keys (in the queue): **A** accept (the operator vouches: the rays become hand measurements,
so a later automatic run leaves them alone), **R** / Delete reject (the point's automatic
measurements are removed; hand ones stay), **M** re-measure by hand (the point becomes the
current point on its first photo in measure mode). "Reject below" removes every point whose
weakest correlation is below the threshold. Every change is one undoable step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np
from PySide6.QtCore import QEvent, QPointF, Qt
from PySide6.QtGui import QColor, QImage, QPainter, QPen, QPixmap
from PySide6.QtWidgets import (QAbstractItemView, QDoubleSpinBox, QHBoxLayout, QHeaderView, QLabel, QPushButton,
                               QScrollArea, QTableWidget, QTableWidgetItem, QWidget)

from triplet_at.core.commands import AddMeasurement, Macro, RemoveMeasurement

from triplet_at.app.gui.widgets import RefreshLater, compact_table, panel_layout

CHIP_HALF_PX = 24  # image pixels each side of the ray in a chip
CHIP_ZOOM = 3  # screen pixels per image pixel


@dataclass
class QueueItem:
    """One automatic point in the queue."""

    point_id: str
    rays: list[tuple[str, float, float, Optional[float]]]  # photo, x, y (px), correlation
    min_correlation: float
    max_w: Optional[float] = None  # largest |w| of its rays after the last solve

    @property
    def doubt_key(self):
        return (-(self.max_w if self.max_w is not None else -1.0), self.min_correlation)


def automatic_points(project, report=None) -> list[QueueItem]:
    """The points with automatic measurements, most doubtful first."""
    by_point: dict[str, list] = {}
    for photo, m in project.iter_measurements():
        if m.automatic:
            by_point.setdefault(m.point_id, []).append((photo.id, m.x, m.y, m.correlation))
    w_max: dict[str, float] = {}
    if report is not None and getattr(report, "residuals", None) is not None:
        res = report.residuals
        w = np.abs(np.nan_to_num(np.asarray(res.w, float), nan=0.0)).max(axis=1) if len(res.point_ids) else []
        for pid, wi in zip(res.point_ids, w):
            if pid in by_point:
                w_max[pid] = max(w_max.get(pid, 0.0), float(wi))
    items = []
    for pid, rays in by_point.items():
        corr = [c for *_, c in rays if c is not None]
        items.append(QueueItem(pid, rays, min(corr) if corr else math.nan, w_max.get(pid)))
    items.sort(key=lambda it: it.doubt_key)
    return items


def reject_command(project, point_ids: list[str], label: str) -> Optional[Macro]:
    """Remove the automatic measurements of ``point_ids`` (one step); None if there are none."""
    cmds = [RemoveMeasurement(photo.id, m.point_id, m.kind == "fiducial")
            for photo, m in project.iter_measurements() if m.point_id in point_ids and m.automatic]
    return Macro(cmds, label) if cmds else None


def accept_command(project, point_id: str) -> Optional[Macro]:
    """The point's automatic rays become hand measurements (one step)."""
    cmds = []
    for photo, m in project.iter_measurements():
        if m.point_id == point_id and m.automatic:
            cmds += [RemoveMeasurement(photo.id, m.point_id, m.kind == "fiducial"),
                     AddMeasurement(photo.id, replace(m, source="manual"))]
    return Macro(cmds, f"accept automatic point {point_id}") if cmds else None


def pyramid_chip(controller) -> Callable:
    """(photo, x, y, half) -> uint8 grey chip around (x, y) from the photo's pyramid (None if unavailable)."""
    from triplet_at.app.view.image_pyramid import ImagePyramid, ImagePyramidError

    def chip(photo, x, y, half):
        path = controller.image_path(photo)
        if path is None or not path.is_file():
            return None
        try:
            pyr = ImagePyramid.open(path)
        except ImagePyramidError:
            return None
        level = 0 if pyr.is_complete else pyr.finest_available
        if level is None:
            return None
        s = 2 ** level
        x0, y0 = int(math.floor(x)) - half, int(math.floor(y)) - half
        a = pyr.region(level, x0 // s, y0 // s, (x0 + 2 * half + 1) // s + 1, (y0 + 2 * half + 1) // s + 1)
        if a.ndim == 3:
            a = (a[..., :3] @ np.array([0.299, 0.587, 0.114])).astype(np.uint8)
        if s > 1:
            a = np.repeat(np.repeat(a, s, axis=0), s, axis=1)
        return a[:2 * half + 1, :2 * half + 1]

    return chip


def chip_pixmap(chip: Optional[np.ndarray], x: float, y: float, half: int, zoom: int) -> QPixmap:
    """The chip enlarged ``zoom`` times with a crosshair on (x, y); grey when there is no image."""
    size = (2 * half + 1) * zoom
    if chip is None or chip.size == 0:
        pm = QPixmap(size, size)
        pm.fill(QColor(70, 70, 70))
        return pm
    a = np.ascontiguousarray(np.clip(chip, 0, 255).astype(np.uint8))
    img = QImage(a.data, a.shape[1], a.shape[0], a.strides[0], QImage.Format.Format_Grayscale8).copy()
    pm = QPixmap.fromImage(img.scaled(a.shape[1] * zoom, a.shape[0] * zoom))
    p = QPainter(pm)
    p.setPen(QPen(QColor(255, 220, 0), 1))
    # chip pixel (0, 0) covers image [floor(x) - half, ...): the ray is at (x - floor(x) + half) chip px
    cx = (x - math.floor(x) + half) * zoom
    cy = (y - math.floor(y) + half) * zoom
    gap, arm = 4, 12
    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        p.drawLine(QPointF(cx + dx * gap, cy + dy * gap), QPointF(cx + dx * arm, cy + dy * arm))
    p.end()
    return pm


class _QueueTable(QTableWidget):
    """The queue's table: its keys (A, R, Delete, M) win over the window's shortcuts while it has focus."""

    KEYS = (Qt.Key.Key_A, Qt.Key.Key_R, Qt.Key.Key_Delete, Qt.Key.Key_M)

    def __init__(self, rows: int, cols: int, on_key: Callable[[int], bool]):
        super().__init__(rows, cols)
        self.on_key = on_key

    def event(self, e) -> bool:  # noqa: D401 - Qt's name
        if e.type() == QEvent.Type.ShortcutOverride and e.key() in self.KEYS and not e.modifiers():
            e.accept()  # deliver the key to keyPressEvent, not to a window action with the same shortcut
            return True
        return super().event(e)

    def keyPressEvent(self, e) -> None:  # noqa: N802 - Qt's name
        if e.key() in self.KEYS and not e.modifiers() and self.on_key(e.key()):
            return
        super().keyPressEvent(e)


class ReviewQueue(QWidget):
    """The queue table, the chips of the selected point, accept / reject / re-measure, bulk reject."""

    COLUMNS = ("Point", "Rays", "Min corr", "Max |w|")

    def __init__(self, controller, parent=None, chip_source: Optional[Callable] = None):
        super().__init__(parent)
        self.controller = controller
        self.chip_source = chip_source or pyramid_chip(controller)
        self.items: list[QueueItem] = []
        lay = panel_layout(self)
        self.table = _QueueTable(0, len(self.COLUMNS), self._on_key)
        self.table.setHorizontalHeaderLabels(self.COLUMNS)
        compact_table(self.table, QHeaderView.ResizeMode.ResizeToContents)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.currentCellChanged.connect(lambda row, *_: self._show_chips(row))
        self.count_label = QLabel("")
        lay.addWidget(self.count_label)
        lay.addWidget(self.table, 1)
        self.chips_row = QHBoxLayout()
        self.chips_row.setContentsMargins(0, 0, 0, 0)
        chips = QWidget()
        chips.setLayout(self.chips_row)
        # the chips side by side in a strip that scrolls sideways: a point with many rays must not
        # widen the dock past its column (the buttons would be cut off)
        self.chips_area = QScrollArea()
        self.chips_area.setWidget(chips)
        self.chips_area.setWidgetResizable(True)
        self.chips_area.setFrameShape(QScrollArea.Shape.NoFrame)
        self.chips_area.setVerticalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.chips_area.setFixedHeight((2 * CHIP_HALF_PX + 1) * CHIP_ZOOM
                                       + self.chips_area.horizontalScrollBar().sizeHint().height() + 4)
        lay.addWidget(self.chips_area)
        buttons = QHBoxLayout()
        self.btn_accept = QPushButton("Accept (A)")
        self.btn_reject = QPushButton("Reject (R)")
        self.btn_remeasure = QPushButton("Re-measure (M)")
        self.btn_accept.clicked.connect(self.accept_current)
        self.btn_reject.clicked.connect(self.reject_current)
        self.btn_remeasure.clicked.connect(self.remeasure_current)
        for b in (self.btn_accept, self.btn_reject, self.btn_remeasure):
            buttons.addWidget(b)
        lay.addLayout(buttons)
        bulk = QHBoxLayout()
        self.threshold = QDoubleSpinBox()
        self.threshold.setRange(-1.0, 1.0)
        self.threshold.setSingleStep(0.05)
        self.threshold.setValue(0.85)
        self.btn_bulk = QPushButton("Reject all below")
        self.btn_bulk.clicked.connect(lambda: self.reject_below(self.threshold.value()))
        bulk.addWidget(QLabel("Correlation"))
        bulk.addWidget(self.threshold)
        bulk.addWidget(self.btn_bulk)
        lay.addLayout(bulk)
        self.schedule_refresh = RefreshLater(self.refresh, self)  # the many change events of one macro: one refresh
        controller.document_changed.connect(self.schedule_refresh)
        controller.project_replaced.connect(self.schedule_refresh)
        controller.report_changed.connect(self.schedule_refresh)
        self.refresh()

    # -- the table ----------------------------------------------------------------
    def refresh(self) -> None:
        current = self.current_item()
        keep = current.point_id if current else None
        old_row = self.table.currentRow()
        self.items = automatic_points(self.controller.project, self.controller.report)
        t = self.table
        t.blockSignals(True)
        t.setRowCount(len(self.items))
        for r, it in enumerate(self.items):
            vals = (it.point_id, str(len(it.rays)), f"{it.min_correlation:.3f}",
                    "" if it.max_w is None else f"{it.max_w:.2f}")
            for c, v in enumerate(vals):
                t.setItem(r, c, QTableWidgetItem(v))
        t.blockSignals(False)
        self.count_label.setText(f"{len(self.items)} automatic point(s), most doubtful first")
        # the same point stays current; when it left the queue (accepted, rejected) the next one in its row
        row = next((r for r, it in enumerate(self.items) if it.point_id == keep),
                   min(max(old_row, 0), len(self.items) - 1))
        if row >= 0:
            t.setCurrentCell(row, 0)
        self._show_chips(row)

    def current_item(self) -> Optional[QueueItem]:
        r = self.table.currentRow()
        return self.items[r] if 0 <= r < len(self.items) else None

    def chip_labels(self) -> list[QLabel]:
        return [self.chips_row.itemAt(i).widget() for i in range(self.chips_row.count())
                if isinstance(self.chips_row.itemAt(i).widget(), QLabel)]

    def _show_chips(self, row: int) -> None:
        while self.chips_row.count():
            w = self.chips_row.takeAt(0).widget()
            if w is not None:
                w.deleteLater()
        if not 0 <= row < len(self.items):
            return
        it = self.items[row]
        for pid, x, y, corr in it.rays:
            try:
                photo = self.controller.project.photo(pid)
            except KeyError:
                continue
            chip = self.chip_source(photo, x, y, CHIP_HALF_PX)
            label = QLabel()
            label.setPixmap(chip_pixmap(chip, x, y, CHIP_HALF_PX, CHIP_ZOOM))
            label.setToolTip(f"{it.point_id} on {pid}: ({x:.2f}, {y:.2f}) px, correlation "
                             f"{'-' if corr is None else f'{corr:.3f}'}")
            self.chips_row.addWidget(label)

    # -- decisions --------------------------------------------------------------------
    def accept_current(self) -> bool:
        it = self.current_item()
        cmd = accept_command(self.controller.project, it.point_id) if it else None
        return self.controller.push(cmd) if cmd else False

    def reject_current(self) -> bool:
        it = self.current_item()
        cmd = reject_command(self.controller.project, [it.point_id], f"reject automatic point {it.point_id}") \
            if it else None
        return self.controller.push(cmd) if cmd else False

    def remeasure_current(self) -> bool:
        it = self.current_item()
        if it is None:
            return False
        c = self.controller
        c.set_current_photo(it.rays[0][0])
        c.set_mode("measure")
        c.set_current_point(it.point_id)
        return True

    def reject_below(self, threshold: float) -> int:
        ids = [it.point_id for it in self.items if it.min_correlation < threshold]
        cmd = reject_command(self.controller.project, ids,
                             f"reject {len(ids)} automatic point(s) below correlation {threshold:.2f}")
        if cmd is None:
            return 0
        return len(ids) if self.controller.push(cmd) else 0

    def _on_key(self, key) -> bool:
        if key == Qt.Key.Key_A:
            self.accept_current()
        elif key in (Qt.Key.Key_R, Qt.Key.Key_Delete):
            self.reject_current()
        elif key == Qt.Key.Key_M:
            self.remeasure_current()
        else:
            return False
        return True
