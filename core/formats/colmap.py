"""COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``) of an oriented project,
so it can be densified or meshed by COLMAP, OpenMVS and the like.

Conventions (COLMAP's):

* Poses are world-to-camera: ``X_cam = R X_world + t``, ``R`` as the quaternion
  ``QW QX QY QZ`` (QW >= 0), camera axes x right, y down, z forward. Ours (see
  ``core.geometry``) are x right, y up, z back, so ``R = diag(1, -1, -1) M`` and
  ``t = -R C`` with C the projection centre.
* Cameras are ``PINHOLE`` in pixels: ``fx = fy = c / pixel``, ``cx, cy`` the principal
  point in pixels from the top-left corner. COLMAP puts the centre of the top-left
  pixel at (0.5, 0.5), so the image's corner is (0, 0) -- the origin of the
  project's ``px`` -- and no half-pixel shift is needed.
* 2D points are the *refined* photo coordinates (interior orientation, distortion
  and other corrections applied) mapped into that ideal pinhole: for a camera
  without distortion or fiducials they are the measured pixels. A camera without
  ``pixel_size_mm`` gets a virtual 1 um pixel (``FALLBACK_PIXEL_MM``), its size
  from ``format_mm`` or else from the extent of its points around the principal point.
* 3D points are the report's adjusted points, else the project's points with X, Y, Z;
  2D points of other points have POINT3D_ID -1. Coordinates are the project's
  (``control_crs``): large map coordinates are written as they are. Colour 128 grey;
  ERROR is the mean reprojection error of the track (px).

``read_model(folder)`` reads such a model back (enough for the tests and checks).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import AtomicBatch
from ..geometry import rotation_matrix
from ..model import Camera, Project
from . import FormatError
from .lines import ground_coordinates, photo_name, photo_orientations, read_lines

log = logging.getLogger(__name__)

FALLBACK_PIXEL_MM = 0.001
FLIP = np.diag([1.0, -1.0, -1.0])  # photogrammetric camera axes -> COLMAP's


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(qw, qx, qy, qz) of a rotation matrix (Shepperd's method), qw >= 0."""
    R = np.asarray(R, float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quaternion_to_rotation(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@dataclass
class PinholeCamera:
    """A COLMAP PINHOLE camera: size (px), fx fy cx cy (px)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def project(self, X_cam: np.ndarray) -> np.ndarray:
        X_cam = np.atleast_2d(X_cam)
        return np.column_stack([self.fx * X_cam[:, 0] / X_cam[:, 2] + self.cx,
                                self.fy * X_cam[:, 1] / X_cam[:, 2] + self.cy])


@dataclass
class ColmapImage:
    name: str
    camera_id: int
    qvec: np.ndarray
    tvec: np.ndarray
    xys: np.ndarray  # (n, 2) px
    point3d_ids: np.ndarray  # (n,) int, -1 for none

    @property
    def R(self) -> np.ndarray:
        return quaternion_to_rotation(self.qvec)


@dataclass
class ColmapModel:
    cameras: dict[int, PinholeCamera] = field(default_factory=dict)
    images: dict[int, ColmapImage] = field(default_factory=dict)
    points: dict[int, tuple[np.ndarray, float, list[tuple[int, int]]]] = field(default_factory=dict)  # xyz, error, track


def pinhole(camera: Camera, xy_mm: np.ndarray) -> tuple[PinholeCamera, float]:
    """The PINHOLE camera of ``camera`` and the pixel size used (mm)."""
    s = camera.pixel_size_mm or FALLBACK_PIXEL_MM
    ppx, ppy = camera.principal_point_mm
    cx, cy = ppx / s, -ppy / s
    if camera.image_size_px and camera.pixel_size_mm:
        w, h = camera.image_size_px
    elif camera.format_mm:
        w, h = (int(math.ceil(camera.format_mm[0] / s)), int(math.ceil(camera.format_mm[1] / s)))
    else:
        ext = np.abs(xy_mm).max(axis=0) if len(xy_mm) else np.array([1.0, 1.0])
        w, h = int(math.ceil(2 * ext[0] / s)) + 1, int(math.ceil(2 * ext[1] / s)) + 1
        cx, cy = w / 2.0, h / 2.0
    if not camera.pixel_size_mm:
        log.warning("colmap: camera %s has no pixel size: a virtual %.3f mm pixel is used", camera.id, s)
    return PinholeCamera(int(w), int(h), camera.focal_mm / s, camera.focal_mm / s, cx, cy), s


def write(project: Project, report=None, out=None) -> list[Path]:
    """Write ``cameras.txt``, ``images.txt`` and ``points3D.txt`` into the folder ``out``."""
    from ..refinement import refine_photo

    if out is None:
        raise FormatError("COLMAP export needs an output folder")
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise FormatError(f"{folder}: a COLMAP model is a folder, and this is a file")
    folder.mkdir(parents=True, exist_ok=True)
    eos = photo_orientations(project, report)
    xyz = ground_coordinates(project, report)
    photos = [p for p in project.photos if p.id in eos]
    if not photos:
        raise FormatError("the project has no orientation to export (solve it, or set approximate orientations)")
    missing = [p.id for p in project.photos if p.id not in eos]
    if missing:
        log.warning("colmap: photos without orientation left out: %s", ", ".join(missing))

    refined = {p.id: refine_photo(project, p) for p in photos}
    cam_ids: dict[str, int] = {}
    cams: dict[int, PinholeCamera] = {}
    pixel: dict[str, float] = {}
    for p in photos:
        if p.camera_id in cam_ids:
            continue
        pts = np.vstack([refined[q.id].xy_mm for q in photos if q.camera_id == p.camera_id] or [np.zeros((0, 2))])
        k = len(cam_ids) + 1
        cams[k], pixel[p.camera_id] = pinhole(project.cameras[p.camera_id], pts)
        cam_ids[p.camera_id] = k

    point_ids = {pid: k for k, pid in enumerate(sorted(xyz), 1)}
    tracks: dict[int, list[tuple[int, int]]] = {k: [] for k in point_ids.values()}
    errors: dict[int, list[float]] = {k: [] for k in point_ids.values()}
    img_lines = ["# Image list with two lines of data per image:",
                 "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                 "#   POINTS2D[] as (X, Y, POINT3D_ID)",
                 f"# Number of images: {len(photos)}"]
    for image_id, p in enumerate(photos, 1):
        eo = eos[p.id]
        R = FLIP @ rotation_matrix(np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg]))
        C = np.array([eo.X0, eo.Y0, eo.Z0])
        t = -R @ C
        q = rotation_to_quaternion(R)
        cam = cams[cam_ids[p.camera_id]]
        s = pixel[p.camera_id]
        name = photo_name(p)
        if any(c.isspace() for c in name):
            raise FormatError(f"image name {name!r} cannot be written to a COLMAP model (it has a space)")
        img_lines.append(" ".join([str(image_id)] + [repr(float(v)) for v in q] + [repr(float(v)) for v in t]
                                  + [str(cam_ids[p.camera_id]), name]))
        obs = []
        for m, (x, y) in zip(refined[p.id].measurements, refined[p.id].xy_mm):
            if not m.active:
                continue
            u = x / s + cam.cx
            v = -y / s + cam.cy
            pid3 = point_ids.get(m.point_id, -1)
            if pid3 > 0:
                tracks[pid3].append((image_id, len(obs)))
                X_cam = R @ xyz[m.point_id] + t
                uv = cam.project(X_cam)[0]
                errors[pid3].append(float(np.hypot(uv[0] - u, uv[1] - v)))
            obs.append(f"{float(u)!r} {float(v)!r} {pid3}")
        img_lines.append(" ".join(obs))

    cam_lines = ["# Camera list with one line of data per camera:",
                 "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]", f"# Number of cameras: {len(cams)}"]
    for k, c in cams.items():
        cam_lines.append(f"{k} PINHOLE {c.width} {c.height} {c.fx!r} {c.fy!r} {c.cx!r} {c.cy!r}")

    pt_lines = ["# 3D point list with one line of data per point:",
                "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    n_written = 0
    for pid, k in point_ids.items():
        if not tracks[k]:
            continue  # a point seen on no exported photo
        err = float(np.mean(errors[k])) if errors[k] else 0.0
        X, Y, Z = xyz[pid]
        track = " ".join(f"{i} {j}" for i, j in tracks[k])
        pt_lines.append(f"{k} {float(X)!r} {float(Y)!r} {float(Z)!r} 128 128 128 {err!r} {track}")
        n_written += 1
    pt_lines.insert(2, f"# Number of points: {n_written}")

    written = []
    files = AtomicBatch()  # the three files together: a failure leaves the old model or none
    for name, lines in (("cameras.txt", cam_lines), ("images.txt", img_lines), ("points3D.txt", pt_lines)):
        path = folder / name
        files.add(path, "\n".join(lines) + "\n")
        written.append(path)
    files.commit()
    return written


def read_model(folder) -> ColmapModel:
    """Read a COLMAP text model of PINHOLE cameras (FormatError naming file:line)."""
    folder = Path(folder)
    model = ColmapModel()
    problems: list[str] = []
    for lineno, text in _data_lines(folder / "cameras.txt"):
        f = text.split()
        where = f"{folder / 'cameras.txt'}:{lineno}"
        if len(f) != 8 or f[1] != "PINHOLE":
            problems.append(f"{where}: expected 'ID PINHOLE W H fx fy cx cy'")
            continue
        try:
            model.cameras[int(f[0])] = PinholeCamera(int(f[2]), int(f[3]), *map(float, f[4:8]))
        except ValueError:
            problems.append(f"{where}: not numbers")
    lines = _data_lines(folder / "images.txt", keep_empty=True)
    for i in range(0, len(lines) - 1, 2):
        (l1, a), (l2, b) = lines[i], lines[i + 1]
        f = a.split()
        where = f"{folder / 'images.txt'}:{l1}"
        if len(f) != 10:
            problems.append(f"{where}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'")
            continue
        try:
            obs = b.split()
            if len(obs) % 3:
                raise ValueError
            arr = np.array(obs, float).reshape(-1, 3)
            model.images[int(f[0])] = ColmapImage(f[9], int(f[8]), np.array(f[1:5], float), np.array(f[5:8], float),
                                                  arr[:, :2], arr[:, 2].astype(int))
        except ValueError:
            problems.append(f"{where}: bad numbers in the image or its points (line {l2})")
    if len(lines) % 2:
        problems.append(f"{folder / 'images.txt'}:{lines[-1][0]}: truncated: an image without its points line")
    for lineno, text in _data_lines(folder / "points3D.txt"):
        f = text.split()
        where = f"{folder / 'points3D.txt'}:{lineno}"
        try:
            if len(f) < 8 or (len(f) - 8) % 2:
                raise ValueError
            track = [(int(f[j]), int(f[j + 1])) for j in range(8, len(f), 2)]
            model.points[int(f[0])] = (np.array(f[1:4], float), float(f[7]), track)
        except ValueError:
            problems.append(f"{where}: expected 'ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...'")
    if problems:
        raise FormatError(problems)
    return model


def _data_lines(path: Path, keep_empty: bool = False) -> list[tuple[int, str]]:
    out = []
    for lineno, text in read_lines(path):
        if text.startswith("#"):
            continue
        if not text.strip() and not keep_empty:
            continue
        out.append((lineno, text))
    if keep_empty:  # drop a trailing empty line only
        while out and not out[-1][1].strip() and len(out) % 2:
            out.pop()
    return out
