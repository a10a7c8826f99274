"""Import of the common CSV exchange: observations, control, camera, strip order.

* ``OBS.csv``: ``photo,point,x_mm,y_mm[,sigma_um]``; photo coordinates in mm with
  the principal point at the origin, x right, y up.
* ``CONTROL.csv``: ``point,X,Y,Z,sX,sY,sZ[,role]`` in metres. A sigma >= 1000 m on
  X and Y makes height-only (vertical) control; a sigma of 0 holds a coordinate
  fixed. ``role`` is one of control, horizontal, vertical, check, tie.
* ``CAMERA.json``: ``{"focal_mm": .., "principal_point_mm": [x, y]}``, optional
  ``pixel_size_mm``, ``fiducials_mm`` ({id: [x, y]}), ``distortion`` ({k1..p2,
  radial_table}), ``format_mm``, ``id``.
* ``ORDER.txt``: photo ids one a line in flight order; a blank line starts the next
  strip.

Every bad row is reported as ``file:line:column: message``; nothing is returned
(so nothing is written) unless all files are clean.
"""
from __future__ import annotations

import csv
import math
from functools import partial
from itertools import compress, count, repeat
from operator import ne
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..model import POINT_ROLES, Camera, GroundPoint, Measurement, Photo, Project, Settings
from . import FormatError
from .lines import csv_rows, floats, load_json, number, pieces, read_text, set_measurement_kinds, shorten, table

HEIGHT_ONLY_SIGMA_M = 1000.0


def _read_text(path: Path, problems: list[str]) -> Optional[str]:
    """The file's text, or None with the reason it cannot be read added to ``problems``."""
    try:
        return read_text(path)
    except FormatError as exc:
        problems.extend(exc.problems)
    return None


def _rows(path: Path, text: str, required: list[str], optional: list[str], problems: list[str]):
    """Yield (line number, {column: (value, column number)}) of a CSV file with a header."""
    reader = csv_rows(text)
    header = None
    known = set(required + optional)
    while True:
        try:
            row = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:
            problems.append(f"{path}:{reader.line_num}: not CSV ({shorten(exc, 60)})")
            return
        line = reader.line_num
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [c.strip() for c in row]
            missing = [c for c in required if c not in header]
            if missing:
                problems.append(f"{path}:{line}: header lacks column(s) {', '.join(missing)} "
                                f"(expected {','.join(required + optional)})")
                return
            unknown = [c for c in header if c not in known]
            if unknown:
                problems.append(f"{path}:{line}: unknown column(s) {', '.join(shorten(c) for c in unknown[:5])}")
                return
            if len(set(header)) != len(header):
                problems.append(f"{path}:{line}: a column is named twice")
                return
            continue
        if len(row) != len(header):
            problems.append(f"{path}:{line}: {len(row)} fields, the header has {len(header)}")
            continue
        yield line, {h: (row[i].strip(), i + 1) for i, h in enumerate(header)}
    if header is None:
        problems.append(f"{path}: empty file (no header)")


def _number(path, line, rec, col, problems, allow_empty=False) -> Optional[float]:
    text, colno = rec.get(col, ("", 0))
    if text == "" and allow_empty:
        return None
    return number(text, f"{path}:{line}:{colno}", col, problems)


def read_camera(path: Path, problems: list[str]) -> Optional[Camera]:
    text = _read_text(path, problems)
    if text is None:
        return None
    try:
        d = load_json(path, text)
    except FormatError as exc:
        problems.extend(exc.problems)
        return None
    if not isinstance(d, dict):
        problems.append(f"{path}: the top level is not a JSON object")
        return None
    # Reuse the project-file validator: a camera here has the same fields.
    from ..project_file import _Validator

    v = _Validator()
    d = dict(d)
    d.setdefault("id", "camera")
    cam = v.camera(d, "camera")
    known = {"id", "name", "focal_mm", "principal_point_mm", "format_mm", "pixel_size_mm", "image_size_px",
             "fiducials_mm", "distortion"}
    for k in d:
        if k not in known:
            v.bad(f"camera.{shorten(k)}", "unknown field")
    problems.extend(f"{path}: {p}" for p in v.problems)
    return cam if not v.problems else None


OBSERVATION_COLUMNS = (["photo", "point", "x_mm", "y_mm"], ["sigma_um"])


