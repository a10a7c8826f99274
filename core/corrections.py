"""Step 5 of the paper, second half: systematic corrections of photo coordinates.

Every function takes photo coordinates ``xy`` (n, 2) in mm with the principal point
at the origin and returns the *correction* (n, 2) in mm, to be *added*:
``x_refined = x + dx``. All corrections are evaluated at the same (principal-point
reduced) measured coordinates and summed, in the classic order of the textbooks
(lens radial, lens decentering, atmospheric refraction, earth curvature). That is
also how the published Calgary refined coordinates were computed (see
``tests/test_corrections.py``).

Sign conventions:

* ``Distortion`` coefficients describe the *distortion* of the lens (distorted
  minus ideal position), as a calibration certificate gives it:
  radial ``dr = k0 r + k1 r^3 + k2 r^5 + k3 r^7`` i.e. ``dx = x (k0 + k1 r^2 + k2 r^4 + k3 r^6)``;
  decentering ``dx = P1 (r^2 + 2 x^2) + 2 P2 x y``, ``dy = P2 (r^2 + 2 y^2) + 2 P1 x y``;
  the certificate table ``[(r_mm, dr_um)]`` adds ``dr`` radially. The correction
  is the negative of the distortion.
* Atmospheric refraction displaces images radially *outwards*; the correction is
  ``dr = -K (r + r^3 / f^2)``.
* Earth curvature (ground lower than the tangent plane) displaces images
  *inwards*; the correction is ``dr = + r^3 H' / (2 R f^2)``, H' the flying height
  above the terrain. Only for control that is *not* in a local geocentric system
  (``core.crs`` removes curvature by transforming control to a local tangent
  plane; do not do both).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Optional

import numpy as np

from .interior import RefinementError
from .model import Camera, Distortion, Photo, Project

EARTH_RADIUS_M = 6_371_000.0  # mean radius used for the image-space curvature correction


# -- lens ---------------------------------------------------------------------
def radial_distortion_correction(xy: np.ndarray, distortion: Distortion) -> np.ndarray:
    """Correction (mm) for the radial polynomial ``dr = k0 r + k1 r^3 + k2 r^5 + k3 r^7``."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    d = distortion
    k0 = d.k0
    r2 = xy[:, 0] ** 2 + xy[:, 1] ** 2
    f = k0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3))
    return -xy * f[:, None]


def radial_table_correction(xy: np.ndarray, table: list[tuple[float, float]]) -> np.ndarray:
    """Correction (mm) for a certificate table ``[(r_mm, dr_um), ...]``, interpolated linearly.

    ``dr(0) = 0`` is assumed when the table starts beyond the centre; beyond its last
    radius the last segment is extended (a corner of the format outside the table).
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if not table:
        return np.zeros_like(xy)
    rs, drs, r_last, dr_last, slope = _table_arrays(tuple(map(tuple, table)))
    r = np.sqrt(xy[:, 0] ** 2 + xy[:, 1] ** 2)
    dr = np.interp(r, rs, drs)
    if r.max() > r_last:
        beyond = r > r_last
        dr[beyond] = dr_last + (r[beyond] - r_last) * slope
    r[r == 0.0] = 1.0  # dr(0) = 0: no correction at the centre
    return -xy * (dr / r)[:, None]


@lru_cache(maxsize=64)
def _table_arrays(table: tuple) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """The certificate table as radii (mm) and distortions (mm), with dr(0) = 0 and its last segment."""
    t = np.asarray(table, dtype=float).reshape(-1, 2)
    rs, drs = t[:, 0], t[:, 1] * 1e-3
    if rs[0] > 0:
        rs, drs = np.concatenate([[0.0], rs]), np.concatenate([[0.0], drs])
    slope = float((drs[-1] - drs[-2]) / (rs[-1] - rs[-2])) if len(rs) >= 2 else 0.0
    return rs, drs, float(rs[-1]), float(drs[-1]), slope


def decentering_correction(xy: np.ndarray, distortion: Distortion) -> np.ndarray:
    """Correction (mm) for decentering (Brown-Conrady P1, P2)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    x, y = xy[:, 0], xy[:, 1]
    p1, p2 = distortion.p1, distortion.p2
    r2 = x * x + y * y
    return -np.column_stack([p1 * (r2 + 2 * x * x) + 2 * p2 * x * y, p2 * (r2 + 2 * y * y) + 2 * p1 * x * y])


# -- atmosphere and earth -------------------------------------------------------
def refraction_coefficient(flying_height_m: float, terrain_height_m: float) -> float:
    """K (radians) of the ARDC standard-atmosphere model (Bertram; Wolf & Dewitt):

    ``K = [2410 H / (H^2 - 6 H + 250) - 2410 h^2 / ((h^2 - 6 h + 250) H)] 1e-6``,
    H the flying height and h the terrain height, both above sea level in km.
    """
    hh, h = flying_height_m / 1000.0, terrain_height_m / 1000.0
    if not hh > h:
        raise ValueError(f"flying height {flying_height_m:g} m is not above the terrain height {terrain_height_m:g} m")
    if not hh > 0:  # the model divides by H: it holds for flights above the vertical datum
        raise ValueError(f"flying height {flying_height_m:g} m: the refraction model needs a height above sea level")
    return (2410.0 * hh / (hh * hh - 6.0 * hh + 250.0) - 2410.0 * h * h / ((h * h - 6.0 * h + 250.0) * hh)) * 1e-6


