"""The measurement view: one photo, or the triplet of the current photo and its neighbours.

Holds one or three ``PhotoView`` widgets (app.photo_view) and binds each to a photo
id: the views' requests (place, move, delete, nudge, rename, select) go to the
controller with that id; the marks are rebuilt from the document on every change.
A point selected in one view is centred in every view where it is measured or
predicted, so the triplet stays synchronised.
"""
from __future__ import annotations

import logging
import math
from typing import Optional

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import QInputDialog, QLabel, QSizePolicy, QSplitter, QVBoxLayout, QWidget

from triplet_at.core.formats.lines import measurement_kind
from triplet_at.core.report import FLAG_INACTIVE, FLAG_LEFT_OUT

from triplet_at.app.gui.docks.point_table import shown_kind
from triplet_at.app.gui.photo_view import PhotoView, PointMark
from triplet_at.app.gui.plain_text import elide, is_file, plain
from triplet_at.app.view.prediction import mm_to_pixel, pixel_to_mm_function, predict
from triplet_at.app.gui.widgets import RefreshLater, strip_number

log = logging.getLogger(__name__)

RESIDUAL_PX_PER_UM = 5.0  # residual vectors on the photos: screen px per µm of residual (any zoom)


DRIVE_MIN_ZOOM = 2.0  # Drive to shows the point at least this close (screen px per image px)