def read_observations(path: Path, problems: list[str], principal_point_mm=(0.0, 0.0)) \
        -> tuple[list[str], list[Measurement], Sequence[int]]:
    """The photo, the measurement and the line of each observation (three sequences; in the file's order,
    or grouped by photo in the order of their first observations), the measurement in the fiducial
    frame: the file's principal-point-origin coordinates plus ``principal_point_mm``."""
    text = _read_text(path, problems)
    if text is None:
        return [], [], []
    ppx, ppy = principal_point_mm
    fast = _observations_fast(text, ppx, ppy)
    if fast is not None:
        return fast
    out = []
    seen: dict[tuple[str, str], int] = {}
    for line, rec in _rows(path, text, *OBSERVATION_COLUMNS, problems):
        photo, point = rec["photo"][0], rec["point"][0]
        if not photo:
            problems.append(f"{path}:{line}:{rec['photo'][1]}: empty photo id")
        if not point:
            problems.append(f"{path}:{line}:{rec['point'][1]}: empty point id")
        x = _number(path, line, rec, "x_mm", problems)
        y = _number(path, line, rec, "y_mm", problems)
        sigma = _number(path, line, rec, "sigma_um", problems, allow_empty=True) if "sigma_um" in rec else None
        if sigma is not None and sigma <= 0:
            problems.append(f"{path}:{line}:{rec['sigma_um'][1]}: sigma_um must be positive")
            sigma = None
        if (photo, point) in seen and photo and point:
            problems.append(f"{path}:{line}: point {shorten(point)} on photo {shorten(photo)} already given on line "
                            f"{seen[(photo, point)]}")
            continue
        seen[(photo, point)] = line
        if x is None or y is None or not photo or not point:
            continue
        out.append((photo, Measurement(point_id=point, x=x + ppx, y=y + ppy, unit="mm", sigma_um=sigma), line))
    return tuple(map(list, zip(*out))) if out else ([], [], [])


def _observations_fast(text: str, ppx: float, ppy: float) -> Optional[tuple[list[str], list[Measurement], np.ndarray]]:
    """``read_observations``'s observations, read column by column a piece of the file at a time, for a
    clean file whose first line is the header; None otherwise (the line-by-line reader names every
    problem). Each piece's are grouped by photo (in the order of the photos' first observations in
    the file; a photo's own in the file's order), and a point's id is one string however many photos
    see it: a photo's measurements are made together and lie together in memory, so that what is
    then done photo by photo (the import's check) does not wait on memory spread over gigabytes."""
    head, _, body = text.partition("\n")
    header = [c.strip() for c in head.split(",")]
    required, optional = OBSERVATION_COLUMNS
    if '"' in head or "#" in head or not set(required) <= set(header) <= set(required + optional) \
            or len(set(header)) != len(header):
        return None
    photos: list[str] = []
    marks: list[Measurement] = []
    lines: list[np.ndarray] = []
    first: dict[str, int] = {}  # photo -> the row of its first observation, the key that groups a piece's rows
    one: dict[str, str] = {}  # one string an id (of a photo, of a point)
    for piece, first_line in pieces(body, 2):
        t = table(piece, ",", first_line)
        if t is None or (t.count != len(header)).any():
            return None
        col = {h: t.column(j, strip=True) for j, h in enumerate(header)}
        photo, point = col["photo"], col["point"]
        if not all(photo) or not all(point) or "#" in piece and any(p.startswith("#") for p in photo):
            return None  # (a point twice on a photo is left to the import's check, which then reads line by line)
        x, y = floats(col["x_mm"]), floats(col["y_mm"])
        if x is None or y is None:
            return None
        sigma = [None] * len(x)
        if "sigma_um" in col and any(col["sigma_um"]):
            given = [k for k, v in enumerate(col["sigma_um"]) if v]
            values = floats([col["sigma_um"][k] for k in given])
            if values is None or (values <= 0).any():
                return None
            for k, v in zip(given, values.tolist()):
                sigma[k] = v
        photo, point = list(map(one.setdefault, photo, photo)), list(map(one.setdefault, point, point))
        key = np.fromiter(map(first.setdefault, photo, count(len(photos))), np.intp, len(photo))
        order = np.argsort(key, kind="stable")
        lines.append(t.lineno[order])
        x, y, order = (x[order] + ppx).tolist(), (y[order] + ppy).tolist(), order.tolist()
        photos += map(photo.__getitem__, order)
        marks += map(Measurement, map(point.__getitem__, order), x, y, repeat("mm"), map(sigma.__getitem__, order))
    return (photos, marks, np.concatenate(lines)) if marks else None


