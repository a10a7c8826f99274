"""Predicted image positions of a point on the other photos (Qt-free, for the views).

Once exterior orientations exist (the last solve, else the photos' approximate EO),
the predicted pixel position of point P on photo Q is the collinearity projection
(``core.geometry.project``) of P's ground coordinates -- adjusted, given, or
intersected from the photos where P is already measured; from one ray, the ray at the
point's height (vertical control) or at the project's terrain height -- mapped back from photo
coordinates to pixels by the inverse of the photo's pixel -> fiducial-frame mapping
(interior orientation from fiducials, else the pixel size). Lens distortion is
ignored: a prediction guides the operator, it is not an observation.
"""
from __future__ import annotations

import logging
from typing import Callable, Optional

import numpy as np

from triplet_at.core.geometry import project as collinearity_project
from triplet_at.core.geometry import rotation_matrix
from triplet_at.core.model import ExteriorOrientation, Photo, Project
from triplet_at.core.corrections import correct_photo_coordinates
from triplet_at.core.refinement import RefinementError, pixel_to_fiducial_frame, predict_pixels
from triplet_at.core.report import stored_solution

log = logging.getLogger(__name__)


def pixel_to_mm_function(project: Project, photo: Photo) -> Optional[Callable[[np.ndarray], np.ndarray]]:
    """pixels (n, 2) -> fiducial-frame mm (n, 2) for ``photo``, or None when unknown."""
    camera = project.cameras.get(photo.camera_id)
    if camera is None:
        return None
    fids = [m for m in photo.fiducials() if m.active and m.point_id in camera.fiducials_mm]
    if camera.fiducials_mm and len(fids) >= 3:
        try:
            from triplet_at.core.interior import interior_orientation

            io = interior_orientation(camera, photo, project.settings.io_model)
            return lambda xy: np.asarray(io.transform(np.asarray(xy, float).reshape(-1, 2)), float).reshape(-1, 2)
        except Exception as exc:  # noqa: BLE001 - no interior orientation: fall back to the pixel size
            log.debug("photo %s: no interior orientation (%s)", photo.id, exc)
    if camera.pixel_size_mm:
        return lambda xy: pixel_to_fiducial_frame(camera, photo.id, xy)
    return None


def mm_to_pixel(to_mm: Callable[[np.ndarray], np.ndarray], xy_mm: np.ndarray) -> np.ndarray:
    """Invert a pixel -> mm mapping at ``xy_mm`` (n, 2): an affine fit, then Newton steps."""
    xy_mm = np.asarray(xy_mm, float).reshape(-1, 2)
    base = np.array([[0.0, 0.0], [1000.0, 0.0], [0.0, 1000.0]])
    f = to_mm(base)
    a = np.column_stack([(f[1] - f[0]) / 1000.0, (f[2] - f[0]) / 1000.0])  # d mm / d px
    a_inv = np.linalg.inv(a)
    px = (xy_mm - f[0]) @ a_inv.T
    for _ in range(3):  # exact for similarity/affine; converges for a projective mapping
        px = px - (to_mm(px) - xy_mm) @ a_inv.T
    return px


def photo_orientations(project: Project, report=None) -> dict[str, ExteriorOrientation]:
    """EO of each photo: this session's solve where it has one, else the solve stored in the
    project's results, else the approximate EO."""
    out = {p.id: p.approx_eo for p in project.photos if p.approx_eo is not None}
    if report is not None:
        out.update(getattr(report, "photos", {}) or {})
    else:
        out.update(stored_solution(project.results)[1])
    return out


def ground_position(project: Project, point_id: str, orientations: dict[str, ExteriorOrientation],
                    report=None) -> Optional[np.ndarray]:
    """Ground coordinates of a point: adjusted, given, or intersected from its measured rays."""
    points = (getattr(report, "points", {}) or {}) if report is not None else stored_solution(project.results)[2]
    if point_id in points:
        return np.asarray(points[point_id], float)
    gp = project.points.get(point_id)
    if gp is not None and gp.has_xyz():
        return np.array([gp.X, gp.Y, gp.Z], float)
    two_rays = intersect(project, point_id, orientations)
    if two_rays is not None:
        return two_rays
    # one ray (or none): a height makes it a point -- the point's own Z (vertical control), else
    # the terrain height of the settings; given X, Y (horizontal control) take that height
    height = gp.Z if gp is not None and gp.Z is not None else project.settings.terrain_height_m
    if gp is not None and gp.X is not None and gp.Y is not None and height is not None:
        return np.array([gp.X, gp.Y, height], float)
    if height is None:
        return None
    return ray_at_height(project, point_id, orientations, float(height))