class _PhotoPane(QWidget):
    """A PhotoView with a title line naming its photo."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.photo_id = ""
        self.title = plain(QLabel())
        self.title.setObjectName("photoTitle")
        self.title.setStyleSheet("QLabel#photoTitle { font-weight: bold; padding: 2px 4px; }")
        # a long title (current, image missing) must not widen its pane: the triplet shares the width equally
        self.title.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.view = PhotoView(self)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addWidget(self.title)
        lay.addWidget(self.view, 1)
        self._image_key = None


class MeasurePanel(QWidget):
    """The central measurement view; ``triplet`` toggles one or three photos."""

    cursor_moved = Signal(str, float, float)  # photo id, x, y (px)

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.triplet = False
        self.snap = None  # callable(photo_id, x, y) -> (x, y) | None, installed by the window
        self.residual_px_per_um = RESIDUAL_PX_PER_UM  # 0: no residual vectors
        self.sync_zoom = True  # the panes of the triplet keep one zoom
        self.enhancements: dict = {}  # photo id -> app.enhancement.Enhancement (display only, this session)
        self._syncing = False
        self.splitter = QSplitter(Qt.Orientation.Horizontal, self)
        self.panes: list[_PhotoPane] = []
        for _ in range(3):
            pane = _PhotoPane(self.splitter)
            self._connect(pane)
            self.splitter.addWidget(pane)
            self.panes.append(pane)
        # the residual vectors' legend: one line under the panes (they share the vectors' scale), not
        # over an image, where it would hide marks; shown while vectors are drawn
        self.legend = plain(QLabel())
        self.legend.setObjectName("residualLegend")
        self.legend.setStyleSheet("QLabel#residualLegend { color: #333; padding: 1px 4px; }")
        self.legend.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.legend.hide()
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addWidget(self.splitter, 1)
        lay.addWidget(self.legend)
        self.schedule_refresh = RefreshLater(self.refresh, self)  # the many change events of a drag: one redraw
        self._shown: tuple = ()
        controller.document_changed.connect(lambda _c: self.schedule_refresh())
        controller.project_replaced.connect(self.rebind)
        controller.current_photo_changed.connect(lambda _p: self.rebind())
        controller.current_point_changed.connect(self._on_current_point)
        controller.mode_changed.connect(self._on_mode)
        controller.report_changed.connect(self.schedule_refresh)
        self.rebind()

    # ------------------------------------------------------------------ wiring
    def _connect(self, pane: _PhotoPane) -> None:
        v, c = pane.view, self.controller
        v.place_requested.connect(lambda x, y, p=pane: p.photo_id and self._place(p.photo_id, x, y))
        v.move_requested.connect(lambda pid, x, y, final, p=pane: p.photo_id and c.move(p.photo_id, pid, x, y, final))
        v.select_requested.connect(lambda pid, p=pane: self._select(p.photo_id, pid))
        v.delete_requested.connect(lambda pid, p=pane: p.photo_id and c.delete(p.photo_id, pid))
        v.nudge_requested.connect(lambda pid, dx, dy, p=pane: p.photo_id and c.nudge(p.photo_id, pid, dx, dy))
        v.rename_requested.connect(lambda pid, p=pane: p.photo_id and self._rename(p.photo_id, pid))
        v.cursor_moved.connect(lambda x, y, p=pane: self.cursor_moved.emit(p.photo_id, x, y))
        v.zoomed.connect(lambda p=pane: self._sync_zoom(p))

    def _place(self, photo_id: str, x: float, y: float) -> None:
        c = self.controller
        if self.snap is not None and c.mode == "measure":
            snapped = self.snap(photo_id, x, y)
            if snapped is not None:
                x, y = snapped
        c.place(photo_id, x, y)

    def _select(self, photo_id: str, point_id: str) -> None:
        if self.controller.mode != "fiducial":
            self.controller.set_current_point(point_id)
        self.centre_point(point_id, exclude=photo_id)

    def _rename(self, photo_id: str, point_id: str) -> None:
        new, ok = QInputDialog.getText(self, "Rename point", f"New id of {point_id} (on every photo):", text=point_id)
        if ok and new.strip() and new.strip() != point_id:
            self.controller.rename(None, point_id, new.strip())

    # ------------------------------------------------------------------ state
    def set_triplet(self, on: bool) -> None:
        self.triplet = bool(on)
        self.rebind()

    def visible_photo_ids(self) -> list[str]:
        c = self.controller
        if not c.current_photo_id:
            return []
        return c.neighbours(c.current_photo_id) if self.triplet else [c.current_photo_id]

    def views(self) -> list[PhotoView]:
        return [p.view for p in self.panes if p.isVisibleTo(self)]

    def view_for(self, photo_id: str) -> Optional[PhotoView]:
        for p in self.panes:
            if p.photo_id == photo_id and not p.isHidden():
                return p.view
        return None

    def rebind(self) -> None:
        """Assign photos to panes (after a change of the current photo or of the project)."""
        c = self.controller
        ids = self.visible_photo_ids()
        for i, pane in enumerate(self.panes):
            pid = ids[i] if i < len(ids) else ""
            pane.setVisible(bool(pid) or i == 0)
            pane.photo_id = pid
            pane.view.set_mode(c.mode)
            self._load_image(pane)
        shown = tuple(not p.isHidden() for p in self.panes)
        if shown != self._shown:
            self._shown = shown
            self.equalise()
        self.refresh()

    def equalise(self) -> None:
        """Give the visible photos equal widths (a triplet is compared side by side)."""
        shown = [not p.isHidden() for p in self.panes]
        n = max(1, sum(shown))
        total = sum(self.splitter.sizes()) or self.width()
        self.splitter.setSizes([total // n if v else 0 for v in shown])

    def _load_image(self, pane: _PhotoPane) -> None:
        c = self.controller
        if not pane.photo_id:
            pane.title.setText("no photo" if not c.project.photos else "")
            if pane._image_key is not None:
                pane.view.set_image(None)
                pane._image_key = None
            return
        photo = c.project.photo(pane.photo_id)
        cam = c.project.cameras.get(photo.camera_id)
        path = c.image_path(photo)
        size = tuple(cam.image_size_px) if cam is not None and cam.image_size_px else None
        exists = is_file(path)
        key = (str(path) if exists else None, size)
        if key != pane._image_key:
            pane.view.set_image(str(path) if exists else None, size)
            pane._image_key = key
            pane.view.fit()
        pixel_um = 1000.0 * cam.pixel_size_mm if cam is not None and cam.pixel_size_mm else 0.0
        pane.view.set_residual_scale(self.residual_px_per_um * pixel_um)
        pane.view.legend_px_per_um = self.residual_px_per_um
        pane.view.set_enhancement(self.enhancements.get(pane.photo_id))
        current = " (current)" if self.triplet and pane.photo_id == c.current_photo_id else ""
        missing = "" if exists else ("  — image missing: " + elide(photo.image or "none")) if photo.image else "  — no image"
        pane.title.setText(f"Photo {photo.id}  · strip {strip_number(photo.strip)} #{strip_number(photo.position)}{current}{missing}")

    def refresh(self) -> None:
        c = self.controller
        predicted = {}
        if c.current_point_id and c.mode != "fiducial":
            try:
                predicted = predict(c.project, c.current_point_id, c.report)
            except Exception as exc:  # noqa: BLE001 - a prediction never breaks the view
                log.debug("no prediction of %s: %s", c.current_point_id, exc)
        for pane in self.panes:
            if not pane.photo_id:
                pane.view.set_marks([])
                continue
            try:
                photo = c.project.photo(pane.photo_id)
            except KeyError:  # the photo vanished (undo of an import): rebind later
                QTimer.singleShot(0, self.rebind)
                return
            self._load_image(pane)
            pane.view.set_marks(self.marks_for(photo, predicted.get(photo.id)))
        self.show_legend()

    def resizeEvent(self, event):  # noqa: N802 - Qt's name: the long or the short legend
        super().resizeEvent(event)
        self.show_legend()

    def show_legend(self) -> None:
        """The legend of the vectors drawn in the panes shown (hidden when none is)."""
        text = next((t for t in (p.view.residual_legend(self.width() - 12) for p in self.panes
                                 if p.photo_id and not p.isHidden()) if t), "")
        self.legend.setText(text)
        self.legend.setVisible(bool(text))

    def marks_for(self, photo, predicted_xy=None) -> list[PointMark]:
        """The marks of one photo: points (or fiducials in fiducial mode), residuals, the prediction."""
        c = self.controller
        residuals = self._residuals_px(photo)
        to_mm = None
        marks = []
        point_ids = {m.point_id for m in photo.points()}
        for m in photo.measurements:
            fid = m.kind == "fiducial"
            if c.mode == "fiducial" and not fid:
                continue
            if c.mode != "fiducial" and fid and m.point_id in point_ids:
                continue  # a fiducial named like a point: ids must be unique in a view
            x, y = m.x, m.y
            if m.unit == "mm":
                to_mm = to_mm or pixel_to_mm_function(c.project, photo)
                if to_mm is None:
                    continue
                x, y = mm_to_pixel(to_mm, [[m.x, m.y]])[0]
            vector = residuals.get(m.point_id) if not fid else None
            marks.append(PointMark(point_id=m.point_id, x=float(x), y=float(y), kind=shown_kind(c.project, m),
                                   active=m.active,
                                   selected=(not fid and m.point_id == c.current_point_id),
                                   residual_px=vector[:2] if vector else None,
                                   residual_colour=vector[2] if vector else None,
                                   residual_label=vector[3] if vector else ""))
        if c.mode == "fiducial":
            marks += self._predicted_fiducials(photo)
        if predicted_xy is not None and photo.find(c.current_point_id, "tie") is None:
            kind = measurement_kind(c.project.point_role(c.current_point_id))
            marks.append(PointMark(point_id=c.current_point_id, x=predicted_xy[0], y=predicted_xy[1], kind=kind,
                                   predicted=True, selected=True))
        return marks

    def _predicted_fiducials(self, photo) -> list[PointMark]:
        """Where the fiducials not yet measured should be: the calibrated positions (mm) through
        the interior orientation of the measured ones (three or more), else through the pixel
        size about the image centre. The next one to measure is selected (the operator clicks it)."""
        c = self.controller
        cam = c.project.cameras.get(photo.camera_id)
        if cam is None or not cam.fiducials_mm:
            return []
        missing = [f for f in cam.fiducials_mm if photo.find(f, "fiducial") is None]
        if not missing:
            return []
        xy_mm = [cam.fiducials_mm[f] for f in missing]
        measured = [m for m in photo.fiducials() if m.active and m.point_id in cam.fiducials_mm]
        if len(measured) >= 3:
            try:
                px = mm_to_pixel(pixel_to_mm_function(c.project, photo), xy_mm)
            except Exception as exc:  # noqa: BLE001 - a degenerate fit: no guide, measuring still works
                log.debug("no fiducial prediction on %s: %s", photo.id, exc)
                return []
        elif cam.pixel_size_mm and cam.image_size_px:  # the principal point near the image centre
            w, h = cam.image_size_px
            px = [(w / 2 + x / cam.pixel_size_mm, h / 2 - y / cam.pixel_size_mm) for x, y in xy_mm]
        else:
            return []
        nxt = c.next_fiducial(photo.id)
        return [PointMark(point_id=f, x=float(x), y=float(y), kind="fiducial", predicted=True, selected=f == nxt)
                for f, (x, y) in zip(missing, px)]

    def set_residual_px_per_um(self, px_per_um: float) -> None:
        """Length of the residual vectors on the photos, screen px per µm (0 hides them)."""
        self.residual_px_per_um = max(0.0, float(px_per_um))
        self.refresh()

    def _residuals_px(self, photo) -> dict[str, tuple]:
        """Residuals of the last solve on this photo: point -> (vx, vy in image px, row down so y
        flips; colour by standardised residual; label, the size in µm of the flagged ones)."""
        from PySide6.QtGui import QColor

        from triplet_at.core import diagnostics as dg

        from triplet_at.app.gui.plots import BLUNDER_COLOUR, UNCHECKED_COLOUR, W_CLASSES, _bucket

        rep = self.controller.report
        cam = self.controller.project.cameras.get(photo.camera_id)
        if rep is None or cam is None or not cam.pixel_size_mm or self.residual_px_per_um <= 0:
            return {}
        scale = 1.0 / (cam.pixel_size_mm * 1000.0)
        crit = dg.report_critical_value(self.controller.project, rep)
        out = {}
        res = rep.residuals
        for i in range(len(res)):
            if res.photo_ids[i] != photo.id:
                continue
            vx, vy = (float(v) for v in res.v_um[i])
            if not (math.isfinite(vx) and math.isfinite(vy)):
                continue
            w = [abs(float(v)) for v in res.w[i] if math.isfinite(float(v))]
            flag = res.flags[i]
            label = ""
            if flag == "blunder":
                rgb = BLUNDER_COLOUR
                label = f"{math.hypot(vx, vy):.0f} µm"
            elif flag in (FLAG_INACTIVE, FLAG_LEFT_OUT) or not w:
                rgb = UNCHECKED_COLOUR
            else:
                rgb = W_CLASSES[_bucket(max(w), crit)][1]
                if max(w) > crit:
                    label = f"{math.hypot(vx, vy):.0f} µm"
            out[res.point_ids[i]] = (vx * scale, -vy * scale, QColor(*rgb), label)
        return out

    def _on_mode(self, mode: str) -> None:
        for pane in self.panes:
            pane.view.set_mode(mode)
        self.refresh()

    def _on_current_point(self, point_id: str) -> None:
        self.refresh()

    def centre_point(self, point_id: str, exclude: str = "") -> None:
        """Centre every view (but ``exclude``) on the point where it is measured or predicted."""
        c = self.controller
        predicted = None
        for pane in self.panes:
            if not pane.photo_id or pane.photo_id == exclude or pane.isHidden():
                continue
            m = c.project.photo(pane.photo_id).find(point_id, "tie")
            if m is not None and m.unit == "px":
                pane.view.centre_on(m.x, m.y)
                continue
            if predicted is None:
                try:
                    predicted = predict(c.project, point_id, c.report)
                except Exception:  # noqa: BLE001
                    predicted = {}
            if pane.photo_id in predicted:
                pane.view.centre_on(*predicted[pane.photo_id])

    def _sync_zoom(self, source: _PhotoPane) -> None:
        """A zoom in one pane of the triplet zooms the others to the same scale, about their centres."""
        if self._syncing or not self.triplet or not self.sync_zoom:
            return
        scale = source.view.scale
        self._syncing = True
        try:
            for pane in self.panes:
                if pane is source or pane.isHidden() or not pane.photo_id:
                    continue
                v = pane.view
                cx, cy = v.widget_to_image(v.width() / 2, v.height() / 2)
                v.centre_on(cx, cy, scale)
        finally:
            self._syncing = False

    def set_enhancement(self, photo_id: str, enhancement) -> None:
        """Brightness/contrast/gamma of one photo's display, wherever it is shown."""
        self.enhancements[photo_id] = enhancement
        for pane in self.panes:
            if pane.photo_id == photo_id:
                pane.view.set_enhancement(enhancement)

    def drive_to(self, point_id: str = "", zoom: Optional[float] = None) -> dict[str, tuple[float, float]]:
        """Centre every visible pane on the point where it is measured, else predicted, all at one
        zoom (``zoom``, else the current photo's, at least DRIVE_MIN_ZOOM); {photo: (x, y)} centred."""
        c = self.controller
        point_id = point_id or c.current_point_id
        if not point_id:
            return {}
        if zoom is None:
            current = self.view_for(c.current_photo_id)
            zoom = max(DRIVE_MIN_ZOOM, current.scale if current is not None else DRIVE_MIN_ZOOM)
        predicted = None
        done = {}
        self._syncing = True
        try:
            for pane in self.panes:
                if not pane.photo_id or pane.isHidden():
                    continue
                m = c.project.photo(pane.photo_id).find(point_id, "tie")
                xy = None
                if m is not None and m.unit == "px":
                    xy = (m.x, m.y)
                else:
                    if predicted is None:
                        try:
                            predicted = predict(c.project, point_id, c.report)
                        except Exception:  # noqa: BLE001 - no prediction: that pane stays
                            predicted = {}
                    xy = predicted.get(pane.photo_id)
                if xy is not None:
                    pane.view.centre_on(xy[0], xy[1], zoom)
                    done[pane.photo_id] = (float(xy[0]), float(xy[1]))
        finally:
            self._syncing = False
        return done

    def fit_all(self) -> None:
        for pane in self.panes:
            if not pane.isHidden():
                pane.view.fit()
