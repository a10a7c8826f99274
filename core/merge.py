"""The merge of an imported piece into a project (PAT-B, control CSV, PhotoModeler ``--into``): photos
matched by id, cameras carried along, measurements replaced point by point, ground points added or
replaced. Its own module, so that the format readers and the format registry need not import each
other."""
from __future__ import annotations

import copy
from itertools import compress, repeat
from operator import attrgetter, eq, ne

import numpy as np

from .formats import FormatError
from .model import Project


def merge_projects(base: Project, piece: Project) -> Project:
    """A copy of ``base`` with ``piece`` merged: photos matched by id get the piece's
    orientation and measurements (a measurement of the same point replaces the old
    one; fiducial-frame mm are shifted when the cameras' principal points differ),
    new photos come with their cameras, ground points are added or replaced. The piece's
    photos, measurements and points move into the result, uncopied: the piece (an importer's,
    read for this merge) is not used after; ``base`` is left unchanged."""
    new = base.copy()
    if piece.control_crs:
        if new.control_crs and new.control_crs != piece.control_crs:
            raise FormatError(f"the file's CRS {piece.control_crs} is not the project's {new.control_crs}")
        new.control_crs = piece.control_crs
    index = {}  # photo id -> photo of the copy: the merge stays linear in the photos
    for q in new.photos:
        index.setdefault(q.id, q)
    for p in piece.photos:
        target = index.get(p.id)
        if target is None:
            if p.camera_id not in piece.cameras:
                raise FormatError(f"photo {p.id} is not in the project and the file gives it no camera")
            cam = copy.deepcopy(piece.cameras[p.camera_id])
            if cam.id in new.cameras and new.cameras[cam.id] != cam:
                k = 2
                while f"{cam.id}-{k}" in new.cameras:
                    k += 1
                cam.id = f"{cam.id}-{k}"
            new.cameras.setdefault(cam.id, cam)
            q = p
            q.camera_id = cam.id
            new.photos.append(q)
            index.setdefault(q.id, q)
            continue
        if p.approx_eo is not None:
            target.approx_eo = p.approx_eo
        if p.image and not target.image:
            target.image = p.image
        dx = dy = 0.0
        if p.camera_id in piece.cameras and target.camera_id in new.cameras:
            pp_new = new.cameras[target.camera_id].principal_point_mm
            pp_piece = piece.cameras[p.camera_id].principal_point_mm
            dx, dy = pp_new[0] - pp_piece[0], pp_new[1] - pp_piece[1]
        incoming = p.measurements
        for m in incoming if "mm" in map(attrgetter("unit"), incoming) else ():
            if m.unit == "mm":
                m.x, m.y = m.x + dx, m.y + dy
                if m.kind != "fiducial":
                    m.x, m.y = _as_measured(new, target, m.x, m.y)
        # a measurement of the same point (fiducial or not) replaces the old one, the last of the piece's winning:
        # one pass over the photo's list instead of one a measurement (linear, not quadratic, in the marks)
        fiducial = list(map(eq, map(attrgetter("kind"), incoming), repeat("fiducial")))
        keys = list(zip(map(attrgetter("point_id"), incoming), fiducial))
        last = dict(zip(keys, incoming))
        if len(last) < len(incoming):  # a point given twice: the piece's last, in the order of those last ones
            last = {}
            for key, m in zip(keys, incoming):
                last.pop(key, None)
                last[key] = m
        old = target.measurements
        target.measurements = ([o for o in old if (o.point_id, o.kind == "fiducial") not in last] if old else []) \
            + list(last.values())
    points = list(piece.points.values())
    if all(map(eq, piece.points, map(attrgetter("id"), points))):
        new.points.update(piece.points)  # keyed by their ids (as a reader gives them): one C-level merge
    else:
        new.points.update(zip(map(attrgetter("id"), points), points))
    from .formats.lines import measurement_kind

    marked = any(p.measurements for p in new.photos)  # else no kind to set (a file of control alone)
    kinds = {pid: measurement_kind(new.point_role(pid)) for pid in piece.points} if marked else {}  # once a point
    for p in new.photos if kinds else ():
        if not p.measurements:
            continue
        now, ids = zip(*map(attrgetter("kind", "point_id"), p.measurements))  # one visit a measurement
        wanted = list(map(kinds.get, ids, now))
        for m, kind in compress(zip(p.measurements, wanted), map(ne, wanted, now)):  # only those that change
            if m.kind != "fiducial":
                m.kind = kind
    new.sort_photos()
    return new


def _as_measured(project: Project, photo, x: float, y: float) -> tuple[float, float]:
    """Photo coordinates in mm from an exchange file are refined ones (PAT-B's are): where the target
    camera or project applies corrections (distortion, refraction, curvature), store what would
    have been measured, so that the corrections are not applied twice."""
    from .corrections import distort_photo_coordinates
    from .refinement import RefinementError

    cam = project.cameras[photo.camera_id]
    s = project.settings
    if cam.distortion.is_zero() and not (s.apply_refraction or s.apply_earth_curvature):
        return x, y
    pp = np.asarray(cam.principal_point_mm, float)
    try:
        xy = distort_photo_coordinates(project, cam, np.array([[x, y]]) - pp, photo)[0] + pp
    except RefinementError as exc:
        raise FormatError(f"photo {photo.id}: cannot take refined coordinates into camera {cam.id}: {exc}") from None
    return float(xy[0]), float(xy[1])
