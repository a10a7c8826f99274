"""Residual tables of the last solve: per image coordinate pair, per point, per photo, per window, and
the bundle's GNSS/INS observations of the orientation (``report.orientation_tests``) with their tests.

Qt model/view: one :class:`RowTableModel` per table over the rows of ``core.diagnostics``
(so the tables, plots and HTML report agree), a :class:`FlaggedFilterProxy` for sorting
(numerically) and the "only flagged" / text filters. Flagged rows are highlighted:
rejected by data snooping red, |w| above the critical value orange, switched off grey.

A click on a row makes its photo and point current (the measurement view centres on it);
Space or R, or the context menu, switches the selected observations off or on through
``core.commands.SetMeasurementActive`` pushed on the controller (one undo step). The
re-solve that follows is ``app.analysis.AutoResolver``'s job.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Callable, Optional

from PySide6.QtCore import QAbstractTableModel, QModelIndex, QSortFilterProxyModel, Qt, Signal
from PySide6.QtGui import QAction, QBrush, QColor, QKeySequence
from PySide6.QtWidgets import (
    QAbstractItemView,
    QCheckBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QMenu,
    QPushButton,
    QTableView,
    QTabWidget,
    QWidget,
)

from triplet_at.core.model import ChangeKind
from triplet_at.core import diagnostics as dg
from triplet_at.core.commands import SetMeasurementActive
from triplet_at.core.report import FLAG_INACTIVE, FLAG_LEFT_OUT, NOT_USED

from triplet_at.app.gui.plain_text import plain
from triplet_at.app.gui.widgets import RefreshLater, compact_table, panel_layout, strip_number, window_label

log = logging.getLogger(__name__)

SORT_ROLE = Qt.ItemDataRole.UserRole + 1  # the raw value (numbers sort as numbers; nan last)
CLASS_ROLE = Qt.ItemDataRole.UserRole + 2  # "blunder" | "warn" | "inactive" | ""
KEY_ROLE = Qt.ItemDataRole.UserRole + 3  # (photo id, point id) of the row; either may be ""
ROW_COLOURS = {"blunder": QColor(250, 200, 195), "warn": QColor(253, 226, 180), "inactive": QColor(225, 225, 225)}
INACTIVE_TEXT = QColor(120, 120, 120)
SEVERITY = {"blunder": 3.0, "warn": 2.0, "inactive": 1.0, "": 0.0}  # the order of the "flag" column


@dataclass
class Column:
    title: str
    value: Callable[[Any], Any]  # row -> raw value
    digits: Optional[int] = None  # None: text
    tip: str = ""


def _fmt(v, digits):
    if digits is None:
        return "" if v is None else str(v)
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}f}"


class RowTableModel(QAbstractTableModel):
    """A read-only table of row objects described by :class:`Column`s."""

    columns: list[Column] = []

    def __init__(self, parent=None):
        super().__init__(parent)
        self.rows: list = []
        self.critical = 3.29

    # subclasses: fill ``rows`` from the project and report
    def build(self, project, report) -> list:  # pragma: no cover - interface
        raise NotImplementedError

    def row_class(self, row) -> str:
        return ""

    def row_key(self, row) -> tuple[str, str]:
        return ("", "")

    def column_index(self, title: str) -> int:
        return [c.title for c in self.columns].index(title)

    def abs_w(self, row) -> float:
        """The row's largest |w|: the "flag" column sorts by severity, then by it."""
        return float("nan")

    def refresh(self, project, report) -> None:
        self.beginResetModel()
        if report is None:
            self.rows = []
        else:
            self.critical = dg.report_critical_value(project, report)
            self.rows = self.build(project, report)
        self.endResetModel()

    def rowCount(self, parent=QModelIndex()):  # noqa: N802
        return 0 if parent.isValid() else len(self.rows)

    def columnCount(self, parent=QModelIndex()):  # noqa: N802
        return 0 if parent.isValid() else len(self.columns)

    def headerData(self, section, orientation, role=Qt.ItemDataRole.DisplayRole):  # noqa: N802
        if orientation == Qt.Orientation.Horizontal and 0 <= section < len(self.columns):
            if role == Qt.ItemDataRole.DisplayRole:
                return self.columns[section].title
            if role == Qt.ItemDataRole.ToolTipRole:
                return self.columns[section].tip or None
        return None

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        if not index.isValid():
            return None
        row = self.rows[index.row()]
        col = self.columns[index.column()]
        if role == Qt.ItemDataRole.DisplayRole:
            return _fmt(col.value(row), col.digits)
        if role == SORT_ROLE and col.title == "flag":  # rejected, |w| above critical, switched off, then |w|
            w = self.abs_w(row)
            return 1000.0 * SEVERITY[self.row_class(row)] + (w if math.isfinite(w) else 0.0)
        if role == SORT_ROLE:
            v = col.value(row)
            if col.digits is None:
                return "" if v is None else str(v)
            return float("nan") if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)
        if role == CLASS_ROLE:
            return self.row_class(row)
        if role == KEY_ROLE:
            return self.row_key(row)
        if role == Qt.ItemDataRole.BackgroundRole:
            c = ROW_COLOURS.get(self.row_class(row))
            return QBrush(c) if c is not None else None
        if role == Qt.ItemDataRole.ForegroundRole and self.row_class(row) == "inactive":
            return QBrush(INACTIVE_TEXT)
        if role == Qt.ItemDataRole.TextAlignmentRole:
            return int(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter) if col.digits is not None else None
        return None


