"""Check the hand measurements of a point by image matching: which ray is off, not only that one is.

The adjustment cannot always tell which photo is at fault. In a triplet the three x
coordinates of a three-ray point share one condition (the x-parallaxes of its two pairs
must agree), so a blunder in x gives all three the same standardised residual |w|, however
many other points orient the photos; data snooping then rejects one of the three by a
rounding difference. The images can tell: every ray of the point is transferred by NCC +
least-squares matching (``core.matching``) onto every other photo of the point, starting
at the hand position there. A ray is *suspect* when none of the other rays finds it where
it was measured (farther than ``max_discrepancy_px`` and than ``sigma_factor`` a-priori image
sigmas) -- the transfers from the good rays onto a good ray agree with its hand position, those
onto the blundered ray all miss it by the blunder.

``check_hand_measurements`` proposes; it changes nothing (the operator decides, a hand
measurement always wins). Only measurements in pixels placed by hand are checked.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional

import numpy as np

from ..matching import MatchConfig
from ..model import Measurement, Photo, Project
from .images import ImageSource, window
from .ties import TieConfig, _detection_level, _transfer_turned

log = logging.getLogger(__name__)

CHECKED_KINDS = ("control", "check", "tie")


@dataclass
class HandCheckConfig:
    """Options of the check. Sizes in px of the full-resolution photo."""

    max_discrepancy_px: float = 1.0  # a ray no other ray finds within this is suspect ...
    sigma_factor: float = 4.0  # ... nor within this many a-priori image sigmas of the measurement
    half_size_px: int = 12  # matching template (2 h + 1)^2, at least 3 detection-level px each side
    search_radius_px: int = 8  # NCC looks this far around the hand position
    min_correlation: float = 0.8  # transfers below this are not used
    min_rays: int = 3  # points with fewer hand rays cannot tell the ray at fault: not checked


@dataclass
class RayCheck:
    """One hand ray: where the other rays find it (the nearest of their transfers) and how far that is."""

    point_id: str
    photo_id: str
    found_from: str = ""  # the ray whose transfer came nearest
    dx_px: float = math.nan  # found minus measured (px)
    dy_px: float = math.nan
    correlation: float = math.nan
    transfers: int = 0  # transfers onto this ray that matched
    limit_px: float = math.nan  # the distance beyond which the ray is suspect
    suspect: bool = False

    @property
    def distance_px(self) -> float:
        return math.hypot(self.dx_px, self.dy_px)

    def line(self) -> str:
        if not self.transfers:
            return f"point {self.point_id} on {self.photo_id}: no other ray matched onto it (not checked)"
        verdict = "SUSPECT" if self.suspect else "ok"
        return (f"point {self.point_id} on {self.photo_id}: {verdict}, the matching puts it {self.distance_px:.2f} px "
                f"away (limit {self.limit_px:.2f} px; dx {self.dx_px:+.2f}, dy {self.dy_px:+.2f} px, from "
                f"{self.found_from}, correlation {self.correlation:.2f})")


@dataclass
class HandCheck:
    """The check of the hand measurements of a project."""

    rays: list[RayCheck] = field(default_factory=list)
    points_checked: int = 0
    skipped: list[str] = field(default_factory=list)  # sentences: what could not be checked and why

    @property
    def suspects(self) -> list[RayCheck]:
        return [r for r in self.rays if r.suspect]

    def brief(self) -> str:
        checked = sum(1 for r in self.rays if r.transfers)
        text = (f"hand measurements checked by matching: {self.points_checked} points, {checked} rays; "
                f"{len(self.suspects)} suspect")
        if self.suspects:
            text += ": " + "; ".join(f"{r.point_id} on {r.photo_id} ({r.distance_px:.2f} px)" for r in self.suspects)
        return text


def _hand_rays(project: Project, point_ids: Optional[set]) -> dict[str, list[tuple[Photo, Measurement]]]:
    out: dict[str, list[tuple[Photo, Measurement]]] = {}
    for ph in project.photos:
        for m in ph.measurements:
            if (m.active and m.source != "automatic" and m.kind in CHECKED_KINDS and m.unit == "px"
                    and (point_ids is None or m.point_id in point_ids)):
                out.setdefault(m.point_id, []).append((ph, m))
    return out


def _sigma_px(project: Project, photo: Photo, m: Measurement) -> float:
    """The a-priori image sigma of a measurement in px (its own, else the project's; 0 without a pixel size)."""
    cam = project.cameras.get(photo.camera_id)
    pixel_mm = cam.pixel_size_mm if cam is not None else None
    if not pixel_mm:
        return 0.0
    return (m.sigma_um or project.settings.image_sigma_um) * 1e-3 / pixel_mm


def _pair_linear(project: Project, a: Photo, b: Photo) -> np.ndarray:
    """The 2 x 2 linear part of the affine a -> b fitted to their common hand points (identity with < 3):
    it tells the matcher whether b is turned against a (a photo of a strip flown the other way)."""
    pa = {m.point_id: (m.x, m.y) for m in a.measurements if m.kind != "fiducial" and m.unit == "px" and m.active}
    common = [(pa[m.point_id], (m.x, m.y)) for m in b.measurements
              if m.point_id in pa and m.kind != "fiducial" and m.unit == "px" and m.active]
    if len(common) < 3:
        return np.eye(2)
    src = np.array([c[0] for c in common], float)
    dst = np.array([c[1] for c in common], float)
    M = np.c_[src, np.ones(len(src))]
    coef, *_ = np.linalg.lstsq(M, dst, rcond=None)
    if np.linalg.matrix_rank(M) < 3:
        return np.eye(2)
    return coef[:2].T


def check_hand_measurements(project: Project, images: Callable[[Photo], ImageSource],
                            config: HandCheckConfig | None = None,
                            point_ids: Optional[Iterable[str]] = None) -> HandCheck:
    """Transfer every hand ray of every point onto its other photos and name the rays no transfer finds."""
    cfg = config or HandCheckConfig()
    out = HandCheck()
    wanted = set(point_ids) if point_ids is not None else None
    sources: dict[str, Optional[ImageSource]] = {}

    def source(ph: Photo) -> Optional[ImageSource]:
        if ph.id not in sources:
            try:
                sources[ph.id] = images(ph) if ph.image else None
            except (OSError, ValueError) as exc:
                out.skipped.append(f"photo {ph.id}: {exc}")
                sources[ph.id] = None
        return sources[ph.id]

    linear: dict[tuple[str, str], np.ndarray] = {}
    for pid, rays in sorted(_hand_rays(project, wanted).items()):
        rays = [(ph, m) for ph, m in rays if source(ph) is not None]
        if len(rays) < cfg.min_rays:
            continue
        out.points_checked += 1
        for ph_to, m_to in rays:
            rc = RayCheck(pid, ph_to.id)
            src_to = sources[ph_to.id]
            for ph_from, m_from in rays:
                if ph_from is ph_to:
                    continue
                src_from = sources[ph_from.id]
                h = max(cfg.half_size_px, 3 * 2 ** _detection_level(src_from, TieConfig()))
                mcfg = MatchConfig(half_size_px=h, search_radius_px=cfg.search_radius_px,
                                   min_correlation=cfg.min_correlation, max_iterations=100)
                reach = h + 8
                win_from, off_from = window(src_from, m_from.x - reach, m_from.y - reach, m_from.x + reach + 1,
                                            m_from.y + reach + 1)
                r2 = h + cfg.search_radius_px + 8
                win_to, off_to = window(src_to, m_to.x - r2, m_to.y - r2, m_to.x + r2 + 1, m_to.y + r2 + 1)
                key = (ph_from.id, ph_to.id)
                if key not in linear:
                    linear[key] = _pair_linear(project, ph_from, ph_to)
                res = _transfer_turned(win_from, (m_from.x, m_from.y), off_from, win_to, (m_to.x, m_to.y), off_to,
                                       linear[key], mcfg)
                if not (res.ok and math.isfinite(res.x)):
                    log.debug("hand check %s %s -> %s: %s", pid, ph_from.id, ph_to.id, res.message)
                    continue
                rc.transfers += 1
                dx, dy = res.x - m_to.x, res.y - m_to.y
                if not rc.found_from or math.hypot(dx, dy) < rc.distance_px:
                    rc.found_from, rc.dx_px, rc.dy_px, rc.correlation = ph_from.id, dx, dy, res.correlation
            rc.limit_px = max(cfg.max_discrepancy_px, cfg.sigma_factor * _sigma_px(project, ph_to, m_to))
            rc.suspect = rc.transfers > 0 and rc.distance_px > rc.limit_px
            out.rays.append(rc)
    log.info("%s", out.brief())
    return out
