"""The point table of the current photo: typed or pasted coordinates, validated cell by cell.

Columns: point, x, y, unit, sigma (um, blank = the project's), kind, active. The kind of
a point's measurement is its ground point's role (what the solve uses; edited in the
ground-points table), whatever the measurement was stored with. An edit
is checked (``app.numeric_entry``) and becomes a command through the controller; a
refused value leaves the cell as it was and says why under the table. Rows
``point x y [sigma_um] [kind]`` pasted (Ctrl+V) or typed in the entry line are added
-- or re-measured when the point is already on the photo -- as one undo step.
"""
from __future__ import annotations

from typing import Optional

from PySide6.QtCore import Qt
from PySide6.QtGui import QBrush, QColor, QGuiApplication, QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QAbstractItemView,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QTableView,
    QWidget,
)

from triplet_at.core.commands import AddMeasurement, Macro, MoveMeasurement, SetMeasurementActive
from triplet_at.core.formats.lines import measurement_kind
from triplet_at.core.model import Measurement

from triplet_at.app.gui.plain_text import plain
from triplet_at.app.view.numeric_entry import EntryError, parse_number, parse_point_id, parse_rows, parse_unit
from triplet_at.app.gui.widgets import reload_keeping_cell, CheckedTableModel, RefreshLater, compact_table, panel_layout, problem_label

COLUMNS = ["Point", "x", "y", "Unit", "σ (µm)", "Kind", "Active"]
def shown_kind(project, m: Measurement) -> str:
    """What a measurement is shown as: a fiducial, or its point's role as the solve reads it
    (control, check or tie; a renamed or re-imported point keeps no stale kind)."""
    return "fiducial" if m.kind == "fiducial" else measurement_kind(project.point_role(m.point_id))


KIND_COLOURS = {"control": "#c0392b", "check": "#2471a3", "tie": "#1e8449", "fiducial": "#7d3c98"}


def _sort_key(m: Measurement):
    pid = m.point_id
    return (m.kind != "fiducial", not pid.isdigit(), int(pid) if pid.isdigit() else 0, pid)


