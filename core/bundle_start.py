"""Initial values for the bundle adjustment when no strip solution is given, and ray intersection.

The automatic start is made for near-vertical photography with kappa anywhere in
360 degrees and no prior orientation: a photo that sees at least two points of known
planimetry gets the 2D similarity ``X + iY = a (x + iy) + t`` from its photo
coordinates to the ground (for a vertical photo ``a = s e^{i kappa}`` with the
scale ``s = (Z0 - Z) / c`` in m/mm, and ``t`` is the nadir X0, Y0), so kappa =
arg a, Z0 = mean Z + c |a|, omega = phi = 0. Points seen on two started photos are
intersected, photos without control are then started from the intersected points,
and so on until every photo is started or no more progress is possible.

Conventions of ``core.geometry``: arrays of exterior orientation are
(X0, Y0, Z0, omega, phi, kappa) with the angles in radians.
"""
from __future__ import annotations

import logging
from typing import Optional

import numpy as np

from .geometry import rotation_matrix
from .report import SolveError

log = logging.getLogger(__name__)


def ray_directions(xy_mm: np.ndarray, focal_mm: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Unit ground directions (n, 3) of the image rays: M^T (x, y, -c)."""
    img = np.column_stack([xy_mm[:, 0], xy_mm[:, 1], -np.asarray(focal_mm, float)])
    d = np.einsum("nji,nj->ni", rotation, img)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def intersect(xy_mm: np.ndarray, cam: np.ndarray, pt: np.ndarray, n_pt: int, eo: np.ndarray,
              focal_mm: np.ndarray, min_rays: int = 2, min_angle_deg: float = 0.5):
    """Multi-ray least-squares intersection of every point with >= ``min_rays`` rays.

    Minimises the sum of squared perpendicular distances to the rays (vectorised
    3x3 normal equations per point). Returns ``(X (n_pt,3) nan where not
    intersected, rays (n_pt,) int)``; a point whose rays meet at less than
    ``min_angle_deg`` is not intersected.
    """
    cam = np.asarray(cam, np.intp)
    pt = np.asarray(pt, np.intp)
    out = np.full((n_pt, 3), np.nan)
    rays = np.bincount(pt, minlength=n_pt)
    if len(pt) == 0:
        return out, rays
    R = rotation_matrix(eo[:, 3:])
    d = ray_directions(xy_mm, focal_mm[cam], R[cam])
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    C = eo[cam, :3]
    A = np.zeros((n_pt, 3, 3))
    b = np.zeros((n_pt, 3))
    np.add.at(A, pt, P)
    np.add.at(b, pt, np.einsum("nij,nj->ni", P, C))
    ok = rays >= min_rays
    # the smallest eigenvalue of A measures the spread of the ray directions
    ev = np.linalg.eigvalsh(A[ok])
    good = ev[:, 0] > np.sin(np.radians(min_angle_deg)) ** 2 / 2
    idx = np.flatnonzero(ok)[good]
    if len(idx):
        out[idx] = np.linalg.solve(A[idx], b[idx][:, :, None])[:, :, 0]
    return out, rays


def similarity_start(xy_mm: np.ndarray, ground: np.ndarray, focal_mm: float) -> np.ndarray:
    """EO (6,) of a near-vertical photo from >= 2 points: photo (x, y) -> ground (X, Y[, Z]).

    ``ground`` (m, 3) may have nan Z (the mean of the known heights is used, 0 without any).
    """
    z = xy_mm[:, 0] + 1j * xy_mm[:, 1]
    G = ground[:, 0] + 1j * ground[:, 1]
    A = np.column_stack([z, np.ones_like(z)])
    (a, t), *_ = np.linalg.lstsq(A, G, rcond=None)
    zs = ground[:, 2][np.isfinite(ground[:, 2])]
    zmean = float(zs.mean()) if len(zs) else 0.0
    return np.array([t.real, t.imag, zmean + focal_mm * abs(a), 0.0, 0.0, float(np.angle(a))])


def _monoplot(xy_mm, cam, pt, n_pt, eo, started, focal_mm, pts, have_xy) -> np.ndarray:
    """Intersect single rays of started photos with the plane Z = mean known height; fills ``pts``."""
    zs = pts[np.isfinite(pts[:, 2]), 2]
    zmean = float(zs.mean()) if len(zs) else 0.0
    sel = started[cam] & ~have_xy[pt]
    placed = np.zeros(n_pt, bool)
    if not sel.any():
        return placed
    R = rotation_matrix(eo[cam[sel], 3:])
    d = ray_directions(xy_mm[sel], focal_mm[cam[sel]], R)
    C = eo[cam[sel], :3]
    t = (zmean - C[:, 2]) / d[:, 2]
    G = C + t[:, None] * d
    j = pt[sel]
    first = np.unique(j, return_index=True)[1]
    pts[j[first]] = G[first]
    placed[j[first]] = True
    return placed


REFINE_EVERY_WAVES = 2  # the errors of chained resections grow ~1.4x a wave: refined every second wave
RESECTION_MIN_POINTS = 4  # a photo is resected (all six elements) from at least this many known points
RESECTION_MAX_RMS_MM = 0.2  # a resection with a larger residual RMS keeps the similarity start


def _refine_by_resection(photos: np.ndarray, xy_mm, cam, pt, pts, have_xyz, focal_mm, eo) -> None:
    """Resect ``photos`` (their EO started by the similarity, in ``eo``) from their points of known XYZ.

    The similarity assumes a vertical photo (omega = phi = 0, Z0 from the scale): chained from photo
    to photo along a strip its errors grow until points land behind the photos. The resection takes
    omega, phi and Z0 from the points. A photo whose resection does not converge, or fits badly
    (RMS > RESECTION_MAX_RMS_MM), keeps its similarity start.
    """
    from .resection import resect

    local = np.full(len(eo), -1)
    local[photos] = np.arange(len(photos))
    sel = (local[cam] >= 0) & have_xyz[pt]
    counts = np.bincount(local[cam[sel]], minlength=len(photos))
    ok_photo = counts >= RESECTION_MIN_POINTS
    if not ok_photo.any():
        return
    sel &= ok_photo[np.maximum(local[cam], 0)]
    sub = local[cam[sel]]
    keep = np.flatnonzero(ok_photo)
    remap = np.full(len(photos), -1)
    remap[keep] = np.arange(len(keep))
    with np.errstate(all="ignore"):
        res = resect(remap[sub], xy_mm[sel], pts[pt[sel]], focal_mm[photos[keep]], eo[photos[keep]], max_iterations=15)
    rms = np.sqrt(np.bincount(remap[sub], weights=(res.v_mm ** 2).sum(axis=1), minlength=len(keep))
                  / np.maximum(2 * np.bincount(remap[sub], minlength=len(keep)), 1))
    good = res.converged & np.isfinite(res.eo).all(axis=1) & (rms < RESECTION_MAX_RMS_MM)
    eo[photos[keep[good]]] = res.eo[good]


def automatic_start(xy_mm: np.ndarray, cam: np.ndarray, pt: np.ndarray, n_cam: int, n_pt: int,
                    focal_mm: np.ndarray, known: np.ndarray, photo_ids: Optional[list[str]] = None,
                    fixed_eo: Optional[np.ndarray] = None, refine=None):
    """EO (n_cam, 6) and points (n_pt, 3) for a near-vertical block from control alone.

    Photos are started in waves outward from the control: resected from >= 4 known points
    (similarity first), or by the similarity alone from 2-3 when nothing else moves; the points
    they see are intersected. ``refine(started, eo, pts)``, if given, adjusts what is started so
    far after each wave (in place): chained resections alone amplify their errors from photo to
    photo (cantilever) and put points behind photos in the middle of long strips and blocks.

    ``known (n_pt, 3)``: given coordinates (nan where not given). ``fixed_eo``
    (n_cam, 6) with nan rows: photos whose orientation is already known. Raises
    SolveError naming the photos that cannot be started (fewer than two points of
    known planimetry on them, even after intersection).
    """
    cam = np.asarray(cam, np.intp)
    pt = np.asarray(pt, np.intp)
    eo = np.full((n_cam, 6), np.nan) if fixed_eo is None else np.array(fixed_eo, float)
    started = np.isfinite(eo).all(axis=1)
    pts = np.array(known, float)
    have_xy = np.isfinite(pts[:, :2]).all(axis=1)
    waves = 0
    for _ in range(4 * n_cam + 10):
        progress = False
        n_known = np.bincount(cam[have_xy[pt]], minlength=n_cam)
        have_xyz = have_xy & np.isfinite(pts[:, 2])
        n_known3 = np.bincount(cam[have_xyz[pt]], minlength=n_cam)
        # photos that see enough known points start first (resected); the others wait for intersections,
        # and only when nothing else moves are photos started from two or three points by the similarity
        ready = ~started & (n_known3 >= RESECTION_MIN_POINTS)
        if not ready.any():
            ready = ~started & (n_known >= 2)
        new_photos = []
        for k in np.flatnonzero(ready):
            sel = (cam == k) & have_xy[pt]
            g = pts[pt[sel]]
            if np.ptp(g[:, 0]) + np.ptp(g[:, 1]) <= 0:
                continue
            eo[k] = similarity_start(xy_mm[sel], g, float(focal_mm[k]))
            started[k] = True
            progress = True
            new_photos.append(k)
        if new_photos:
            _refine_by_resection(np.array(new_photos), xy_mm, cam, pt, pts, have_xyz, focal_mm, eo)
        # intersect what the started photos see
        sel = started[cam]
        X, _ = intersect(xy_mm[sel], cam[sel], pt[sel], n_pt, np.nan_to_num(eo), focal_mm)
        new = np.isfinite(X).all(axis=1)
        fill = new & ~have_xy
        pts[fill] = X[fill]
        # heights of points with known planimetry but no height: take the intersection
        zfill = new & ~np.isfinite(pts[:, 2])
        pts[zfill, 2] = X[zfill, 2]
        if fill.any():
            progress = True
        if refine is not None and new_photos:
            waves += 1
            if waves % REFINE_EVERY_WAVES == 0 or started.all():
                refine(started, eo, pts)
        have_xy = np.isfinite(pts[:, :2]).all(axis=1)
        if started.all() and not fill.any():
            break
        if not progress:
            # stalled: place points seen on one started photo on the mean height (mono-plotting)
            placed = _monoplot(xy_mm, cam, pt, n_pt, eo, started, focal_mm, pts, have_xy)
            if not placed.any():
                break
            pts[placed] = np.nan_to_num(pts[placed])  # keep the placed values
            have_xy = np.isfinite(pts[:, :2]).all(axis=1)
    if not started.all():
        bad = [photo_ids[k] if photo_ids else str(k) for k in np.flatnonzero(~started)]
        raise SolveError(
            "automatic start: photo(s) " + ", ".join(bad) + " cannot be started: fewer than two points of known "
            "planimetry (control or intersected from started photos) are measured on them; give initial "
            "orientations (e.g. the triplet strip solution) or measure more points", photos=bad)
    # heights still unknown (no Z anywhere): mean of the known ones
    zs = pts[np.isfinite(pts[:, 2]), 2]
    pts[~np.isfinite(pts[:, 2]) & have_xy, 2] = zs.mean() if len(zs) else 0.0
    log.debug("automatic start: %d photos, %d points placed", n_cam, int(np.isfinite(pts).all(axis=1).sum()))
    return eo, pts
