"""PhotoModeler "2D points" export: the marks of a PhotoModeler project.

Layout (as in DBAT's Strasbourg data): a few preamble lines, then a CSV header
``Object Point ID,Photo #,X (pixels),Y (pixels),Residual X,...`` and one row per
mark. Pixel coordinates have their origin at the top-left corner of the image,
Y down. Photos are numbered from 1; a ``photo_names`` list maps them to ids.
"""
from __future__ import annotations

import csv
import math
from itertools import repeat
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..atomic import write_atomic
from ..model import Measurement
from . import FormatError
from .lines import OTHER_LINE_BREAKS, csv_rows, data_lines, floats, iter_lines, number, pieces, quoted, read_text, \
    shorten, table

HEADER_START = "Object Point ID"


def read_marks(path, photo_names: Optional[Sequence[str]] = None) -> dict[str, list[Measurement]]:
    """Marks per photo id: {photo id: [Measurement in px]}; FormatError on a bad line."""
    path = Path(path)
    text = read_text(path)
    fast = _marks_fast(text, photo_names)
    if fast is not None:
        return fast
    lines = text.splitlines()
    start = next((i for i, l in enumerate(lines) if l.startswith(HEADER_START)), None)
    if start is None:
        raise FormatError(f"{path}: no header line starting with {HEADER_START!r}")
    header = [h.strip() for h in next(csv_rows(lines[start]), [])]
    try:
        ci, cp, cx, cy = (header.index(h) for h in ("Object Point ID", "Photo #", "X (pixels)", "Y (pixels)"))
    except ValueError as exc:
        raise FormatError(f"{path}:{start + 1}: header lacks a column ({shorten(exc)})") from None
    body = "\n".join(lines[start + 1:])
    problems: list[str] = []
    out: dict[str, list[Measurement]] = {}
    seen: set[tuple[str, str]] = set()
    rows = csv_rows(body)
    lineno = start + 1
    while True:
        try:
            row = next(rows)
        except StopIteration:
            break
        except csv.Error as exc:
            raise FormatError(f"{path}:{start + 1 + rows.line_num}: not CSV ({shorten(exc, 60)})") from None
        lineno = start + 1 + rows.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) <= max(ci, cp, cx, cy):
            problems.append(f"{path}:{lineno}: {len(row)} fields, expected at least {max(ci, cp, cx, cy) + 1}")
            continue
        pid = row[ci].strip()
        try:
            num = int(row[cp]) if len(row[cp]) < 20 else int("x")
        except ValueError:
            problems.append(f"{path}:{lineno}:{cp + 1}: photo number {quoted(row[cp].strip())} is not an integer")
            continue
        vals = []
        for col in (cx, cy):
            try:
                v = float(row[col])
                if not math.isfinite(v):
                    raise ValueError
                vals.append(v)
            except ValueError:
                problems.append(f"{path}:{lineno}:{col + 1}: {shorten(header[col])} {quoted(row[col].strip())} "
                                "is not a number")
        if len(vals) != 2 or not pid:
            if not pid:
                problems.append(f"{path}:{lineno}:{ci + 1}: empty point id")
            continue
        if photo_names is not None:
            if not 1 <= num <= len(photo_names):
                problems.append(f"{path}:{lineno}:{cp + 1}: photo number {num} outside 1..{len(photo_names)}")
                continue
            photo = photo_names[num - 1]
        else:
            photo = str(num)
        if (photo, pid) in seen:
            problems.append(f"{path}:{lineno}: point {shorten(pid)} marked twice on photo {shorten(photo)}")
            continue
        seen.add((photo, pid))
        out.setdefault(photo, []).append(Measurement(point_id=pid, x=vals[0], y=vals[1], unit="px"))
    if problems:
        raise FormatError(problems)
    return out


def _header(text: str) -> Optional[tuple[int, list[str], str]]:
    """(line number, fields, the text after it) of the marks' header line found without splitting the
    whole file (the line-by-line reader's lines are those of ``splitlines``: None for a text with
    other line breaks than "\n", or without the header)."""
    if any(c in text for c in OTHER_LINE_BREAKS if c != "\r") or "\r" in text and "\r" in text.replace("\r\n", ""):
        return None
    pos, lineno = 0, 1
    while pos < len(text):
        end = text.find("\n", pos)
        end = len(text) if end < 0 else end
        line = text[pos:end].removesuffix("\r")
        if line.startswith(HEADER_START):
            return lineno, [h.strip() for h in next(csv_rows(line), [])], text[end + 1:]
        pos, lineno = end + 1, lineno + 1
    return None


