"""Step 5 of the paper: measured image coordinates -> refined photo coordinates.

In the classic order:

1. pixels -> the camera's fiducial frame (mm, x right, y up) by the interior
   orientation (``core.interior``), fitted to the photo's measured fiducials with
   ``settings.io_model`` when the camera has calibrated fiducials and the photo has
   any of them measured; otherwise by the pixel size (origin at the image's
   top-left corner, ``y = -row * pixel``). Measurements already in mm are in the
   fiducial frame and skip this step;
2. the principal point is subtracted;
3. lens distortion, atmospheric refraction and earth curvature are corrected
   (``core.corrections``, as the camera and the settings ask).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from itertools import chain
from typing import Callable, Optional

import numpy as np

from .corrections import correct_photo_coordinates, distort_photo_coordinates
from .interior import InteriorOrientation, RefinementError, interior_orientation
from .model import Camera, Measurement, Photo, Project
from .observations import attribute_array

__all__ = ["RefinementError", "RefinedPhoto", "RefinedPhotos", "refine_photo", "refine_photos", "pixel_to_fiducial_frame", "photo_interior_orientation",
           "predict_pixels"]


@dataclass
class RefinedPhoto:
    photo_id: str
    measurements: list[Measurement]  # the point measurements (fiducials excluded), in order
    xy_mm: np.ndarray  # (n, 2) photo coordinates, principal point at the origin
    warnings: list[str] = field(default_factory=list)
    interior: Optional[InteriorOrientation] = None  # None: pixel size (or no pixel measurements)
    measured_mm: Optional[np.ndarray] = None  # (n, 2) fiducial-frame mm before the camera's corrections (self-calibration)


def pixel_to_fiducial_frame(camera: Camera, photo_id: str, xy_px: np.ndarray) -> np.ndarray:
    """Pixels -> fiducial-frame mm by the pixel size (no fiducials)."""
    if not camera.pixel_size_mm:
        raise RefinementError(f"photo {photo_id}: measurements in pixels need fiducials or the pixel size of camera {camera.id}")
    s = camera.pixel_size_mm
    xy_px = np.asarray(xy_px, float).reshape(-1, 2)
    return np.column_stack([xy_px[:, 0] * s, -xy_px[:, 1] * s])


def photo_interior_orientation(project: Project, photo: Photo) -> Optional[InteriorOrientation]:
    """The interior orientation fitted to the photo's fiducials, or None when none are measured.

    Fits are cached by value (photo id, model, the fiducial measurements and the
    camera's calibrated fiducials), so refining the same photos again -- every solve,
    every prediction in the GUI -- skips the fit; any edit changes the key.
    """
    camera = project.cameras[photo.camera_id]
    if not camera.fiducials_mm:
        return None
    fids = tuple((m.point_id, m.x, m.y, m.unit) for m in photo.measurements if m.kind == "fiducial" and m.active)
    if not fids:
        return None
    model = project.settings.io_model
    key = (photo.id, model, fids, tuple(camera.fiducials_mm.items()))
    io = _IO_CACHE.get(key)
    if io is None:
        io = interior_orientation(camera, photo, model)
        if len(_IO_CACHE) >= _IO_CACHE_SIZE:
            _IO_CACHE.pop(next(iter(_IO_CACHE)))  # the oldest entry
        _IO_CACHE[key] = io
    return io


_IO_CACHE: dict[tuple, InteriorOrientation] = {}
_IO_CACHE_SIZE = 20000


def refine_photo(project: Project, photo: Photo) -> RefinedPhoto:
    """Refined photo coordinates (mm, principal point at the origin) of the photo's point measurements."""
    r = refine_photos(project, [photo])
    return RefinedPhoto(photo.id, r.measurements[0], r.xy_mm, r.warnings, r.interiors[0], r.measured_mm)


@dataclass
class RefinedPhotos:
    """:func:`refine_photo` of several photos, their rows one after the other (photo by photo)."""

    measurements: list[list[Measurement]]  # per photo: its point measurements, in order
    xy_mm: np.ndarray  # (n, 2) refined photo coordinates of all photos' rows
    measured_mm: np.ndarray  # (n, 2) fiducial-frame mm before the camera's corrections
    warnings: list[str]
    interiors: list[Optional[InteriorOrientation]]


def refine_photos(project: Project, photos: list[Photo]) -> RefinedPhotos:
    """Refined photo coordinates of the point measurements of ``photos``: the pixel step photo by photo
    (each its own interior orientation), the principal point and the corrections in one pass over the rows
    of all photos that share a camera (and, for refraction and curvature, a flying height); the same values
    as photo by photo, the corrections being the same function of every row."""
    measurements, warnings = [], []
    for photo in photos:
        if photo.camera_id not in project.cameras:
            raise RefinementError(f"photo {photo.id}: unknown camera {photo.camera_id!r}")
        measurements.append(photo.points())
    counts = [len(ms) for ms in measurements]
    row_photo = np.repeat(np.arange(len(photos)), counts)
    starts = np.r_[0, np.cumsum(counts)[:-1]].astype(np.intp) if photos else np.zeros(0, np.intp)
    flat = list(chain.from_iterable(measurements))
    xy = np.column_stack([attribute_array(flat, "x", float), attribute_array(flat, "y", float)])
    px = attribute_array(flat, "unit", object) == "px"
    interiors: list[Optional[InteriorOrientation]] = [None] * len(photos)
    n_px = np.bincount(row_photo[px], minlength=len(photos))
    for i in np.flatnonzero(n_px).tolist():  # in photo order (their warnings too)
        photo = photos[i]
        to_mm, interiors[i] = _pixel_transform(project, project.cameras[photo.camera_id], photo, warnings)
        rows = starts[i] + np.flatnonzero(px[starts[i]:starts[i] + counts[i]])
        xy[rows] = to_mm(xy[rows])
    measured = xy.copy()
    s = project.settings
    by_height = s.apply_refraction or s.apply_earth_curvature  # the corrections depend on the photo's height
    groups: dict[tuple, int] = {}
    group_of = np.array([groups.setdefault((p.camera_id, p.approx_eo.Z0 if by_height and p.approx_eo is not None
                                            else None), len(groups)) for p in photos], np.intp)
    first = {g: i for i, g in reversed(list(enumerate(group_of.tolist())))}
    for g in range(len(groups)):
        rows = np.flatnonzero(group_of[row_photo] == g)
        photo = photos[first[g]]  # names the photo in an error: the first of its group, as photo by photo
        camera = project.cameras[photo.camera_id]
        part = xy[rows]
        if camera.principal_point_mm[0] or camera.principal_point_mm[1]:
            part -= np.asarray(camera.principal_point_mm, float)
        xy[rows] = correct_photo_coordinates(project, camera, part, photo)
    return RefinedPhotos(measurements, xy, measured, warnings, interiors)


def predict_pixels(project: Project, photo: Photo, xy_photo_mm: np.ndarray) -> np.ndarray:
    """Refined photo coordinates (e.g. projected ground points) -> pixels, the inverse of :func:`refine_photo`.

    For the GUI to draw where a point should be. Distortion, refraction and
    curvature are put back, the principal point added, and the inverse interior
    orientation (or pixel size) applied.
    """
    camera = project.cameras[photo.camera_id]
    xy = distort_photo_coordinates(project, camera, xy_photo_mm, photo)
    xy = xy + np.asarray(camera.principal_point_mm, float)
    io = photo_interior_orientation(project, photo)
    if io is not None:
        return io.inverse(xy)
    if not camera.pixel_size_mm:
        raise RefinementError(f"photo {photo.id}: no fiducials measured and no pixel size for camera {camera.id}")
    return np.column_stack([xy[:, 0] / camera.pixel_size_mm, -xy[:, 1] / camera.pixel_size_mm])


def _pixel_transform(project: Project, camera: Camera, photo: Photo,
                     warnings: list[str]) -> tuple[Callable[[np.ndarray], np.ndarray], Optional[InteriorOrientation]]:
    io = photo_interior_orientation(project, photo)
    if io is not None:
        warnings.extend(io.warnings(project.settings.io_warning_um))
        return io.transform, io
    if camera.fiducials_mm:
        warnings.append(f"photo {photo.id}: no fiducials measured; pixels mapped by the pixel size of camera {camera.id}")
    return (lambda xy_px: pixel_to_fiducial_frame(camera, photo.id, xy_px)), None
