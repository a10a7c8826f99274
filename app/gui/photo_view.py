"""The measurement view: one photo (:class:`PhotoView`) or k side by side (:class:`TripletView`).

Widgets request, the controller decides: a click emits ``place_requested(x, y)``, a drag
``move_requested(id, x, y, final)`` (``final`` only at the release, so the controller makes
one undo step of a drag), and the view shows whatever marks the controller gives it with
``set_marks``. The view never edits the document.

Coordinates (the convention of ``core/model.py``, unit "px"): image x is the column, y the
row, origin at the top-left *corner* of the image, row down; pixel ``(c, r)`` covers
``[c, c+1) x [r, r+1)``, so the centre of the top-left pixel is ``(0.5, 0.5)``. The view maps

    widget = (image - (ox, oy)) * scale        image = (ox, oy) + widget / scale

with ``scale`` in screen (logical) pixels per image pixel and widget coordinates whose
origin is the widget's top-left corner. A mouse event designates the *centre* of the
screen pixel under the cursor (``floor(p * dpr) + 0.5) / dpr``), so a click at zoom 8
resolves 1/8 px and lands in the image pixel drawn under the cursor.

Keys: wheel, + and - zoom about the cursor; F fits; 1 shows 1:1; L toggles the loupe;
arrows nudge the selected mark by 0.1 px (Shift: 1 px) or pan when nothing is selected;
Delete/Backspace delete, F2 renames the selected mark; Esc clears the selection (or
cancels a drag). Pan with the middle or right button, Space + left drag, or a left drag
on the background.
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from typing import Optional

import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import (QColor, QFont, QFontMetricsF, QImage, QKeyEvent, QMouseEvent, QPainter, QPainterPath,
                           QPaintEvent, QPen, QPolygonF, QResizeEvent, QWheelEvent)
from PySide6.QtWidgets import QHBoxLayout, QLabel, QVBoxLayout, QWidget

from triplet_at.app.view.image_pyramid import ImagePyramid, ImagePyramidError
from triplet_at.app.view.label_placement import place_labels
from triplet_at.app.gui.loupe import Loupe, draw_crosshair

log = logging.getLogger(__name__)

MODES = ("navigate", "measure", "fiducial")
KIND_COLOURS = {
    "tie": QColor(255, 214, 0),  # yellow
    "control": QColor(255, 70, 70),  # red
    "check": QColor(0, 210, 255),  # cyan
    "fiducial": QColor(255, 80, 255),  # magenta
}
INACTIVE_COLOUR = QColor(150, 150, 150)
SELECTED_HALO = QColor(255, 255, 255)
RESIDUAL_COLOUR = QColor(255, 140, 0)
MIN_SCALE = 1.0 / 256.0  # screen px per image px
MAX_SCALE = 64.0
WHEEL_STEP = 1.25  # zoom factor per wheel notch (120 units)
HIT_RADIUS_PX = 8.0  # screen px within which a click hits a mark
DRAG_THRESHOLD_PX = 3.0  # screen px a press must move before it is a drag and not a click
NUDGE_STEP_PX = 0.1  # image px per arrow key (Shift: NUDGE_STEP_BIG_PX)
NUDGE_STEP_BIG_PX = 1.0
MAX_RESIDUAL_ARROW_PX = 160.0  # longer vectors (blunders) are cut here and drawn with a break mark


@dataclass
class PointMark:
    """A mark to draw: a measurement (or a predicted position) of one point on this photo.

    ``x, y`` in image pixels (column, row; origin the top-left corner of the image, row down).
    """

    point_id: str
    x: float
    y: float
    kind: str  # "tie" | "control" | "check" | "fiducial"
    active: bool = True
    selected: bool = False
    predicted: bool = False  # a predicted position (drawn hollow/dashed), not a measurement
    residual_px: tuple[float, float] | None = None  # optional residual vector (drawn exaggerated)
    residual_colour: QColor | None = None  # its colour (by standardised residual); None: RESIDUAL_COLOUR
    residual_label: str = ""  # written at the vector's end (the flagged ones: their size in um)


class PhotoView(QWidget):
    """Shows one photo with its marks; zoom, pan, loupe; requests edits by signals."""

    place_requested = Signal(float, float)
    move_requested = Signal(str, float, float, bool)
    select_requested = Signal(str)  # "" clears the selection (Esc)
    delete_requested = Signal(str)
    nudge_requested = Signal(str, float, float)
    rename_requested = Signal(str)
    cursor_moved = Signal(float, float)
    view_changed = Signal()
    zoomed = Signal()  # the operator zoomed (wheel, + / -, 1): a triplet keeps its panes at one zoom
    _pyramid_finished = Signal()  # from the pyramid's worker thread, queued to the GUI thread

    def __init__(self, parent: QWidget | None = None, *, cache_dir: str | None = None) -> None:
        super().__init__(parent)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setMouseTracking(True)
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent, True)
        self.setMinimumSize(120, 120)
        self._cache_dir = cache_dir
        self._pyramid: Optional[ImagePyramid] = None
        self._path: Optional[str] = None
        self._image_size: tuple[int, int] = (1000, 1000)
        self._note: Optional[str] = None  # "image missing ..." or a read error
        self._marks: list[PointMark] = []
        self._mode = "navigate"
        self._scale = 1.0
        self._ox = 0.0
        self._oy = 0.0
        self._fit_pending = True
        self._residual_scale = 50.0  # screen px per px of residual
        self.enhancement = None  # app.enhancement.Enhancement of the display, None: the pixels as they are
        self.legend_px_per_um = 0.0  # the vectors' scale the legend names (0: screen px per image px)
        self.label_texts: list[str] = []  # what the last paint wrote beside the marks
        self.label_rects: dict[str, tuple[float, float, float, float]] = {}  # where (left, top, width, height)
        self.loupe = Loupe()
        self._cursor: Optional[QPointF] = None  # widget position of the cursor (pixel centre)
        self._space_down = False
        self._press: Optional[dict] = None  # the current press: kind pan|click|drag, positions
        self._drag_preview: Optional[tuple[str, float, float]] = None
        self._bg_cache: Optional[tuple[tuple, QImage]] = None
        self._pyramid_finished.connect(self._on_pyramid_finished)
        self._update_cursor_shape()

    # -- contract --------------------------------------------------------------
    def set_image(self, path: str | None, size_px: tuple[int, int] | None = None) -> None:
        """Show the photo at ``path``; None or a missing file: a blank canvas of ``size_px``."""
        if self._pyramid is not None:
            self._pyramid.remove_listener(self._pyramid_listener)
        self._pyramid = None
        self._path = path
        self._note = None
        self._bg_cache = None
        if size_px is not None:
            self._image_size = (int(size_px[0]), int(size_px[1]))
        if path is None or not os.path.isfile(path):
            self._note = "image missing" + (f": {path}" if path else "")
        else:
            try:
                pyr = ImagePyramid.open(path, cache_dir=self._cache_dir)
            except ImagePyramidError as exc:
                self._note = str(exc)
                log.warning("%s", exc)
            else:
                if size_px is not None and tuple(size_px) != pyr.size:
                    log.warning("image %s is %d x %d px, the project says %d x %d", path, *pyr.size, *size_px)
                self._pyramid = pyr
                self._image_size = pyr.size
                pyr.add_listener(self._pyramid_listener)
        self._fit_pending = True
        self.fit()

    def set_marks(self, marks: list[PointMark]) -> None:
        self._marks = list(marks)
        self.update()

    def marks(self) -> list[PointMark]:
        return list(self._marks)

    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown view mode {mode!r}: expected one of {', '.join(MODES)}")
        self._mode = mode
        self._update_cursor_shape()
        self.update()

    def mode(self) -> str:
        return self._mode

    def centre_on(self, x: float, y: float, zoom: float | None = None) -> None:
        """Put image point (x, y) at the centre of the view, at ``zoom`` (screen px per image px)."""
        if zoom is not None:
            self._scale = self._clamp_scale(zoom)
        self._fit_pending = False
        self._ox = x - self.width() / (2 * self._scale)
        self._oy = y - self.height() / (2 * self._scale)
        self._view_moved()

    def fit(self) -> None:
        """Show the whole photo."""
        w, h = self._image_size
        W, H = max(1, self.width()), max(1, self.height())
        self._scale = self._clamp_scale(0.98 * min(W / max(1, w), H / max(1, h)))
        self._ox = w / 2 - W / (2 * self._scale)
        self._oy = h / 2 - H / (2 * self._scale)
        self._view_moved()

    def set_enhancement(self, enhancement) -> None:
        """Brightness, contrast, gamma of the display (``app.enhancement.Enhancement``; None: none)."""
        new = None if enhancement is None or enhancement.is_identity() else enhancement
        if new == self.enhancement:
            return
        self.enhancement = new
        self._bg_cache = None
        self.update()

    def set_residual_scale(self, factor: float) -> None:
        """Residual vectors are drawn ``factor`` screen px long per pixel of residual."""
        self._residual_scale = float(factor)
        self.update()

    def view_state(self) -> dict:
        cx, cy = self.widget_to_image(self.width() / 2, self.height() / 2)
        return {"scale": self._scale, "centre": [cx, cy], "loupe": self.loupe.enabled}

    def set_view_state(self, state: dict) -> None:
        if "loupe" in state:
            self.loupe.enabled = bool(state["loupe"])
        cx, cy = state.get("centre", self.view_state()["centre"])
        self.centre_on(float(cx), float(cy), float(state.get("scale", self._scale)))

    # -- queries ---------------------------------------------------------------
    @property
    def scale(self) -> float:
        return self._scale

    @property
    def image_size(self) -> tuple[int, int]:
        return self._image_size

    @property
    def note(self) -> Optional[str]:
        """Why no image is shown ("image missing ...", a read error) or None."""
        return self._note

    @property
    def pyramid(self) -> Optional[ImagePyramid]:
        return self._pyramid

    def widget_to_image(self, wx: float, wy: float) -> tuple[float, float]:
        return (self._ox + wx / self._scale, self._oy + wy / self._scale)

    def image_to_widget(self, x: float, y: float) -> tuple[float, float]:
        return ((x - self._ox) * self._scale, (y - self._oy) * self._scale)

    def selected_id(self) -> Optional[str]:
        for m in self._marks:
            if m.selected and not m.predicted:
                return m.point_id
        return None

    def find_mark(self, point_id: str, include_predicted: bool = True) -> Optional[PointMark]:
        for m in self._marks:
            if m.point_id == point_id and (include_predicted or not m.predicted):
                return m
        return None

    # -- internals: mapping ------------------------------------------------------
    def _pixel_centre(self, pos: QPointF) -> QPointF:
        """The centre of the device pixel under a mouse position (logical coordinates)."""
        dpr = self.devicePixelRatioF() or 1.0
        return QPointF((math.floor(pos.x() * dpr) + 0.5) / dpr, (math.floor(pos.y() * dpr) + 0.5) / dpr)

    def _clamp_scale(self, s: float) -> float:
        return min(MAX_SCALE, max(MIN_SCALE, float(s)))

    def _view_moved(self) -> None:
        self._bg_cache = None
        self.update()
        self.view_changed.emit()

    def zoom_at(self, wpos: QPointF, factor: float) -> None:
        """Zoom by ``factor`` keeping the image point under widget position ``wpos`` fixed."""
        x, y = self.widget_to_image(wpos.x(), wpos.y())
        self._scale = self._clamp_scale(self._scale * factor)
        self._ox = x - wpos.x() / self._scale
        self._oy = y - wpos.y() / self._scale
        self._fit_pending = False
        self._view_moved()
        self.zoomed.emit()

    def _hit(self, wpos: QPointF) -> Optional[PointMark]:
        best, best_d = None, HIT_RADIUS_PX
        for m in self._marks:
            if m.predicted:
                continue  # a prediction is not a measurement: a click near it measures
            px, py = self.image_to_widget(m.x, m.y)
            d = math.hypot(px - wpos.x(), py - wpos.y())
            if d <= best_d:
                best, best_d = m, d
        return best

    def _update_cursor_shape(self) -> None:
        if self._press is not None and self._press["kind"] == "pan":
            self.setCursor(Qt.CursorShape.ClosedHandCursor)
        elif self._space_down:
            self.setCursor(Qt.CursorShape.OpenHandCursor)
        elif self._mode in ("measure", "fiducial"):
            self.setCursor(Qt.CursorShape.BlankCursor)  # the view draws a fine crosshair itself
        else:
            self.setCursor(Qt.CursorShape.CrossCursor)

    # -- pyramid progress ------------------------------------------------------
    def _pyramid_listener(self, pyramid: ImagePyramid) -> None:
        # called from the worker thread: hand over to the GUI thread through a queued signal
        try:
            self._pyramid_finished.emit()
        except RuntimeError:  # the widget was deleted meanwhile
            pass

    def _on_pyramid_finished(self) -> None:
        if self._pyramid is not None and self._pyramid.error:
            self._note = self._pyramid.error
        self._bg_cache = None
        self.update()

    # -- events ----------------------------------------------------------------
    def resizeEvent(self, event: QResizeEvent) -> None:
        old = event.oldSize()
        if self._fit_pending:
            self.fit()
        elif old.width() > 0 and old.height() > 0:
            # keep the image point at the centre where it was
            cx = self._ox + old.width() / (2 * self._scale)
            cy = self._oy + old.height() / (2 * self._scale)
            self._ox = cx - self.width() / (2 * self._scale)
            self._oy = cy - self.height() / (2 * self._scale)
            self._view_moved()
        super().resizeEvent(event)

    def wheelEvent(self, event: QWheelEvent) -> None:
        delta = event.angleDelta().y() or event.angleDelta().x()
        if delta:
            self.zoom_at(self._pixel_centre(event.position()), WHEEL_STEP ** (delta / 120.0))
        event.accept()

    def mousePressEvent(self, event: QMouseEvent) -> None:
        pos = self._pixel_centre(event.position())
        button = event.button()
        self.setFocus(Qt.FocusReason.MouseFocusReason)
        pan = {"kind": "pan", "start": pos, "origin": (self._ox, self._oy), "moved": False}
        if button in (Qt.MouseButton.MiddleButton, Qt.MouseButton.RightButton) or (
                button == Qt.MouseButton.LeftButton and self._space_down):
            self._press = pan
        elif button == Qt.MouseButton.LeftButton:
            hit = self._hit(pos)
            if hit is not None:
                self.select_requested.emit(hit.point_id)
                if self._mode in ("measure", "fiducial"):
                    self._press = {"kind": "drag", "start": pos, "id": hit.point_id, "mark": (hit.x, hit.y),
                                   "moved": False}
                else:
                    self._press = dict(pan, kind="pan-or-click")
            else:
                self._press = dict(pan, kind="pan-or-click")
        self._update_cursor_shape()
        event.accept()

    def mouseMoveEvent(self, event: QMouseEvent) -> None:
        pos = self._pixel_centre(event.position())
        self._cursor = pos
        x, y = self.widget_to_image(pos.x(), pos.y())
        self.cursor_moved.emit(x, y)
        p = self._press
        if p is not None:
            d = math.hypot(pos.x() - p["start"].x(), pos.y() - p["start"].y())
            if not p["moved"] and d >= DRAG_THRESHOLD_PX:
                p["moved"] = True
                if p["kind"] == "pan-or-click":
                    p["kind"] = "pan"
                    self._update_cursor_shape()
            if p["moved"] and p["kind"] == "pan":
                ox0, oy0 = p["origin"]
                self._ox = ox0 - (pos.x() - p["start"].x()) / self._scale
                self._oy = oy0 - (pos.y() - p["start"].y()) / self._scale
                self._fit_pending = False
                self._view_moved()
                return
            if p["moved"] and p["kind"] == "drag":
                nx, ny = self._drag_target(p, pos)
                self._drag_preview = (p["id"], nx, ny)
                self.move_requested.emit(p["id"], nx, ny, False)
        self.update()

    def _drag_target(self, press: dict, pos: QPointF) -> tuple[float, float]:
        """The mark keeps its offset from the cursor: it moves by the cursor's image displacement."""
        mx, my = press["mark"]
        return (mx + (pos.x() - press["start"].x()) / self._scale,
                my + (pos.y() - press["start"].y()) / self._scale)

    def mouseReleaseEvent(self, event: QMouseEvent) -> None:
        pos = self._pixel_centre(event.position())
        p, self._press = self._press, None
        if p is not None:
            if p["kind"] == "drag" and p["moved"]:
                nx, ny = self._drag_target(p, pos)
                self._drag_preview = None
                self.move_requested.emit(p["id"], nx, ny, True)
            elif p["kind"] == "pan-or-click" and not p["moved"] and self._mode in ("measure", "fiducial"):
                # the point is where the button went down: that is where the operator aimed
                x, y = self.widget_to_image(p["start"].x(), p["start"].y())
                self.place_requested.emit(x, y)
        self._update_cursor_shape()
        self.update()
        event.accept()

    def leaveEvent(self, event) -> None:
        self._cursor = None
        self.update()
        super().leaveEvent(event)

    def keyPressEvent(self, event: QKeyEvent) -> None:
        key = event.key()
        mods = event.modifiers()
        sel = self.selected_id()
        centre = self._cursor if self._cursor is not None else QPointF(self.width() / 2, self.height() / 2)
        arrows = {Qt.Key.Key_Left: (-1, 0), Qt.Key.Key_Right: (1, 0), Qt.Key.Key_Up: (0, -1),
                  Qt.Key.Key_Down: (0, 1)}
        if key == Qt.Key.Key_Space:
            if not event.isAutoRepeat():
                self._space_down = True
                self._update_cursor_shape()
        elif key in (Qt.Key.Key_Plus, Qt.Key.Key_Equal):
            self.zoom_at(centre, WHEEL_STEP)
        elif key in (Qt.Key.Key_Minus, Qt.Key.Key_Underscore):
            self.zoom_at(centre, 1 / WHEEL_STEP)
        elif key == Qt.Key.Key_F and not mods & Qt.KeyboardModifier.ControlModifier:
            self._fit_pending = False
            self.fit()
        elif key == Qt.Key.Key_1:
            self.zoom_at(centre, 1.0 / self._scale)
        elif key == Qt.Key.Key_L:
            self.loupe.enabled = not self.loupe.enabled
            self.update()
        elif key in arrows:
            dx, dy = arrows[key]
            if sel is not None:
                step = NUDGE_STEP_BIG_PX if mods & Qt.KeyboardModifier.ShiftModifier else NUDGE_STEP_PX
                self.nudge_requested.emit(sel, dx * step, dy * step)
            else:
                self._ox += dx * 50 / self._scale
                self._oy += dy * 50 / self._scale
                self._fit_pending = False
                self._view_moved()
        elif key in (Qt.Key.Key_Delete, Qt.Key.Key_Backspace):
            if sel is not None:
                self.delete_requested.emit(sel)
        elif key == Qt.Key.Key_F2:
            if sel is not None:
                self.rename_requested.emit(sel)
        elif key == Qt.Key.Key_Escape:
            p = self._press
            if p is not None and p["kind"] == "drag" and p["moved"]:
                # cancel the drag: the mark goes back, and the controller's stream is closed
                self._press = None
                self._drag_preview = None
                self.move_requested.emit(p["id"], p["mark"][0], p["mark"][1], True)
                self.update()
            else:
                self.select_requested.emit("")
        else:
            super().keyPressEvent(event)
            return
        event.accept()

    def keyReleaseEvent(self, event: QKeyEvent) -> None:
        if event.key() == Qt.Key.Key_Space and not event.isAutoRepeat():
            self._space_down = False
            self._update_cursor_shape()
            event.accept()
            return
        super().keyReleaseEvent(event)

    # -- painting --------------------------------------------------------------
    def paintEvent(self, event: QPaintEvent) -> None:
        painter = QPainter(self)
        painter.drawImage(0, 0, self._background())
        self._paint_marks(painter, self._ox, self._oy, self._scale)
        if self._cursor is not None and self._mode in ("measure", "fiducial") and self._press is None:
            self._paint_crosshair(painter, self._cursor)
        if self.loupe.enabled and self._cursor is not None:
            ix, iy = self.widget_to_image(self._cursor.x(), self._cursor.y())
            self.loupe.paint(painter, self._cursor, (ix, iy), self._scale, self._render_loupe)
        self._paint_status(painter)
        painter.end()

    def _background(self) -> QImage:
        """The photo at the current view, cached until the view or the pyramid changes."""
        dpr = self.devicePixelRatioF() or 1.0
        pyr = self._pyramid
        key = (id(pyr), pyr.finest_available if pyr else None, self._ox, self._oy, self._scale,
               self.width(), self.height(), dpr, self.enhancement)
        if self._bg_cache is not None and self._bg_cache[0] == key:
            return self._bg_cache[1]
        img = QImage(max(1, round(self.width() * dpr)), max(1, round(self.height() * dpr)),
                     QImage.Format.Format_RGB32)
        img.setDevicePixelRatio(dpr)
        img.fill(QColor(48, 48, 48))
        p = QPainter(img)
        self._paint_image(p, self._ox, self._oy, self._scale, QRectF(0, 0, self.width(), self.height()))
        p.end()
        if self.enhancement is not None:
            self.enhancement.apply(img)  # brightness, contrast, gamma: on screen only
        self._bg_cache = (key, img)
        return img

    def _paint_image(self, painter: QPainter, ox: float, oy: float, s: float, rect: QRectF) -> None:
        """Draw the photo into widget ``rect`` with the mapping ``widget = (image - o) * s``."""
        w, h = self._image_size
        extent = QRectF(-ox * s, -oy * s, w * s, h * s)
        pyr = self._pyramid
        level = None
        if pyr is not None and pyr.finest_available is not None:
            level = max(pyr.level_for_scale(s), pyr.finest_available)
        if level is None:
            painter.fillRect(extent.intersected(rect), QColor(112, 112, 112))
            return
        f = 2**level
        x0, y0 = ox + rect.left() / s, oy + rect.top() / s
        x1, y1 = ox + rect.right() / s, oy + rect.bottom() / s
        lx0, ly0 = math.floor(x0 / f), math.floor(y0 / f)
        lx1, ly1 = math.ceil(x1 / f) + 1, math.ceil(y1 / f) + 1
        try:
            arr = pyr.region(level, lx0, ly0, lx1, ly1)
        except ImagePyramidError as exc:  # a level disappeared (rebuild): draw nothing this time
            log.debug("%s", exc)
            return
        if arr.size == 0:
            return
        lx0, ly0 = max(0, lx0), max(0, ly0)
        arr = np.ascontiguousarray(arr)
        rows, cols = arr.shape[:2]
        fmt = QImage.Format.Format_RGB888 if arr.ndim == 3 else QImage.Format.Format_Grayscale8
        qimg = QImage(arr.data, cols, rows, arr.strides[0], fmt)
        target = QRectF((lx0 * f - ox) * s, (ly0 * f - oy) * s, cols * f * s, rows * f * s)
        # nearest neighbour when the operator looks at the pixels themselves, smooth otherwise
        smooth = not (level == 0 and s >= 1.0)
        painter.save()
        painter.setClipRect(rect, Qt.ClipOperation.IntersectClip)  # keep the loupe's disc clip
        painter.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, smooth)
        painter.drawImage(target, qimg, QRectF(0, 0, cols, rows))
        painter.restore()
        del arr  # qimg borrowed the buffer until drawImage returned

    def _render_loupe(self, painter: QPainter, ox: float, oy: float, s: float, rect: QRectF) -> None:
        self._paint_image(painter, ox, oy, s, rect)
        self._paint_marks(painter, ox, oy, s, labels=False)

    def _paint_marks(self, painter: QPainter, ox: float, oy: float, s: float, labels: bool = True) -> None:
        if not self._marks:
            return
        painter.save()
        painter.setRenderHint(QPainter.RenderHint.Antialiasing, True)
        font = QFont(self.font())
        font.setPointSizeF(max(7.0, font.pointSizeF()))
        bold = QFont(font)
        bold.setBold(True)
        W, H = self.width(), self.height()
        preview = self._drag_preview
        ordered = sorted(self._marks, key=lambda m: (m.selected, m.active, not m.predicted))
        # measurements at one place (within half an image pixel: a duplicate, e.g. one target found twice):
        # one label, the top mark's, that says how many more lie under it, instead of labels over each other
        under: dict[int, int] = {}  # index in ordered of the top mark of a place -> how many lie under it
        hidden: set[int] = set()
        places: dict[tuple[int, int], list[int]] = {}
        for i, m in enumerate(ordered):
            if not m.predicted:
                places.setdefault((round(2 * m.x), round(2 * m.y)), []).append(i)
        for group in places.values():
            if len(group) > 1:
                under[group[-1]] = len(group) - 1
                hidden.update(group[:-1])
        to_label: list[tuple] = []  # (x, y, radius, text, selected, colour) in drawing order
        for i, m in enumerate(ordered):
            x, y = (preview[1], preview[2]) if preview and preview[0] == m.point_id and not m.predicted else (m.x, m.y)
            px, py = (x - ox) * s, (y - oy) * s
            if not (-60 <= px <= W + 60 and -60 <= py <= H + 60):
                continue
            c = QPointF(px, py)
            colour = KIND_COLOURS.get(m.kind, KIND_COLOURS["tie"]) if m.active else INACTIVE_COLOUR
            if m.residual_px is not None and self._residual_scale > 0 and not m.predicted:
                self._paint_residual(painter, m, c, font if labels else None)
                # where the solution puts the point: measured + residual, at true scale
                a = QPointF(c.x() + m.residual_px[0] * s, c.y() + m.residual_px[1] * s)
                _draw_cross(painter, a, m.residual_colour or RESIDUAL_COLOUR)
            r = 9.0 if m.selected else 7.0
            path = _mark_path(m.kind, c, r)
            if m.selected:
                painter.setPen(Qt.PenStyle.NoPen)
                painter.setBrush(QColor(255, 255, 255, 90))
                painter.drawEllipse(c, 1.9 * r, 1.9 * r)
                painter.setBrush(Qt.BrushStyle.NoBrush)
                painter.setPen(QPen(SELECTED_HALO, 5.0))
                painter.drawPath(path)
            painter.setBrush(Qt.BrushStyle.NoBrush)
            painter.setPen(QPen(QColor(0, 0, 0, 220), 3.0))
            painter.drawPath(path)
            pen = QPen(colour, 2.0 if m.selected else 1.5)
            if m.predicted:
                pen.setStyle(Qt.PenStyle.DashLine)
            painter.setPen(pen)
            painter.drawPath(path)
            if not m.predicted:  # a fine centre cross, gap at the centre
                for colour_w in ((QColor(0, 0, 0, 200), 2.5), (colour, 1.0)):
                    painter.setPen(QPen(*colour_w))
                    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                        painter.drawLine(QPointF(px + 2 * dx, py + 2 * dy), QPointF(px + (r - 1) * dx, py + (r - 1) * dy))
            if labels and i not in hidden:
                text = m.point_id + ("?" if m.predicted else "") + (f" (+{under[i]} here)" if i in under else "")
                to_label.append((px, py, r, text, m.selected, colour))
        if labels:
            self._paint_labels(painter, to_label, font, bold)
            self.label_texts = [t[3] for t in to_label]
        painter.restore()

    def _paint_labels(self, painter: QPainter, items: list[tuple], font: QFont, bold: QFont) -> None:
        """The labels after all marks, each where it covers no other label and no mark
        (``app.view.label_placement``): the topmost mark (the selected one) chooses first."""
        metrics = {False: QFontMetricsF(font), True: QFontMetricsF(bold)}
        order = items[::-1]
        sizes = [(metrics[sel].horizontalAdvance(text), metrics[sel].ascent() + metrics[sel].descent())
                 for _x, _y, _r, text, sel, _c in order]
        rects = place_labels([(x, y, r) for x, y, r, *_ in order], sizes, (0.0, 0.0, self.width(), self.height()))
        self.label_rects = {}
        for (_x, _y, _r, text, selected, colour), rect in reversed(list(zip(order, rects))):
            self.label_rects[text] = rect
            tp = QPainterPath()
            tp.addText(QPointF(rect[0], rect[1] + metrics[selected].ascent()), bold if selected else font, text)
            painter.setPen(QPen(QColor(0, 0, 0, 230), 3.0))
            painter.drawPath(tp)
            painter.fillPath(tp, SELECTED_HALO if selected else colour)

    def residual_legend(self, width_px: Optional[float] = None) -> str:
        """Which is which, for a line outside the image (the pane's header, where it covers nothing):
        the measured mark, the adjusted position, the vectors' scale; '' when no vector is drawn.
        The short form when the full one is wider than ``width_px``."""
        if self._residual_scale <= 0 or not any(m.residual_px is not None and not m.predicted for m in self._marks):
            return ""
        scale = (f"{self.legend_px_per_um:.3g} screen px per µm" if self.legend_px_per_um
                 else f"× {self._residual_scale:.3g}")
        text = f"○ measured   × adjusted (true scale)   → residual, {scale}"
        if width_px is not None and self.fontMetrics().horizontalAdvance(text) + 12 > width_px:
            text = f"○ meas.  × adj.  → v {scale.replace(' screen px per µm', ' px/µm')}"
        return text

    def _paint_residual(self, painter: QPainter, m: PointMark, c: QPointF, font: Optional[QFont]) -> None:
        """The residual vector of a mark, ``residual_scale`` screen px per image px, cut at
        MAX_RESIDUAL_ARROW_PX (a break mark across the shaft says it is longer)."""
        dx, dy = m.residual_px[0] * self._residual_scale, m.residual_px[1] * self._residual_scale
        length = math.hypot(dx, dy)
        cut = length > MAX_RESIDUAL_ARROW_PX
        if cut:
            dx, dy = dx * MAX_RESIDUAL_ARROW_PX / length, dy * MAX_RESIDUAL_ARROW_PX / length
        colour = m.residual_colour or RESIDUAL_COLOUR
        end = QPointF(c.x() + dx, c.y() + dy)
        _draw_arrow(painter, c, end, colour)
        if cut:  # two short strokes across the shaft, two thirds along
            L = math.hypot(dx, dy)
            ux, uy = dx / L, dy / L
            for k in (0.62, 0.68):
                bx, by = c.x() + k * dx, c.y() + k * dy
                a, b = QPointF(bx - 6 * uy, by + 6 * ux), QPointF(bx + 6 * uy, by - 6 * ux)
                for col, width in ((QColor(0, 0, 0, 200), 3.5), (colour, 1.5)):
                    painter.setPen(QPen(col, width))
                    painter.drawLine(a, b)
        if m.residual_label and font is not None:
            tp = QPainterPath()
            tp.addText(QPointF(end.x() + (4 if dx >= 0 else -4 - 7 * len(m.residual_label)), end.y() + 4), font,
                       m.residual_label)
            painter.setPen(QPen(QColor(0, 0, 0, 230), 3.0))
            painter.drawPath(tp)
            painter.fillPath(tp, colour)

    def _paint_crosshair(self, painter: QPainter, c: QPointF) -> None:
        painter.save()
        draw_crosshair(painter, c, gap=3.0, arm=14.0)
        painter.restore()

    def _paint_status(self, painter: QPainter) -> None:
        lines = []
        if self._note:
            lines.append(self._note)
        elif self._pyramid is not None and not self._pyramid.is_complete:
            lines.append("building the image pyramid ..." if self._pyramid.finest_available is not None
                         else "reading the image ...")
        if not lines:
            return
        painter.save()
        font = QFont(self.font())
        font.setPointSizeF(font.pointSizeF() * (1.3 if self._note else 1.0))
        painter.setFont(font)
        rect = QRectF(10, 10, self.width() - 20, self.height() - 20)
        align = Qt.AlignmentFlag.AlignCenter if self._note else (Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignBottom)
        flags = int(align) | int(Qt.TextFlag.TextWordWrap)
        bound = painter.boundingRect(rect, flags, "\n".join(lines))
        painter.fillRect(bound.adjusted(-6, -4, 6, 4), QColor(0, 0, 0, 170))
        painter.setPen(QColor(255, 230, 120) if self._note else QColor(220, 220, 220))
        painter.drawText(rect, flags, "\n".join(lines))
        painter.restore()


