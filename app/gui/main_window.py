"""The operator's main window: menus, toolbar, status bar and the dock layout.

The window only wires things: the document and its undo stack live in the
controller (``app.controller``), the measurement view and each dock in their own
modules. Dialogs that would block (questions, errors) go through small hooks
(``ask``, ``ask_save``, ``show_message``) so that tests can answer them.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Callable

from PySide6.QtCore import QSettings, Qt, QTimer
from PySide6.QtGui import QAction, QActionGroup, QCloseEvent, QKeySequence
from PySide6.QtWidgets import (
    QDockWidget,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QMainWindow,
    QTabBar,
    QMessageBox,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from triplet_at.app.gui.autosave import Autosaver, pending_recovery
from triplet_at.app.gui.controller import ProjectController
from triplet_at.app.gui.docks.camera import CameraPanel
from triplet_at.app.gui.docks.ground_points import GroundPointsPanel
from triplet_at.app.gui.docks.history import HistoryPanel
from triplet_at.app.gui.docks.interior import InteriorPanel
from triplet_at.app.gui.docks.log import LogPanel
from triplet_at.app.gui.docks.point_table import PointTablePanel
from triplet_at.app.gui.docks.results import ResultsPanel
from triplet_at.app.gui.docks.strip import StripPanel
from triplet_at.app.gui.measure_panel import MeasurePanel
from triplet_at.app.gui.plain_text import elide, plain, tip
from triplet_at.app.gui.widgets import scrolled
from triplet_at.app.view.prediction import pixel_to_mm_function

log = logging.getLogger(__name__)

APP_NAME = "triplet-at"
PROJECT_FILTER = "triplet-at projects (*.tat *.json);;All files (*)"
MAX_RECENT = 8
LAYOUT_VERSION = 3  # a saved dock layout of another version is not restored (the docks changed)
BOTTOM_HEIGHT_PX = 250  # the bottom docks while measuring
SOLVED_BOTTOM_FRACTION = 0.42  # ... and after a solve: the residual tables come forward with room
DEFAULT_EXAGGERATION = 3000.0  # the residual vectors' exaggeration the plots start at (photos: RESIDUAL_PX_PER_UM)
AUTOSAVE_DEBOUNCE_MS = 1500  # the recovery copy is written this long after the last change at the latest
AUTOSAVE_AT_ONCE_S = 0.05  # ... and at once after each edit while writing it takes less than this


def recent_entry(path: str) -> str:
    """'strasbourg.tat   (~/jobs/sxb)': a recent project's name and its folder, so that two projects of one
    name (a copy, the bundled sample) are told apart before one is opened ('&' doubled: not a mnemonic)."""
    p = Path(path)
    folder = str(p.parent)
    home = str(Path.home())
    if folder == home or folder.startswith(home + os.sep):
        folder = "~" + folder[len(home):]
    return f"{p.name}   ({folder})".replace("&", "&&")


class MainWindow(QMainWindow):
    def __init__(self, parent=None, autosave_interval_s: float = 60.0, restore_layout: bool = True):
        super().__init__(parent)
        from triplet_at.app.gui import gc_guard

        gc_guard.install()  # garbage collection in the GUI thread only (worker threads must not free Qt objects)
        self.setObjectName("MainWindow")
        self.controller = c = ProjectController(self)
        c.confirm = lambda q: self.ask("triplet-at", q)
        self.autosaver = Autosaver(c, interval_s=autosave_interval_s, parent=self)
        self._autosave_timer = QTimer(self)
        self._autosave_timer.setSingleShot(True)
        self._autosave_timer.setInterval(AUTOSAVE_DEBOUNCE_MS)
        self._autosave_timer.timeout.connect(self._autosave_now)
        self._autosave_seconds = 0.0  # how long the last recovery write took
        c.stack.indexChanged.connect(lambda _i: self._autosave_soon(edit=True))
        c.document_changed.connect(lambda _change: self._autosave_soon(edit=False))
        self._stale_timer = QTimer(self)
        self._stale_timer.setSingleShot(True)
        self._stale_timer.setInterval(300)
        self._stale_timer.timeout.connect(self._update_stale)
        c.document_changed.connect(lambda _change: self._stale_timer.start())
        c.project_replaced.connect(self._stale_timer.start)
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
        from triplet_at.app.gui.auto_panel import install_auto_tools  # automatic fiducials and tie points, review queue (issue 11)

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
        self.setAcceptDrops(True)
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
        self.banner_label = plain(QLabel())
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
        self.camera.edit_requested.connect(lambda cid: self.edit_cameras(cid))
        self.interior = InteriorPanel(c)
        self.results = ResultsPanel(c)
        self.results.ask = lambda title, text: self.show_message("error", f"{title}: {text}")
        self.log_panel = LogPanel()
        self.history = HistoryPanel(c)
        self._dock("stripDock", "Strip", self.strip, L, "Alt+1")
        self._dock("historyDock", "Undo history", self.history, L, "Alt+8")
        self._dock("pointsDock", "Image points", self.points, R, "Alt+2")
        self._dock("groundDock", "Ground points", self.ground, R, "Alt+3")
        self._dock("cameraDock", "Camera", scrolled(self.camera), R, "Alt+4")
        self._dock("interiorDock", "Interior orientation", self.interior, R, "Alt+5")
        from triplet_at.app.gui.enhancement import EnhancementPanel

        self.enhance = EnhancementPanel(c, self.measure)
        self._dock("imageDock", "Image", self.enhance, R, "Alt+0")
        from triplet_at.app.gui.work_list import WorkListPanel

        self.work_list = WorkListPanel(c, self.measure)
        self._dock("workDock", "To measure", self.work_list, L, "Alt+W")
        self._dock("resultsDock", "Solve", self.results, B, "Alt+6")
        self._dock("logDock", "Log", self.log_panel, B, "Alt+7")
        from triplet_at.app.gui.results_tables import SolutionTables

        self.solution = SolutionTables(c)
        self._dock("solutionDock", "Solution", self.solution, B, "Alt+9")
        self.tabifyDockWidget(self.docks["pointsDock"], self.docks["groundDock"])
        self.tabifyDockWidget(self.docks["groundDock"], self.docks["cameraDock"])
        self.tabifyDockWidget(self.docks["cameraDock"], self.docks["imageDock"])
        self.tabifyDockWidget(self.docks["historyDock"], self.docks["workDock"])
        self.docks["historyDock"].raise_()
        self.docks["pointsDock"].raise_()
        # app.analysis arranges the bottom area once the window is laid out (tabifying now leaves
        # a stray tab bar): the residual tables and plots on the wide left, the solve summary
        # with the log behind it (its warnings are in the summary too) on the right
        self.splitDockWidget(self.docks["resultsDock"], self.docks["logDock"], Qt.Orientation.Horizontal)
        self.tabifyDockWidget(self.docks["logDock"], self.docks["solutionDock"])
        self.docks["logDock"].raise_()
        self.resizeDocks([self.docks["stripDock"], self.docks["pointsDock"]], [300, 420], Qt.Orientation.Horizontal)
        self.resizeDocks([self.docks["resultsDock"]], [BOTTOM_HEIGHT_PX], Qt.Orientation.Vertical)
        self.resizeDocks([self.docks["stripDock"], self.docks["historyDock"]], [500, 200], Qt.Orientation.Vertical)
        self.resizeDocks([self.docks["pointsDock"], self.docks["interiorDock"]], [520, 180], Qt.Orientation.Vertical)
        from triplet_at.app.gui.analysis import install_analysis_docks  # residual tables, plots, 3D model, report

        install_analysis_docks(self, self.controller)
        self.analysis.plots.exaggeration_changed.connect(self._on_exaggeration)
        self.analysis.plots.point_selected.connect(lambda _ph, pt: self.measure.drive_to(pt))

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
        self.act_new = self._action("&New project…", self.new_project, K.New,
                                    "A new project: cameras, photos, strips, settings and control, step by step")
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
        self.act_snap_template = self._action("Snap &template from…", self.choose_snap_template, None,
                                              "The photo whose measurement is matched when snapping")
        self.act_triplet = self._action("&Triplet view", self.measure.set_triplet, "T",
                                        "Show the photo with its neighbours", checkable=True)
        self.act_fit = self._action("&Fit to window", self.measure.fit_all, "Ctrl+0", "Show the whole photo")
        self.act_next_flagged = self._action("Next &flagged observation", lambda: self.step_flagged(+1), "F3",
                                             "The next observation the last solve flagged, centred in every pane")
        self.act_prev_flagged = self._action("Previous flagged observation", lambda: self.step_flagged(-1),
                                             "Shift+F3", "The previous flagged observation")
        self.act_drive = self._action("&Drive to point", self.drive_to, "G",
                                      "Centre every photo of the window on the current point (measured or "
                                      "predicted), at one zoom")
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
        self.act_cameras = self._action("&Cameras…", self.edit_cameras, None, "Edit the cameras (calibration)")
        self.act_add_photos = self._action("Add &photos…", self.add_photos, "Ctrl+Shift+P", "Add image files as photos")
        self.act_strips = self._action("&Strips and order…", self.edit_strips, None, "Order the photos into strips")
        self.act_settings = self._action("S&ettings…", self.edit_settings, None, "The project's solve settings")
        self.act_import_control = self._action("Import &control…", self.import_control, None,
                                               "Control points from a CSV, with their CRS")
        self.act_import_opk = self._action("Import approximate &orientation…", self.import_orientation, None,
                                           "Omega-phi-kappa file (GNSS/INS) as approximate orientation")
        self.act_shortcuts = self._action("&Keyboard shortcuts", self.show_shortcuts, "F1", "The list of shortcuts")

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
        m.addAction(self.act_snap_template)
        v = mb.addMenu("&View")
        for a in (self.act_triplet, self.act_fit, self.act_drive, self.act_next, self.act_prev,
                  self.act_next_flagged, self.act_prev_flagged):
            v.addAction(a)
        v.addSeparator()
        for a in (self.act_vectors, self.act_longer, self.act_shorter):
            v.addAction(a)
        v.addSeparator()
        for dock in self.docks.values():
            v.addAction(dock.toggleViewAction())
        v.addSeparator()
        v.addAction(self.act_reset_layout)
        pm = mb.addMenu("&Project")
        for a in (self.act_cameras, self.act_add_photos, self.act_strips, self.act_settings, None,
                  self.act_import_control, self.act_import_opk):
            pm.addAction(a) if a is not None else pm.addSeparator()
        s = mb.addMenu("&Solve")
        s.addAction(self.act_solve)
        s.addAction(self.act_cancel)
        from triplet_at.app.gui.export_menu import build_export_menu

        self.export_menu = build_export_menu(self, mb.addMenu("E&xport"))
        h = mb.addMenu("&Help")
        h.addAction(self.act_shortcuts)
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
        for a in (self.act_snap, None, self.act_prev, self.act_next, self.act_triplet, self.act_fit, self.act_drive, None,
                  self.act_solve, self.act_cancel):
            tb.addAction(a) if a is not None else tb.addSeparator()

    def _build_status(self) -> None:
        sb = self.statusBar()
        self.cursor_label = plain(QLabel(""))
        self.mm_label = QLabel("")
        self.point_label = plain(QLabel(""))
        self.solve_label = plain(QLabel("idle"))
        self.stale_label = plain(QLabel(""))
        self.stale_label.setObjectName("staleLabel")
        for w in (self.cursor_label, self.mm_label, self.point_label, self.solve_label, self.stale_label):
            w.setMinimumWidth(120)
            sb.addPermanentWidget(w)
        # the solve text ("triplets: σ0 0.872, 2 flagged, 14 ms", "solving 85% resection") is never cut
        self.solve_label.setMinimumWidth(self.solve_label.fontMetrics().horizontalAdvance("M" * 30))
        self.solve_label.setSizePolicy(self.solve_label.sizePolicy().horizontalPolicy().Expanding,
                                       self.solve_label.sizePolicy().verticalPolicy())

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
        box = QMessageBox(QMessageBox.Icon.Question, title, question,
                          QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No, self)
        box.setTextFormat(Qt.TextFormat.PlainText)  # paths and ids in the question are data, not markup
        return box.exec() == QMessageBox.StandardButton.Yes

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
            box = QMessageBox(QMessageBox.Icon.Critical, "triplet-at", elide(text, 4000), QMessageBox.StandardButton.Ok,
                              self)
            box.setTextFormat(Qt.TextFormat.PlainText)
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
        if self.controller.report is None:
            self.solve_label.setText("idle")  # not the last project's 'bundle: σ0 0.890, 0 flagged'
        missing = self.controller.missing_images()
        if missing:
            shown = ", ".join(f"{elide(pid, 60)} ({elide(img, 100)})" for pid, img in missing[:6]) + (" …" if len(missing) > 6 else "")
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

    def new_project(self, wizard: bool = True):
        """A new, empty project and the set-up wizard (returned, shown non-modal); None if cancelled."""
        if not self.maybe_save():
            return None
        self.autosaver.discard()
        self.controller.new_project()
        if not wizard:
            return None
        from triplet_at.app.gui.setup_wizard import SetupWizard

        self.setup_wizard = SetupWizard(self.controller, self, save=lambda path: self.save_as(str(path)))
        self.setup_wizard.setModal(False)
        self.setup_wizard.show()
        return self.setup_wizard

    # ------------------------------------------------------------------ project set-up dialogs
    def _show_dialog(self, dialog):
        """Show a set-up dialog window-modal without blocking (tests drive it); returned."""
        self.active_dialog = dialog
        dialog.setWindowModality(Qt.WindowModality.WindowModal)
        dialog.show()
        return dialog

    def edit_cameras(self, select: str = ""):
        from triplet_at.app.gui.camera_editor import CameraDialog

        return self._show_dialog(CameraDialog(self.controller, self, select))

    def add_photos(self, files=None):
        if not self.controller.project.cameras:
            self.show_message("warning", "Add a camera first (Project → Cameras…)")
            return self.edit_cameras()
        from triplet_at.app.gui.photo_list import PhotosDialog

        return self._show_dialog(PhotosDialog(self.controller, self, files))

    def edit_strips(self):
        from triplet_at.app.gui.strip_order import StripOrderDialog

        return self._show_dialog(StripOrderDialog(self.controller, self))

    def edit_settings(self):
        from triplet_at.app.gui.settings_dialog import SettingsDialog

        return self._show_dialog(SettingsDialog(self.controller, self))

    def import_control(self, path: str = ""):
        from triplet_at.app.gui.import_dialogs import ControlImportDialog

        return self._show_dialog(ControlImportDialog(self.controller, self, path))

    def import_orientation(self, path=None) -> bool:
        from triplet_at.core.formats.registry import importer

        from triplet_at.app.gui.import_dialogs import import_opk

        if path is None:
            path, _ = QFileDialog.getOpenFileName(self, "Approximate orientation (omega, phi, kappa)",
                                                  str(self._last_folder()),
                                                  importer("opk").file_filter + ";;All files (*)")
            if not path:
                return False
        ok, text = import_opk(self.controller, path)
        self.show_message("info" if ok else "error", text)
        return ok

    def show_shortcuts(self):
        from triplet_at.app.gui.help_dialog import ShortcutsDialog

        return self._show_dialog(ShortcutsDialog(self))

    # ------------------------------------------------------------------ drag and drop
    def dragEnterEvent(self, event) -> None:  # noqa: N802
        if event.mimeData().hasUrls():
            event.acceptProposedAction()

    def dropEvent(self, event) -> None:  # noqa: N802
        """Image files dropped on the window are added as photos; a project file is opened."""
        from triplet_at.app.gui.photo_list import image_files

        paths = [u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()]
        event.acceptProposedAction()
        projects = [p for p in paths if Path(p).suffix.lower() in (".tat", ".json")]
        if projects:
            self.open_path(projects[0])
            return
        images = image_files(paths)
        if not images:
            self.show_message("warning", "none of the dropped files is an image (JPEG, PNG, TIFF)")
            return
        wiz = getattr(self, "setup_wizard", None)
        if wiz is not None and wiz.isVisible():
            wiz.photos_page.editor.add_files(images)
            return
        self.add_photos(images)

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
            a = self.recent_menu.addAction(f"&{i + 1} {recent_entry(f)}")
            a.setToolTip(tip(f))
            a.triggered.connect(lambda _=False, f=f: self.open_path(f))
        self.recent_menu.setEnabled(bool(files))

    # ------------------------------------------------------------------ measuring
    def flagged_observations(self) -> list[tuple[str, str]]:
        """(photo, point) of the observations the last solve flagged, in flight order."""
        rep = self.controller.report
        if rep is None:
            return []
        order = {pid: i for i, pid in enumerate(p.id for strip in self.controller.project.strips() for p in strip)}
        items = sorted({(ph, pt) for ph, pt, _axis in rep.residuals.flagged_axes},
                       key=lambda k: (order.get(k[0], 1 << 30), k[1]))
        return items

    def step_flagged(self, delta: int):
        """F3 / Shift+F3: make the next (previous) flagged observation current and drive to it."""
        items = self.flagged_observations()
        c = self.controller
        if not items:
            self.show_message("info", "no flagged observations" if c.report is not None else "no solve yet (F5)")
            return None
        key = (c.current_photo_id, c.current_point_id)
        i = items.index(key) + delta if key in items else (0 if delta > 0 else len(items) - 1)
        photo_id, point_id = items[i % len(items)]
        c.set_current_photo(photo_id)
        c.set_current_point(point_id)
        self.measure.drive_to(point_id)
        k = items.index((photo_id, point_id)) + 1
        self.statusBar().showMessage(f"flagged {k} of {len(items)}: {point_id} on {photo_id}", 6000)
        return photo_id, point_id

    def choose_snap_template(self, photo_id=None) -> str:
        """The photo snapping takes its template from ('' = automatic: the best-checked measurement)."""
        from PySide6.QtWidgets import QInputDialog

        c = self.controller
        if photo_id is None:
            holders = [p.id for p in c.project.photos if p.find(c.current_point_id, "tie") is not None]
            auto = "automatic (the best-checked measurement)"
            item, ok = QInputDialog.getItem(self, "Snap template",
                                            f"Match {c.current_point_id or 'the current point'} from the photo:",
                                            [auto] + holders, 0, False)
            if not ok:
                return c.snap_template_photo
            photo_id = "" if item == auto else item
        c.snap_template_photo = photo_id
        self.statusBar().showMessage(f"snap template: {photo_id or 'automatic'}", 5000)
        return photo_id

    def drive_to(self) -> dict:
        """G: the panes centre on the current point; says so when it is nowhere to be seen."""
        c = self.controller
        if not c.current_point_id:
            self.show_message("warning", "Drive to: no current point (type its id or click a mark)")
            return {}
        done = self.measure.drive_to(c.current_point_id)
        if not done:
            self.show_message("warning", f"Drive to: {c.current_point_id} is neither measured nor predicted on "
                                         "these photos (orient the photos or give a terrain height)")
        return done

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
        from triplet_at.app.gui.measure_panel import RESIDUAL_PX_PER_UM

        self.measure.set_residual_px_per_um((self._vector_scale or RESIDUAL_PX_PER_UM) if on else 0.0)

    def vector_exaggeration_box(self):
        """The one control of the residual vectors' length: the Plots dock's exaggeration (× 3000
        default), which the photos follow too ([ and ] halve and double it)."""
        return self.analysis.plots.exaggeration

    def _on_exaggeration(self, value: float) -> None:
        from triplet_at.app.gui.measure_panel import RESIDUAL_PX_PER_UM

        self._vector_scale = RESIDUAL_PX_PER_UM * value / DEFAULT_EXAGGERATION
        if self.act_vectors.isChecked():
            self.measure.set_residual_px_per_um(self._vector_scale)

    def _scale_vectors(self, factor: float) -> None:
        box = self.vector_exaggeration_box()
        box.setValue(box.value() * factor)  # (clamped by the box's range); the photos follow
        self.act_vectors.setChecked(True)
        self._on_exaggeration(box.value())
        self.statusBar().showMessage(f"residual vectors × {box.value():g}", 4000)

    def _toggle_snap(self, on: bool) -> None:
        from triplet_at.app.view.snapping import make_snapper

        self.measure.snap = make_snapper(self.controller, self.measure) if on else None

    def _on_solved(self) -> None:
        """A solve the operator started has finished: the residual tables come forward, with room."""
        from triplet_at.app.gui.analysis import bring_results_forward

        bring_results_forward(self, SOLVED_BOTTOM_FRACTION)

    # ------------------------------------------------------------------ autosave and stale results
    def _autosave_soon(self, edit: bool) -> None:
        """After an edit the recovery copy is written at once (while that is quick), else debounced:
        a crash (kill -9) right after an edit loses nothing the recovery offer cannot bring back."""
        try:
            if not self.controller.is_modified():
                return
        except RuntimeError:  # the stack emits while it is destroyed with the window
            return
        if edit and self._autosave_seconds < AUTOSAVE_AT_ONCE_S:
            self._autosave_now()
        else:
            self._autosave_timer.start()  # (re)started: the last of a burst of changes is written

    def _autosave_now(self) -> None:
        import time

        self._autosave_timer.stop()
        t0 = time.perf_counter()
        if self.autosaver.autosave() is not None:
            self._autosave_seconds = time.perf_counter() - t0

    def _update_stale(self) -> None:
        """The status bar says whether the stored solve is the document's (core.solve_state)."""
        states = self.controller.result_states()
        stale = [m for m, st in states.items() if st]
        if stale:
            self.stale_label.setText(f"stored {', '.join(stale)}: STALE")
            self.stale_label.setStyleSheet("color: #c0392b;")
            self.stale_label.setToolTip("The document changed after the stored solve; Solve (F5) updates it")
        elif states:
            self.stale_label.setText("stored solve: current" if any(v is False for v in states.values())
                                     else "stored solve: state unknown")
            self.stale_label.setStyleSheet("")
            self.stale_label.setToolTip("")
        else:
            self.stale_label.setText("")
        # as wide as its text: a crowded status bar (a long solve text) must not cut "current" or "STALE"
        self.stale_label.setMinimumWidth(max(120, self.stale_label.fontMetrics().horizontalAdvance(
            self.stale_label.text()) + 8))
        self.results.show_results()

    # ------------------------------------------------------------------ closing
    def childEvent(self, event) -> None:  # noqa: N802
        """The tab bars of tabbed docks (made by QMainWindow whenever docks are tabbed, restored or dragged) show
        whole titles and scroll when they do not fit: elided, the right column read 'Image ...', 'Ground ...',
        'Ca...', 'I...' once the automatic measurement took a tab."""
        super().childEvent(event)
        child = event.child()
        if event.polished() and isinstance(child, QTabBar):
            child.setElideMode(Qt.TextElideMode.ElideNone)
            child.setUsesScrollButtons(True)

    def closeEvent(self, event: QCloseEvent) -> None:  # noqa: N802
        if not self.maybe_save():
            event.ignore()
            return
        self.results.shutdown()
        self.autosaver.stop()
        self._autosave_timer.stop()
        self.autosaver.discard()
        self.save_layout()
        self.log_panel.detach()
        event.accept()


def _mtime(path: Path) -> str:
    import datetime

    return datetime.datetime.fromtimestamp(path.stat().st_mtime).strftime("%Y-%m-%d %H:%M:%S")
