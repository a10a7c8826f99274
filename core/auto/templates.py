"""Fiducial templates: cut from a photo whose fiducials the operator measured, or drawn.

A template is a small grey image whose *middle pixel centre* is the mark's centre (odd
size ``2 n + 1``, centre at ``(n + 0.5, n + 0.5)`` in ``core.model``'s pixel convention), so
that it turns by quarter turns about the mark (a scan with the film loaded 90 / 180 / 270
degrees) without moving the centre. Correlation is invariant to brightness and contrast,
so a drawn mark is 1 on 0 (or 0 on 1 for a dark mark on a light ground).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..matching import cut_template
from ..model import Camera, Measurement, Photo
from .images import ImageSource, window

MARK_TYPES = ("cross", "dot", "circle", "dot_in_square")
MARGIN_PX = 3  # pixels around the matched area, for least-squares matching's resampling
MAX_MATCH_HALF_PX = 40  # least-squares matching uses at most (2 x 40 + 1)^2 pixels of a template


class TemplateError(ValueError):
    """A template that cannot be made (the message names the photo or the mark)."""


@dataclass
class FiducialTemplate:
    """The image of one fiducial mark, centred on its middle pixel."""

    image: np.ndarray  # (2 n + 1, 2 n + 1) float64
    source: str  # "drawn cross", "photo 1-01 (mean of 8)", ...

    @property
    def half_size_px(self) -> int:
        return self.image.shape[0] // 2

    @property
    def match_half_size_px(self) -> int:
        """The half size least-squares matching uses: the template less the resampling margin, at most
        ``MAX_MATCH_HALF_PX`` (the mark's centre and arms; a larger patch costs time, not precision)."""
        return max(3, min(MAX_MATCH_HALF_PX, self.half_size_px - MARGIN_PX))

    @property
    def centre(self) -> tuple[float, float]:
        c = self.half_size_px + 0.5
        return (c, c)

    def rotated(self, quarter_turns: int) -> "FiducialTemplate":
        """The mark as it appears on a scan turned ``quarter_turns`` x 90 degrees counter-clockwise."""
        return FiducialTemplate(np.ascontiguousarray(np.rot90(self.image, quarter_turns % 4)), self.source)

    def reduced(self, factor: int) -> np.ndarray:
        """The template box-reduced by ``factor`` about its centre (odd size again), for the coarse search."""
        if factor <= 1:
            return self.image
        n = self.half_size_px
        m = max(1, int(round((n + 0.5) / factor - 0.5)))  # half size at the reduced scale
        # resample on the reduced grid centred on the mark: mean of factor x factor samples per cell
        off = (np.arange(factor) + 0.5) / factor - 0.5
        cells = np.arange(-m, m + 1, dtype=np.float64)
        pos = (cells[:, None] + off[None, :]).ravel() * factor  # full-res offsets from the centre
        from scipy import ndimage

        yy, xx = np.meshgrid(pos + n, pos + n, indexing="ij")
        vals = ndimage.map_coordinates(self.image, [yy.ravel(), xx.ravel()], order=1, mode="nearest")
        k = 2 * m + 1
        return vals.reshape(k, factor, k, factor).mean(axis=(1, 3))


def draw_template(mark: str, pixel_size_mm: float, size_mm: float, line_mm: float = 0.1,
                  dot_mm: float = 0.5, dark: bool = False, supersample: int = 8) -> FiducialTemplate:
    """A drawn fiducial mark, antialiased by ``supersample``^2 samples a pixel.

    ``size_mm``: the cross's arm length tip to tip, the circle's or square's outer width;
    ``line_mm``: the width of the cross arms, the circle's ring and the square's sides;
    ``dot_mm``: the diameter of the dot (``dot`` and ``dot_in_square``; a cross has a dot of
    ``dot_mm`` at its centre when ``dot_mm`` > ``line_mm``). ``dark``: a dark mark on a light ground.
    """
    if mark not in MARK_TYPES:
        raise TemplateError(f"unknown fiducial mark {mark!r} (one of {', '.join(MARK_TYPES)})")
    if not pixel_size_mm or pixel_size_mm <= 0:
        raise TemplateError("a drawn template needs the camera's pixel size (mm)")
    outer = max(size_mm, dot_mm)
    n = int(math.ceil(0.5 * outer / pixel_size_mm)) + 4 + MARGIN_PX
    s = supersample
    sub = (np.arange((2 * n + 1) * s) + 0.5) / s - (n + 0.5)  # sample offsets in px from the centre
    yy, xx = np.meshgrid(sub * pixel_size_mm, sub * pixel_size_mm, indexing="ij")  # mm
    half, hw, rdot = size_mm / 2, line_mm / 2, dot_mm / 2
    r = np.hypot(xx, yy)
    if mark == "cross":
        cover = ((np.abs(xx) <= half) & (np.abs(yy) <= hw)) | ((np.abs(yy) <= half) & (np.abs(xx) <= hw))
        if dot_mm > line_mm:
            cover |= r <= rdot
    elif mark == "dot":
        cover = r <= rdot
    elif mark == "circle":
        cover = np.abs(r - (half - hw)) <= hw
    else:  # dot_in_square
        cheb = np.maximum(np.abs(xx), np.abs(yy))
        cover = (np.abs(cheb - (half - hw)) <= hw) | (r <= rdot)
    img = cover.reshape(2 * n + 1, s, 2 * n + 1, s).mean(axis=(1, 3)).astype(np.float64)
    if dark:
        img = 1.0 - img
    return FiducialTemplate(img, f"drawn {mark}")


def templates_from_photo(source: ImageSource, photo: Photo, camera: Camera, half_size_px: int,
                         min_agreement: float = 0.9) -> dict[str, FiducialTemplate]:
    """Templates cut around the fiducials the operator measured on ``photo`` (px).

    Each mark is resampled on a grid centred on its measured sub-pixel position; with two or more
    measured, the others are found on the same photo from them (``_cut_predicted``). When every
    mark agrees with their mean (correlation >= ``min_agreement``: one mark type on the whole
    frame) the mean serves for all fiducials, its centre error averaged down by the number
    of marks; otherwise each fiducial keeps its own template. Returns ``{fiducial id: template}``
    for every calibrated fiducial (the mean covers the ones not measured on this photo).
    """
    measured = [m for m in photo.fiducials() if m.unit == "px" and m.active and m.point_id in camera.fiducials_mm]
    if not measured:
        raise TemplateError(f"photo {photo.id}: no fiducial measured in px to cut a template from")
    n = half_size_px
    cuts: dict[str, np.ndarray] = {}
    for m in measured:
        win, off = window(source, m.x - n - 8, m.y - n - 8, m.x + n + 9, m.y + n + 9)
        t = cut_template(win, (m.x, m.y), n, offset=off) if win.size else None
        if t is None:
            raise TemplateError(f"photo {photo.id}: the template of fiducial {m.point_id} ({2 * n + 1} px) "
                                "leaves the image")
        if t.std() < 1e-3:
            raise TemplateError(f"photo {photo.id}: no mark around fiducial {m.point_id} at ({m.x:.1f}, {m.y:.1f}):"
                                " the template is flat")
        cuts[m.point_id] = t
    positions = {m.point_id: (m.x, m.y) for m in measured}
    cuts.update(_cut_predicted(source, photo, camera, positions, n))
    mean = np.mean(list(cuts.values()), axis=0)

    def corr(a, b):
        a0, b0 = a - a.mean(), b - b.mean()
        return float((a0 * b0).sum() / math.sqrt((a0 * a0).sum() * (b0 * b0).sum()))

    if len(cuts) >= 2 and all(corr(t, mean) >= min_agreement for t in cuts.values()):
        common = FiducialTemplate(mean, f"photo {photo.id} (mean of {len(cuts)} marks)")
        return {fid: common for fid in camera.fiducials_mm}
    out = {fid: FiducialTemplate(t, f"photo {photo.id}, fiducial {fid}") for fid, t in cuts.items()}
    if len(out) < len(camera.fiducials_mm):
        common = FiducialTemplate(mean, f"photo {photo.id} (mean of {len(cuts)} marks)")
        for fid in camera.fiducials_mm:
            out.setdefault(fid, common)
    return out


def _cut_predicted(source: ImageSource, photo: Photo, camera: Camera, positions: dict[str, tuple[float, float]],
                   n: int, min_correlation: float = 0.7) -> dict[str, np.ndarray]:
    """Templates of the fiducials not measured on ``photo``, cut where they are: the similarity of the
    measured ones (two suffice) predicts each, the centre of a measured mark (a third of its template: the
    mark, not its surroundings, which differ from mark to mark) is matched there by NCC + least-squares matching,
    and the template is cut about the match. A mark not found so keeps none (the mean stands in)."""
    from ..interior import RefinementError, interior_orientation
    from ..matching import MatchConfig, transfer_point

    missing = [f for f in camera.fiducials_mm if f not in positions]
    if len(positions) < 2 or not missing:
        return {}
    trial = Photo(photo.id, photo.camera_id)
    trial.measurements = [Measurement(f, x, y, "px", kind="fiducial") for f, (x, y) in positions.items()]
    try:
        io = interior_orientation(camera, trial, "similarity")
    except RefinementError:
        return {}
    core = max(4, n // 3)
    out = {}
    for fid in missing:
        px, py = io.inverse(np.array([camera.fiducials_mm[fid]], dtype=np.float64))[0]
        nearest = min(math.hypot(px - x, py - y) for x, y in positions.values())
        radius = int(math.ceil(5 + 0.01 * nearest))  # the scan's affinity, beyond the similarity, grows with distance
        reach = n + radius + 8
        win, off = window(source, px - reach, py - reach, px + reach + 1, py + reach + 1)
        if not win.size:
            continue
        best = None
        for f, (x, y) in positions.items():
            src, src_off = window(source, x - core - 8, y - core - 8, x + core + 9, y + core + 9)
            res = transfer_point(src, (x, y), win, (px, py), MatchConfig(half_size_px=core, search_radius_px=radius,
                                                                          min_correlation=min_correlation),
                                 offset_from=src_off, offset_to=off)
            if res.ok and (best is None or res.correlation > best.correlation):
                best = res
        if best is None:
            continue
        t = cut_template(win, (best.x, best.y), n, offset=off)
        if t is not None and t.std() >= 1e-3:
            out[fid] = t
    return out


def template_photo(photos: list[Photo], camera: Camera) -> Optional[Photo]:
    """The photo with the most hand-measured fiducials (px) of ``camera``, or None."""
    best, count = None, 0
    for p in photos:
        if p.camera_id != camera.id:
            continue
        k = sum(1 for m in p.fiducials() if m.unit == "px" and not m.automatic and m.point_id in camera.fiducials_mm)
        if k > count:
            best, count = p, k
    return best