class PointTableModel(CheckedTableModel):
    """Rows: the measurements of one photo, fiducials first, then points by id."""

    columns = COLUMNS

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.photo_id = ""
        self.rows: list[tuple[str, bool]] = []  # (point id, fiducial)

    def set_photo(self, photo_id: str) -> None:
        self.photo_id = photo_id
        self.reload()

    def reload(self) -> None:
        self.beginResetModel()
        photo = self._photo()
        ms = sorted(photo.measurements, key=_sort_key) if photo else []
        self.rows = [(m.point_id, m.kind == "fiducial") for m in ms]
        self.endResetModel()

    def _photo(self):
        try:
            return self.controller.project.photo(self.photo_id)
        except KeyError:
            return None

    def measurement(self, row: int) -> Optional[Measurement]:
        photo = self._photo()
        if photo is None or not (0 <= row < len(self.rows)):
            return None
        pid, fid = self.rows[row]
        return photo.find(pid, "fiducial" if fid else "tie")

    def row_of(self, point_id: str) -> int:
        for i, (pid, fid) in enumerate(self.rows):
            if pid == point_id and not fid:
                return i
        return -1

    # -- Qt model
    def row_count(self) -> int:
        return len(self.rows)

    def row_name(self, row: int):
        return None if self.measurement(row) is None else self.rows[row][0]

    def flags(self, index):
        f = Qt.ItemFlag.ItemIsEnabled | Qt.ItemFlag.ItemIsSelectable
        if index.column() == 6:
            return f | Qt.ItemFlag.ItemIsUserCheckable
        if index.column() == 5:  # the ground point's role: edited in the ground-points table
            return f
        return f | Qt.ItemFlag.ItemIsEditable

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        m = self.measurement(index.row())
        if m is None:
            return None
        col = index.column()
        if role in (Qt.ItemDataRole.DisplayRole, Qt.ItemDataRole.EditRole):
            if col == 0:
                return m.point_id
            if col in (1, 2):
                v = m.x if col == 1 else m.y
                return f"{v:.3f}" if m.unit == "px" else f"{v:.4f}"
            if col == 3:
                return m.unit
            if col == 4:
                return "" if m.sigma_um is None else f"{m.sigma_um:g}"
            if col == 5:
                return shown_kind(self.controller.project, m)
            return None
        if role == Qt.ItemDataRole.CheckStateRole and col == 6:
            return Qt.CheckState.Checked if m.active else Qt.CheckState.Unchecked
        if role == Qt.ItemDataRole.ForegroundRole:
            if not m.active:
                return QBrush(QColor("#909090"))
            if col in (0, 5):
                return QBrush(QColor(KIND_COLOURS.get(shown_kind(self.controller.project, m), "#000000")))
        if role == Qt.ItemDataRole.TextAlignmentRole and col in (1, 2, 4):
            return int(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        return None

    def edit(self, index, value, role) -> bool:
        m = self.measurement(index.row())
        c = self.controller
        pid, fid = self.rows[index.row()]
        col = index.column()
        if col == 6 and role == Qt.ItemDataRole.CheckStateRole:
            active = Qt.CheckState(value) == Qt.CheckState.Checked if not isinstance(value, bool) else value
            if fid:
                return c.edit_measurement(self.photo_id, pid, True, active=active)
            return c.push(SetMeasurementActive([(self.photo_id, pid)], active))
        if role != Qt.ItemDataRole.EditRole:
            return False
        text = str(value)
        if col == 0:
            new = parse_point_id(text)
            if new == pid:
                return False
            if fid:
                raise EntryError("point: a fiducial keeps the camera's fiducial id")
            return c.rename(self.photo_id, pid, new)
        if col in (1, 2):
            v = parse_number(text, COLUMNS[col])
            x, y = (v, m.y) if col == 1 else (m.x, v)
            return c.push(MoveMeasurement(self.photo_id, pid, x, y, fiducial=fid))
        if col == 3:
            unit = parse_unit(text)
            return unit != m.unit and c.edit_measurement(self.photo_id, pid, fid, unit=unit)
        if col == 4:
            sigma = parse_number(text, "sigma (um)", allow_empty=True, positive=True)
            return sigma != m.sigma_um and c.edit_measurement(self.photo_id, pid, fid, sigma_um=sigma)
        return False


class PointTablePanel(QWidget):
    """The table, an entry line (point x y) and the paste action."""

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.model = PointTableModel(controller, self)
        self.view = QTableView(self)
        self.view.setModel(self.model)
        self.view.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.view.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        compact_table(self.view, QHeaderView.ResizeMode.ResizeToContents)
        self.view.horizontalHeader().setStretchLastSection(False)  # "Active" stays narrow
        self.view.setEditTriggers(QAbstractItemView.EditTrigger.DoubleClicked
                                  | QAbstractItemView.EditTrigger.EditKeyPressed
                                  | QAbstractItemView.EditTrigger.AnyKeyPressed)
        self.title = plain(QLabel())
        self.entry_point = QLineEdit(placeholderText="point")
        self.entry_x = QLineEdit(placeholderText="x (px)")
        self.entry_y = QLineEdit(placeholderText="y (px)")
        self.add_button = QPushButton("Add")
        self.add_button.setToolTip("Add (or re-measure) the point at x, y on this photo (Enter)")
        self.paste_button = QPushButton("Paste rows")
        self.paste_button.setToolTip("Add rows 'point x y [sigma_um] [kind]' from the clipboard (Ctrl+V on the table)")
        self.status = problem_label()
        entry = QHBoxLayout()
        for w in (self.entry_point, self.entry_x, self.entry_y, self.add_button, self.paste_button):
            entry.addWidget(w)
        lay = panel_layout(self)
        lay.addWidget(self.title)
        lay.addWidget(self.view, 1)
        lay.addLayout(entry)
        lay.addWidget(self.status)
        for w in (self.entry_point, self.entry_x, self.entry_y):
            w.returnPressed.connect(self.add_typed)
        self.add_button.clicked.connect(self.add_typed)
        self.paste_button.clicked.connect(lambda: self.add_text(QGuiApplication.clipboard().text()))
        paste = QShortcut(QKeySequence.StandardKey.Paste, self.view)
        paste.setContext(Qt.ShortcutContext.WidgetShortcut)
        paste.activated.connect(lambda: self.add_text(QGuiApplication.clipboard().text()))
        self.model.problem.connect(self.show_problem)
        self.view.selectionModel().selectionChanged.connect(self._on_selection)
        self._syncing = False
        self._reload_later = RefreshLater(self._reload, self)
        controller.document_changed.connect(self._reload_later)
        controller.project_replaced.connect(self._on_photo)
        controller.current_photo_changed.connect(lambda _p: self._on_photo())
        controller.current_point_changed.connect(self._select_point)
        self._on_photo()

    def show_problem(self, text: str) -> None:
        self.status.setText(text)

    def _reload(self) -> None:
        def reload_and_select():
            self._syncing = True
            self.model.reload()
            self._syncing = False
            self._select_point(self.controller.current_point_id)

        reload_keeping_cell(self.view, reload_and_select,  # the current cell stays after a commit
                            lambda r: self.model.rows[r] if 0 <= r < len(self.model.rows) else None,
                            lambda k: self.model.rows.index(k) if k in self.model.rows else -1)
        self._update_title()

    def _on_photo(self) -> None:
        self.model.set_photo(self.controller.current_photo_id)
        self.status.clear()
        self._update_title()
        self._select_point(self.controller.current_point_id)

    def _update_title(self) -> None:
        photo = self.controller.current_photo()
        if photo is None:
            self.title.setText("no photo")
        else:
            self.title.setText(f"Photo {photo.id}: {len(photo.points())} points, {len(photo.fiducials())} fiducials")

    def _select_point(self, point_id: str) -> None:
        row = self.model.row_of(point_id) if point_id else -1
        self._syncing = True
        if row >= 0:
            from PySide6.QtCore import QItemSelectionModel

            col = max(0, self.view.currentIndex().column())  # the row changes, the column stays (Tab, arrows)
            flags = (QItemSelectionModel.SelectionFlag.ClearAndSelect | QItemSelectionModel.SelectionFlag.Rows)
            self.view.selectionModel().setCurrentIndex(self.model.index(row, col), flags)
            self.view.scrollTo(self.model.index(row, col))
        else:
            self.view.clearSelection()
        self._syncing = False

    def _on_selection(self, *_):
        if self._syncing:
            return
        rows = self.view.selectionModel().selectedRows()
        if rows:
            pid, fid = self.model.rows[rows[0].row()]
            if not fid:
                self.controller.set_current_point(pid)

    def add_typed(self) -> bool:
        text = f"{self.entry_point.text()}\t{self.entry_x.text()}\t{self.entry_y.text()}"
        ok = self.add_text(text)
        if ok:
            self.entry_point.clear()
            self.entry_x.clear()
            self.entry_y.clear()
            self.entry_point.setFocus()
        return ok

    def add_text(self, text: str) -> bool:
        """Add or re-measure the rows of ``text`` on the current photo, all as one undo step."""
        c = self.controller
        photo = c.current_photo()
        if photo is None:
            self.show_problem("no current photo")
            return False
        rows, problems = parse_rows(text)
        if not rows and not problems:
            problems = ["nothing to add: rows 'point x y [sigma_um] [kind]' expected"]
        if problems:
            self.show_problem("Not added — " + "; ".join(problems[:8]) + (" …" if len(problems) > 8 else ""))
            return False
        commands = []
        for r in rows:
            existing = photo.find(r.point_id, "tie")
            if existing is not None:
                commands.append(MoveMeasurement(photo.id, r.point_id, r.x, r.y))
                continue
            role = c.project.point_role(r.point_id)
            kind = r.kind or ("check" if role == "check" else "tie" if role == "tie" else "control")
            commands.append(AddMeasurement(photo.id, Measurement(r.point_id, r.x, r.y, "px", r.sigma_um, True, kind)))
        ok = c.push(Macro(commands, label=f"enter {len(commands)} point(s) on {photo.id}")
                    if len(commands) > 1 else commands[0])
        if ok:
            self.status.clear()
        return ok