def read_control(path: Path, problems: list[str]) -> list[GroundPoint]:
    text = _read_text(path, problems)
    if text is None:
        return []
    out = []
    seen: dict[str, int] = {}
    for line, rec in _rows(path, text, ["point", "X", "Y", "Z", "sX", "sY", "sZ"], ["role", "name"], problems):
        pid = rec["point"][0]
        if not pid:
            problems.append(f"{path}:{line}:{rec['point'][1]}: empty point id")
            continue
        if pid in seen:
            problems.append(f"{path}:{line}: point {shorten(pid)} already given on line {seen[pid]}")
            continue
        seen[pid] = line
        xyz = [_number(path, line, rec, c, problems) for c in ("X", "Y", "Z")]
        sig = [_number(path, line, rec, c, problems) for c in ("sX", "sY", "sZ")]
        for c, s in zip(("sX", "sY", "sZ"), sig):
            if s is not None and s < 0:
                problems.append(f"{path}:{line}:{rec[c][1]}: {c} must not be negative")
        role = rec.get("role", ("", 0))[0]
        if role and role not in POINT_ROLES:
            problems.append(f"{path}:{line}:{rec['role'][1]}: role {shorten(role)!r} is not one of {', '.join(POINT_ROLES)}")
            continue
        if None in xyz or None in sig:
            continue
        if not role:
            role = "vertical" if sig[0] >= HEIGHT_ONLY_SIGMA_M and sig[1] >= HEIGHT_ONLY_SIGMA_M else "control"
        sigma = list(sig)
        if role == "vertical":
            sigma[0] = sigma[1] = None
        elif role == "horizontal":
            sigma[2] = None
        elif role in ("check", "tie"):
            sigma = [None, None, None] if role == "tie" else sigma
        out.append(GroundPoint(id=pid, X=xyz[0], Y=xyz[1], Z=xyz[2], sigma_m=tuple(sigma), role=role,
                               name=rec.get("name", ("", 0))[0]))
    return out


def read_strip_order(path: Path, problems: list[str]) -> list[list[str]]:
    text = _read_text(path, problems)
    if text is None:
        return []
    strips: list[list[str]] = [[]]
    seen: dict[str, int] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        s = raw.strip()
        if s.startswith("#"):
            continue
        if not s:
            if strips[-1]:
                strips.append([])
            continue
        if s in seen:
            problems.append(f"{path}:{lineno}: photo {shorten(s)} already listed on line {seen[s]}")
            continue
        seen[s] = lineno
        strips[-1].append(s)
    return [s for s in strips if s]


def import_csv(observations, control, camera, strip_order=None, image_sigma_um: Optional[float] = None,
               name: Optional[str] = None) -> Project:
    """Build a project from the CSV exchange files; raise FormatError listing every problem.
    The project is validated as ``load_project`` validates a file (one validator for both)."""
    from .guard import checked_import, reader_errors

    with reader_errors(observations):
        read = partial(_import_csv, observations, control, camera, strip_order, image_sigma_um, name)
        return checked_import(read(), observations, reread=read)


def _import_csv(observations, control, camera, strip_order, image_sigma_um, name) -> Project:
    problems: list[str] = []
    obs_path, ctl_path, cam_path = Path(observations), Path(control), Path(camera)
    cam = read_camera(cam_path, problems)
    obs = read_observations(obs_path, problems, cam.principal_point_mm if cam is not None else (0.0, 0.0))
    ground = read_control(ctl_path, problems)
    order = read_strip_order(Path(strip_order), problems) if strip_order else None
    if image_sigma_um is not None and not (image_sigma_um > 0 and math.isfinite(image_sigma_um)):
        problems.append(f"--image-sigma-um: {image_sigma_um} must be a positive number")
    if problems:
        raise FormatError(problems)

    obs_photos, obs_marks, obs_lines = obs
    photo_ids = list(dict.fromkeys(obs_photos))  # first-seen order, linear
    if order is not None:
        listed = {p for s in order for p in s}
        for pid, line in zip(obs_photos, obs_lines):
            if pid not in listed:
                problems.append(f"{obs_path}:{line}: photo {shorten(pid)} is not in {strip_order}")
                listed.add(pid)  # report once
        observed = set(photo_ids)
        for p in [p for s in order for p in s]:
            if p not in observed:
                problems.append(f"{strip_order}: photo {shorten(p)} has no observations in {obs_path}")
        strips = order
    else:
        strips = [photo_ids]
    if not obs_marks:
        problems.append(f"{obs_path}: no observations")
    if problems:
        raise FormatError(problems)

    project = Project(name=name or obs_path.stem)
    project.settings = Settings()
    if image_sigma_um is not None:
        project.settings.image_sigma_um = float(image_sigma_um)
    cam.id = cam.id or "camera"
    project.cameras[cam.id] = cam
    by_photo: dict[str, Photo] = {}
    for s, ids in enumerate(strips):
        for k, pid in enumerate(ids):
            ph = Photo(id=pid, camera_id=cam.id, strip=s, position=k)
            by_photo[pid] = ph
            project.photos.append(ph)
    add_to = {pid: ph.measurements.extend for pid, ph in by_photo.items()}
    cuts = [0, *compress(range(1, len(obs_photos)), map(ne, obs_photos[1:], obs_photos)), len(obs_photos)]
    for a, b in zip(cuts, cuts[1:]):  # each run of one photo's marks to it (the fast path gives them in runs)
        add_to[obs_photos[a]](obs_marks[a:b])
    for g in ground:
        project.points[g.id] = g
    set_measurement_kinds(project)
    project.sort_photos()
    return project