def _mark_path(kind: str, c: QPointF, r: float) -> QPainterPath:
    """The outline of a mark: tie circle, control triangle, check square, fiducial double circle."""
    path = QPainterPath()
    x, y = c.x(), c.y()
    if kind == "control":
        path.addPolygon(QPolygonF([QPointF(x, y - 1.25 * r), QPointF(x + 1.1 * r, y + 0.7 * r),
                                   QPointF(x - 1.1 * r, y + 0.7 * r), QPointF(x, y - 1.25 * r)]))
    elif kind == "check":
        path.addRect(QRectF(x - r, y - r, 2 * r, 2 * r))
    elif kind == "fiducial":
        path.addEllipse(c, r, r)
        path.addEllipse(c, 1.6 * r, 1.6 * r)
    else:
        path.addEllipse(c, r, r)
    return path


def _draw_cross(painter: QPainter, c: QPointF, colour: QColor, r: float = 4.0) -> None:
    """A small diagonal cross (the adjusted position), outlined in black."""
    for col, width in ((QColor(0, 0, 0, 220), 3.0), (colour, 1.5)):
        painter.setPen(QPen(col, width))
        painter.drawLine(QPointF(c.x() - r, c.y() - r), QPointF(c.x() + r, c.y() + r))
        painter.drawLine(QPointF(c.x() - r, c.y() + r), QPointF(c.x() + r, c.y() - r))


