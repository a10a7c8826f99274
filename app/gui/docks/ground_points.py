"""Ground points: control, check and tie points with their coordinates and sigmas.

Columns: id, role, X, Y, Z (m, the project's control CRS) and sigma X, Y, Z (m;
blank = not controlled, 0 = fixed), the number of photos measuring the point, and for control
the last solve's test of each coordinate (w or tau per axis, "rejected" where data snooping removed it).
Every cell is validated on its own and becomes a ``SetGroundPoint`` (or, for the id,
a ``RenamePoint`` of the point everywhere) through the controller. As in a spreadsheet, typing
overwrites the current cell, Tab / Enter move on and the current cell stays after a commit;
Ctrl+V pastes rows ``id X Y Z [sX sY sZ] [role]`` as one undo step.
"""
from __future__ import annotations

from dataclasses import replace

from PySide6.QtCore import Qt
from PySide6.QtGui import QBrush, QColor, QGuiApplication, QKeySequence, QShortcut
from PySide6.QtWidgets import QAbstractItemView, QHeaderView, QPushButton, QTableView, QWidget

from triplet_at.core.commands import SetGroundPoint
from triplet_at.core.model import GroundPoint

from triplet_at.app.view.numeric_entry import EntryError, parse_number, parse_point_id, parse_role, split_cells
from triplet_at.app.gui.widgets import (CheckedTableModel, RefreshLater, button_row, compact_table, panel_layout, problem_label,
                       reload_keeping_cell)

COLUMNS = ["Id", "Role", "X (m)", "Y (m)", "Z (m)", "σX", "σY", "σZ", "Photos", "Control test"]
ROLE_COLOURS = {"control": "#c0392b", "horizontal": "#ca6f1e", "vertical": "#b9770e", "check": "#2471a3", "tie": "#1e8449"}


def _key(pid: str):
    return (not pid.isdigit(), int(pid) if pid.isdigit() else 0, pid)


def control_test_texts(controller) -> dict[str, str]:
    """Per control point, its coordinates' test in the last solve: "w X 0.52 Y -1.20 Z 4556.0 rejected Z"
    (tau instead of w when the solve used Pope's test); from the session's report, else the stored one."""
    report = getattr(controller, "report", None)
    items, test = [], "w"
    if report is not None and getattr(report, "control_tests", None):
        items = [(c.point_id, c.axis, c.w, c.flagged) for c in report.control_tests]
        test = (report.snooping or {}).get("test", "w")
    else:
        from triplet_at.core.report import stored_solution

        method, _, _ = stored_solution(controller.project.results)
        summary = controller.project.results.get(method, {}) if method else {}
        for c in summary.get("control_tests") or []:
            if isinstance(c, dict) and {"point", "axis"} <= set(c):
                items.append((str(c["point"]), str(c["axis"]), c.get("w"), bool(c.get("flagged"))))
        test = (summary.get("snooping") or {}).get("test", "w")
    by_point: dict[str, list] = {}
    for q, axis, w, flagged in items:
        by_point.setdefault(q, []).append((axis, w, flagged))
    out = {}
    for q, rows in by_point.items():
        rows.sort()
        parts = [f"{a} {w:.2f}" if isinstance(w, (int, float)) and w == w else f"{a} -" for a, w, _ in rows]
        bad = [a for a, _, f in rows if f]
        out[q] = f"{test} " + " ".join(parts) + (f"  rejected {' '.join(bad)}" if bad else "")
    return out


