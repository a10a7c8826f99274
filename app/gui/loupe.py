"""A magnifier loupe drawn around the cursor of a photo view.

The loupe is a disc centred on the cursor in which the photo is drawn ``magnification``
times larger than in the view, with the marks and a fine crosshair, so that the
operator sees the pixels around the measuring mark without zooming the whole view.
The cursor's image point maps to the loupe's centre, so the loupe's crosshair and the
view's crosshair designate the same sub-pixel image position.

It knows nothing of images: the view passes a ``render(painter, ox, oy, scale, rect)``
callback that draws the photo (and marks) with the view's own mapping
``widget = (image - (ox, oy)) * scale``.
"""
from __future__ import annotations

from typing import Callable

from PySide6.QtCore import QPointF, QRectF, Qt
from PySide6.QtGui import QColor, QPainter, QPainterPath, QPen

RenderFn = Callable[[QPainter, float, float, float, QRectF], None]


def draw_crosshair(painter: QPainter, c: QPointF, gap: float, arm: float) -> None:
    """A crosshair centred on ``c`` (widget px): four arms from ``gap`` to ``arm`` px, white on a
    dark halo so it reads on any image; the gap leaves the centre pixel visible."""
    for colour, width in ((QColor(0, 0, 0, 200), 3.0), (QColor(255, 255, 255), 1.0)):
        painter.setPen(QPen(colour, width))
        painter.drawLine(QPointF(c.x() - arm, c.y()), QPointF(c.x() - gap, c.y()))
        painter.drawLine(QPointF(c.x() + gap, c.y()), QPointF(c.x() + arm, c.y()))
        painter.drawLine(QPointF(c.x(), c.y() - arm), QPointF(c.x(), c.y() - gap))
        painter.drawLine(QPointF(c.x(), c.y() + gap), QPointF(c.x(), c.y() + arm))


class Loupe:
    """State and painting of the magnifier (``enabled`` toggled by the L key)."""

    def __init__(self, radius_px: float = 90.0, magnification: float = 4.0, max_scale: float = 64.0) -> None:
        self.radius_px = radius_px  # radius of the disc in widget (logical) pixels
        self.magnification = magnification  # loupe scale / view scale
        self.max_scale = max_scale  # at most this many screen px per image px
        self.enabled = False

    def scale_for(self, view_scale: float) -> float:
        """Loupe scale (screen px per image px) for a view at ``view_scale``."""
        return min(self.max_scale, max(view_scale * self.magnification, view_scale))

    def rect(self, centre: QPointF) -> QRectF:
        r = self.radius_px
        return QRectF(centre.x() - r, centre.y() - r, 2 * r, 2 * r)

    def paint(self, painter: QPainter, centre: QPointF, image_xy: tuple[float, float], view_scale: float,
              render: RenderFn) -> None:
        """Draw the loupe centred on ``centre`` (widget coords) showing ``image_xy`` at its centre."""
        scale = self.scale_for(view_scale)
        ox = image_xy[0] - centre.x() / scale
        oy = image_xy[1] - centre.y() / scale
        rect = self.rect(centre)
        clip = QPainterPath()
        clip.addEllipse(rect)
        painter.save()
        painter.setClipPath(clip)
        painter.fillRect(rect, QColor(40, 40, 40))
        render(painter, ox, oy, scale, rect)
        # fine crosshair with a gap, so the centre pixel stays visible
        painter.setRenderHint(QPainter.RenderHint.Antialiasing, True)
        draw_crosshair(painter, centre, gap=4.0, arm=self.radius_px)
        painter.restore()
        painter.save()
        painter.setRenderHint(QPainter.RenderHint.Antialiasing, True)
        painter.setBrush(Qt.BrushStyle.NoBrush)
        painter.setPen(QPen(QColor(0, 0, 0), 3.0))
        painter.drawEllipse(rect)
        painter.setPen(QPen(QColor(230, 230, 230), 1.5))
        painter.drawEllipse(rect)
        painter.setPen(QColor(230, 230, 230))
        painter.drawText(QRectF(rect.left(), rect.bottom() - 22, rect.width(), 16),
                         Qt.AlignmentFlag.AlignHCenter, f"{scale:.3g}× magnified")
        painter.restore()