def ray_at_height(project: Project, point_id: str, orientations: dict[str, ExteriorOrientation],
                  height_m: float) -> Optional[np.ndarray]:
    """Where the ray of the point's first measurement on an oriented photo meets Z = ``height_m``."""
    for centre, d in _rays(project, point_id, orientations):
        if abs(d[2]) < 1e-9 * np.linalg.norm(d):
            continue  # a horizontal ray never reaches the height
        t = (height_m - centre[2]) / d[2]
        if t <= 0:
            continue  # the height is above the camera
        return centre + t * d
    return None


def _rays(project: Project, point_id: str, orientations: dict[str, ExteriorOrientation]):
    """(projection centre, ground direction) of each measured ray of ``point_id`` on an oriented photo,
    in project order (directions not normalised)."""
    for photo in project.photos:
        m = photo.find(point_id, "tie")
        eo = orientations.get(photo.id)
        if m is None or eo is None:
            continue
        xy = photo_coordinates(project, photo, m)
        if xy is None:
            continue
        cam = project.cameras[photo.camera_id]
        rot = rotation_matrix(np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg]))
        yield np.array([eo.X0, eo.Y0, eo.Z0]), rot.T @ np.array([xy[0], xy[1], -cam.focal_mm])


def intersect(project: Project, point_id: str, orientations: dict[str, ExteriorOrientation]) -> Optional[np.ndarray]:
    """Least-squares intersection of the rays of ``point_id`` from oriented photos (two or more)."""
    centres, directions = [], []
    for centre, d in _rays(project, point_id, orientations):
        centres.append(centre)
        directions.append(d / np.linalg.norm(d))
    if len(centres) < 2:
        return None
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d in zip(np.asarray(centres), np.asarray(directions)):
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ c
    if np.linalg.cond(a) > 1e10:
        return None
    return np.linalg.solve(a, b)


def photo_coordinates(project: Project, photo: Photo, m) -> Optional[np.ndarray]:
    """Photo coordinates (mm, principal point at the origin) of one measurement."""
    cam = project.cameras[photo.camera_id]
    if m.unit == "mm":
        xy = np.array([m.x, m.y], float)
    else:
        to_mm = pixel_to_mm_function(project, photo)
        if to_mm is None:
            return None
        xy = to_mm(np.array([[m.x, m.y]]))[0]
    xy = xy - np.asarray(cam.principal_point_mm, float)
    try:  # lens distortion, refraction and curvature, as the solvers see the measurement
        return correct_photo_coordinates(project, cam, xy[None], photo=photo)[0]
    except (RefinementError, ValueError):
        return xy


def predict(project: Project, point_id: str, report=None) -> dict[str, tuple[float, float]]:
    """Predicted pixel position of ``point_id`` on every oriented photo where it falls in the frame."""
    orientations = photo_orientations(project, report)
    if not orientations:
        return {}
    ground = ground_position(project, point_id, orientations, report)
    if ground is None:
        return {}
    out: dict[str, tuple[float, float]] = {}
    for photo in project.photos:
        eo = orientations.get(photo.id)
        if eo is None:
            continue
        cam = project.cameras[photo.camera_id]
        rot = rotation_matrix(np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg]))
        if (rot @ (ground - np.array([eo.X0, eo.Y0, eo.Z0])))[2] >= 0:
            continue  # behind the camera
        xy = collinearity_project(ground, np.array([eo.X0, eo.Y0, eo.Z0]),
                                  np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg]), cam.focal_mm)
        try:  # distortion, refraction and curvature put back, then the inverse interior orientation
            px = predict_pixels(project, photo, np.atleast_2d(xy))[0]
        except (RefinementError, ValueError, np.linalg.LinAlgError):
            continue
        if cam.image_size_px:
            w, h = cam.image_size_px
            if not (-0.05 * w <= px[0] <= 1.05 * w and -0.05 * h <= px[1] <= 1.05 * h):
                continue
        out[photo.id] = (float(px[0]), float(px[1]))
    return out
