"""The 3D strip model dock (pyvistaqt): the scene of ``triplet_at.app.view.scene3d`` in a
``QtInteractor``, created only when the dock is first shown; picking a point there makes it the
current point, and the current point chosen elsewhere is highlighted here.
"""
from __future__ import annotations

import logging
from typing import Optional

import numpy as np

from triplet_at.app.view.scene3d import (BACKGROUND_RGB, Scene, add_scene, build_scene, render_offscreen, set_view)

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- the dock widget
def _qt():
    from PySide6.QtCore import Qt, QTimer
    from PySide6.QtWidgets import (QCheckBox, QComboBox, QDoubleSpinBox, QHBoxLayout, QLabel, QPushButton,
                                   QVBoxLayout, QWidget)

    return Qt, QTimer, QCheckBox, QComboBox, QDoubleSpinBox, QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget


def make_view_class():
    """The Qt widget class (defined lazily: this module's scene functions need no Qt)."""
    Qt, QTimer, QCheckBox, QComboBox, QDoubleSpinBox, QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget = _qt()
    from triplet_at.app.gui.widgets import RefreshLater, panel_layout

    class StripModelView(QWidget):
        """The 3D strip model in a pyvistaqt interactor (created on first show)."""

        def __init__(self, controller, parent=None):
            super().__init__(parent)
            self.controller = controller
            self.interactor = None
            self.static = None  # a QLabel with an off-screen rendering where no OpenGL widget can be made
            self.static_image = None  # its last rendering (an RGB array); None while nothing is shown
            self._unavailable = ""
            self.scene: Optional[Scene] = None
            self.colour_box = QComboBox()
            self.colour_box.addItem("colour by role", "role")
            self.colour_box.addItem("colour by residual |w|", "residual")
            self.terrain_box = QCheckBox("terrain")
            self.terrain_box.setChecked(True)
            self.ellipsoid_box = QCheckBox("error ellipsoids ×")
            self.ellipsoid_scale = QDoubleSpinBox()
            self.ellipsoid_scale.setRange(1, 100000)
            self.ellipsoid_scale.setDecimals(0)
            self.ellipsoid_scale.setValue(1000)
            self.ellipsoid_box.setToolTip("Exaggerated 1-σ ellipsoids of the points (bundle only)")
            self.reset_button = QPushButton("Reset view")
            self.top_button = QPushButton("Top")
            self.info = QLabel("")
            self.info.setTextFormat(Qt.TextFormat.PlainText)
            row = QHBoxLayout()
            row.setContentsMargins(0, 0, 0, 0)
            for w in (self.colour_box, self.terrain_box, self.ellipsoid_box, self.ellipsoid_scale, self.top_button,
                      self.reset_button):
                row.addWidget(w)
            row.addWidget(self.info, 1)
            self.placeholder = QLabel("The 3D model appears here after a solve.")
            self.placeholder.setAlignment(Qt.AlignmentFlag.AlignCenter)
            self.body = QVBoxLayout()
            self.body.addWidget(self.placeholder, 1)
            lay = panel_layout(self)
            lay.addLayout(row)
            lay.addLayout(self.body, 1)
            self.schedule_refresh = RefreshLater(self.refresh, self)
            self._fresh_view = True
            for sig in (self.colour_box.currentIndexChanged, self.terrain_box.toggled, self.ellipsoid_box.toggled,
                        self.ellipsoid_scale.valueChanged):
                sig.connect(lambda *_: self.schedule_refresh())
            self.reset_button.clicked.connect(lambda: self._view("oblique"))
            self.top_button.clicked.connect(lambda: self._view("top"))
            controller.report_changed.connect(self._on_new_report)
            controller.project_replaced.connect(self._on_new_report)
            controller.current_point_changed.connect(lambda _p: self.schedule_refresh())

        def showEvent(self, event):  # noqa: N802
            super().showEvent(event)
            self.ensure_interactor()
            self.schedule_refresh()

        def ensure_interactor(self) -> bool:
            """Create the VTK interactor (once); False where no OpenGL widget can be made (the
            off-screen platform, a remote display): the view then shows static off-screen renders."""
            if self.interactor is not None:
                return True
            if self._unavailable or getattr(self, "_creating", False):
                return False  # (the interactor's constructor shows widgets: no second one from showEvent)
            self._creating = True
            try:
                return self._make_interactor()
            finally:
                self._creating = False

        def _make_interactor(self) -> bool:
            from PySide6.QtGui import QGuiApplication

            if QGuiApplication.platformName() in ("offscreen", "minimal"):
                self._unavailable = f"no OpenGL widgets on the {QGuiApplication.platformName()} platform"
            else:
                # the interactor is made inside a holder: a constructor that fails half-way (no GLX on
                # the display) leaves a child widget behind, which is deleted with the holder
                holder = QWidget(self)
                try:
                    from pyvistaqt import QtInteractor

                    # no periodic re-render (pyvistaqt's default is 5 per second, ~10 % of a core at
                    # idle): the scene is rendered when it changes (render() below) and on paint
                    self.interactor = QtInteractor(holder, auto_update=False)
                    self.interactor.set_background(tuple(c / 255 for c in BACKGROUND_RGB))
                except Exception as exc:  # noqa: BLE001 - no OpenGL: static pictures instead
                    log.debug("no 3D interactor", exc_info=True)
                    self._unavailable = str(exc) or type(exc).__name__
                    self.interactor = None
                    holder.hide()
                    holder.deleteLater()
                else:
                    self.interactor.setParent(self)
                    holder.deleteLater()
            if self.interactor is None:
                log.info("3D view: static renderings (%s)", self._unavailable)
                self.placeholder.hide()
                self.static = QLabel()
                self.static.setAlignment(Qt.AlignmentFlag.AlignCenter)
                self.static.setMinimumSize(200, 150)
                self.static.setToolTip(f"static rendering: {self._unavailable}")
                self.body.addWidget(self.static, 1)
                return False
            self.placeholder.hide()
            self.body.addWidget(self.interactor, 1)
            try:
                self.interactor.enable_point_picking(self._picked, left_clicking=True, show_message=False,
                                                     show_point=False, pickable_window=False)
            except Exception as exc:  # noqa: BLE001
                log.debug("no picking: %s", exc)
            return True

        def resizeEvent(self, event):  # noqa: N802 - a static picture is rendered at the widget's size
            super().resizeEvent(event)
            if self.static is not None and self.scene is not None:
                if not hasattr(self, "_resize_timer"):
                    self._resize_timer = QTimer(self)
                    self._resize_timer.setSingleShot(True)
                    self._resize_timer.setInterval(200)
                    self._resize_timer.timeout.connect(self._render_static)
                self._resize_timer.start()

        def _on_new_report(self) -> None:
            self._fresh_view = True
            self.schedule_refresh()

        def build(self) -> Optional[Scene]:
            c = self.controller
            if c.report is None:
                return None
            return build_scene(c.project, c.report, c.current_point_id, self.colour_box.currentData(),
                               self.terrain_box.isChecked(),
                               self.ellipsoid_scale.value() if self.ellipsoid_box.isChecked() else 0.0)

        def refresh(self) -> None:
            if not self.isVisible():
                return
            try:
                self.scene = self.build()
            except Exception as exc:  # noqa: BLE001
                self.info.setText(f"cannot build the 3D model: {exc}")
                log.warning("cannot build the 3D model: %s", exc)
                return
            if self.scene is None:  # a new or another project: the last one's model goes
                self.info.setText("no solve yet")
                if self.interactor is not None:
                    self.interactor.clear_actors()
                    self.interactor.render()
                elif self.static is not None:
                    self.static.clear()
                    self.static_image = None
                return
            rep = self.controller.report
            self.info.setText(f"{rep.method}: {len(self.scene.camera_ids)} stations, {len(self.scene.point_ids)} points"
                              + (f"; selected {self.scene.selected_point}" if self.scene.selected_point else ""))
            if self.interactor is None:
                self._render_static()
                return
            cam = None if self._fresh_view else self.interactor.camera_position
            self.interactor.clear_actors()
            add_scene(self.interactor, self.scene)
            if cam is None:
                set_view(self.interactor, self.scene, "oblique")
                self._fresh_view = False
            else:
                self.interactor.camera_position = cam
            self.interactor.render()

        def _render_static(self, view: str = "oblique") -> None:
            if self.static is None or self.scene is None:
                return
            from PySide6.QtGui import QImage, QPixmap

            w, h = max(self.static.width(), 320), max(self.static.height(), 200)
            try:
                img = np.ascontiguousarray(render_offscreen(self.scene, size=(w, h), view=view))
            except Exception as exc:  # noqa: BLE001
                self.static.setText(f"3D view unavailable: {exc}")
                return
            self.static_image = img
            q = QImage(img.data, img.shape[1], img.shape[0], 3 * img.shape[1], QImage.Format.Format_RGB888).copy()
            self.static.setPixmap(QPixmap.fromImage(q))

        def _view(self, view: str) -> None:
            if self.interactor is not None and self.scene is not None:
                set_view(self.interactor, self.scene, view)
                self.interactor.render()
            elif self.static is not None:
                self._render_static(view)

        def _picked(self, point, *args) -> None:
            if self.scene is None or point is None:
                return
            q = self.scene.nearest_point(point)
            if q:
                self.controller.set_current_point(q)

        def closeEvent(self, event):  # noqa: N802
            if self.interactor is not None:
                self.interactor.close()
            super().closeEvent(event)

    return StripModelView
