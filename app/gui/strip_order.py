"""Strips and flight order: drag photos to reorder, start a new strip, reverse a strip.

``StripOrderEditor`` shows each strip as a branch with its photos in flight order.
Photos are dragged within and between strips; New strip starts an empty one (drop
photos on it, or select photos and press New strip to move them there); Reverse
turns the selected strip round (a strip flown the other way); Up / Down move the
selected photos by one. ``strips()`` is the order, which ``SetStripOrder`` makes the
document's: what the strip panel, Page Up/Down and the triplet view use.
"""
from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QAbstractItemView,
    QDialog,
    QLabel,
    QPushButton,
    QTreeWidget,
    QTreeWidgetItem,
    QVBoxLayout,
    QWidget,
)

from triplet_at.core.commands import SetStripOrder
from triplet_at.core.model import Project

from triplet_at.app.gui.widgets import button_row, ok_cancel_layout, problem_label, strip_label

ID_ROLE = Qt.ItemDataRole.UserRole


class _StripTree(QTreeWidget):
    """Internal moves only; a photo dropped onto a photo goes before it; strips stay top level."""

    def dropEvent(self, event):  # noqa: N802
        super().dropEvent(event)
        self.parent_editor.normalise()


class StripOrderEditor(QWidget):
    def __init__(self, project: Project, parent=None):
        super().__init__(parent)
        self.tree = _StripTree()
        self.tree.parent_editor = self
        self.tree.setObjectName("stripOrder")
        self.tree.setHeaderLabels(["Strip / photo", "Image"])
        self.tree.setSelectionMode(QAbstractItemView.SelectionMode.ExtendedSelection)
        self.tree.setDragDropMode(QAbstractItemView.DragDropMode.InternalMove)
        self.tree.setDefaultDropAction(Qt.DropAction.MoveAction)
        self.new_button = QPushButton("New strip")
        self.new_button.setToolTip("start a new strip (with the selected photos, if any)")
        self.reverse_button = QPushButton("Reverse strip")
        self.reverse_button.setToolTip("turn the selected strip (or the strip of the selected photo) round")
        self.up_button = QPushButton("Up")
        self.down_button = QPushButton("Down")
        self.new_button.clicked.connect(self.new_strip)
        self.reverse_button.clicked.connect(self.reverse_selected)
        self.up_button.clicked.connect(lambda: self.move_selected(-1))
        self.down_button.clicked.connect(lambda: self.move_selected(+1))
        self.problem = problem_label()
        hint = QLabel("Drag photos to change the flight order or to move them to another strip; "
                      "select photos and press New strip to start a strip with them.")
        hint.setWordWrap(True)
        lay = QVBoxLayout(self)
        lay.addWidget(hint)
        lay.addWidget(self.tree, 1)
        lay.addLayout(button_row(self.new_button, self.reverse_button, self.up_button, self.down_button))
        lay.addWidget(self.problem)
        self.load(project)

    def load(self, project: Project) -> None:
        self.tree.clear()
        for strip in project.strips():
            top = self._strip_item()
            for p in strip:
                top.addChild(self._photo_item(p.id, p.image or ""))
        if not project.photos:
            self._strip_item()
        self.normalise()

    def _strip_item(self) -> QTreeWidgetItem:
        top = QTreeWidgetItem(["Strip"])
        top.setFlags((top.flags() | Qt.ItemFlag.ItemIsDropEnabled) & ~Qt.ItemFlag.ItemIsDragEnabled)
        self.tree.addTopLevelItem(top)
        top.setExpanded(True)
        return top

    @staticmethod
    def _photo_item(pid: str, image: str) -> QTreeWidgetItem:
        item = QTreeWidgetItem([pid, image])
        item.setData(0, ID_ROLE, pid)
        item.setFlags((item.flags() | Qt.ItemFlag.ItemIsDragEnabled) & ~Qt.ItemFlag.ItemIsDropEnabled)
        return item

    def normalise(self) -> None:
        """Photos dropped at the top level go into the strip above them; strips are numbered."""
        t = self.tree
        i = 0
        while i < t.topLevelItemCount():
            item = t.topLevelItem(i)
            if item.data(0, ID_ROLE):  # a photo at the top level
                t.takeTopLevelItem(i)
                target = t.topLevelItem(i - 1) if i > 0 else None
                if target is None:
                    target = QTreeWidgetItem(["Strip"])
                    target.setFlags((target.flags() | Qt.ItemFlag.ItemIsDropEnabled)
                                    & ~Qt.ItemFlag.ItemIsDragEnabled)
                    t.insertTopLevelItem(0, target)
                    i = 1
                target.addChild(item)
                continue
            i += 1
        for k in range(t.topLevelItemCount()):
            top = t.topLevelItem(k)
            n = top.childCount()
            top.setText(0, f"{strip_label(k)}  ({n} photo{'' if n == 1 else 's'})")  # the index SetStripOrder gives it
            top.setExpanded(True)
        t.resizeColumnToContents(0)

    def strips(self) -> list[list[str]]:
        """Photo ids of each non-empty strip, in flight order."""
        out = []
        for k in range(self.tree.topLevelItemCount()):
            top = self.tree.topLevelItem(k)
            ids = [top.child(j).data(0, ID_ROLE) for j in range(top.childCount())]
            if ids:
                out.append(ids)
        return out

    def _selected_photos(self) -> list[QTreeWidgetItem]:
        return [i for i in self.tree.selectedItems() if i.data(0, ID_ROLE)]

    def new_strip(self) -> None:
        moving = self._selected_photos()
        top = self._strip_item()
        for item in moving:
            item.parent().removeChild(item)
            top.addChild(item)
        self.normalise()

    def _strip_of_selection(self):
        items = self.tree.selectedItems()
        if not items:
            return self.tree.topLevelItem(0) if self.tree.topLevelItemCount() == 1 else None
        return items[0] if not items[0].data(0, ID_ROLE) else items[0].parent()

    def reverse_selected(self) -> None:
        top = self._strip_of_selection()
        if top is None:
            self.problem.setText("select a strip (or a photo of it) to reverse")
            return
        kids = [top.takeChild(0) for _ in range(top.childCount())]
        for item in reversed(kids):
            top.addChild(item)
        self.problem.clear()
        self.normalise()

    def reverse_strip(self, index: int) -> None:
        self.tree.clearSelection()
        self.tree.topLevelItem(index).setSelected(True)
        self.reverse_selected()

    def move_selected(self, delta: int) -> None:
        for item in (self._selected_photos() if delta < 0 else reversed(self._selected_photos())):
            parent = item.parent()
            i = parent.indexOfChild(item)
            j = i + delta
            if 0 <= j < parent.childCount():
                parent.takeChild(i)
                parent.insertChild(j, item)
                item.setSelected(True)
        self.normalise()

    def move_photo(self, photo_id: str, strip: int, position: int) -> None:
        """Put a photo at ``position`` of strip ``strip`` (0-based; a new strip if past the last)."""
        for k in range(self.tree.topLevelItemCount()):
            top = self.tree.topLevelItem(k)
            for j in range(top.childCount()):
                if top.child(j).data(0, ID_ROLE) == photo_id:
                    item = top.takeChild(j)
                    break
            else:
                continue
            break
        else:
            raise KeyError(photo_id)
        while self.tree.topLevelItemCount() <= strip:
            self._strip_item()
        target = self.tree.topLevelItem(strip)
        target.insertChild(min(position, target.childCount()), item)
        self.normalise()

    def command(self, project: Project):
        """The ``SetStripOrder`` of the edit, or None when the order is unchanged."""
        new = self.strips()
        if new == [[p.id for p in s] for s in project.strips()]:
            return None
        return SetStripOrder(new)


class StripOrderDialog(QDialog):
    """Project -> Strips and order…; OK applies the order as one undo step."""

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Strips and flight order")
        self.controller = controller
        self.editor = StripOrderEditor(controller.project)
        ok_cancel_layout(self, self.editor, self._ok)
        self.resize(520, 560)

    def _ok(self) -> None:
        cmd = self.editor.command(self.controller.project)
        if cmd is None or self.controller.push(cmd):
            self.accept()
        else:
            self.editor.problem.setText(self.controller.last_refusal)
