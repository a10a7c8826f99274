"""The operator's main window: menus, toolbar, status bar and the dock layout.

The window only wires things: the document and its undo stack live in the
controller (``app.controller``), the measurement view and each dock in their own
modules. Dialogs that would block (questions, errors) go through small hooks
(``ask``, ``ask_save``, ``show_message``) so that tests can answer them.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable

from PySide6.QtCore import QSettings, Qt
from PySide6.QtGui import QAction, QActionGroup, QCloseEvent, QKeySequence
from PySide6.QtWidgets import (
    QDockWidget,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QMainWindow,
    QMessageBox,
    QPushButton,
    QScrollArea,
    QVBoxLayout,
    QWidget,
)

from .autosave import Autosaver, pending_recovery
from .controller import ProjectController
from .docks.camera import CameraPanel
from .docks.ground_points import GroundPointsPanel
from .docks.history import HistoryPanel
from .docks.interior import InteriorPanel
from .docks.log import LogPanel
from .docks.point_table import PointTablePanel
from .docks.results import ResultsPanel
from .docks.strip import StripPanel
from .measure_panel import MeasurePanel
from .prediction import pixel_to_mm_function

log = logging.getLogger(__name__)

APP_NAME = "triplet-at"
PROJECT_FILTER = "triplet-at projects (*.tat *.json);;All files (*)"
MAX_RECENT = 8
LAYOUT_VERSION = 2  # a saved dock layout of another version is not restored (the docks changed)
BOTTOM_HEIGHT_PX = 250  # the bottom docks while measuring
SOLVED_BOTTOM_FRACTION = 0.42  # ... and after a solve: the residual tables come forward with room


class MainWindow(QMainWindow):
    def __init__(self, parent=None, autosave_interval_s: float = 60.0, restore_layout: bool = True):
        super().__init__(parent)
        self.setObjectName("MainWindow")
        self.controller = c = ProjectController(self)
        c.confirm = lambda q: self.ask("triplet-at", q)
        self.autosaver = Autosaver(c, interval_s=autosave_interval_s, parent=self)
        self.last_message: tuple[str, str] = ("", "")
        self._vector_scale = 0.0  # residual vectors, screen px per µm (0: the default)
        self.bottom_height_px = BOTTOM_HEIGHT_PX  # app.analysis lays out the bottom docks at this height
        self.measure = MeasurePanel(c, self)
        self._build_central()
        self._build_docks()
        self._build_actions()
        self._build_menus()
        self._build_toolbar()
        self._build_status()
        from .auto_panel import install_auto_tools  # automatic fiducials and tie points, review queue (issue 11)

        install_auto_tools(self)
        c.message.connect(self.show_message)
        c.modified_changed.connect(self.setWindowModified)
        c.path_changed.connect(lambda _p: self._update_title())
        c.project_replaced.connect(self._on_project_replaced)
        c.current_point_changed.connect(self._on_current_point)
        c.mode_changed.connect(self._on_mode)
        c.current_photo_changed.connect(lambda _p: self._update_status_point())
        c.document_changed.connect(lambda _change: self._update_status_point())  # next fiducial after an edit
        c.stack.canUndoChanged.connect(self.act_undo.setEnabled)
        c.stack.canRedoChanged.connect(self.act_redo.setEnabled)
        self.results.state_changed.connect(lambda s: self.solve_label.setText(s))
        self.results.solved.connect(lambda _report: self._on_solved())
        self.measure.cursor_moved.connect(self._on_cursor)
        self.resize(1500, 950)
        self._default_state = self.saveState()
        if restore_layout:
            self._restore_layout()
        self._update_title()
        self._on_project_replaced()

    # ------------------------------------------------------------------ construction
    def _build_central(self) -> None:
        self.banner = QWidget(self)
        self.banner.setObjectName("missingBanner")
        self.banner.setStyleSheet("#missingBanner { background: #fdebd0; } QLabel { color: #784212; }")
        self.banner_label = QLabel()
        self.banner_label.setWordWrap(True)
        relocate = QPushButton("Relocate images…")
        relocate.clicked.connect(self.relocate_images)
        hide = QPushButton("Dismiss")
        hide.clicked.connect(self.banner.hide)
        row = QHBoxLayout(self.banner)
        row.setContentsMargins(6, 3, 6, 3)
        row.addWidget(self.banner_label, 1)
        row.addWidget(relocate)
        row.addWidget(hide)
        self.banner.hide()
        central = QWidget(self)
        lay = QVBoxLayout(central)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addWidget(self.banner)
        lay.addWidget(self.measure, 1)
        self.setCentralWidget(central)

    def _dock(self, name: str, title: str, widget: QWidget, area, shortcut: str = "") -> QDockWidget:
        dock = QDockWidget(title, self)
        dock.setObjectName(name)
        dock.setWidget(widget)
        self.addDockWidget(area, dock)
        if shortcut:
            dock.toggleViewAction().setShortcut(QKeySequence(shortcut))
        self.docks[name] = dock
        return dock

    def _build_docks(self) -> None:
        c = self.controller
        self.docks: dict[str, QDockWidget] = {}
        L, R, B = (Qt.DockWidgetArea.LeftDockWidgetArea, Qt.DockWidgetArea.RightDockWidgetArea,
                   Qt.DockWidgetArea.BottomDockWidgetArea)
        self.strip = StripPanel(c)
        self.points = PointTablePanel(c)
        self.ground = GroundPointsPanel(c)
        self.camera = CameraPanel(c)
        self.interior = InteriorPanel(c)
        self.results = ResultsPanel(c)
        self.results.ask = lambda title, text: self.show_message("error", f"{title}: {text}")
        self.log_panel = LogPanel()
        self.history = HistoryPanel(c)
        self._dock("stripDock", "Strip", self.strip, L, "Alt+1")
        self._dock("historyDock", "Undo history", self.history, L, "Alt+8")
        self._dock("pointsDock", "Image points", self.points, R, "Alt+2")
        self._dock("groundDock", "Ground points", self.ground, R, "Alt+3")
        self._dock("cameraDock", "Camera", _scrolled(self.camera), R, "Alt+4")
        self._dock("interiorDock", "Interior orientation", self.interior, R, "Alt+5")
        self._dock("resultsDock", "Solve", self.results, B, "Alt+6")
        self._dock("logDock", "Log", self.log_panel, B, "Alt+7")
        self.tabifyDockWidget(self.docks["pointsDock"], self.docks["groundDock"])
        self.tabifyDockWidget(self.docks["groundDock"], self.docks["cameraDock"])
        self.docks["pointsDock"].raise_()
        # app.analysis arranges the bottom area once the window is laid out (tabifying now leaves
        # a stray tab bar): the residual tables and plots on the wide left, the solve summary
        # with the log behind it (its warnings are in the summary too) on the right
        self.splitDockWidget(self.docks["resultsDock"], self.docks["logDock"], Qt.Orientation.Horizontal)
        self.resizeDocks([self.docks["stripDock"], self.docks["pointsDock"]], [300, 420], Qt.Orientation.Horizontal)
        self.resizeDocks([self.docks["resultsDock"]], [BOTTOM_HEIGHT_PX], Qt.Orientation.Vertical)
        self.resizeDocks([self.docks["stripDock"], self.docks["historyDock"]], [500, 200], Qt.Orientation.Vertical)
        self.resizeDocks([self.docks["pointsDock"], self.docks["interiorDock"]], [520, 180], Qt.Orientation.Vertical)
        from .analysis import install_analysis_docks  # residual tables, plots, 3D model, report

        install_analysis_docks(self, self.controller)

    def _action(self, text: str, slot: Callable, shortcut=None, tip: str = "", checkable: bool = False) -> QAction:
        a = QAction(text, self)
        if shortcut is not None:
            if isinstance(shortcut, (list, tuple)):
                a.setShortcuts([QKeySequence(s) for s in shortcut])
            else:
                a.setShortcut(QKeySequence(shortcut))
        a.setCheckable(checkable)
        if tip:
            a.setStatusTip(tip)
            a.setToolTip(f"{tip} ({a.shortcut().toString()})" if not a.shortcut().isEmpty() else tip)
        a.triggered.connect(lambda checked=False: slot(checked) if checkable else slot())
        self.addAction(a)
        return a

    def _build_actions(self) -> None:
        c = self.controller
        K = QKeySequence.StandardKey
        self.act_new = self._action("&New", self.new_project, K.New, "A new, empty project")
        self.act_open = self._action("&Open…", self.open_dialog, K.Open, "Open a project")
        self.act_save = self._action("&Save", self.save, K.Save, "Save the project")
        self.act_save_as = self._action("Save &As…", self.save_as, "Ctrl+Shift+S", "Save under a new name")
        self.act_relocate = self._action("&Relocate images…", self.relocate_images, None,
                                         "Find missing images in a folder")
        self.act_quit = self._action("&Quit", self.close, K.Quit, "Close the window")
        self.act_undo = c.stack.createUndoAction(self, "&Undo")
        self.act_undo.setShortcut(QKeySequence(K.Undo))
        self.act_redo = c.stack.createRedoAction(self, "&Redo")
        self.act_redo.setShortcuts([QKeySequence("Ctrl+Shift+Z"), QKeySequence("Ctrl+Y")])
        for a, short in ((self.act_undo, "Undo"), (self.act_redo, "Redo")):
            a.setIconText(short)  # the toolbar stays narrow; the menu names the command
            self.addAction(a)
        self.act_delete_point = self._action("&Delete current point on this photo", self.delete_current_point,
                                             None, "Delete the current point's measurement on the current photo")
        self.act_next_id = self._action("Next free point &id", lambda: c.set_current_point(c.next_free_point_id()),
                                        "Ctrl+I", "Continue with the next free point id")
        modes = QActionGroup(self)
        self.act_navigate = self._action("&Navigate", lambda _on: c.set_mode("navigate"), "N",
                                         "Pan and zoom, select points", checkable=True)
        self.act_measure = self._action("&Measure points", lambda _on: c.set_mode("measure"), "M",
                                        "A click measures the current point", checkable=True)
        self.act_fiducial = self._action("Measure &fiducials", lambda _on: c.set_mode("fiducial"), "Shift+M",
                                         "Clicks measure the camera's fiducials in order", checkable=True)
        for a in (self.act_navigate, self.act_measure, self.act_fiducial):
            modes.addAction(a)
        self.act_navigate.setChecked(True)
        self.act_snap = self._action("S&nap transferred points", self._toggle_snap, "Ctrl+T",
                                     "Refine a click near a predicted point by image correlation", checkable=True)
        self.act_triplet = self._action("&Triplet view", self.measure.set_triplet, "T",
                                        "Show the photo with its neighbours", checkable=True)
        self.act_fit = self._action("&Fit to window", self.measure.fit_all, "Ctrl+0", "Show the whole photo")
        self.act_vectors = self._action("Residual &vectors", self._toggle_vectors, "V",
                                        "Draw the residuals of the last solve on the photos", checkable=True)
        self.act_vectors.setChecked(True)
        self.act_longer = self._action("&Longer residual vectors", lambda: self._scale_vectors(2.0), "]",
                                       "Double the exaggeration of the residual vectors")
        self.act_shorter = self._action("S&horter residual vectors", lambda: self._scale_vectors(0.5), "[",
                                        "Halve the exaggeration of the residual vectors")
        self.act_next = self._action("Ne&xt photo", lambda: c.step_photo(+1), "PgDown", "Next photo in flight order")
        self.act_prev = self._action("Pre&vious photo", lambda: c.step_photo(-1), "PgUp", "Previous photo")
        self.act_solve = self._action("&Solve", lambda: self.results.solve(), ["F5", "Ctrl+R"],
                                      "Solve with the chosen method")
        self.act_cancel = self._action("&Cancel solve", self.results.cancel, "Shift+F5", "Stop the running solve")
        self.act_reset_layout = self._action("Reset &layout", self.reset_layout, None, "The default dock layout")

    def _build_menus(self) -> None:
        mb = self.menuBar()
        f = mb.addMenu("&File")
        for a in (self.act_new, self.act_open):
            f.addAction(a)
        self.recent_menu = f.addMenu("Open &recent")
        f.addSeparator()
        for a in (self.act_save, self.act_save_as):
            f.addAction(a)
        f.addSeparator()
        f.addAction(self.act_relocate)
        f.addSeparator()
        f.addAction(self.act_quit)
        e = mb.addMenu("&Edit")
        for a in (self.act_undo, self.act_redo):
            e.addAction(a)
        e.addSeparator()
        e.addAction(self.act_delete_point)
        e.addAction(self.act_next_id)
        m = mb.addMenu("&Measure")
        for a in (self.act_navigate, self.act_measure, self.act_fiducial):
            m.addAction(a)
        m.addSeparator()
        m.addAction(self.act_snap)
        v = mb.addMenu("&View")
        for a in (self.act_triplet, self.act_fit, self.act_next, self.act_prev):
            v.addAction(a)
        v.addSeparator()
        for a in (self.act_vectors, self.act_longer, self.act_shorter):
            v.addAction(a)
        v.addSeparator()
        for dock in self.docks.values():
            v.addAction(dock.toggleViewAction())
        v.addSeparator()
        v.addAction(self.act_reset_layout)
        s = mb.addMenu("&Solve")
        s.addAction(self.act_solve)
        s.addAction(self.act_cancel)
        self._update_recent_menu()

    def _build_toolbar(self) -> None:
        tb = self.addToolBar("Main")
        tb.setObjectName("mainToolbar")
        for a in (self.act_open, self.act_save, None, self.act_undo, self.act_redo, None,
                  self.act_navigate, self.act_measure, self.act_fiducial):
            tb.addAction(a) if a is not None else tb.addSeparator()
        tb.addWidget(QLabel("  Point "))
        self.point_edit = QLineEdit()
        self.point_edit.setObjectName("pointIdEdit")
        self.point_edit.setPlaceholderText("next free")
        self.point_edit.setMaximumWidth(110)
        self.point_edit.setToolTip("The id the next click measures (empty: the next free id)")
        self.point_edit.editingFinished.connect(lambda: self.controller.set_current_point(self.point_edit.text()))
        tb.addWidget(self.point_edit)
        for a in (self.act_snap, None, self.act_prev, self.act_next, self.act_triplet, self.act_fit, None,
                  self.act_solve, self.act_cancel):
            tb.addAction(a) if a is not None else tb.addSeparator()

    def _build_status(self) -> None:
        sb = self.statusBar()
        self.cursor_label = QLabel("")
        self.mm_label = QLabel("")
        self.point_label = QLabel("")
        self.solve_label = QLabel("idle")
        for w in (self.cursor_label, self.mm_label, self.point_label, self.solve_label):
            w.setMinimumWidth(120)
            sb.addPermanentWidget(w)

    # ------------------------------------------------------------------ layout memory
    def _restore_layout(self) -> None:
        s = QSettings()
        geometry = s.value("window/geometry")
        state = s.value("window/state")
        if geometry is not None:
            self.restoreGeometry(geometry)
        if state is not None and s.value("window/layout_version", 0, type=int) == LAYOUT_VERSION:
            self.restoreState(state)
        elif state is not None:  # the layout of an older version: start from the default one
            s.remove("window/state")
        self.act_triplet.setChecked(s.value("view/triplet", False, type=bool))
        self.measure.set_triplet(self.act_triplet.isChecked())

    def save_layout(self) -> None:
        s = QSettings()
        s.setValue("window/geometry", self.saveGeometry())
        s.setValue("window/state", self.saveState())
        s.setValue("window/layout_version", LAYOUT_VERSION)
        s.setValue("view/triplet", self.act_triplet.isChecked())

    def reset_layout(self) -> None:
        self.restoreState(self._default_state)
        for dock in self.docks.values():
            dock.show()

    # ------------------------------------------------------------------ hooks for dialogs
    def ask(self, title: str, question: str) -> bool:
        return QMessageBox.question(self, title, question) == QMessageBox.StandardButton.Yes

    def ask_save(self) -> str:
        """'save', 'discard' or 'cancel' before unsaved work is lost."""
        r = QMessageBox.question(self, "Unsaved changes",
                                 f"Save the changes to {self.controller.project.name}?",
                                 QMessageBox.StandardButton.Save | QMessageBox.StandardButton.Discard
                                 | QMessageBox.StandardButton.Cancel)
        return {QMessageBox.StandardButton.Save: "save", QMessageBox.StandardButton.Discard: "discard"}.get(r, "cancel")

    def show_message(self, level: str, text: str) -> None:
        """Errors in a (non-blocking) message box; warnings and information in the status bar and log."""
        self.last_message = (level, text)
        if level == "error":
            box = QMessageBox(QMessageBox.Icon.Critical, "triplet-at", text, QMessageBox.StandardButton.Ok, self)
            box.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
            box.open()
            self._message_box = box
        else:
            self.statusBar().showMessage(text, 8000)
            (log.warning if level == "warning" else log.info)("%s", text)

    # ------------------------------------------------------------------ project
    def _update_title(self) -> None:
        c = self.controller
        name = c.path.name if c.path else c.project.name or "untitled"
        self.setWindowTitle(f"{name}[*] — {APP_NAME}")
        self.setWindowModified(c.is_modified())

    def _on_project_replaced(self) -> None:
        self._update_title()
        missing = self.controller.missing_images()
        if missing:
            shown = ", ".join(f"{pid} ({img})" for pid, img in missing[:6]) + (" …" if len(missing) > 6 else "")
            self.banner_label.setText(f"{len(missing)} image(s) not found: {shown}. "
                                      "Numeric work is possible; relocate them to measure.")
            self.banner.show()
        else:
            self.banner.hide()

    def maybe_save(self) -> bool:
        """True when unsaved work may be dropped (saved, discarded, or none)."""
        if not self.controller.is_modified():
            return True
        answer = self.ask_save()
        if answer == "save":
            return self.save()
        return answer == "discard"

    def new_project(self) -> None:
        if self.maybe_save():
            self.autosaver.discard()
            self.controller.new_project()

    def open_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Open project", str(self._last_folder()), PROJECT_FILTER)
        if path:
            self.open_path(path)

    def open_path(self, path, offer_recovery: bool = True) -> bool:
        """Open a project (offering its recovery file after a crash); False leaves the current one."""
        if not self.maybe_save():
            return False
        path = Path(path)
        recovery = pending_recovery(path) if offer_recovery else None
        if recovery is not None and self.ask(
                "Recover unsaved work?",
                f"{path.name} was not closed properly. A recovery copy from "
                f"{_mtime(recovery)} has unsaved changes.\n\nOpen the recovered work?"):
            ok = self.controller.open_project(path, recovered_from=recovery)
            if ok:
                log.warning("recovered unsaved work of %s from %s", path, recovery)
                self._add_recent(path)
                return True
        elif recovery is not None:
            recovery.unlink(missing_ok=True)
        ok = self.controller.open_project(path)
        if ok:
            self._add_recent(path)
        return ok

    def save(self) -> bool:
        if self.controller.path is None:
            return self.save_as()
        ok = self.controller.save()
        if ok:
            self._add_recent(self.controller.path)
        return ok

    def save_as(self, path=None) -> bool:
        if path is None:
            path, _ = QFileDialog.getSaveFileName(self, "Save project as", str(self._last_folder()), PROJECT_FILTER)
            if not path:
                return False
        ok = self.controller.save(path)
        if ok:
            self._add_recent(path)
        return ok

    def relocate_images(self, folder=None) -> int:
        if folder is None:
            folder = QFileDialog.getExistingDirectory(self, "Folder of the missing images", str(self._last_folder()))
            if not folder:
                return 0
        n = self.controller.relocate_images(folder)
        self._on_project_replaced()
        self.measure.rebind()
        return n

    def _last_folder(self) -> Path:
        c = self.controller
        return c.path.parent if c.path else Path.cwd()

    def recent_files(self) -> list[str]:
        v = QSettings().value("recent/files", [])
        if isinstance(v, str):
            v = [v]
        return [str(p) for p in (v or [])]

    def _add_recent(self, path) -> None:
        p = str(Path(path).resolve())
        files = [p] + [f for f in self.recent_files() if f != p]
        QSettings().setValue("recent/files", files[:MAX_RECENT])
        self._update_recent_menu()

    def _update_recent_menu(self) -> None:
        self.recent_menu.clear()
        files = self.recent_files()
        for i, f in enumerate(files):
            a = self.recent_menu.addAction(f"&{i + 1} {Path(f).name}")
            a.setToolTip(f)
            a.triggered.connect(lambda _=False, f=f: self.open_path(f))
        self.recent_menu.setEnabled(bool(files))

    # ------------------------------------------------------------------ measuring
    def delete_current_point(self) -> None:
        c = self.controller
        if c.current_photo_id and c.current_point_id:
            c.delete(c.current_photo_id, c.current_point_id)

    def _on_current_point(self, point_id: str) -> None:
        if self.point_edit.text() != point_id:
            self.point_edit.setText(point_id)
        self._update_status_point()

    def _update_status_point(self) -> None:
        c = self.controller
        pid = c.current_point_id
        if c.mode == "fiducial" and c.current_photo_id:
            nxt = c.next_fiducial(c.current_photo_id)
            self.point_label.setText(f"next fiducial: {nxt or 'all measured'}")
        else:
            self.point_label.setText(f"point: {pid or '(next free)'}")

    def _on_mode(self, mode: str) -> None:
        {"navigate": self.act_navigate, "measure": self.act_measure, "fiducial": self.act_fiducial}[mode].setChecked(True)
        if mode == "fiducial":
            self.docks["interiorDock"].show()
        self._update_status_point()

    def _on_cursor(self, photo_id: str, x: float, y: float) -> None:
        self.cursor_label.setText(f"{photo_id}: col {x:.2f}  row {y:.2f} px")
        c = self.controller
        try:
            to_mm = pixel_to_mm_function(c.project, c.project.photo(photo_id))
        except KeyError:
            to_mm = None
        if to_mm is not None:
            mm = to_mm([[x, y]])[0]
            self.mm_label.setText(f"x {mm[0]:.3f}  y {mm[1]:.3f} mm")
        else:
            self.mm_label.setText("")

    def _toggle_vectors(self, on: bool) -> None:
        from .measure_panel import RESIDUAL_PX_PER_UM

        self.measure.set_residual_px_per_um((self._vector_scale or RESIDUAL_PX_PER_UM) if on else 0.0)

    def _scale_vectors(self, factor: float) -> None:
        from .measure_panel import RESIDUAL_PX_PER_UM

        scale = min(100.0, max(0.05, (self._vector_scale or RESIDUAL_PX_PER_UM) * factor))
        self._vector_scale = scale
        self.act_vectors.setChecked(True)
        self.measure.set_residual_px_per_um(scale)
        self.statusBar().showMessage(f"residual vectors: {scale:g} screen px per µm", 4000)

    def _toggle_snap(self, on: bool) -> None:
        from .snapping import make_snapper

        self.measure.snap = make_snapper(self.controller, self.measure) if on else None

    def _on_solved(self) -> None:
        """A solve the operator started has finished: the residual tables come forward, with room."""
        from .analysis import bring_results_forward

        bring_results_forward(self, SOLVED_BOTTOM_FRACTION)

    # ------------------------------------------------------------------ closing
    def closeEvent(self, event: QCloseEvent) -> None:  # noqa: N802
        if not self.maybe_save():
            event.ignore()
            return
        self.results.shutdown()
        self.autosaver.stop()
        self.autosaver.discard()
        self.save_layout()
        self.log_panel.detach()
        event.accept()


def _scrolled(widget: QWidget) -> QScrollArea:
    """A tall panel in a scroll area, so that it does not set the window's minimum height."""
    area = QScrollArea()
    area.setWidget(widget)
    area.setWidgetResizable(True)
    area.setFrameShape(QScrollArea.Shape.NoFrame)
    return area


def _mtime(path: Path) -> str:
    import datetime

    return datetime.datetime.fromtimestamp(path.stat().st_mtime).strftime("%Y-%m-%d %H:%M:%S")