def _draw_arrow(painter: QPainter, a: QPointF, b: QPointF, colour: QColor) -> None:
    dx, dy = b.x() - a.x(), b.y() - a.y()
    length = math.hypot(dx, dy)
    if length < 1.0:
        return
    ux, uy = dx / length, dy / length
    head = min(8.0, 0.4 * length)
    left = QPointF(b.x() - head * (ux - 0.5 * uy), b.y() - head * (uy + 0.5 * ux))
    right = QPointF(b.x() - head * (ux + 0.5 * uy), b.y() - head * (uy - 0.5 * ux))
    for col, width in ((QColor(0, 0, 0, 200), 3.5), (colour, 1.5)):
        painter.setPen(QPen(col, width))
        painter.drawLine(a, b)
        painter.drawLine(b, left)
        painter.drawLine(b, right)


class TripletView(QWidget):
    """k photo views side by side (three for a triplet) with synchronised selection.

    Selecting a point in one view (a click on its mark) centres every other view where the
    point exists (measured or predicted) on it, at that view's zoom. The children's signals
    are re-emitted with the photo id first. ``sync_zoom`` makes a zoom in one view zoom all.
    """

    place_requested = Signal(str, float, float)  # photo id, x, y
    move_requested = Signal(str, str, float, float, bool)  # photo id, point id, x, y, final
    select_requested = Signal(str, str)  # photo id, point id ("" clears)
    delete_requested = Signal(str, str)
    nudge_requested = Signal(str, str, float, float)
    rename_requested = Signal(str, str)
    cursor_moved = Signal(str, float, float)
    view_changed = Signal(str)

    def __init__(self, parent: QWidget | None = None, *, cache_dir: str | None = None) -> None:
        super().__init__(parent)
        self._cache_dir = cache_dir
        self._layout = QHBoxLayout(self)
        self._layout.setContentsMargins(0, 0, 0, 0)
        self._layout.setSpacing(4)
        self._views: dict[str, PhotoView] = {}
        self._columns: list[QWidget] = []
        self._current: Optional[str] = None
        self.sync_zoom = False
        self._syncing = False

    def set_photos(self, photos: list[tuple[str, Optional[str], Optional[tuple[int, int]]]]) -> None:
        """Show ``[(photo_id, image_path_or_None, size_px_or_None), ...]`` side by side, in order."""
        for col in self._columns:
            self._layout.removeWidget(col)
            col.deleteLater()
        self._columns, self._views = [], {}
        for photo_id, path, size in photos:
            col = QWidget(self)
            lay = QVBoxLayout(col)
            lay.setContentsMargins(0, 0, 0, 0)
            lay.setSpacing(2)
            label = QLabel(col)
            label.setTextFormat(Qt.TextFormat.PlainText)  # an id is data, not markup: plain before the text is set
            label.setText(photo_id)  # (QLabel(text) renders it as rich text at once, loading its images)
            label.setAlignment(Qt.AlignmentFlag.AlignCenter)
            view = PhotoView(col, cache_dir=self._cache_dir)
            lay.addWidget(label)
            lay.addWidget(view, 1)
            self._layout.addWidget(col, 1)
            self._columns.append(col)
            self._views[photo_id] = view
            self._wire(photo_id, view)
            view.set_image(path, size)
        self._current = photos[0][0] if photos else None

    def _wire(self, pid: str, v: PhotoView) -> None:
        v.place_requested.connect(lambda x, y: self._emit_current(pid, self.place_requested, pid, x, y))
        v.move_requested.connect(lambda i, x, y, f: self._emit_current(pid, self.move_requested, pid, i, x, y, f))
        v.select_requested.connect(lambda i: self._on_select(pid, i))
        v.delete_requested.connect(lambda i: self._emit_current(pid, self.delete_requested, pid, i))
        v.nudge_requested.connect(lambda i, dx, dy: self._emit_current(pid, self.nudge_requested, pid, i, dx, dy))
        v.rename_requested.connect(lambda i: self._emit_current(pid, self.rename_requested, pid, i))
        v.cursor_moved.connect(lambda x, y: self.cursor_moved.emit(pid, x, y))
        v.view_changed.connect(lambda: self._on_view_changed(pid))

    def _emit_current(self, pid: str, signal, *args) -> None:
        self._current = pid
        signal.emit(*args)

    def _on_select(self, pid: str, point_id: str) -> None:
        self._current = pid
        self.select_requested.emit(pid, point_id)
        if point_id:
            self.show_point(point_id, exclude=pid)

    def _on_view_changed(self, pid: str) -> None:
        self.view_changed.emit(pid)
        if self.sync_zoom and not self._syncing:
            self._syncing = True
            try:
                s = self._views[pid].scale
                for other, v in self._views.items():
                    if other != pid and abs(v.scale - s) > 1e-12 * s:
                        c = v.view_state()["centre"]
                        v.centre_on(c[0], c[1], s)
            finally:
                self._syncing = False

    # -- API -----------------------------------------------------------------
    def photo_ids(self) -> list[str]:
        return list(self._views)

    def view(self, photo_id: str) -> PhotoView:
        return self._views[photo_id]

    def current_photo_id(self) -> Optional[str]:
        """The photo of the view used last (click, key), or the first."""
        return self._current

    def set_marks(self, photo_id: str, marks: list[PointMark]) -> None:
        self._views[photo_id].set_marks(marks)

    def set_image(self, photo_id: str, path: str | None, size_px: tuple[int, int] | None = None) -> None:
        self._views[photo_id].set_image(path, size_px)

    def set_mode(self, mode: str) -> None:
        for v in self._views.values():
            v.set_mode(mode)

    def set_residual_scale(self, factor: float) -> None:
        for v in self._views.values():
            v.set_residual_scale(factor)

    def fit(self) -> None:
        for v in self._views.values():
            v.fit()

    def show_point(self, point_id: str, exclude: str | None = None, zoom: float | None = None) -> list[str]:
        """Centre every view (but ``exclude``) holding ``point_id`` on it; returns their photo ids."""
        shown = []
        for pid, v in self._views.items():
            if pid == exclude:
                continue
            m = v.find_mark(point_id)
            if m is not None:
                v.centre_on(m.x, m.y, zoom)
                shown.append(pid)
        return shown
