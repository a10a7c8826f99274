"""Small pieces shared by the docks and panels: the compact table look, the panel margins,
the red problem line, a button row, deferred refresh, and a table model whose cells are
validated one by one.

They hold no photogrammetry; they exist so that every panel looks and behaves alike
(2 px margins, 20 px table rows, one redraw per edit, refused entries said under the table).
"""
from __future__ import annotations

from typing import Callable, Sequence

from PySide6.QtCore import QAbstractTableModel, QModelIndex, QObject, Qt, QTimer, Signal
from PySide6.QtWidgets import (QDialog, QDialogButtonBox, QHBoxLayout, QHeaderView, QLabel, QScrollArea, QVBoxLayout,
                               QWidget)

from triplet_at.app.view.numeric_entry import EntryError

PROBLEM_COLOUR = "#c0392b"


def strip_number(index: int) -> int:
    """The number an operator reads for the project file's 0-based strip index (or a photo's
    position in its strip): counted from 1, the same in every window."""
    return int(index) + 1


def strip_label(index: int) -> str:
    """'Strip 1' for the file's strip index 0."""
    return f"Strip {strip_number(index)}"


def compact_table(view, resize_mode: QHeaderView.ResizeMode) -> None:
    """No row numbers, 20 px rows, the columns sized by ``resize_mode`` (a QTableView or QTableWidget)."""
    view.verticalHeader().setVisible(False)
    view.verticalHeader().setDefaultSectionSize(20)
    view.horizontalHeader().setSectionResizeMode(resize_mode)


def panel_layout(panel: QWidget) -> QVBoxLayout:
    """The vertical layout of a dock panel, with the 2 px margins every panel uses."""
    lay = QVBoxLayout(panel)
    lay.setContentsMargins(2, 2, 2, 2)
    return lay


def window_label(photo_ids, short: bool = False) -> str:
    """A window's photos for an operator: '1-02, 1-03, 1-04' ('1-02 … 1-04' when ``short``); photo ids
    often hold hyphens, so a hyphen cannot join them."""
    ids = [str(p) for p in photo_ids]
    if short and len(ids) > 2:
        return f"{ids[0]} … {ids[-1]}"
    return ", ".join(ids)


def scrolled(widget: QWidget) -> QScrollArea:
    """A tall panel in a scroll area, so that a dock does not raise the window's minimum size."""
    area = QScrollArea()
    area.setWidget(widget)
    area.setWidgetResizable(True)
    area.setFrameShape(QScrollArea.Shape.NoFrame)
    area.setMinimumSize(120, 80)
    return area


def problem_label() -> QLabel:
    """The red, wrapped line under a table or form that says why an entry was refused."""
    label = QLabel()
    label.setTextFormat(Qt.TextFormat.PlainText)  # the reason quotes ids: data, not markup
    label.setStyleSheet(f"color: {PROBLEM_COLOUR};")
    label.setWordWrap(True)
    return label


def button_row(*buttons: QWidget) -> QHBoxLayout:
    """The buttons side by side, packed to the left."""
    row = QHBoxLayout()
    for b in buttons:
        row.addWidget(b)
    row.addStretch(1)
    return row


def ok_cancel_layout(dialog: QDialog, body: QWidget, on_ok: Callable[[], object]) -> QDialogButtonBox:
    """The layout of an editing dialog: ``body`` above OK/Cancel; OK calls ``on_ok`` (which accepts or
    says what is wrong), Cancel rejects."""
    buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel)
    buttons.accepted.connect(on_ok)
    buttons.rejected.connect(dialog.reject)
    lay = QVBoxLayout(dialog)
    lay.addWidget(body, 1)
    lay.addWidget(buttons)
    return buttons


class RefreshLater(QObject):
    """Call ``callback`` once on the next turn of the event loop, however often it is asked
    before then: the many change events of one edit (a drag, an import) make one redraw.

    A child of the panel it refreshes, so a request pending when the panel goes away is dropped.
    """

    def __init__(self, callback: Callable[[], None], parent: QObject):
        super().__init__(parent)
        self._callback = callback
        self.pending = False

    def __call__(self, *_signal_args) -> None:
        if not self.pending:
            self.pending = True
            QTimer.singleShot(0, self._run)

    def _run(self) -> None:
        self.pending = False
        self._callback()


class CheckedTableModel(QAbstractTableModel):
    """A flat table with fixed column titles whose cells are edited one at a time and checked
    (``app.numeric_entry``): an entry refused with an ``EntryError`` leaves the cell as it was and
    is reported by ``problem`` as "<row name>: <why>".

    Subclasses set ``columns`` and implement ``row_count``, ``row_name`` (None for a row that is
    not there) and ``edit`` (True when the document changed).
    """

    problem = Signal(str)
    columns: Sequence[str] = ()

    def row_count(self) -> int:  # pragma: no cover - interface
        raise NotImplementedError

    def row_name(self, row: int):  # pragma: no cover - interface
        raise NotImplementedError

    def edit(self, index, value, role) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def rowCount(self, parent=QModelIndex()):  # noqa: N802
        return 0 if parent.isValid() else self.row_count()

    def columnCount(self, parent=QModelIndex()):  # noqa: N802
        return 0 if parent.isValid() else len(self.columns)

    def headerData(self, section, orientation, role=Qt.ItemDataRole.DisplayRole):  # noqa: N802
        if role == Qt.ItemDataRole.DisplayRole and orientation == Qt.Orientation.Horizontal:
            return self.columns[section]
        return None

    def setData(self, index, value, role=Qt.ItemDataRole.EditRole):  # noqa: N802
        name = self.row_name(index.row())
        if name is None:
            return False
        try:
            return self.edit(index, value, role)
        except EntryError as exc:
            self.problem.emit(f"{name}: {exc}")
            return False


def reload_keeping_cell(view, reload: Callable[[], None], key_of_row: Callable[[int], object],
                        row_of_key: Callable[[object], int]) -> None:
    """Reload a table's model and put the current cell back where it was (the same row key and
    column), as a spreadsheet keeps the cursor after a commit (Tab / Enter move on from there)."""
    cur = view.currentIndex()
    key = key_of_row(cur.row()) if cur.isValid() else None
    col = cur.column() if cur.isValid() else 0
    reload()
    if key is None:
        return
    row = row_of_key(key)
    if row is None or row < 0:
        row = min(cur.row(), view.model().rowCount() - 1)
    if row >= 0:
        from PySide6.QtCore import QItemSelectionModel

        view.selectionModel().setCurrentIndex(view.model().index(row, col),
                                              QItemSelectionModel.SelectionFlag.NoUpdate)
