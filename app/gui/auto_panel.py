"""The "Automatic" dock: measure fiducials and find tie points automatically, off the GUI thread.

The panel only *calls* the Qt-free stages (``core.auto.fiducials.measure_fiducials``,
``core.auto.ties.find_tie_points``, ``core.auto.hand_check.check_hand_measurements``) through the worker-thread runner of the solves
(``app.solve_worker.SolveRunner``: a copy of the project, progress, Cancel). The result comes
back to the GUI thread and is applied as one undoable command (a hand measurement is never
replaced); the photos needing review are listed, a click shows the photo. The review queue of
the automatic points (``app.auto_review.ReviewQueue``) sits under it.
"""
from __future__ import annotations

import logging
from typing import Callable, Optional

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (QComboBox, QDockWidget, QFormLayout, QGroupBox, QHBoxLayout, QLabel,
                               QListWidget, QListWidgetItem, QProgressBar, QPushButton, QSpinBox, QWidget)

from triplet_at.app.gui.auto_review import ReviewQueue
from triplet_at.app.gui.plain_text import tip
from triplet_at.app.gui.solve_worker import SolveRunner
from triplet_at.app.gui.widgets import panel_layout, problem_label

log = logging.getLogger(__name__)

SCOPES = ("current photo", "current triplet", "all photos")


def pyramid_opener(controller) -> Callable:
    """photo -> the photo's image pyramid (built in the calling thread when it is not cached yet)."""
    from triplet_at.app.view.image_pyramid import ImagePyramid, ImagePyramidError

    def open_photo(photo):
        path = controller.image_path(photo)
        if path is None:
            raise OSError(f"photo {photo.id}: no image file in the project")
        try:
            return ImagePyramid.open(path, background=False)
        except ImagePyramidError as exc:
            raise OSError(f"photo {photo.id}: {exc}") from exc

    return open_photo