def _obs_class(o: dg.ObservationRow, crit: float) -> str:
    if not o.active or o.flag in (FLAG_INACTIVE, FLAG_LEFT_OUT):
        return "inactive"
    if o.flag == "blunder":
        return "blunder"
    return "warn" if dg.is_flagged(o, crit) else ""


def _in_solve(o: dg.ObservationRow, value):
    """A value the adjustment computed for an observation it used; None (shown "—") for the
    rejected and switched-off ones, whose redundancy is not defined."""
    return None if o.flag in NOT_USED else value


class ObservationModel(RowTableModel):
    """One row per image point: residuals (um), standardised residuals, redundancy, MDB, flag."""

    columns = [
        Column("photo", lambda o: o.photo), Column("point", lambda o: o.point), Column("role", lambda o: o.role),
        Column("flag", lambda o: o.state, None, "sorted by severity: rejected, |w| above the critical value, "
               "switched off, then by |w|"),
        Column("vx µm", lambda o: o.v_um[0], 1, "residual x (observed - computed), µm"),
        Column("vy µm", lambda o: o.v_um[1], 1, "residual y (observed - computed), µm"),
        Column("wx", lambda o: o.w[0], 2, "standardised residual x"),
        Column("wy", lambda o: o.w[1], 2, "standardised residual y"),
        Column("|w|", lambda o: o.max_abs_w, 2, "the larger standardised residual of x and y: sort by it to find blunders"),
        Column("rx", lambda o: _in_solve(o, o.r[0]), 3, "redundancy number x (0: not checked; — : not in the solve)"),
        Column("ry", lambda o: _in_solve(o, o.r[1]), 3, "redundancy number y"),
        Column("MDB x µm", lambda o: o.mdb_um[0], 0, "minimal detectable blunder x"),
        Column("MDB y µm", lambda o: o.mdb_um[1], 0, "minimal detectable blunder y"),
    ]
    def build(self, project, report):
        return dg.observation_rows(project, report)

    def abs_w(self, row) -> float:
        return row.max_abs_w

    def row_class(self, row):
        return _obs_class(row, self.critical)

    def row_key(self, row):
        return (row.photo, row.point)


class PointModel(RowTableModel):
    columns = [
        Column("point", lambda p: p.point), Column("role", lambda p: p.role),
        Column("rays", lambda p: p.rays, 0, "active image observations"),
        Column("dX m", lambda p: p.d_m[0], 3, "control/check: adjusted or derived minus given"),
        Column("dY m", lambda p: p.d_m[1], 3), Column("dZ m", lambda p: p.d_m[2], 3),
        Column("σX m", lambda p: p.sigma_m[0], 3, "a-posteriori standard deviation (bundle)"),
        Column("σY m", lambda p: p.sigma_m[1], 3), Column("σZ m", lambda p: p.sigma_m[2], 3),
        Column("max |w|", lambda p: p.max_abs_w, 2), Column("flagged", lambda p: p.flagged, 0),
    ]

    def build(self, project, report):
        return dg.point_rows(project, report, self.critical)

    def row_class(self, row):
        if row.rays == 0:
            return "inactive"
        return "warn" if row.flagged else ""

    def row_key(self, row):
        return ("", row.point)


