"""PhotoModeler's full-project text export (DBAT's ``*-pmexport.txt``): a minimal reader.

``core.formats.photomodeler`` reads PhotoModeler's "2D points" CSV; this is the other
export DBAT reads (its ``loadpm``): whitespace-separated sections

* a title line; ``tolerance max_iterations image_width_px image_height_px``; the nine
  default sigmas; the camera ``c xp yp format_w format_h K1 K2 K3 P1 P2`` (mm, PhotoModeler's
  convention: principal point from the top-left corner, y down; K, P the correction
  added) and its ten sigmas;
* per photo: ``index camera-line`` (11 numbers) and its sigmas, ``index image-path``,
  ``index X Y Z kappa phi omega`` (m, degrees; the angles in DBAT's and
  ``core.geometry``'s convention, listed kappa first) and its sigmas;
* object points ``id X Y Z sX sY sZ``;
* marks ``photo-index point-id x_px y_px sx_px sy_px`` (pixels, origin at the top-left
  corner, y down);
* feature tables of 3 and 2 columns, not needed here and skipped.

Only what a bundle needs is kept (:class:`PMExport`). Errors name the file and line.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..model import Camera, Distortion, ExteriorOrientation, GroundPoint, Measurement, Photo, Project
from . import FormatError


@dataclass
class PMPhoto:
    index: int
    image: str
    camera: tuple[float, ...]  # c xp yp fw fh K1 K2 K3 P1 P2
    X0: float
    Y0: float
    Z0: float
    omega_deg: float
    phi_deg: float
    kappa_deg: float


@dataclass
class PMExport:
    """The parts of a PhotoModeler export a bundle needs."""

    title: str
    image_size_px: tuple[int, int]
    camera: tuple[float, ...]  # c xp yp fw fh K1 K2 K3 P1 P2 (mm)
    photos: list[PMPhoto] = field(default_factory=list)
    points: dict[int, tuple[float, float, float]] = field(default_factory=dict)  # id -> X, Y, Z (m)
    marks: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # photo index, id, x, y, sx, sy (px)


def _floats(tokens, path, lineno):
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise FormatError(f"{path}:{lineno}: expected numbers, got {' '.join(tokens)!r}") from None


def read_pmexport(path) -> PMExport:
    """Read a PhotoModeler full-project text export (module docstring)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="strict").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: cannot read ({exc})") from None
    if len(lines) < 5:
        raise FormatError(f"{path}: {len(lines)} lines, too short for a PhotoModeler export")
    head = lines[1].split()
    if len(head) != 4:
        raise FormatError(f"{path}:2: expected 'tolerance iterations width height', got {lines[1].strip()!r}")
    size = _floats(head[2:], path, 2)
    camera = _floats(lines[3].split(), path, 4)
    if len(camera) != 10:
        raise FormatError(f"{path}:4: the camera line has {len(camera)} numbers, expected 10")
    out = PMExport(title=lines[0].strip(), image_size_px=(int(size[0]), int(size[1])), camera=tuple(camera))
    cams: dict[int, tuple[float, ...]] = {}
    names: dict[int, str] = {}
    eo: dict[int, list[float]] = {}
    marks = []
    state = "photos"
    pending = 0  # 7-number lines still expected after a photo's image line: orientation, its sigmas
    for lineno, line in enumerate(lines[5:], 6):
        t = line.split()
        if not t:
            continue
        n = len(t)
        if state == "photos":
            if n == 11:
                idx = int(t[0])
                if idx not in cams:
                    cams[idx] = tuple(_floats(t[1:], path, lineno))
                continue
            if n == 2 and not _is_number(t[1]):
                names[int(t[0])] = t[1]
                pending = 2
                continue
            if n == 7 and pending:
                if pending == 2:
                    eo[int(t[0])] = _floats(t[1:], path, lineno)
                pending -= 1  # the second is the orientation's sigmas
                continue
            state = "points"
        if state == "points":
            if n == 7:
                v = _floats(t, path, lineno)
                out.points[int(v[0])] = (v[1], v[2], v[3])
                continue
            state = "marks"
        if state == "marks":
            if n == 6:
                marks.append(_floats(t, path, lineno))
                continue
            break  # the feature tables
    for idx in sorted(names):
        if idx not in eo:
            raise FormatError(f"{path}: photo {idx} ({names[idx]}) has no orientation line")
        X, Y, Z, kappa, phi, omega = eo[idx]
        out.photos.append(PMPhoto(index=idx, image=names[idx], camera=cams.get(idx, out.camera), X0=X, Y0=Y, Z0=Z,
                                  omega_deg=omega, phi_deg=phi, kappa_deg=kappa))
    out.marks = np.asarray(marks, float).reshape(-1, 6)
    if not out.photos or not len(out.marks):
        raise FormatError(f"{path}: no photos or no marks found")
    unknown = set(out.marks[:, 1].astype(int)) - set(out.points)
    if unknown:
        raise FormatError(f"{path}: marks of points with no object point line: {sorted(unknown)[:5]}")
    return out


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def project_from_pmexport(export: PMExport, control=(), name: str = "") -> Project:
    """A project of a PhotoModeler export: one camera, its photos (the export's orientation as ``approx_eo``)
    with their marks in pixels and sigmas, every object point a tie point; ``control`` rows of
    ``core.formats.photomodeler.read_dbat_control`` become control points (fixed where no sigmas are given).

    The camera in the project's convention: pixel size = format height / image height (DBAT's square
    pixels), the principal point ``(xp, -yp)`` (PhotoModeler's is from the top-left corner, y down) and
    the distortion's signs flipped (PhotoModeler's K, P are a correction added, the project's distorted
    minus ideal).
    """
    c, xp, yp, fw, fh, k1, k2, k3, p1, p2 = export.camera
    width, height = export.image_size_px
    pixel_mm = fh / height
    camera = Camera(id="camera", focal_mm=c, principal_point_mm=(xp, -yp), format_mm=(fw, fh),
                    pixel_size_mm=pixel_mm, image_size_px=(width, height),
                    distortion=Distortion(k1=-k1, k2=-k2, k3=-k3, p1=-p1, p2=-p2), name=export.title)
    project = Project(name=name or export.title, cameras={camera.id: camera})
    photo_of = {}
    for k, p in enumerate(export.photos):
        photo = Photo(id=Path(p.image).stem or f"photo{p.index}", camera_id=camera.id, image=p.image, strip=0,
                      position=k, approx_eo=ExteriorOrientation(p.X0, p.Y0, p.Z0, p.omega_deg, p.phi_deg,
                                                                p.kappa_deg))
        photo_of[p.index] = photo
        project.photos.append(photo)
    for row in export.marks:
        idx, pid, x, y, sx, _sy = row
        if int(idx) not in photo_of:
            raise FormatError(f"marks of photo {int(idx)}, which has no photo lines")
        photo_of[int(idx)].measurements.append(Measurement(point_id=str(int(pid)), x=float(x), y=float(y), unit="px",
                                                           sigma_um=float(sx) * pixel_mm * 1e3))
    for pid in export.points:
        project.points[str(pid)] = GroundPoint(id=str(pid))
    for pid, pname, X, Y, Z, sig in control:
        project.points[str(pid)] = GroundPoint(id=str(pid), X=X, Y=Y, Z=Z, sigma_m=tuple(sig) if sig else (0.0, 0.0, 0.0),
                                               role="control", name=pname)
    return project


def read(source, into=None, control=None) -> Project:
    """Importer entry (``core.formats.registry``): the project of a PhotoModeler full-project export, with
    the DBAT control file ``control`` ('id, name, X, Y, Z[, sX, sY, sZ]') as control points."""
    from .photomodeler import read_dbat_control

    if into is not None:
        raise FormatError(f"{source}: a PhotoModeler project export builds a whole project; import it as a new "
                          "project (without --into)")
    rows = read_dbat_control(control) if control else ()
    return project_from_pmexport(read_pmexport(source), rows, name=Path(source).stem)