def refraction_correction(xy: np.ndarray, focal_mm: float, k_rad: float) -> np.ndarray:
    """Correction (mm) for atmospheric refraction: ``dr = -K (r + r^3 / f^2)``."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    r2 = xy[:, 0] ** 2 + xy[:, 1] ** 2
    return -xy * (k_rad * (1.0 + r2 / (focal_mm * focal_mm)))[:, None]


def earth_curvature_correction(xy: np.ndarray, focal_mm: float, height_above_terrain_m: float,
                               earth_radius_m: float = EARTH_RADIUS_M) -> np.ndarray:
    """Correction (mm) for earth curvature in image space: ``dr = r^3 H' / (2 R f^2)``, outwards."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    r2 = xy[:, 0] ** 2 + xy[:, 1] ** 2
    return xy * (r2 * height_above_terrain_m / (2.0 * earth_radius_m * focal_mm * focal_mm))[:, None]


# -- what a project asks for -------------------------------------------------------
def flying_height_m(project: Project, photo: Optional[Photo]) -> float:
    """Flying height above the vertical datum: the photo's approximate Z0, else ``settings.flying_height_m``."""
    if photo is not None and photo.approx_eo is not None:
        return float(photo.approx_eo.Z0)
    h = getattr(project.settings, "flying_height_m", None)
    if h is None:
        where = f"photo {photo.id}" if photo is not None else "the project"
        raise RefinementError(f"{where}: refraction and earth curvature need the flying height: give the photo an "
                              f"approximate projection centre (Z0) or set settings.flying_height_m")
    return float(h)


def terrain_height_m(project: Project, photo: Optional[Photo]) -> float:
    """Mean terrain height above the vertical datum, ``settings.terrain_height_m``."""
    h = project.settings.terrain_height_m
    if h is None:
        where = f"photo {photo.id}" if photo is not None else "the project"
        raise RefinementError(f"{where}: refraction and earth curvature need settings.terrain_height_m (mean terrain height, m)")
    return float(h)


def photo_corrections(project: Project, camera: Camera, xy_mm: np.ndarray, photo: Optional[Photo] = None) -> np.ndarray:
    """The summed correction (mm) of every correction the project and camera ask for.

    The same as adding the single corrections above (a test checks it), fused into one
    radial factor so that refining thousands of photos stays cheap.
    """
    xy = np.asarray(xy_mm, dtype=float).reshape(-1, 2)
    s = project.settings
    d = camera.distortion
    # every radial term as one polynomial in r^2: correction = -xy (c0 + c1 r^2 + c2 r^4 + c3 r^6)
    c0, c1, c2, c3 = d.k0, d.k1, d.k2, d.k3
    if s.apply_refraction or s.apply_earth_curvature:
        hf, ht = flying_height_m(project, photo), terrain_height_m(project, photo)
        if not hf > ht:
            where = f"photo {photo.id}" if photo is not None else "the project"
            raise RefinementError(f"{where}: flying height {hf:g} m is not above the terrain height {ht:g} m")
        f2 = camera.focal_mm * camera.focal_mm
        if s.apply_refraction:  # K (1 + r^2 / f^2)
            if not hf > 0:
                where = f"photo {photo.id}" if photo is not None else "the project"
                raise RefinementError(f"{where}: flying height {hf:g} m: settings.apply_refraction needs a flying "
                                      "height above sea level (the model divides by it)")
            k = refraction_coefficient(hf, ht)
            c0, c1 = c0 + k, c1 + k / f2
        if s.apply_earth_curvature:  # - r^2 H' / (2 R f^2)
            c1 -= (hf - ht) / (2.0 * EARTH_RADIUS_M * f2)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    if c1 or c2 or c3:
        q = r2 * c3 + c2 if c3 else np.full_like(r2, c2)
        q = (q * r2 + c1) * r2 + c0
        total = xy * -q[:, None]
    elif c0:
        total = xy * -c0
    else:
        total = np.zeros_like(xy)
    if d.radial_table:
        total += radial_table_correction(xy, d.radial_table)
    if d.p1 or d.p2:
        p1, p2 = d.p1, d.p2
        xy2 = 2.0 * x * y
        total[:, 0] -= p1 * (r2 + 2.0 * x * x) + p2 * xy2
        total[:, 1] -= p2 * (r2 + 2.0 * y * y) + p1 * xy2
    return total


def correct_photo_coordinates(project: Project, camera: Camera, xy_mm: np.ndarray,
                              photo: Optional[Photo] = None) -> np.ndarray:
    """Measured photo coordinates (mm, principal point at the origin) -> refined ones.

    ``photo`` supplies the flying height (its approximate Z0) for refraction and
    curvature; without it ``settings.flying_height_m`` is used.
    """
    xy = np.asarray(xy_mm, dtype=float).reshape(-1, 2)
    return xy + photo_corrections(project, camera, xy, photo)


def distort_photo_coordinates(project: Project, camera: Camera, xy_mm: np.ndarray,
                              photo: Optional[Photo] = None, iterations: int = 6) -> np.ndarray:
    """The inverse of :func:`correct_photo_coordinates`: refined (ideal) -> measured photo coordinates.

    Fixed-point iteration ``x_meas = x_ideal - dx(x_meas)``; the corrections are a few
    micrometres with gradients of 1e-4, so a few iterations reach 1e-12 mm. For the
    GUI, to draw where a point is predicted on the photo.
    """
    ideal = np.asarray(xy_mm, dtype=float).reshape(-1, 2)
    meas = ideal.copy()
    for _ in range(iterations):
        meas = ideal - photo_corrections(project, camera, meas, photo)
    return meas
