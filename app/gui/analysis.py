"""Visual blunder rejection in the main window: the residual tables, the plots and the 3D
strip model as docks, the automatic re-solve after each accept/reject, the method
comparison in the background and File -> Export report.

``install_analysis_docks(window, controller)`` is the one call the main window makes; it
uses only the controller's public pieces (``report``, ``report_changed``, ``push``, the
current photo/point) and the window's ``measure`` panel, ``docks`` and menu bar.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable, Optional

from PySide6.QtCore import QObject, Qt, QTimer, Signal
from PySide6.QtGui import QAction
from PySide6.QtWidgets import QDockWidget, QFileDialog

from triplet_at.app.gui.plots import AnalysisPlots
from triplet_at.app.gui.residuals_panel import ResidualsPanel
from triplet_at.app.gui.solve_worker import SolveRunner
from triplet_at.app.gui.widgets import scrolled

log = logging.getLogger(__name__)

RESOLVE_CHANGES = ("measurement_state", "measurement_moved", "measurement_added", "measurement_removed",
                   "measurement_renamed", "point_changed", "settings_changed", "camera_changed", "photo_changed",
                   "photos_changed", "cameras_changed", "content_replaced")


class AutoResolver(QObject):
    """Re-solve in the background, debounced, after the document changes -- once there is a
    report to update. The new report replaces ``controller.report`` (the solve of the
    current document state) and its summary replaces the stored one (``controller.store_quietly``:
    not an undo step, so that the undo stack holds the operator's edits only), so that what is
    saved is what is shown. A project opened with a stored solve is solved once more in the
    background with that method (``restore``), so that its residual tables come back."""

    state_changed = Signal(str)  # "re-solving triplets", "triplets: sigma0 0.85 in 14 ms", "failed: ..."
    resolved = Signal(object)  # the new report

    def __init__(self, controller, delay_ms: int = 150, solve: Optional[Callable] = None, parent=None):
        super().__init__(parent or controller)
        self.controller = controller
        self.enabled = True
        self.solve = solve  # tests may install a stage; None: core.solve.solve_project
        self.runner: Optional[SolveRunner] = None
        self.timer = QTimer(self)
        self.timer.setSingleShot(True)
        self.timer.setInterval(delay_ms)
        self.timer.timeout.connect(self.start)
        self._again = False
        self.last_error = ""
        self.runs = 0
        controller.document_changed.connect(self._on_change)
        controller.project_replaced.connect(self._on_replaced)

    def _on_change(self, change) -> None:
        if self.enabled and self.controller.report is not None and change.what in RESOLVE_CHANGES:
            self.timer.start()

    def _on_replaced(self) -> None:
        self.timer.stop()
        self._again = False
        if self.controller.report is None and self.stored_method():
            QTimer.singleShot(0, self.restore)

    def stored_method(self) -> str:
        from triplet_at.core.report import stored_solution

        method, _photos, _points = stored_solution(self.controller.project.results)
        return method or ""

    def restore(self) -> bool:
        """Solve with the stored method to rebuild the report (the residual tables) of an opened project."""
        method = self.stored_method()
        if not self.enabled or not method or self.controller.report is not None or self.is_running():
            return False
        return self._run(method, restoring=True)

    def is_running(self) -> bool:
        return self.runner is not None and self.runner.running

    def start(self) -> bool:
        """Re-solve now with the method of the last report (queued if one is running)."""
        rep = self.controller.report
        if rep is None or not self.controller.project.photos:
            return False
        if self.is_running():
            self._again = True
            return False
        self._again = False
        return self._run(rep.method, restoring=False)

    def _run(self, method: str, restoring: bool) -> bool:
        self._restoring = restoring
        self.runner = SolveRunner(self.controller.project, method, self.solve, self)
        self.runner.succeeded.connect(self._on_success)
        self.runner.failed.connect(self._on_failed)
        self.runner.done.connect(self._on_done)
        self.state_changed.emit(f"{'restoring' if restoring else 're-solving'} {method}")
        self.runner.start()
        return True

    def _on_success(self, method: str, report) -> None:
        self.runs += 1
        self.last_error = ""
        if self._again:  # the document changed meanwhile: this report is already stale
            return
        self.controller.report = report
        if not getattr(self, "_restoring", False):
            self.controller.store_quietly(method, report)  # the stored result is the shown one
        self.controller.report_changed.emit()
        self.state_changed.emit(f"{method}: σ0 {report.sigma0:.3f}, {len(report.residuals.flagged_axes)} flagged, "
                                f"{report.solve_seconds * 1e3:.0f} ms")
        self.resolved.emit(report)

    def _on_failed(self, method: str, text: str) -> None:
        self.last_error = text
        self.state_changed.emit(f"{method} re-solve failed: {text}")
        self.controller.message.emit("warning", f"automatic {method} re-solve failed: {text}")

    def _on_done(self) -> None:
        if self._again:
            QTimer.singleShot(0, self.start)

    def shutdown(self) -> None:
        self.timer.stop()
        if self.runner is not None and self.runner.running:
            self.runner.wait(5000)


def _compare(project, method, progress=None, cancelled=None):
    from triplet_at.core.comparison import compare_methods

    return compare_methods(project, progress=progress, cancelled=cancelled)


class ComparisonRunner(QObject):
    """All four methods on a copy of the project, in a worker thread."""

    finished = Signal(object)  # list[MethodResult]
    failed = Signal(str)

    def __init__(self, controller, parent=None):
        super().__init__(parent or controller)
        self.controller = controller
        self.runner: Optional[SolveRunner] = None
        self.results = None

    def start(self) -> bool:
        if self.runner is not None and self.runner.running:
            return False
        self.runner = SolveRunner(self.controller.project, "comparison", _compare, self)
        self.runner.succeeded.connect(lambda _m, results: self._done(results))
        self.runner.failed.connect(lambda _m, text: self.failed.emit(text))
        self.runner.start()
        return True

    def _done(self, results) -> None:
        self.results = results
        self.finished.emit(results)

    def shutdown(self) -> None:
        if self.runner is not None and self.runner.running:
            self.runner.wait(10000)


class Analysis(QObject):
    """What ``install_analysis_docks`` built (the window keeps it as ``window.analysis``)."""

    def __init__(self, window, controller):
        super().__init__(window)
        self.window = window
        self.controller = controller
        self.residuals = ResidualsPanel(controller)
        self.plots = AnalysisPlots(controller)
        self.resolver = AutoResolver(controller, parent=self)
        self.comparison = ComparisonRunner(controller, parent=self)
        from triplet_at.app.gui.model3d import make_view_class

        self.model3d = make_view_class()(controller)
        self.residuals.centre_requested.connect(self._centre)
        self.resolver.state_changed.connect(self._on_state)
        self.residuals.resolving = lambda: self.resolver.is_running() or self.resolver.timer.isActive()
        self.resolver.state_changed.connect(lambda _text: self.residuals.refresh_status())
        self.plots.comparison.compare_requested.connect(self.compare)
        self.comparison.finished.connect(self.plots.set_comparison)
        self.comparison.failed.connect(lambda t: controller.message.emit("warning", f"comparison failed: {t}"))

    def _centre(self, photo_id: str, point_id: str) -> None:
        measure = getattr(self.window, "measure", None)
        if measure is not None and point_id:
            measure.centre_point(point_id)

    def _on_state(self, text: str) -> None:
        label = getattr(self.window, "solve_label", None)
        if label is not None:
            label.setText(text)

    def compare(self) -> bool:
        ok = self.comparison.start()
        if ok:
            self.plots.comparison.note.setText("comparing pairs, triplets, quadruplets and the bundle…")
        return ok

    def export_report(self, path=None, with_3d: bool = True) -> Optional[Path]:
        """File -> Export report…: the HTML report of the last solve (and the comparison, if any)."""
        c = self.controller
        if c.report is None:
            c.message.emit("warning", "solve first: the report describes the last solve")
            return None
        if path is None:
            start = str((c.path.with_suffix(".html")) if c.path else Path.cwd() / "report.html")
            path, _ = QFileDialog.getSaveFileName(self.window, "Export report", start, "HTML (*.html)")
            if not path:
                return None
        from triplet_at.app.view.report_export import write_report

        try:
            written = write_report(c.project, c.report, path, comparison=self.comparison.results, with_3d=with_3d)
        except OSError as exc:
            c.message.emit("error", f"cannot write {path}: {exc}")
            return None
        c.message.emit("info", f"report written to {written}")
        return written

    def shutdown(self) -> None:
        self.resolver.shutdown()
        self.comparison.shutdown()

    def eventFilter(self, obj, event):  # noqa: N802 - the window closes: stop the background solves
        from PySide6.QtCore import QEvent

        if obj is self.window and event.type() == QEvent.Type.Close:
            self.shutdown()
        return False


def install_analysis_docks(window, controller) -> Analysis:
    """Add the residual tables, plots and 3D model docks, the automatic re-solve and
    File -> Export report… to ``window``."""
    a = Analysis(window, controller)
    B = Qt.DockWidgetArea.BottomDockWidgetArea
    docks = getattr(window, "docks", None)
    if docks is None:
        docks = window.docks = {}
    made = []
    for name, title, widget, area in (("residualsDock", "Residuals", a.residuals, B),
                                      ("plotsDock", "Plots", a.plots, B),
                                      ("model3dDock", "3D model", a.model3d, B)):
        dock = QDockWidget(title, window)
        dock.setObjectName(name)
        dock.setWidget(scrolled(widget))  # the docks must not raise the window's minimum size
        window.addDockWidget(area, dock)
        docks[name] = dock
        made.append(dock)
        if name != "residualsDock":  # a plot or the 3D model taken out of the dock area opens big
            dock.topLevelChanged.connect(lambda floating, d=dock: floating and QTimer.singleShot(
                0, lambda: open_big(window, d)))
    neighbour = docks.get("resultsDock")
    if neighbour is not None:
        # tabified once the window has laid out its own docks (tabifying during its construction
        # leaves a stray tab bar and squeezes the left column); a restored layout overrides this
        for d in made:
            d.hide()

        def tabify():
            from PySide6.QtCore import QSettings

            state = QSettings().value("window/state")
            if state is not None and b"residualsDock" in bytes(state):
                return  # the window restored the operator's own layout of these docks
            for d in made:
                d.show()
            arrange_bottom(window, docks)
            if hasattr(window, "_default_state"):
                window._default_state = window.saveState()  # View -> Reset layout comes back here

        QTimer.singleShot(0, tabify)
    a.act_export = QAction("Export &report…", window)
    a.act_export.setStatusTip("Write the HTML report of the last solve")
    a.act_export.triggered.connect(lambda: a.export_report())
    a.act_compare = QAction("&Compare methods", window)
    a.act_compare.setStatusTip("Solve with every method in the background and compare the check points")
    a.act_compare.triggered.connect(a.compare)
    a.act_auto = QAction("Re-solve &automatically after accept/reject", window)
    a.act_auto.setCheckable(True)
    a.act_auto.setChecked(True)
    a.act_auto.toggled.connect(lambda on: setattr(a.resolver, "enabled", bool(on)))
    # the window builds its menus after its docks: add the actions once they exist
    if not _add_menu_actions(window, a, made):
        QTimer.singleShot(0, lambda: _add_menu_actions(window, a, made))
    window.installEventFilter(a)
    window.analysis = a
    return a


FLOATING_FRACTION = 0.75  # of the window: the size a plot or the 3D model takes when floated


def open_big(window, dock) -> None:
    """A floated (float button, double-click on its title) plots or 3D dock: three quarters of the window,
    over its centre -- docked they share the bottom strip and are small. Not while a mouse button is down (a
    drag out of the dock area is the operator's own placing), nor when it is already that big (a restored
    layout's floating dock keeps its size)."""
    from PySide6.QtWidgets import QApplication

    if not dock.isFloating() or QApplication.mouseButtons() != Qt.MouseButton.NoButton:
        return
    w, h = int(window.width() * FLOATING_FRACTION), int(window.height() * FLOATING_FRACTION)
    if dock.width() >= w and dock.height() >= h:
        return
    centre = window.geometry().center()
    dock.setGeometry(centre.x() - w // 2, centre.y() - h // 2, w, h)


ANALYSIS_WIDTH_FRACTION = 0.64  # of the bottom area: residual tables / plots / 3D; the rest solve / log


def arrange_bottom(window, docks) -> None:
    """The bottom area: the residual tables, plots and 3D model tabbed on the wide left, the
    solve summary (with the log behind it) on the right -- so that the tables and the
    method's count table and warnings are read side by side."""
    H, B = Qt.Orientation.Horizontal, Qt.DockWidgetArea.BottomDockWidgetArea
    res, solve = docks["residualsDock"], docks["resultsDock"]
    log_dock = docks.get("logDock")
    solution = docks.get("solutionDock")  # the adjusted points and orientations (app.results_tables)
    group = [d for d in (res, docks["plotsDock"], docks["model3dDock"], solve, log_dock, solution) if d is not None]
    # built afresh (re-tabifying docks already split leaves stray tab bars in QMainWindow)
    for d in group:
        window.removeDockWidget(d)
    window.addDockWidget(B, res, H)
    window.addDockWidget(B, solve, H)
    window.tabifyDockWidget(res, docks["plotsDock"])
    window.tabifyDockWidget(docks["plotsDock"], docks["model3dDock"])
    if log_dock is not None:
        window.tabifyDockWidget(solve, log_dock)
    if solution is not None:
        window.tabifyDockWidget(log_dock or solve, solution)
    for d in group:
        d.show()
    res.raise_()
    solve.raise_()
    window.resizeDocks([res], [int(getattr(window, "bottom_height_px", 250))], Qt.Orientation.Vertical)
    width = max(400, window.width())
    window.resizeDocks([res, solve], [int(ANALYSIS_WIDTH_FRACTION * width), int((1 - ANALYSIS_WIDTH_FRACTION) * width)],
                       H)


def bring_results_forward(window, fraction: float = 0.42) -> None:
    """After a solve: the residual tables in front, the bottom area at least ``fraction`` of the
    window's height (the operator reads the tables now, not the photos)."""
    docks = getattr(window, "docks", {})
    res = docks.get("residualsDock")
    if res is None:
        return
    if not res.isVisible():
        res.show()
    res.raise_()
    target = int(fraction * window.height())
    if res.height() < target and not res.isFloating():
        window.resizeDocks([res], [target], Qt.Orientation.Vertical)
    analysis = getattr(window, "analysis", None)
    if analysis is not None:  # the keyboard goes to the table: arrows choose a row, Space rejects it
        panel = analysis.residuals
        panel.views[panel.TABLES[panel.tabs.currentIndex()]].setFocus(Qt.FocusReason.OtherFocusReason)


def _add_menu_actions(window, a: Analysis, docks) -> bool:
    """File -> Export report… (before Quit), Solve -> Compare / automatic re-solve, the docks in View."""
    menus = {m.title().replace("&", ""): m for m in (act.menu() for act in window.menuBar().actions()) if m is not None}
    f = menus.get("File")
    if f is None:
        return False
    if a.act_export not in f.actions():
        quit_action = next((x for x in f.actions() if x.text().replace("&", "").startswith("Quit")), None)
        if quit_action is not None:
            f.insertAction(quit_action, a.act_export)
            f.insertSeparator(quit_action)
        else:
            f.addAction(a.act_export)
    v = menus.get("View")
    if v is not None:
        present = set(v.actions())
        missing = [d.toggleViewAction() for d in docks if d.toggleViewAction() not in present]
        if missing:
            v.addSeparator()
            v.addActions(missing)
    s = menus.get("Solve")
    if s is not None and a.act_compare not in s.actions():
        s.addSeparator()
        s.addAction(a.act_compare)
        s.addAction(a.act_auto)
    return True
