"""Control points with a coordinate reference system, in the two flavours other tools read.

``odm`` -- OpenDroneMap's ``gcp_list.txt``: the first line is the CRS (``EPSG:32632``,
  a proj string ``+proj=utm ...`` or ODM's ``WGS84 UTM 32N``); then one image mark a
  line, tab or space separated: ``geo_x geo_y geo_z im_x im_y image_name [gcp_name]
  [extra ...]``, pixel coordinates with the origin at the image's top-left corner
  (as the project's ``px``). Rows with the same ``gcp_name`` are one point (their
  coordinates must agree to 1 mm); unnamed points are named ``gcp1, gcp2, ...`` by
  their coordinates. The writer puts ``check`` in the first extra column of check
  points (ODM ignores extra columns; the reader makes them check points). The
  format has no sigmas: imported control is fixed (sigma 0) unless ``sigma_m``.
``metashape`` -- Metashape's reference CSV: ``label, x, y, z[, sx, sy, sz[, enabled]]``
  (comma or tab separated, ``#`` comments). The CRS is read from a ``# CRS: EPSG:2056``
  comment (written so) or Metashape's ``#CoordinateSystem: ... (EPSG::2056)``. An
  empty x and y makes vertical control, an empty z horizontal control; enabled 0
  makes a check point.
``dbat`` -- DBAT's / PhotoModeler's control list ``id, name, X, Y, Z[, sX, sY, sZ]`` (``#`` comments; the
  name is kept), ``core.formats.photomodeler.read_dbat_control``; no CRS. ``auto`` reads a file that is
  not a gcp_list and that the Metashape reader refuses as a DBAT list when it is one.

Import adds or replaces ground points in a copy of the project (``project.control_crs``
takes the file's CRS; a different CRS already set is an error); ODM's image marks
are added to the photos they name (id, image file name or its stem).
"""
from __future__ import annotations

import logging
import math
import re
from itertools import count, repeat
from pathlib import Path
from typing import Optional

import numpy as np

from ..atomic import write_atomic
from ..model import CONTROL_ROLES, GroundPoint, Measurement, Photo, Project
from . import FormatError
from .lines import (
    OTHER_LINE_BREAKS,
    PhotoMatcher,
    data_lines,
    data_table,
    floats,
    is_number,
    iter_lines,
    measurement_pixels,
    number,
    photo_name,
    pieces,
    read_text,
    shorten,
)

log = logging.getLogger(__name__)

FLAVOURS = ("odm", "metashape", "dbat")
SAME_POINT_M = 1e-3  # rows of one gcp_name must agree to this


# --------------------------------------------------------------------------- read
def detect_flavour(path) -> str:
    """``odm`` if the first line is a CRS rather than a row of numbers, else ``metashape``."""
    for _, line in iter_lines(read_text(path)):  # the first data line (as data_lines finds it), not all split
        s = line.strip()
        if s and not s.startswith("#"):
            return "odm" if _looks_like_crs(s) else "metashape"
    return "metashape"


def _cell(xyz) -> tuple[int, int, int]:
    return tuple(int(math.floor(v / SAME_POINT_M)) for v in xyz)


def _near(cells: dict, xyz) -> Optional[str]:
    """The first unnamed point within SAME_POINT_M of ``xyz`` on every axis (the 27 cells around it)."""
    cx, cy, cz = _cell(xyz)
    best = None
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                for c, name in cells.get((cx + dx, cy + dy, cz + dz), ()):
                    if max(abs(a - b) for a, b in zip(c, xyz)) <= SAME_POINT_M:
                        k = int(name[3:])
                        if best is None or k < best[0]:
                            best = (k, name)
    return best[1] if best else None