class AutoPanel(QWidget):
    """Buttons, options, progress and Cancel of the automatic measurement; the photos to review."""

    finished = Signal(str, object)  # "fiducials" | "ties" | "check", the run report

    def __init__(self, controller, parent=None, opener: Optional[Callable] = None):
        super().__init__(parent)
        self.controller = controller
        self.opener = opener or pyramid_opener(controller)
        self.runner: Optional[SolveRunner] = None
        self.last_run = None
        lay = panel_layout(self)
        fid = QGroupBox("Fiducials")
        fl = QFormLayout(fid)
        self.scope = QComboBox()
        self.scope.addItems(SCOPES)
        self.scope.setCurrentIndex(2)
        fl.addRow("Photos", self.scope)
        self.btn_fiducials = QPushButton("Measure fiducials automatically")
        self.btn_fiducials.clicked.connect(self.measure_fiducials)
        fl.addRow(self.btn_fiducials)
        lay.addWidget(fid)
        tie = QGroupBox("Tie points")
        tl = QFormLayout(tie)
        self.per_area = QSpinBox()
        self.per_area.setRange(1, 50)
        self.per_area.setValue(5)
        self.per_area.setToolTip("points per von Gruber area (3 x 3 areas a photo)")
        self.max_per_photo = QSpinBox()
        self.max_per_photo.setRange(3, 2000)
        self.max_per_photo.setValue(60)
        tl.addRow("Per area", self.per_area)
        tl.addRow("Max per photo", self.max_per_photo)
        self.btn_ties = QPushButton("Find tie points automatically")
        self.btn_ties.clicked.connect(self.find_ties)
        tl.addRow(self.btn_ties)
        lay.addWidget(tie)
        self.btn_check = QPushButton("Check hand measurements by matching")
        self.btn_check.setToolTip("transfer every hand ray of a point on three or more photos onto its other photos "
                                  "and list the rays the others do not find: the photo at fault (nothing is changed)")
        self.btn_check.clicked.connect(self.check_hand)
        lay.addWidget(self.btn_check)
        row = QHBoxLayout()
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.btn_cancel = QPushButton("Cancel")
        self.btn_cancel.setEnabled(False)
        self.btn_cancel.clicked.connect(self.cancel)
        row.addWidget(self.progress, 1)
        row.addWidget(self.btn_cancel)
        lay.addLayout(row)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        lay.addWidget(self.status)
        self.problem = problem_label()
        lay.addWidget(self.problem)
        lay.addWidget(QLabel("Photos to review (click to show):"))
        self.review_list = QListWidget()
        self.review_list.setWordWrap(True)  # the reason is the end of a long line: read whole, not cut at the dock
        self.review_list.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.review_list.itemClicked.connect(lambda item: controller.set_current_photo(item.data(Qt.ItemDataRole.UserRole)))
        lay.addWidget(self.review_list, 1)

    def minimumSizeHint(self):  # noqa: N802
        """As tall as the wrapped status lines need at the panel's width: the splitter it sits in knows no
        height-for-width, and squeezed the spin boxes to a sliver when a run's summary took three lines."""
        hint = super().minimumSizeHint()
        lay = self.layout()
        if lay.hasHeightForWidth():
            hint.setHeight(max(hint.height(), lay.totalHeightForWidth(self.width()) - self._list_slack()))
        return hint

    def _list_slack(self) -> int:
        """What the review list's height adds beyond its minimum (it may shrink to that)."""
        return max(0, self.review_list.sizeHint().height() - self.review_list.minimumSizeHint().height())

    # -- running ----------------------------------------------------------------
    def scope_photo_ids(self) -> list[str]:
        c = self.controller
        which = self.scope.currentText()
        if which == "current photo":
            return [c.current_photo_id] if c.current_photo_id else []
        if which == "current triplet":
            return c.neighbours(c.current_photo_id)
        return c.project.photo_ids()

    def measure_fiducials(self, photo_ids: Optional[list[str]] = None) -> bool:
        from triplet_at.core.auto.fiducials import measure_fiducials

        ids = list(photo_ids) if photo_ids else self.scope_photo_ids()
        if not ids:
            self.problem.setText("no photo to measure: choose a current photo")
            return False
        opener = self.opener

        def job(project, _method, progress=None, cancelled=None):
            return measure_fiducials(project, opener, ids, progress=_fraction(progress), cancelled=cancelled)

        return self._start("fiducials", job, f"fiducials of {len(ids)} photo(s)")

    def find_ties(self) -> bool:
        from triplet_at.core.auto.ties import TieConfig, find_tie_points

        cfg = TieConfig(per_area=self.per_area.value(), max_per_photo=self.max_per_photo.value())
        opener = self.opener

        def job(project, _method, progress=None, cancelled=None):
            return find_tie_points(project, opener, cfg, progress=_fraction(progress), cancelled=cancelled)

        return self._start("ties", job, "tie points")

    def check_hand(self) -> bool:
        from triplet_at.core.auto.hand_check import check_hand_measurements

        opener = self.opener

        def job(project, _method, progress=None, cancelled=None):
            return check_hand_measurements(project, opener)

        return self._start("check", job, "the hand measurements")

    def _start(self, what: str, job, text: str) -> bool:
        if self.runner is not None and self.runner.running:
            self.problem.setText("automatic measurement is already running")
            return False
        self.problem.setText("")
        self.status.setText(f"measuring {text} ...")
        self.progress.setValue(0)
        self.runner = SolveRunner(self.controller.project, what, solve=job, parent=self)
        self.runner.progress.connect(lambda f, t: (self.progress.setValue(int(1000 * f)), self.status.setText(t)))
        self.runner.succeeded.connect(self._on_done)
        self.runner.failed.connect(lambda _w, msg: self._on_end(f"failed: {msg}", error=True))
        self.runner.cancelled.connect(lambda _w: self._on_end("cancelled: nothing changed"))
        self._set_running(True)
        self.runner.start()
        return True

    def cancel(self) -> None:
        if self.runner is not None:
            self.runner.cancel()

    def _set_running(self, on: bool) -> None:
        self.btn_cancel.setEnabled(on)
        self.btn_fiducials.setEnabled(not on)
        self.btn_ties.setEnabled(not on)
        self.btn_check.setEnabled(not on)

    def _on_end(self, text: str, error: bool = False) -> None:
        self._set_running(False)
        (self.problem if error else self.status).setText(text)

    def _on_done(self, what: str, run) -> None:
        from triplet_at.core.auto.fiducials import fiducial_commands
        from triplet_at.core.auto.ties import tie_commands

        self._set_running(False)
        self.progress.setValue(1000)
        self.last_run = run
        project = self.controller.project
        if what == "check":  # a check proposes nothing to apply: its suspect rays are listed
            self.status.setText(run.brief())
            self.review_list.clear()
            for ray in run.suspects:
                item = QListWidgetItem(ray.line())
                item.setData(Qt.ItemDataRole.UserRole, ray.photo_id)
                self.review_list.addItem(item)
            self.finished.emit(what, run)
            return
        try:
            cmd = fiducial_commands(project, run) if what == "fiducials" else tie_commands(project, run)
        except KeyError as exc:  # a photo deleted while the run went on
            self.problem.setText(f"the project changed during the run: {exc}")
            return
        if cmd is not None:
            self.controller.push(cmd)
        self.status.setText(run.brief())
        self.review_list.clear()
        if what == "fiducials":
            lines = [(res.line(), res.photo_id) for res in run.needing_review()]
        else:
            lines = [(text, text.split(":")[0].replace("photos ", "").replace("photo ", "").split(" and ")[0])
                     for text in run.problems]
        for text, pid in lines:
            item = QListWidgetItem(text)
            item.setData(Qt.ItemDataRole.UserRole, pid)
            item.setToolTip(tip(text))
            self.review_list.addItem(item)
        self.finished.emit(what, run)

    def wait(self, ms: int = 10000) -> bool:
        return self.runner.wait(ms) if self.runner is not None else True


