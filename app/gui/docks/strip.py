"""The strip panel: photos in flight order, per strip, with their state.

Columns: photo, fiducials measured (of the camera's), points measured, oriented
(by the last solve or an approximate EO), image found. Selecting a row makes that
photo current.
"""
from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtGui import QBrush, QColor
from PySide6.QtWidgets import QAbstractItemView, QTreeWidget, QTreeWidgetItem, QWidget

from triplet_at.core.report import stored_solution

from triplet_at.app.gui.plain_text import tip
from triplet_at.app.gui.widgets import RefreshLater, panel_layout, strip_label, strip_number

COLUMNS = ["Photo", "Fiducials", "Points", "Oriented", "Image"]


class StripPanel(QWidget):
    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.tree = QTreeWidget(self)
        self.tree.setColumnCount(len(COLUMNS))
        self.tree.setHeaderLabels(COLUMNS)
        self.tree.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.tree.setRootIsDecorated(True)
        self.tree.setUniformRowHeights(True)
        self.tree.itemSelectionChanged.connect(self._on_selection)
        panel_layout(self).addWidget(self.tree)
        self._items: dict[str, QTreeWidgetItem] = {}
        self._updating = False
        self._rebuild_later = RefreshLater(self.rebuild, self)
        controller.project_replaced.connect(self.rebuild)
        controller.document_changed.connect(self._rebuild_later)
        controller.report_changed.connect(self._rebuild_later)
        controller.current_photo_changed.connect(self._select_current)
        self.rebuild()

    def rebuild(self) -> None:
        c = self.controller
        self._updating = True
        self.tree.clear()
        self._items.clear()
        oriented = set((getattr(c.report, "photos", None) or {}).keys())
        stored = set(stored_solution(c.project.results)[1]) if c.report is None else set()
        missing = {pid for pid, _ in c.missing_images()}
        for strip in c.project.strips():
            top = QTreeWidgetItem([strip_label(strip[0].strip), "", str(sum(len(p.points()) for p in strip)), "", ""])
            top.setFlags(top.flags() & ~Qt.ItemFlag.ItemIsSelectable)
            self.tree.addTopLevelItem(top)
            for p in strip:
                cam = c.project.cameras.get(p.camera_id)
                n_fid = len(cam.fiducials_mm) if cam else 0
                done = len([m for m in p.fiducials() if cam and m.point_id in cam.fiducials_mm])
                fid_text = f"{done}/{n_fid}" + (" ✓" if n_fid and done >= n_fid else "") if n_fid else "—"
                if p.id in oriented:
                    ori = "solved"
                elif p.id in stored:
                    ori = "saved"  # the solve stored in the project file
                elif p.approx_eo is not None:
                    ori = "approx."
                else:
                    ori = ""
                img = "missing" if p.id in missing else ("" if p.image else "none")
                item = QTreeWidgetItem([p.id, fid_text, str(len(p.points())), ori, img or "ok"])
                item.setData(0, Qt.ItemDataRole.UserRole, p.id)
                item.setToolTip(0, tip(f"photo {p.id}, strip {strip_number(p.strip)}, photo {strip_number(p.position)} of the strip, image {p.image}"))
                if p.id in missing:
                    item.setForeground(4, QBrush(QColor("#c0392b")))
                top.addChild(item)
                self._items[p.id] = item
            top.setExpanded(True)
        for i in range(len(COLUMNS)):
            self.tree.resizeColumnToContents(i)
        self._updating = False
        self._select_current(c.current_photo_id)

    def _select_current(self, photo_id: str) -> None:
        item = self._items.get(photo_id)
        if item is None or item.isSelected():
            return
        self._updating = True
        self.tree.setCurrentItem(item)
        self._updating = False

    def _on_selection(self) -> None:
        if self._updating:
            return
        items = self.tree.selectedItems()
        if items:
            pid = items[0].data(0, Qt.ItemDataRole.UserRole)
            if pid:
                self.controller.set_current_photo(pid)