def read_odm(path, sigma_m=None) -> tuple[Optional[str], dict[str, GroundPoint], tuple[list, list, list]]:
    """(CRS, points, (image names, marks in px, lines)) of a gcp_list.txt: the marks as three lists."""
    path = Path(path)
    sig = tuple(sigma_m) if sigma_m is not None else (0.0, 0.0, 0.0)
    problems: list[str] = []
    crs: Optional[str] = None
    points: dict[str, GroundPoint] = {}
    first_line: dict[str, int] = {}
    marks: list[tuple[str, Measurement, int]] = []
    seen_marks: set[tuple[str, str]] = set()
    unnamed: dict[tuple[int, int, int], list] = {}  # unnamed points in cells of SAME_POINT_M: a linear search
    unnamed_count = [0]
    text = read_text(path)
    fast = _odm_fast(text, sig)
    if fast is not None:
        return fast
    for lineno, s in data_lines(path, None, text):
        where = f"{path}:{lineno}"
        if crs is None:
            if not _looks_like_crs(s):
                problems.append(f"{where}: the first line of a gcp_list must be its CRS (EPSG:..., +proj=... or "
                                f"WGS84 UTM ..), not {s[:40]!r}")
                break
            crs = _normal_crs(s)
            continue
        f = s.split("\t") if "\t" in s else s.split()
        f = [t.strip() for t in f if t.strip()]
        if len(f) < 6:
            problems.append(f"{where}: {len(f)} fields, expected at least 6 (geo_x geo_y geo_z im_x im_y image_name)")
            continue
        vals = [number(t, f"{where}:{i + 1}", a, problems)
                for i, (t, a) in enumerate(zip(f[:5], ("geo_x", "geo_y", "geo_z", "im_x", "im_y")))]
        if any(v is None for v in vals):
            continue
        X, Y, Z, col, row = vals
        image = f[5]
        role = "check" if len(f) > 7 and f[7].lower() == "check" else "control"
        if len(f) > 6:
            pid = f[6]
        else:
            pid = _near(unnamed, (X, Y, Z))
            if pid is None:
                pid = f"gcp{unnamed_count[0] + 1}"
                unnamed_count[0] += 1
                unnamed.setdefault(_cell((X, Y, Z)), []).append(((X, Y, Z), pid))
        if pid in points:
            g = points[pid]
            d = max(abs(g.X - X), abs(g.Y - Y), abs(g.Z - Z))
            if d > SAME_POINT_M:
                problems.append(f"{where}: point {pid} at ({X}, {Y}, {Z}) differs by {d:.3f} from line {first_line[pid]}")
                continue
        else:
            points[pid] = GroundPoint(id=pid, X=X, Y=Y, Z=Z, role=role,
                                      sigma_m=sig if role != "check" else (None, None, None))
            first_line[pid] = lineno
        if (image, pid) in seen_marks:
            problems.append(f"{where}: point {pid} marked twice on image {image}")
            continue
        seen_marks.add((image, pid))
        kind = "check" if role == "check" else "control"
        marks.append((image, Measurement(point_id=pid, x=col, y=row, unit="px", kind=kind), lineno))
    if crs is None and not problems:
        problems.append(f"{path}: empty gcp_list (no CRS line)")
    if problems:
        raise FormatError(problems)
    return crs, points, tuple(map(list, zip(*marks))) if marks else ([], [], [])


