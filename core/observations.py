"""The image observations of a project as flat arrays, ready for the solvers.

``collect(project)`` runs step 5 of the paper for every photo (``core.refinement``:
pixels or fiducial-frame mm -> refined photo coordinates relative to the principal
point) and returns one :class:`ImageObservations` with an entry per measured image
point (fiducials excluded). Solvers index photos and points by position in
``photo_ids`` / ``point_ids``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from itertools import chain
from operator import attrgetter
from typing import Optional

import numpy as np

from .model import Project


@dataclass
class ImageObservations:
    photo_ids: list[str]  # in strip/flight order
    point_ids: list[str]  # sorted
    photo_index: np.ndarray  # (n,) int, into photo_ids
    point_index: np.ndarray  # (n,) int, into point_ids
    xy_mm: np.ndarray  # (n, 2) refined photo coordinates, principal point at the origin
    sigma_mm: np.ndarray  # (n,) a-priori sigma of each coordinate
    active: np.ndarray  # (n,) bool
    focal_mm: np.ndarray  # (n_photos,) camera constant of each photo
    warnings: list[str] = field(default_factory=list)  # e.g. large fiducial residuals
    measured_mm: Optional[np.ndarray] = None  # (n, 2) fiducial-frame mm before the camera's corrections
    camera_ids: Optional[list[str]] = None  # (n_photos,) camera of each photo

    @property
    def n(self) -> int:
        return len(self.photo_index)

    def select(self, mask: np.ndarray) -> "ImageObservations":
        """The observations where ``mask`` is true (indices unchanged)."""
        return ImageObservations(self.photo_ids, self.point_ids, self.photo_index[mask], self.point_index[mask],
                                 self.xy_mm[mask], self.sigma_mm[mask], self.active[mask], self.focal_mm,
                                 list(self.warnings), None if self.measured_mm is None else self.measured_mm[mask],
                                 self.camera_ids)

    def key(self, i: int) -> tuple[str, str]:
        return self.photo_ids[self.photo_index[i]], self.point_ids[self.point_index[i]]


def attribute_array(items: list, name: str, dtype) -> np.ndarray:
    """The attribute ``name`` of every item as an array (one pass in C: 3-4x faster than an array of a list
    comprehension on the measurements of a large project)."""
    return np.fromiter(map(attrgetter(name), items), dtype, len(items))


def collect(project: Project) -> ImageObservations:
    from .refinement import refine_photos  # late: refinement imports this module's types

    photo_ids = [p.id for p in project.photos]
    refined = refine_photos(project, project.photos)  # names an unknown camera
    focal = np.array([project.cameras[p.camera_id].focal_mm for p in project.photos], float)
    ms = list(chain.from_iterable(refined.measurements))
    default_sigma_mm = project.settings.image_sigma_um * 1e-3
    names = list(map(attrgetter("point_id"), ms))
    own = list(map(attrgetter("sigma_um"), ms))  # None (or 0): the project's
    sigma = (np.full(len(ms), default_sigma_mm) if own.count(None) == len(own) else
             np.array([x * 1e-3 if x else default_sigma_mm for x in own], float))
    point_ids = sorted(set(names))
    pindex = {p: i for i, p in enumerate(point_ids)}
    return ImageObservations(
        photo_ids=photo_ids, point_ids=point_ids,
        photo_index=np.repeat(np.arange(len(photo_ids), dtype=np.intp), [len(m) for m in refined.measurements]),
        point_index=np.fromiter(map(pindex.__getitem__, names), np.intp, len(names)),
        xy_mm=refined.xy_mm, sigma_mm=sigma,
        active=attribute_array(ms, "active", bool), focal_mm=focal, warnings=refined.warnings,
        measured_mm=refined.measured_mm, camera_ids=[p.camera_id for p in project.photos],
    )