def _marks_fast(text: str, photo_names) -> Optional[dict[str, list[Measurement]]]:
    """``read_marks``'s result column by column, a piece of the file at a time (``pieces``), when every
    row is clean, else None."""
    found = _header(text)
    if found is None:
        return None
    lineno, header, body = found
    try:
        columns = ci, cp, cx, cy = [header.index(h) for h in ("Object Point ID", "Photo #", "X (pixels)", "Y (pixels)")]
    except ValueError:
        return None
    nums, ids, xs, ys = [], [], [], []
    point_ids: dict[str, str] = {}  # one string an id
    for piece, first_line in pieces(body, lineno + 1):
        t = table(piece, ",", first_line)
        if t is None or len(t.count) and t.count.min() <= max(columns):
            return None
        if not len(t.count):
            continue
        numbers = t.column(cp)
        if max(map(len, numbers)) >= 20:
            return None
        try:
            nums.append(np.fromiter(map(int, numbers), np.int64, len(numbers)))
        except ValueError:
            return None
        x, y, point = floats(t.column(cx)), floats(t.column(cy)), t.column(ci, strip=True)
        if x is None or y is None or not all(point):
            return None
        xs.append(x)
        ys.append(y)
        ids += map(point_ids.setdefault, point, point)
    if not ids:
        return None
    nums, xs, ys = np.concatenate(nums), np.concatenate(xs), np.concatenate(ys)
    if photo_names is not None:
        names = list(photo_names)
        if len(set(names)) != len(names) or nums.min() < 1 or nums.max() > len(names):
            return None
    else:
        names = None
    order = np.argsort(nums, kind="stable")
    ordered = nums[order]
    first_rows = order[np.r_[0, np.flatnonzero(np.diff(ordered)) + 1]]  # each photo's first mark
    ids = list(map(ids.__getitem__, order.tolist()))
    bounds = np.r_[0, np.cumsum(np.bincount(ordered - nums.min()))].tolist()
    if any(len(set(ids[a:b])) != b - a for a, b in zip(bounds, bounds[1:])):
        return None  # a point marked twice on a photo: the line-by-line reader names it
    marks = list(map(Measurement, ids, xs[order].tolist(), ys[order].tolist(), repeat("px")))
    out: dict[str, list[Measurement]] = {}
    for n in nums[np.sort(first_rows)].tolist():
        k = n - int(nums.min())
        out[names[n - 1] if names is not None else str(n)] = marks[bounds[k]:bounds[k + 1]]
    return out


def dbat_control_points(path, sigma_m=None) -> dict:
    """DBAT's control list as control points {id: GroundPoint}, with their names; the file's sigmas, else
    ``sigma_m`` (m), else fixed (sigma 0)."""
    from ..model import GroundPoint

    default = tuple(float(v) for v in sigma_m) if sigma_m is not None else (0.0, 0.0, 0.0)
    return {pid: GroundPoint(id=pid, name=name, X=X, Y=Y, Z=Z, sigma_m=sig if sig is not None else default,
                             role="control")
            for pid, name, X, Y, Z, sig in read_dbat_control(path)}


def read_dbat_control(path) -> list[tuple[str, str, float, float, float, Optional[tuple[float, float, float]]]]:
    """DBAT control file: ``id, name, X, Y, Z[, sX, sY, sZ]`` with ``#`` comments."""
    path = Path(path)
    problems = []
    out = []
    seen: dict[str, int] = {}
    for lineno, s in data_lines(path):
        parts = [p.strip() for p in s.split(",")]
        if len(parts) not in (5, 8):
            problems.append(f"{path}:{lineno}: {len(parts)} fields, expected 5 or 8 (id, name, X, Y, Z[, sX, sY, sZ])")
            continue
        n = len(problems)
        nums = [number(t, f"{path}:{lineno}:{i + 3}", a, problems)
                for i, (t, a) in enumerate(zip(parts[2:], ("X", "Y", "Z", "sX", "sY", "sZ")))]
        if not parts[0]:
            problems.append(f"{path}:{lineno}:1: empty point id")
        elif parts[0] in seen:
            problems.append(f"{path}:{lineno}:1: point {shorten(parts[0])} already given on line {seen[parts[0]]}")
        seen.setdefault(parts[0], lineno)
        for i, v in enumerate(nums[3:]):
            if v is not None and v < 0:
                problems.append(f"{path}:{lineno}:{i + 6}: {('sX', 'sY', 'sZ')[i]} must not be negative")
        if len(problems) > n:
            continue
        out.append((parts[0], parts[1], nums[0], nums[1], nums[2], tuple(nums[3:6]) if len(nums) == 6 else None))
    if problems:
        raise FormatError(problems)
    return out


# ---------------------------------------------------------------------------- write
PHOTOS_PREAMBLE = "Photos:"  # our preamble line naming PhotoModeler's photo numbers: "Photos: 1=8811, 2=8936"