def _odm_fast(text: str, sig) -> Optional[tuple[str, dict[str, GroundPoint], tuple[list, list, list]]]:
    """``read_odm``'s result column by column for a clean gcp_list (tab-separated on every line, or
    spaces on every line) whose every row names its point; None otherwise (unnamed points, any
    problem: the line-by-line reader)."""
    text = text.replace("\r\n", "\n") if "\r" in text else text
    if any(c in text for c in OTHER_LINE_BREAKS):
        return None  # numbered by splitlines in the line-by-line reader
    crs_line, lineno = None, 0
    for lineno, line in enumerate(text.split("\n", 64)[:64], 1):  # the CRS: the first data line
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            crs_line = stripped
            break
    if crs_line is None or not _looks_like_crs(crs_line):
        return None
    body = text.split("\n", lineno)[-1] if text.count("\n") >= lineno else ""
    sep = "\t" if "\t" in body else None
    images: list[str] = []
    names: list[str] = []
    lines: list[int] = []
    values: list[list[np.ndarray]] = [[], [], [], [], []]  # geo_x geo_y geo_z im_x im_y, a piece at a time
    checks: list[np.ndarray] = []
    one: dict[str, str] = {}  # one string an image name, one a point name
    for piece, first_line in pieces(body, lineno + 1):
        parsed = data_table(piece, sep, first_line)
        if parsed is None:
            return None
        t = parsed[0]
        if (t.count < 7).any():
            return None
        if sep is not None:  # fields stripped, and none empty (the reader drops empty ones)
            if not t.bare:
                t.words = list(map(str.strip, t.words))  # before a column is taken
            if not all(t.words):
                return None
        vals = [floats(t.column(j)) for j in range(5)]
        if any(v is None for v in vals):
            return None
        check = np.zeros(len(t.count), bool)
        extra = np.flatnonzero(t.count > 7)
        if len(extra):
            check[extra] = [w.lower() == "check" for w in t.column(7, extra)]
        for j, v in enumerate(vals):
            values[j].append(v)
        checks.append(check)
        images += map(one.setdefault, t.column(5), t.column(5))
        names += map(one.setdefault, t.column(6), t.column(6))
        lines += t.lineno.tolist()
    if not names or len(set(zip(images, names))) != len(names):
        return None
    vals = [np.concatenate(v) for v in values]
    check = np.concatenate(checks)
    n = len(names)
    first = dict(zip(reversed(names), range(n - 1, -1, -1)))  # a point's first row
    at = np.fromiter(map(first.get, names), np.intp, n)
    X, Y, Z = vals[:3]
    if (np.maximum(np.maximum(abs(X - X[at]), abs(Y - Y[at])), abs(Z - Z[at])) > SAME_POINT_M).any():
        return None
    rows = sorted(first.values())
    X, Y, Z, checks = X.tolist(), Y.tolist(), Z.tolist(), check.tolist()
    points = {names[k]: GroundPoint(names[k], X[k], Y[k], Z[k], (None, None, None) if checks[k] else sig,
                                    "check" if checks[k] else "control") for k in rows}
    # the marks grouped by image (in the order of the images' first rows; an image's own in the file's order):
    # made together, an image's marks lie together in memory for what is done photo by photo after
    seen: dict[str, int] = {}
    order = np.argsort(np.fromiter(map(seen.setdefault, images, count()), np.intp, n), kind="stable")
    kinds = list(map(("control", "check").__getitem__, check[order].tolist()))
    im_x, im_y, order = vals[3][order].tolist(), vals[4][order].tolist(), order.tolist()
    marks = list(map(Measurement, map(names.__getitem__, order), im_x, im_y, repeat("px"), repeat(None),
                     repeat(True), kinds))
    return _normal_crs(crs_line), points, (list(map(images.__getitem__, order)), marks,
                                           list(map(lines.__getitem__, order)))


def _is_header(fields) -> bool:
    """A Metashape header row ('Label, X, Y, Z, ...'): words, not numbers, where x, y and z go. A row with one
    word there is a data row with an error (or DBAT's 'id, name, X, Y, Z' list), not a header to skip."""
    coords = [str(t).strip() for t in list(fields)[1:4]]
    return len(coords) == 3 and all(c and not is_number(c) for c in coords)


