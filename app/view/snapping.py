"""Snap a transferred point: refine a click by image correlation (``core.matching``).

When snapping is on and the current point is already measured on another photo, a
click in measure mode is taken as the approximate position: a template around the
point on that photo is matched on this one (normalised cross-correlation, then
least-squares matching) and the measurement goes where the match is. The correlation
is reported; a failed or weak match keeps the click where it was.
"""
from __future__ import annotations

import logging
from typing import Callable, Optional

import numpy as np

log = logging.getLogger(__name__)


def _window(pyramid, x: float, y: float, radius: int):
    """Full-resolution grey pixels around (x, y) and the image coordinates of their corner."""
    w, h = pyramid.size
    x0, y0 = max(0, int(x) - radius), max(0, int(y) - radius)
    x1, y1 = min(w, int(x) + radius + 1), min(h, int(y) + radius + 1)
    return pyramid.read_full_resolution(x0, y0, x1, y1), (float(x0), float(y0))


def make_snapper(controller, measure_panel=None) -> Optional[Callable[[str, float, float], Optional[tuple[float, float]]]]:
    """A function (photo id, x, y) -> snapped (x, y) or None, or None without ``core.matching``."""
    try:
        from triplet_at.core.matching import MatchConfig, transfer_point
    except ImportError:
        controller.message.emit("warning", "snapping needs core.matching, which is not available in this build")
        return None
    from triplet_at.app.view.image_pyramid import ImagePyramid

    config = MatchConfig()
    radius = config.half_size_px + config.search_radius_px + 8

    def snap(photo_id: str, x: float, y: float):
        c = controller
        point_id = c.current_point_id
        if not point_id:
            return None
        target = c.project.photo(photo_id)
        if target.find(point_id, "tie") is not None:
            return None  # not a transfer: the point is measured here already
        target_path = c.image_path(target)
        source = next((p for p in c.project.photos
                       if p.id != photo_id and (m := p.find(point_id, "tie")) is not None and m.unit == "px"
                       and c.image_path(p) is not None and c.image_path(p).is_file()), None)
        if source is None or target_path is None or not target_path.is_file():
            return None
        m = source.find(point_id, "tie")
        try:
            img_from, off_from = _window(ImagePyramid.open(c.image_path(source)), m.x, m.y, radius)
            img_to, off_to = _window(ImagePyramid.open(target_path), x, y, radius)
            result = transfer_point(img_from, (m.x, m.y), img_to, (x, y), config, off_from, off_to)
        except Exception as exc:  # noqa: BLE001 - a failed match leaves the click as it is
            c.message.emit("warning", f"snap {point_id} on {photo_id}: {exc}")
            return None
        if not result.ok or not np.isfinite(result.x):
            c.message.emit("warning", f"snap {point_id} on {photo_id} from {source.id}: {result.message}; click kept")
            return None
        moved = float(np.hypot(result.x - x, result.y - y))
        c.message.emit("info", f"snapped {point_id} on {photo_id} to {source.id}: correlation "
                               f"{result.correlation:.3f}, moved {moved:.2f} px, "
                               f"sigma {result.sigma_x_px:.2f}/{result.sigma_y_px:.2f} px")
        return float(result.x), float(result.y)

    return snap