def write_marks(project, path, photo_names: Optional[Sequence[str]] = None) -> Path:
    """Write the project's point marks as a PhotoModeler 2D points export (pixels, 6 decimals).

    Photos are numbered 1.. in ``photo_names`` order (default: the project's photo
    order); a ``Photos: 1=id, ...`` preamble line records the numbering for the
    reader. Marks in fiducial-frame mm are converted by the pixel size when the
    camera has one and no fiducials; other mm marks, fiducials and inactive marks
    are not written.
    """
    from .lines import measurement_pixels

    path = Path(path)
    names = list(photo_names) if photo_names is not None else project.photo_ids()
    if any("," in n or "=" in n for n in names):
        raise FormatError("photo ids with ',' or '=' cannot be numbered in a PhotoModeler export")
    lines = ["Project Units: meters", PHOTOS_PREAMBLE + " " + ", ".join(f"{k}={n}" for k, n in enumerate(names, 1)), "",
             "Object Point ID,Photo #,X (pixels),Y (pixels)"]
    skipped = 0
    for k, name in enumerate(names, 1):
        photo = project.photo(name)
        for m in photo.points():
            if not m.active:
                continue
            px = measurement_pixels(project, photo, m)
            if px is None:
                skipped += 1
                continue
            if "," in m.point_id or '"' in m.point_id:
                raise FormatError(f"point id {m.point_id!r} cannot be written to a PhotoModeler export")
            lines.append(f"{m.point_id},{k},{px[0]:.6f},{px[1]:.6f}")
    if skipped:
        import logging

        logging.getLogger(__name__).warning("photomodeler: %d mark(s) in mm could not be put in pixels", skipped)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, "\n".join(lines) + "\n")
    return path


def write(project, report=None, out=None) -> list[Path]:
    """Exporter entry (``core.formats.registry``): the marks of every photo to ``out``."""
    if out is None:
        raise FormatError("PhotoModeler export needs an output file")
    return [write_marks(project, out)]


def preamble_photo_names(path) -> Optional[list[str]]:
    """The photo numbering of a ``Photos: 1=id, ...`` preamble line, if the file has one."""
    path = Path(path)
    try:
        text = read_text(path)
    except FormatError:
        return None  # read_marks says why
    for lineno, line in iter_lines(text):
        if line.startswith(HEADER_START):
            return None
        if line.startswith(PHOTOS_PREAMBLE):
            pairs = [p.strip() for p in line[len(PHOTOS_PREAMBLE):].split(",") if p.strip()]
            out: dict[int, str] = {}
            for p in pairs:
                num, _, name = p.partition("=")
                if not num.strip().isdigit() or not name.strip():
                    raise FormatError(f"{path}:{lineno}: {PHOTOS_PREAMBLE} entry {quoted(p)} is not 'number=photo'")
                if len(num.strip()) > 9:
                    raise FormatError(f"{path}:{lineno}: {PHOTOS_PREAMBLE} number {quoted(num.strip())} is too large")
                out[int(num)] = name.strip()
            if sorted(out) != list(range(1, len(out) + 1)):
                raise FormatError(f"{path}:{lineno}: {PHOTOS_PREAMBLE} numbers are not 1..{len(out)}")
            return [out[k] for k in sorted(out)]
    return None


def read(source, into=None, photo_names: Optional[Sequence[str]] = None, camera=None, control=None):
    """Importer entry: a project of the file's pixel marks (or ``into`` with them merged, a new project).

    Photo numbering: ``photo_names``, else the file's ``Photos:`` preamble, else
    ``into``'s photo order, else the numbers themselves. A new project needs a
    ``camera`` JSON file; ``control`` is an optional DBAT control file.
    """
    from ..model import Photo, Project
    from .lines import set_measurement_kinds

    names = list(photo_names) if photo_names else (preamble_photo_names(source)
                                                  or (into.photo_ids() if into is not None else None))
    marks = read_marks(source, names)
    piece = Project(name=Path(source).stem)
    cam = None
    if camera is not None:
        from .csv_import import read_camera

        problems: list[str] = []
        cam = read_camera(Path(camera), problems)
        if problems:
            raise FormatError(problems)
        piece.cameras[cam.id] = cam
    order = names or sorted(marks, key=lambda n: (len(n), n))
    into_ids = {p.id for p in into.photos} if into is not None else set()
    for k, pid in enumerate(order):
        if pid in into_ids:
            piece.photos.append(Photo(id=pid, camera_id="", measurements=marks.get(pid, [])))
        elif cam is None:
            raise FormatError(f"{source}: photo {pid} is new: a new project needs a camera (option camera=CAMERA.json)")
        else:
            piece.photos.append(Photo(id=pid, camera_id=cam.id, position=k, measurements=marks.get(pid, [])))
    if control is not None:
        piece.points.update(dbat_control_points(control))
    set_measurement_kinds(piece, into)
    if into is None:
        return piece
    from ..merge import merge_projects

    return merge_projects(into, piece)