class GroundPointModel(CheckedTableModel):
    columns = COLUMNS

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.ids: list[str] = []
        self.rays: dict[str, int] = {}
        self.tests: dict[str, str] = {}  # point -> the control test of the last solve, as text

    def reload(self) -> None:
        self.beginResetModel()
        project = self.controller.project
        self.ids = sorted(project.points, key=_key)
        self.rays = {}
        for _, m in project.iter_measurements():
            self.rays[m.point_id] = self.rays.get(m.point_id, 0) + 1
        self.tests = control_test_texts(self.controller)
        self.endResetModel()

    def row_count(self) -> int:
        return len(self.ids)

    def row_name(self, row: int):
        return self.ids[row] if 0 <= row < len(self.ids) else None

    def flags(self, index):
        f = Qt.ItemFlag.ItemIsEnabled | Qt.ItemFlag.ItemIsSelectable
        return f if index.column() >= 8 else f | Qt.ItemFlag.ItemIsEditable

    def point(self, row: int) -> GroundPoint:
        return self.controller.project.points[self.ids[row]]

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        if not (0 <= index.row() < len(self.ids)):
            return None
        g = self.point(index.row())
        col = index.column()
        if role in (Qt.ItemDataRole.DisplayRole, Qt.ItemDataRole.EditRole):
            if col == 0:
                return g.id
            if col == 1:
                return g.role
            if col in (2, 3, 4):
                v = (g.X, g.Y, g.Z)[col - 2]
                return "" if v is None else f"{v:.3f}"
            if col in (5, 6, 7):
                s = g.sigma_m[col - 5]
                return "" if s is None else f"{s:g}"
            if col == 8:
                return str(self.rays.get(g.id, 0))
            if col == 9:
                return self.tests.get(g.id, "")
        if role == Qt.ItemDataRole.ForegroundRole and col in (0, 1):
            return QBrush(QColor(ROLE_COLOURS.get(g.role, "#000000")))
        if role == Qt.ItemDataRole.TextAlignmentRole and col >= 2:
            return int(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        return None

    def edit(self, index, value, role) -> bool:
        if role != Qt.ItemDataRole.EditRole:
            return False
        g = self.point(index.row())
        col = index.column()
        text = str(value)
        c = self.controller
        if col == 0:
            new = parse_point_id(text, "id")
            if new == g.id:
                return False
            if new in c.project.points:
                raise EntryError(f"id: {new} is already a ground point")
            return c.rename(None, g.id, new)
        if col == 1:
            new_g = replace(g, role=parse_role(text))
        elif col in (2, 3, 4):
            v = parse_number(text, COLUMNS[col], allow_empty=True)
            new_g = replace(g, **{"XYZ"[col - 2]: v})
        elif col in (5, 6, 7):
            s = parse_number(text, COLUMNS[col] + " (m)", allow_empty=True)
            if s is not None and s < 0:
                raise EntryError(f"{COLUMNS[col]}: a sigma cannot be negative")
            sig = list(g.sigma_m)
            sig[col - 5] = s
            new_g = replace(g, sigma_m=tuple(sig))
        else:
            return False
        if new_g == g:
            return False
        return c.push(SetGroundPoint(g.id, new_g))


class GroundPointsPanel(QWidget):
    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.model = GroundPointModel(controller, self)
        self.view = QTableView(self)
        self.view.setModel(self.model)
        self.view.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        compact_table(self.view, QHeaderView.ResizeMode.ResizeToContents)
        self.add_button = QPushButton("Add point")
        self.delete_button = QPushButton("Delete")
        self.status = problem_label()
        lay = panel_layout(self)
        lay.addWidget(self.view, 1)
        lay.addLayout(button_row(self.add_button, self.delete_button))
        lay.addWidget(self.status)
        self.add_button.clicked.connect(self.add_point)
        self.delete_button.clicked.connect(self.delete_selected)
        self.model.problem.connect(self.status.setText)
        self.view.selectionModel().selectionChanged.connect(self._on_selection)
        self.view.setEditTriggers(QAbstractItemView.EditTrigger.DoubleClicked
                                  | QAbstractItemView.EditTrigger.EditKeyPressed
                                  | QAbstractItemView.EditTrigger.AnyKeyPressed)  # type to overwrite, as a spreadsheet
        paste = QShortcut(QKeySequence.StandardKey.Paste, self.view)
        paste.setContext(Qt.ShortcutContext.WidgetShortcut)
        paste.activated.connect(lambda: self.paste_rows(QGuiApplication.clipboard().text()))
        self._reload_later = RefreshLater(self._reload, self)
        controller.document_changed.connect(self._reload_later)
        controller.project_replaced.connect(self.model.reload)
        controller.report_changed.connect(self._reload_later)
        self.model.reload()

    def _reload(self) -> None:
        reload_keeping_cell(self.view, self.model.reload,
                            lambda r: self.model.ids[r] if 0 <= r < len(self.model.ids) else None,
                            lambda k: self.model.ids.index(k) if k in self.model.ids else -1)

    def paste_rows(self, text: str) -> bool:
        """Rows 'id X Y Z [sX sY sZ] [role]' (m; tab, semicolon, blank or comma separated) as one undo
        step; a bad cell refuses the whole block and says where."""
        from triplet_at.core.commands import Macro

        commands, problems = [], []
        for lineno, line in enumerate(text.splitlines(), 1):
            cells = split_cells(line)
            if not cells or line.lstrip().startswith("#"):
                continue
            try:
                pid = parse_point_id(cells[0], f"line {lineno}, id")
                nums = []
                role = None
                for k, cell in enumerate(cells[1:7], 2):
                    if not nums and k == 2 and not _is_number(cell) and lineno == 1:
                        raise _Header()
                    if _is_number(cell) or not cell:
                        nums.append(parse_number(cell, f"line {lineno}, column {k}", allow_empty=True))
                    else:
                        role = parse_role(cell)
                        break
                if len(cells) > 7 and role is None:
                    role = parse_role(cells[7])
                if len(nums) < 3:
                    raise EntryError(f"line {lineno}: X, Y and Z are needed ({len(nums)} numbers)")
                sig = tuple(nums[3:6]) + (None,) * (3 - len(nums[3:6]))
                if any(v is not None and v < 0 for v in sig):
                    raise EntryError(f"line {lineno}: a sigma cannot be negative")
                old = self.controller.project.points.get(pid)
                sig = sig if any(v is not None for v in sig) else (old.sigma_m if old else (0.0, 0.0, 0.0))
                role = role or (old.role if old else "control")
                commands.append(SetGroundPoint(pid, GroundPoint(pid, nums[0], nums[1], nums[2], sig, role)))
            except _Header:
                continue
            except EntryError as exc:
                problems.append(str(exc))
        if problems:
            self.status.setText("; ".join(problems[:4]) + (f" (and {len(problems) - 4} more)" if len(problems) > 4 else ""))
            return False
        if not commands:
            self.status.setText("nothing to paste: rows 'id X Y Z [sX sY sZ] [role]'")
            return False
        self.status.clear()
        return self.controller.push(commands[0] if len(commands) == 1 else
                                    Macro(commands, label=f"paste {len(commands)} ground points"))

    def _on_selection(self, *_):
        rows = self.view.selectionModel().selectedRows()
        if rows:
            self.controller.set_current_point(self.model.ids[rows[0].row()])

    def add_point(self) -> bool:
        c = self.controller
        pid = c.current_point_id if c.current_point_id and c.current_point_id not in c.project.points else c.next_free_point_id()
        return c.push(SetGroundPoint(pid, GroundPoint(id=pid, role="control")))

    def delete_selected(self) -> bool:
        rows = self.view.selectionModel().selectedRows()
        if not rows:
            return False
        pid = self.model.ids[rows[0].row()]
        return self.controller.push(SetGroundPoint(pid, None))


class _Header(Exception):
    """A first line of column titles (skipped)."""


def _is_number(cell: str) -> bool:
    try:
        parse_number(cell, "")
        return True
    except EntryError:
        return False