def read_metashape(path, sigma_m=None) -> tuple[Optional[str], dict[str, GroundPoint]]:
    """(CRS, points) of a Metashape reference CSV."""
    path = Path(path)
    default = tuple(sigma_m) if sigma_m is not None else (0.0, 0.0, 0.0)
    text = read_text(path)
    fast = _metashape_fast(text, default)
    if fast is not None:
        return fast
    problems: list[str] = []
    comments: list[str] = []
    points: dict[str, GroundPoint] = {}
    first = True
    for lineno, s in data_lines(path, comments, text):
        where = f"{path}:{lineno}"
        f = [t.strip() for t in s.split(",")] if "," in s else [t.strip() for t in re.split(r"\t| +", s)]
        if first:
            first = False
            if _is_header(f):
                continue
        if len(f) not in (4, 7, 8):
            problems.append(f"{where}: {len(f)} fields, expected 4, 7 or 8 (label, x, y, z[, sx, sy, sz[, enabled]])")
            continue
        label = f[0]
        if not label:
            problems.append(f"{where}:1: empty label")
            continue
        xyz = [None if t == "" else number(t, f"{where}:{i + 2}", a, problems) for i, (t, a) in enumerate(zip(f[1:4], "xyz"))]
        sig = [None if (len(f) < 7 or t == "") else number(t, f"{where}:{i + 5}", f"s{a}", problems)
               for i, (t, a) in enumerate(zip(f[4:7] if len(f) >= 7 else ["", "", ""], "xyz"))]
        if any(t != "" and v is None for t, v in zip(f[1:4], xyz)) or \
                (len(f) >= 7 and any(t != "" and v is None for t, v in zip(f[4:7], sig))):
            continue
        if any(v is not None and v < 0 for v in sig):
            problems.append(f"{where}: a negative sigma")
            continue
        enabled = True
        if len(f) == 8:
            e = f[7].lower()
            if e not in ("1", "0", "true", "false", "yes", "no"):
                problems.append(f"{where}:8: enabled {f[7]!r} is not 1 or 0")
                continue
            enabled = e in ("1", "true", "yes")
        X, Y, Z = xyz
        if X is None and Y is None and Z is not None:
            role = "vertical"
        elif X is not None and Y is not None and Z is None:
            role = "horizontal"
        elif None not in xyz:
            role = "control"
        else:
            problems.append(f"{where}: coordinates must be x y z, x y (horizontal) or z (vertical)")
            continue
        if not enabled:
            role, sig = "check", [None, None, None]
        else:
            have = (X is not None, Y is not None, Z is not None)
            sig = [(s if s is not None else d) if h else None for s, d, h in zip(sig, default, have)]
        if label in points:
            problems.append(f"{where}: point {label} listed twice")
            continue
        points[label] = GroundPoint(id=label, X=X, Y=Y, Z=Z, sigma_m=tuple(sig), role=role)
    if problems:
        raise FormatError(problems)
    return _last_comment_crs(comments), points


def _last_comment_crs(comments: list[str]) -> Optional[str]:
    crs: Optional[str] = None
    for c in comments:  # the last comment naming a CRS
        crs = _comment_crs(c) or crs
    return crs


METASHAPE_ROLES = ("control", "vertical", "horizontal", "check")  # the roles of a Metashape row, by code
METASHAPE_ENABLED = {"1": True, "true": True, "yes": True, "0": False, "false": False, "no": False}


def _metashape_fast(text: str, default) -> Optional[tuple[Optional[str], dict[str, GroundPoint]]]:
    """``read_metashape``'s result column by column, a piece of the file at a time (``pieces``), for a
    clean comma-separated file whose rows all have the same number of fields; None otherwise (the
    line-by-line reader names every problem)."""
    if "," not in text:
        return None
    comments: list[str] = []
    labels: list[str] = []
    points: list[GroundPoint] = []
    width = None  # the fields of every row, from the first that is not the header
    for piece, first_line in pieces(text):
        parsed = data_table(piece, ",", first_line)
        if parsed is None:
            return None
        t, found = parsed
        comments += found
        rows = slice(None)
        if width is None and len(t.count):
            if _is_header(t.words[:int(t.count[0])]):
                rows = slice(1, None)
            width = int(t.count[rows][0]) if len(t.count[rows]) else 0
        if len(t.count[rows]):
            got = _metashape_rows(t, rows, width, default)
            if got is None:
                return None
            labels += got[0]
            points += got[1]
    if not labels or len(set(labels)) != len(labels):
        return None
    return _last_comment_crs(comments), dict(zip(labels, points))