class PhotoModel(RowTableModel):
    columns = [
        Column("photo", lambda p: p.photo), Column("strip", lambda p: strip_number(p.strip), 0),
        Column("#", lambda p: p.position, 0), Column("points", lambda p: p.points, 0, "active image points"),
        Column("vᵀPv %", lambda p: 100 * p.share, 1, "the photo's share of the weighted square sum of residuals"),
        Column("local σ0", lambda p: p.sigma0, 3, "sqrt(sum (v/σ)² / sum r) over the photo's observations"),
        Column("max |w|", lambda p: p.max_abs_w, 2), Column("flagged", lambda p: p.flagged, 0),
        Column("resection σ0", lambda p: p.resection_sigma0, 3, "strip methods: the final resection of the photo"),
    ]

    def build(self, project, report):
        return dg.photo_rows(project, report, self.critical)

    def row_class(self, row):
        return "warn" if row.flagged else ""

    def row_key(self, row):
        return (row.photo, "")


class WindowModel(RowTableModel):
    columns = [
        Column("#", lambda w: w.index, 0), Column("photos", lambda w: window_label(w.photos)),
        Column("σ0", lambda w: w.sigma0, 3), Column("redundancy", lambda w: w.redundancy, 0),
        Column("iterations", lambda w: w.iterations, 0), Column("rejected", lambda w: w.rejected, 0),
        Column("join RMS m", lambda w: w.join_rms_m, 3, "discrepancies of the next window fitted onto the strip"),
        Column("join max m", lambda w: w.join_max_m, 3),
        Column("join RMS model", lambda w: w.join_rms_model, 5, "the same in model units (base = 1)"),
        Column("next", lambda w: window_label(w.next_photos)),
    ]

    def build(self, project, report):
        return dg.window_rows(project, report)

    def row_class(self, row):
        return "warn" if row.rejected or row.sigma0 > 1.5 else ""

    def row_key(self, row):
        return (row.photos[len(row.photos) // 2], "")


class OrientationModel(RowTableModel):
    """One row per direct observation of a photo's orientation (GNSS position, INS attitude), tested like the
    image points: rejected by data snooping red, |w| above the critical value orange."""

    columns = [
        Column("photo", lambda t: t.photo_id), Column("element", lambda t: t.element),
        Column("flag", lambda t: "rejected" if t.flagged else "", None, "rejected by data snooping; sorted by "
               "severity, then by |w|"),
        Column("v", lambda t: t.v, 3, "residual (observed - adjusted), in the unit of the row"),
        Column("unit", lambda t: t.unit), Column("σ", lambda t: t.sigma, 3, "a-priori standard deviation"),
        Column("w", lambda t: t.w, 2, "standardised residual (for a rejected observation: its test when removed)"),
        Column("r", lambda t: t.r, 3, "redundancy number (— : not in the solve)"),
        Column("MDB", lambda t: t.mdb, 3, "minimal detectable blunder, in the unit of the row"),
    ]

    def build(self, project, report):
        return list(getattr(report, "orientation_tests", None) or [])

    def row_class(self, row):
        if row.flagged:
            return "blunder"
        return "warn" if math.isfinite(row.w) and abs(row.w) > self.critical else ""

    def row_key(self, row):
        return (row.photo_id, "")

    def abs_w(self, row) -> float:
        return abs(row.w)


class FlaggedFilterProxy(QSortFilterProxyModel):
    """Sorts by the raw values; ``only_flagged`` keeps highlighted rows; ``text`` matches ids."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.only_flagged = False
        self.text = ""
        self.setSortRole(SORT_ROLE)

    def set_only_flagged(self, on: bool) -> None:
        self._refilter(lambda: setattr(self, "only_flagged", bool(on)))

    def set_text(self, text: str) -> None:
        self._refilter(lambda: setattr(self, "text", text.strip().lower()))

    def _refilter(self, change) -> None:
        if hasattr(self, "beginFilterChange"):  # Qt >= 6.9
            self.beginFilterChange()
            change()
            self.endFilterChange()
        else:  # pragma: no cover - older Qt
            change()
            self.invalidateFilter()

    def filterAcceptsRow(self, source_row, source_parent):  # noqa: N802
        m = self.sourceModel()
        idx = m.index(source_row, 0, source_parent)
        if self.only_flagged and not m.data(idx, CLASS_ROLE):
            return False
        if self.text:
            photo, point = m.data(idx, KEY_ROLE)
            first = str(m.data(idx, Qt.ItemDataRole.DisplayRole))
            if not any(self.text in s.lower() for s in (photo, point, first)):
                return False
        return True

    def lessThan(self, a, b):  # noqa: N802
        va, vb = a.data(SORT_ROLE), b.data(SORT_ROLE)
        if isinstance(va, float) and isinstance(vb, float):
            if math.isnan(va) or math.isnan(vb):  # missing values ("—") last in either order
                descending = self.sortOrder() == Qt.SortOrder.DescendingOrder
                if math.isnan(va) and math.isnan(vb):
                    return False
                return math.isnan(va) == descending
            return va < vb
        return dg._natural(str(va)) < dg._natural(str(vb))


class ResidualsPanel(QWidget):
    """The residual tables with the filters, selection and reject/accept actions; the GNSS/INS tab is shown
    only after a solve with observations of the orientation."""

    centre_requested = Signal(str, str)  # photo id, point id: centre the measurement view there
    TABLES = ("observations", "points", "photos", "windows", "orientation")

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.resolving: Callable[[], bool] = lambda: True  # is a re-solve running or due? (app.analysis's re-solver)
        self.models = {"observations": ObservationModel(self), "points": PointModel(self),
                       "photos": PhotoModel(self), "windows": WindowModel(self), "orientation": OrientationModel(self)}
        self.proxies: dict[str, FlaggedFilterProxy] = {}
        self.views: dict[str, QTableView] = {}
        self.tabs = QTabWidget()
        labels = {"observations": "Image points", "points": "Points", "photos": "Photos", "windows": "Windows",
                  "orientation": "GNSS/INS"}
        for name in self.TABLES:
            proxy = FlaggedFilterProxy(self)
            proxy.setSourceModel(self.models[name])
            view = QTableView()
            view.setObjectName(f"{name}Table")
            view.setModel(proxy)
            view.setSortingEnabled(True)
            if name in ("observations", "orientation"):  # the suspicious ones first: the operator's work list
                view.sortByColumn(self.models[name].column_index("flag"), Qt.SortOrder.DescendingOrder)
            else:
                view.sortByColumn(0, Qt.SortOrder.AscendingOrder)
            view.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
            view.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
            view.setAlternatingRowColors(False)
            compact_table(view, QHeaderView.ResizeMode.Interactive)
            view.horizontalHeader().setStretchLastSection(False)  # the last column as wide as its content (issue 10)
            view.setContextMenuPolicy(Qt.ContextMenuPolicy.CustomContextMenu)
            view.customContextMenuRequested.connect(lambda pos, n=name: self._context_menu(n, pos))
            view.clicked.connect(lambda idx, n=name: self._activated(n, idx))
            view.selectionModel().currentRowChanged.connect(lambda cur, _prev, n=name: self._activated(n, cur))
            self.proxies[name] = proxy
            self.views[name] = view
            self.tabs.addTab(view, labels[name])
        # actions: Space / R toggle, on the tables (not stealing the keys of the measurement view)
        self.act_toggle = QAction("Reject / accept the selected observation(s)", self)
        self.act_toggle.setShortcuts([QKeySequence(Qt.Key.Key_Space), QKeySequence(Qt.Key.Key_R)])
        self.act_toggle.setShortcutContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
        self.act_toggle.triggered.connect(self.toggle_selected)
        self.act_reject = QAction("Reject (switch off)", self)
        self.act_reject.triggered.connect(lambda: self.set_selected_active(False))
        self.act_accept = QAction("Accept (switch on)", self)
        self.act_accept.triggered.connect(lambda: self.set_selected_active(True))
        self.act_reject_flagged = QAction("Reject every flagged observation", self)
        self.act_reject_flagged.triggered.connect(self.reject_flagged)
        for view in (self.views["observations"], self.views["points"]):
            view.addAction(self.act_toggle)

        self.only_flagged = QCheckBox("Only flagged")
        self.only_flagged.setToolTip("Rows rejected by data snooping, with |w| above the critical value, or switched off")
        self.only_flagged.toggled.connect(lambda on: [p.set_only_flagged(on) for p in self.proxies.values()])
        self.filter_edit = QLineEdit()
        self.filter_edit.setPlaceholderText("filter photo / point")
        self.filter_edit.setClearButtonEnabled(True)
        self.filter_edit.textChanged.connect(lambda t: [p.set_text(t) for p in self.proxies.values()])
        self.reject_button = QPushButton("Reject flagged")
        self.reject_button.setToolTip("Switch off every observation rejected by data snooping (one undo step)")
        self.reject_button.clicked.connect(self.reject_flagged)
        self.status = plain(QLabel("no solve yet"))
        self.status.setObjectName("residualStatus")
        row = QHBoxLayout()
        row.setContentsMargins(0, 0, 0, 0)
        row.addWidget(self.only_flagged)
        row.addWidget(self.filter_edit, 1)
        row.addWidget(self.reject_button)
        lay = panel_layout(self)
        lay.addLayout(row)
        lay.addWidget(self.status)
        lay.addWidget(self.tabs, 1)
        self.schedule_refresh = RefreshLater(self.refresh, self)
        self._selecting = False
        controller.report_changed.connect(self.schedule_refresh)
        controller.project_replaced.connect(self.schedule_refresh)
        controller.document_changed.connect(
            lambda ch: ch.what in (ChangeKind.MEASUREMENT_STATE, ChangeKind.MEASUREMENT_ADDED, ChangeKind.MEASUREMENT_REMOVED,
                                   ChangeKind.MEASUREMENT_RENAMED, ChangeKind.POINT_CHANGED) and self.schedule_refresh())
        controller.current_point_changed.connect(self.select_point)
        self.refresh()

    # ------------------------------------------------------------------ refresh
    def refresh(self) -> None:
        """Rebuild every table from the controller's report and document; keep the selection."""
        c = self.controller
        keep = {n: self.selected_keys(n) for n in self.TABLES}
        current = {n: self._current_key(n) for n in self.TABLES}
        for name in self.TABLES:
            self.models[name].refresh(c.project, c.report)
        self._selecting = True
        try:
            for name in self.TABLES:
                self._restore_selection(name, keep[name], current[name])
        finally:
            self._selecting = False
        self.refresh_status()
        self.tabs.setTabVisible(self.TABLES.index("orientation"), bool(self.models["orientation"].rows))
        for name in self.TABLES:
            self.views[name].resizeColumnsToContents()

    def refresh_status(self) -> None:
        """The line over the tables: the solve's figures, and "re-solving…" while a re-solve runs or waits for
        rows the document changed since (a point the solve itself left out is not waiting for one)."""
        c = self.controller
        rep = c.report
        if rep is None:
            self.status.setText("No solve yet: solve (F5) to see the residuals.")
            return
        obs = self.models["observations"].rows
        crit = self.models["observations"].critical
        n_flag = sum(1 for o in obs if dg.is_flagged(o, crit))
        n_off = sum(1 for o in obs if not o.active)
        pending = self.resolving() and any(o.state.endswith("pending)") for o in obs)
        gnss = self.models["orientation"].rows
        n_gnss = sum(1 for t in gnss if t.flagged)
        self.status.setText(f"{rep.method}: σ0 {rep.sigma0:.3f}, {len(obs)} image points, {n_flag} flagged "
                            f"(|w| > {crit:.2f} or rejected), {n_off} switched off"
                            + (f"; {len(gnss)} GNSS/INS observations, {n_gnss} rejected" if gnss else "")
                            + ("  — re-solving…" if pending else ""))

    def _current_key(self, name):
        idx = self.views[name].currentIndex()
        return idx.data(KEY_ROLE) if idx.isValid() else None

    def _restore_selection(self, name, keys, current) -> None:
        view, proxy = self.views[name], self.proxies[name]
        sel = view.selectionModel()
        sel.clearSelection()
        if not keys and current is None:
            return
        from PySide6.QtCore import QItemSelectionModel

        flags = QItemSelectionModel.SelectionFlag.Select | QItemSelectionModel.SelectionFlag.Rows
        for r in range(proxy.rowCount()):
            idx = proxy.index(r, 0)
            k = idx.data(KEY_ROLE)
            if k == current:
                sel.setCurrentIndex(idx, QItemSelectionModel.SelectionFlag.NoUpdate)
            if k in keys:
                sel.select(idx, flags)

    # ------------------------------------------------------------------ selection
    def selected_keys(self, name: str = "observations") -> list[tuple[str, str]]:
        view = self.views[name]
        rows = sorted({i.row() for i in view.selectionModel().selectedRows()})
        return [self.proxies[name].index(r, 0).data(KEY_ROLE) for r in rows]

    def _activated(self, name: str, idx) -> None:
        """A row became current: make its photo/point current and centre the view on it."""
        if self._selecting or not idx.isValid():
            return
        photo, point = self.proxies[name].index(idx.row(), 0).data(KEY_ROLE)
        c = self.controller
        if not photo and point:  # a point: keep the current photo when it sees the point
            cur = c.current_photo()
            if cur is None or cur.find(point, "tie") is None:
                photo = next((p.id for p in c.project.photos if p.find(point, "tie") is not None), "")
        self._selecting = True
        try:
            if photo:
                c.set_current_photo(photo)
            if point:
                c.set_current_point(point)
        finally:
            self._selecting = False
        if point:
            self.centre_requested.emit(photo or c.current_photo_id, point)

    def select_point(self, point_id: str) -> None:
        """The current point changed elsewhere (photo view, 3D): select its row in the point table
        and, in the observation table, its row on the current photo."""
        if self._selecting or not point_id:
            return
        self._selecting = True
        try:
            photo = self.controller.current_photo_id
            for name, key in (("points", ("", point_id)), ("observations", (photo, point_id))):
                view, proxy = self.views[name], self.proxies[name]
                for r in range(proxy.rowCount()):
                    idx = proxy.index(r, 0)
                    if idx.data(KEY_ROLE) == key:
                        view.selectRow(r)
                        view.scrollTo(idx)
                        break
        finally:
            self._selecting = False

    # ------------------------------------------------------------------ reject / accept
    def _items(self, name: str) -> list[tuple[str, str]]:
        """Observations (photo, point) behind the selected rows (a point row: all its images)."""
        keys = self.selected_keys(name)
        if name == "observations":
            return [k for k in keys if k[0] and k[1]]
        if name == "points":
            pts = {k[1] for k in keys}
            return [(p.id, m.point_id) for p, m in self.controller.project.iter_measurements() if m.point_id in pts]
        return []

    def _active_table(self) -> str:
        return self.TABLES[self.tabs.currentIndex()]

    def set_selected_active(self, active: bool, name: Optional[str] = None) -> bool:
        items = self._items(name or self._active_table())
        if not items:
            return False
        return self._push(items, active)

    def toggle_selected(self, name: Optional[str] = None) -> bool:
        """Space / R: switch the selection off, or on again when all of it is off."""
        items = self._items(name or self._active_table())
        if not items:
            return False
        ms = {(p.id, m.point_id): m.active for p, m in self.controller.project.iter_measurements()}
        all_off = all(not ms.get(k, True) for k in items)
        return self._push(items, all_off)

    def reject_flagged(self) -> bool:
        """Switch off every active observation the solve rejected by data snooping."""
        items = [(o.photo, o.point) for o in self.models["observations"].rows if o.flag == "blunder" and o.active]
        if not items:
            self.controller.message.emit("info", "no observation is flagged as a blunder")
            return False
        return self._push(items, False)

    def _push(self, items, active: bool) -> bool:
        ms = {(p.id, m.point_id): m.active for p, m in self.controller.project.iter_measurements()}
        items = [k for k in items if k in ms and ms[k] != active]
        if not items:
            return False
        return self.controller.push(SetMeasurementActive(items, active))

    def _context_menu(self, name: str, pos) -> None:
        menu = QMenu(self)
        if name in ("observations", "points"):
            menu.addAction(self.act_reject)
            menu.addAction(self.act_accept)
            menu.addAction(self.act_toggle)
            menu.addSeparator()
        menu.addAction(self.act_reject_flagged)
        menu.popup(self.views[name].viewport().mapToGlobal(pos))
        self._menu = menu