def _fraction(progress):
    """triplet_at.core.auto's (done, total, what) -> the runner's (fraction, text)."""
    if progress is None:
        return None
    return lambda done, total, what: progress(done / max(1, total), what)


def install_auto_tools(window) -> QDockWidget:
    """The "Automatic" dock (panel + review queue) and its Measure-menu actions, on ``window``."""
    from PySide6.QtWidgets import QSplitter

    c = window.controller
    window.auto_panel = AutoPanel(c, window)
    window.auto_review = ReviewQueue(c, window)
    split = QSplitter(Qt.Orientation.Vertical)
    split.addWidget(window.auto_panel)
    split.addWidget(window.auto_review)
    from triplet_at.app.gui.widgets import scrolled  # the column it shares keeps its height: the panel scrolls instead

    dock = window._dock("autoDock", "Automatic measurement", scrolled(split), Qt.DockWidgetArea.RightDockWidgetArea, "Alt+A")
    # hidden until asked for (the menu actions, View, Alt+A): the default layout stays as it is; when shown it
    # takes a tab behind the camera dock so that the right column keeps its height
    behind = window.docks.get("cameraDock")
    if behind is not None:
        window.tabifyDockWidget(behind, dock)
        if window.docks.get("pointsDock") is not None:
            window.docks["pointsDock"].raise_()
    dock.hide()
    window.auto_panel.finished.connect(lambda _what, _run: window.auto_review.refresh())
    act_fid = QAction("Measure fiducials &automatically", window)
    act_fid.setShortcut(QKeySequence("Ctrl+Shift+F"))
    act_fid.triggered.connect(lambda: (dock.show(), dock.raise_(), window.auto_panel.measure_fiducials()))
    act_tie = QAction("Find &tie points automatically", window)
    act_tie.triggered.connect(lambda: (dock.show(), dock.raise_(), window.auto_panel.find_ties()))
    window.auto_actions = [act_fid, act_tie]
    for menu_action in window.menuBar().actions():
        menu = menu_action.menu()
        if menu is None:
            continue
        title = menu_action.text().replace("&", "")
        if title == "Measure":
            menu.addSeparator()
            menu.addAction(act_fid)
            menu.addAction(act_tie)
        elif title == "View":
            menu.addAction(dock.toggleViewAction())
    return dock