def _metashape_rows(t, rows, n: int, default) -> Optional[tuple[list[str], list[GroundPoint]]]:
    """(labels, points) of the ``rows`` of a Metashape table that all have ``n`` fields, or None."""
    if n not in (4, 7, 8) or (t.count[rows] != n).any():
        return None
    col = [t.column(j, rows, strip=True) for j in range(n)]
    labels = col[0]
    if not all(labels):
        return None

    def present(c):  # which fields are not empty
        return np.ones(len(c), bool) if all(c) else np.fromiter(map(bool, c), bool, len(c))

    given = [present(c) for c in col[1:7]] if n >= 7 else \
        [present(c) for c in col[1:4]] + [np.zeros(len(labels), bool)] * 3
    values = []
    for j in range(6):
        v = np.full(len(labels), np.nan)
        if j < n - 1 and given[j].any():
            parsed_column = floats(col[j + 1] if given[j].all() else [x for x, g in zip(col[j + 1], given[j]) if g])
            if parsed_column is None:
                return None
            v[given[j]] = parsed_column
        values.append(v)
    if (np.stack(values[3:]) < 0).any():
        return None
    gx, gy, gz = given[:3]
    vertical, horizontal, full = ~gx & ~gy & gz, gx & gy & ~gz, gx & gy & gz
    if not (vertical | horizontal | full).all():
        return None
    enabled = np.ones(len(labels), bool)
    if n == 8:
        words = [e.lower() for e in col[7]]
        if not set(words) <= set(METASHAPE_ENABLED):
            return None
        enabled = np.array([METASHAPE_ENABLED[e] for e in words])
    role = np.where(~enabled, 3, np.where(vertical, 1, np.where(horizontal, 2, 0)))  # in METASHAPE_ROLES
    # a sigma where the coordinate is given: the file's, else the default; none for check points
    sig = [np.where(g & enabled, np.where(sg, v, d), np.nan) for g, sg, v, d in zip(given[:3], given[3:], values[3:], default)]

    def listed(v):  # NaN (not given) as None
        return v.tolist() if not np.isnan(v).any() else [None if x != x else x for x in v.tolist()]

    X, Y, Z = (listed(np.where(g, v, np.nan)) for g, v in zip(given[:3], values[:3]))
    sigmas = list(zip(*(listed(v) for v in sig)))
    one: dict = {}  # one tuple for the points of the same sigmas (the usual case: all, the file's default)
    sigmas = list(map(one.setdefault, sigmas, sigmas))
    return labels, list(map(GroundPoint, labels, X, Y, Z, sigmas, map(METASHAPE_ROLES.__getitem__, role.tolist())))


def read(source, into: Optional[Project] = None, flavour: str = "auto", sigma_m=None) -> Project:
    """A copy of ``into`` (or a new project of ground points) with the file's control merged."""
    from .photomodeler import dbat_control_points

    detect = flavour == "auto"
    flavour = detect_flavour(source) if detect else flavour
    if flavour not in FLAVOURS:
        raise FormatError(f"control-csv flavour {flavour!r} is not one of auto, {', '.join(FLAVOURS)}")
    piece = Project(name=Path(source).stem)
    images: list = []
    if flavour == "odm":
        crs, points, (images, marks, _) = read_odm(source, sigma_m)
    elif flavour == "dbat":
        crs, points = None, dbat_control_points(source, sigma_m)
    else:
        try:
            crs, points = read_metashape(source, sigma_m)
        except FormatError as metashape_error:
            if not detect:
                raise
            try:  # 'id, name, X, Y, Z[, sX, sY, sZ]': a name where Metashape has x
                crs, points = None, dbat_control_points(source, sigma_m)
            except FormatError:
                raise metashape_error from None
    if sigma_m is None and into is not None:
        for g in points.values():  # the file has no sigma: keep the project's for points it has
            old = into.points.get(g.id)
            if old is not None and g.role == old.role and flavour == "odm":
                g.sigma_m = old.sigma_m
    piece.control_crs = crs
    piece.points = points
    if images:
        if into is None:
            raise FormatError(f"{source}: a gcp_list's image marks need a project with the photos (--into PROJECT)")
        match = PhotoMatcher(into)
        photo_of = {image: match(image) for image in dict.fromkeys(images)}
        unmatched = [image for image, photo in photo_of.items() if photo is None]
        by_photo: dict[str, Photo] = {}  # one a project photo, in the order of their first marks
        for photo in photo_of.values():
            if photo is not None and photo.id not in by_photo:
                by_photo[photo.id] = Photo(id=photo.id, camera_id=photo.camera_id)
        add_to = {image: by_photo[photo.id].measurements.append for image, photo in photo_of.items()
                  if photo is not None}
        for image, m in zip(images, marks):
            if image in add_to:
                add_to[image](m)
        if not by_photo:
            raise FormatError(f"{source}: no image name matches a photo of the project (first: {images[0]})")
        if unmatched:
            log.warning("control-csv: marks on %d image(s) not in the project dropped: %s",
                        len(set(unmatched)), ", ".join(shorten(u) for u in sorted(set(unmatched))[:10]))
        piece.photos = list(by_photo.values())
    if into is None:
        return piece
    from ..merge import merge_projects

    return merge_projects(into, piece)


