"""Snap a transferred point: refine a click by image correlation (``core.matching``).

When snapping is on and the current point is already measured on another photo, a
click in measure mode is taken as the approximate position: a template around the
point on that photo (``template_photo``: the operator's choice, else the best-checked
measurement, else the nearest photo in flight order) is matched on this one (normalised cross-correlation, then
least-squares matching) and the measurement goes where the match is. The correlation
is reported; a failed or weak match keeps the click where it was and says why (the
matcher's reason, or a template or click too near the edge of the image).
"""
from __future__ import annotations

import logging
from typing import Callable, Optional

import numpy as np

from triplet_at.core.report import NOT_USED

log = logging.getLogger(__name__)


def _window(pyramid, x: float, y: float, radius: int):
    """Full-resolution grey pixels around (x, y) and the image coordinates of their corner."""
    w, h = pyramid.size
    x0, y0 = max(0, int(x) - radius), max(0, int(y) - radius)
    x1, y1 = min(w, int(x) + radius + 1), min(h, int(y) + radius + 1)
    return pyramid.read_full_resolution(x0, y0, x1, y1), (float(x0), float(y0))


def template_photo(controller, point_id: str, target_id: str):
    """The photo whose measurement of ``point_id`` is the template for a snap onto ``target_id``.

    The operator's choice (``controller.snap_template_photo``) where it holds the point; else the
    best-checked measurement of the last solve (active, not flagged, the largest redundancy number
    min(rx, ry): the one the solve controls best); else the photo nearest to the target in flight
    order (the most similar view). Only measurements in px on photos whose image is found count."""
    c = controller
    candidates = [p for p in c.project.photos
                  if p.id != target_id and (m := p.find(point_id, "tie")) is not None and m.unit == "px" and m.active
                  and c.image_path(p) is not None and c.image_path(p).is_file()]
    if not candidates:
        return None
    chosen = getattr(c, "snap_template_photo", "")
    for p in candidates:
        if p.id == chosen:
            return p
    rep = c.report
    if rep is not None:
        res = rep.residuals
        score = {}
        for i in range(len(res)):
            if res.point_ids[i] == point_id and res.flags[i] not in NOT_USED:
                r = [float(v) for v in res.r[i] if np.isfinite(float(v))]
                if r:
                    score[res.photo_ids[i]] = min(r)
        scored = [p for p in candidates if p.id in score]
        if scored:
            return max(scored, key=lambda p: score[p.id])
    order = [p.id for strip in c.project.strips() for p in strip]
    t = order.index(target_id) if target_id in order else 0
    return min(candidates, key=lambda p: abs(order.index(p.id) - t) if p.id in order else 1 << 30)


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
        if target_path is None or not target_path.is_file():
            return None
        source = template_photo(c, point_id, photo_id)
        if source is None:
            return None
        m = source.find(point_id, "tie")
        for what, pid, (px, py) in (("template", source.id, (m.x, m.y)), ("click", photo_id, (x, y))):
            w, h = ImagePyramid.open(c.image_path(c.project.photo(pid))).size
            if min(px, py, w - px, h - py) < radius:
                c.message.emit("warning", f"snap {point_id} on {photo_id}: the {what} on {pid} is within {radius} px "
                                          f"of the edge of the image (the match needs that much around it); click kept")
                return None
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