# -------------------------------------------------------------------------- write
def write(project: Project, report=None, out=None, flavour: Optional[str] = None) -> list[Path]:
    """Write the project's control and check points (given coordinates, not adjusted ones).

    ``flavour`` defaults to ``odm`` for a ``.txt`` and ``metashape`` otherwise.
    Numbers are written to full double precision.
    """
    out = Path(out)
    flavour = flavour or ("odm" if out.suffix.lower() == ".txt" else "metashape")
    if flavour not in FLAVOURS:
        raise FormatError(f"control-csv flavour {flavour!r} is not one of {', '.join(FLAVOURS)}")
    lines = _odm_lines(project) if flavour == "odm" else _metashape_lines(project)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, "\n".join(lines) + "\n")
    return [out]


def _odm_lines(project: Project) -> list[str]:
    if not project.control_crs:
        raise FormatError("an OpenDroneMap gcp_list needs a CRS: the project's control is in a local system "
                          "(set its control CRS, or export the metashape flavour)")
    lines = [project.control_crs]
    skipped = 0
    for photo in project.photos:
        name = photo_name(photo)
        if any(c.isspace() for c in name):
            raise FormatError(f"image name {name!r} cannot be written to a gcp_list (it has a space)")
        for m in photo.points():
            g = project.points.get(m.point_id)
            if g is None or g.role not in CONTROL_ROLES + ("check",) or not m.active:
                continue
            if not g.has_xyz() or any(c.isspace() for c in g.id):
                skipped += 1
                continue
            px = measurement_pixels(project, photo, m)
            if px is None:
                skipped += 1
                continue
            row = [_num(g.X), _num(g.Y), _num(g.Z), _num(px[0]), _num(px[1]), name, g.id]
            if g.role == "check":
                row.append("check")
            lines.append("\t".join(row))
    if skipped:
        log.warning("control-csv: %d mark(s) not written (point lacks X, Y or Z, or the mark cannot be put in pixels)",
                    skipped)
    return lines


def _metashape_lines(project: Project) -> list[str]:
    lines = []
    if project.control_crs:
        lines.append(f"# CRS: {project.control_crs}")
    lines.append("# label, x, y, z, sx, sy, sz, enabled")
    for g in sorted(project.points.values(), key=lambda g: g.id):
        if g.role == "tie":
            continue
        if "," in g.id:
            raise FormatError(f"point id {g.id!r} cannot be written to a CSV (it has a comma)")
        xyz = ["" if v is None else _num(v) for v in (g.X, g.Y, g.Z)]
        sig = ["" if (v is None or g.role == "check") else _num(v) for v in g.sigma_m]
        lines.append(", ".join([g.id] + xyz + sig + ["0" if g.role == "check" else "1"]))
    return lines


# ------------------------------------------------------------------------ helpers
def _num(v: float) -> str:
    return repr(float(v))


def _looks_like_crs(s: str) -> bool:
    low = s.lower()
    if low.startswith(("epsg:", "+proj", "+init", "wgs84", "wgs 84", "proj", "geogcs[", "projcs[", "utm")):
        return True
    first = s.replace(",", " ").split()[0] if s.split() else ""
    return not is_number(first) and len(s.replace(",", " ").split()) < 4


def _normal_crs(s: str) -> str:
    s = s.strip()
    m = re.fullmatch(r"(?i)epsg:\s*(\d+)", s)
    return f"EPSG:{m.group(1)}" if m else s


def _comment_crs(s: str) -> Optional[str]:
    body = s.lstrip("#").strip()
    m = re.search(r"EPSG::?(\d+)", body)
    if body.lower().startswith("crs:"):
        value = body[4:].strip()
        return _normal_crs(value) if value else None
    if body.lower().startswith("coordinatesystem") and m:
        return f"EPSG:{m.group(1)}"
    return None
