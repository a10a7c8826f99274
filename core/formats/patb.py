"""PAT-B, the classic aerotriangulation exchange (Ackermann's PAT-B; read by Inpho
MATCH-AT, PCI OrthoEngine, Trimble and others): three free-format text files.

``<stem>.im`` -- image coordinates, one block a photo::

    <photo number> [<camera constant c, mm>]
    <point> <x> <y>          photo coordinates, mm (or um with unit="um")
    ...
    -99                      end of the photo's block

  The coordinates are refined photo coordinates: principal point at the origin,
  x right, y up, corrected for distortion (PAT-B does no interior orientation).
  A lone ``-99`` after the last block (an end-of-file mark) is accepted.

``<stem>.con`` -- control: ``<point> <X> <Y> <Z> [<code>]`` (m), an optional
  ``-99`` at the end. Codes (ours; PAT-B systems differ here): 3 full control
  (X Y Z), 1 horizontal (X Y; Z written 0 and ignored), 2 vertical (Z; X Y written
  0 and ignored), 0 check point. No code means full control. PAT-B carries no
  sigmas: imported control is held fixed (sigma 0) unless ``sigma_m`` is given.

``<stem>.ori`` -- exterior orientation, per photo three records (as PCI documents
  PAT-B): ``I16,16X,3F16.5`` photo number, X0 Y0 Z0; ``5F16.12`` r11 r12 r13 r21
  r22; ``4F16.12`` r23 r31 r32 r33 (the reader takes any line split of the nine
  elements). The matrix R maps *image to object*: X - X0 = lambda R (x, y, -c),
  so its columns are the image axes in the ground system and R = M^T, the
  transpose of ``core.geometry.rotation_matrix`` (which maps ground to image).
  ``matrix="object_to_image"`` reads and writes M itself for systems that use it.

Photo numbers are integers in PAT-B: projects whose photo ids are not integers
get numbers 1..n and a ``<stem>.map`` file of ``<number> <photo id>`` lines, read
back by the importer. Point ids must be single words.
"""
from __future__ import annotations

import logging
from itertools import repeat
from operator import attrgetter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ..atomic import AtomicBatch
from ..geometry import angles_from_matrix, rotation_matrix
from ..model import Camera, ExteriorOrientation, GroundPoint, Measurement, Photo, Project
from . import FormatError
from .lines import (
    Table,
    check_token,
    data_lines,
    field_lines,
    floats,
    is_number,
    number,
    photo_orientations,
    pieces,
    quoted,
    read_text,
    set_measurement_kinds,
    shorten,
    table,
)

log = logging.getLogger(__name__)

END = "-99"
EXTENSIONS = (".im", ".con", ".ori")
ROLE_CODES = {"control": 3, "horizontal": 1, "vertical": 2, "check": 0}
CODE_ROLES = {v: k for k, v in ROLE_CODES.items()}
MATRIX_CONVENTIONS = ("image_to_object", "object_to_image")
UNIT_SCALE = {"mm": 1.0, "um": 1e-3}  # file unit -> mm
ORTHONORMAL_TOLERANCE = 1e-6


@dataclass
class ImageBlock:
    """One photo's block of a .im file."""

    photo: str  # photo number as written
    focal_mm: Optional[float]
    line: int
    measurements: list[Measurement] = field(default_factory=list)  # mm, principal point at the origin


# --------------------------------------------------------------------------- read
def read_image_coordinates(path, unit: str = "mm") -> list[ImageBlock]:
    """The blocks of a PAT-B .im file; FormatError naming file:line of every bad record. A clean file
    is read column by column (``_image_blocks_fast``); any doubt sends it through the line-by-line
    reader below, which names every problem."""
    path = Path(path)
    scale = _unit_scale(unit)
    text = read_text(path)
    fast = _image_blocks_fast(table(text), scale)
    if fast is not None:
        return fast
    problems: list[str] = []
    blocks: list[ImageBlock] = []
    current: Optional[ImageBlock] = None
    seen_photos: set[str] = set()
    for lineno, where, f in field_lines(path, text):
        if current is None:
            if f[0] == END and len(f) == 1:
                continue  # end-of-file mark
            if len(f) not in (1, 2):
                problems.append(f"{where}: photo header has {len(f)} fields, expected 1 or 2 (photo number [camera constant])")
                continue
            if not _is_int(f[0]):
                problems.append(f"{where}: photo number {quoted(f[0])} is not an integer")
                continue
            c = None
            if len(f) == 2:
                c = number(f[1], f"{where}:2", "camera constant", problems)
                if c is not None and c <= 0:
                    problems.append(f"{where}:2: camera constant {shorten(f[1])} is not positive")
            if f[0] in seen_photos:
                problems.append(f"{where}: photo {shorten(f[0])} has a second block")
            seen_photos.add(f[0])
            current = ImageBlock(f[0], c, lineno)
            current_points: set[str] = set()
            continue
        if f[0] == END:
            if len(f) != 1 and not all(is_number(t) for t in f[1:]):
                problems.append(f"{where}: -99 end record has extra fields")
            blocks.append(current)
            current = None
            continue
        if len(f) != 3:
            problems.append(f"{where}: image point record has {len(f)} fields, expected 3 (point x y)")
            continue
        x = number(f[1], f"{where}:2", "x", problems)
        y = number(f[2], f"{where}:3", "y", problems)
        if x is None or y is None:
            continue
        if f[0] in current_points:  # a set: the reader stays linear in the points per photo
            problems.append(f"{where}: point {shorten(f[0])} measured twice on photo {shorten(current.photo)}")
            continue
        current_points.add(f[0])
        current.measurements.append(Measurement(point_id=f[0], x=x * scale, y=y * scale, unit="mm"))
    if current is not None:
        problems.append(f"{path}:{current.line}: truncated block: photo {shorten(current.photo)} has no -99 end record")
    if problems:
        raise FormatError(problems)
    return blocks


def _image_blocks_fast(t: Optional[Table], scale: float) -> Optional[list[ImageBlock]]:
    """The blocks of a .im file's ``Table`` when every record is clean (what the line-by-line reader
    would return without a problem), else None. Rows: a header (photo [c]) after each -99 end
    record (or first), then point records (point x y) up to the next -99."""
    if t is None or not len(t.count):
        return None
    first = t.first_fields()
    is_end = np.fromiter(map(END.__eq__, first), bool, len(first))
    after_end = np.r_[True, is_end[:-1]]
    header, point = ~is_end & after_end, ~is_end & ~after_end
    if not is_end[-1] or (t.count[is_end] != 1).any() or (t.count[point] != 3).any() \
            or (t.count[header] > 2).any():
        return None
    rows = np.flatnonzero(header)
    photos = [first[r] for r in rows.tolist()]
    if not all(map(_is_int, photos)) or len(set(photos)) != len(photos):
        return None
    problems: list[str] = []
    focal = [number(t.words[t.start[r] + 1], "", "", problems) if t.count[r] == 2 else None for r in rows.tolist()]
    if problems or any(c is not None and c <= 0 for c in focal):
        return None
    xs, ys = floats(t.column(1, point)), floats(t.column(2, point))
    if xs is None or ys is None:
        return None
    ids, xs, ys = t.column(0, point), (xs * scale).tolist(), (ys * scale).tolist()
    bounds = np.searchsorted(np.cumsum(header)[point] - 1, np.arange(len(rows) + 1)).tolist()
    blocks = []
    for k, (photo, c, line) in enumerate(zip(photos, focal, t.lineno[rows].tolist())):
        a, b = bounds[k], bounds[k + 1]
        if len(set(ids[a:b])) != b - a:
            return None  # a point measured twice: the slow reader names it
        blocks.append(ImageBlock(photo, c, line, list(map(Measurement, ids[a:b], xs[a:b], ys[a:b], repeat("mm")))))
    return blocks


def read_control(path, sigma_m: Optional[tuple[float, float, float]] = None) -> list[GroundPoint]:
    """Control and check points of a PAT-B .con file (codes in the module docstring)."""
    path = Path(path)
    sig = tuple(sigma_m) if sigma_m is not None else (0.0, 0.0, 0.0)
    text = read_text(path)
    fast = _control_fast(text, sig)
    if fast is not None:
        return fast
    problems: list[str] = []
    out: list[GroundPoint] = []
    seen: set[str] = set()
    for _, where, f in field_lines(path, text):
        if f[0] == END and len(f) == 1:
            continue
        if len(f) not in (4, 5):
            problems.append(f"{where}: control record has {len(f)} fields, expected 4 or 5 (point X Y Z [code])")
            continue
        xyz = [number(t, f"{where}:{i + 2}", a, problems) for i, (t, a) in enumerate(zip(f[1:4], "XYZ"))]
        code = 3
        if len(f) == 5:
            if f[4].lstrip("+") not in {str(k) for k in CODE_ROLES}:
                problems.append(f"{where}:5: point code {quoted(f[4])} is not one of {sorted(CODE_ROLES)}")
                continue
            code = int(f[4])
        if any(v is None for v in xyz):
            continue
        if f[0] in seen:
            problems.append(f"{where}: point {shorten(f[0])} listed twice")
            continue
        seen.add(f[0])
        role = CODE_ROLES[code]
        X, Y, Z = xyz
        if role == "horizontal":
            Z, s = None, (sig[0], sig[1], None)
        elif role == "vertical":
            X, Y, s = None, None, (None, None, sig[2])
        elif role == "check":
            s = (None, None, None)
        else:
            s = sig
        out.append(GroundPoint(id=f[0], X=X, Y=Y, Z=Z, sigma_m=s, role=role))
    if problems:
        raise FormatError(problems)
    return out


def read_orientations(path, matrix: str = "image_to_object") -> dict[str, tuple[ExteriorOrientation, int]]:
    """{photo number: (orientation, line)} of a PAT-B .ori file; the matrix must be a rotation."""
    path = Path(path)
    _check_convention(matrix)
    text = read_text(path)
    fast = _orientations_fast(table(text), matrix)
    if fast is not None:
        return fast
    problems: list[str] = []
    out: dict[str, tuple[ExteriorOrientation, int]] = {}
    header: Optional[tuple[str, list[float], int]] = None
    elements: list[float] = []
    for lineno, where, f in field_lines(path, text):
        if header is None:
            if f[0] == END and len(f) == 1:
                continue
            if len(f) != 4:
                problems.append(f"{where}: orientation header has {len(f)} fields, expected 4 (photo X0 Y0 Z0)")
                continue
            if not _is_int(f[0]):
                problems.append(f"{where}: photo number {quoted(f[0])} is not an integer")
                continue
            xyz = [number(t, f"{where}:{i + 2}", a, problems) for i, (t, a) in enumerate(zip(f[1:], ("X0", "Y0", "Z0")))]
            if any(v is None for v in xyz):
                continue
            header = (f[0], xyz, lineno)
            elements = []
            continue
        if len(elements) + len(f) > 9:
            problems.append(f"{where}: rotation matrix of photo {shorten(header[0])} has {len(elements) + len(f)} "
                            "elements, expected 9")
            header = None
            continue
        vals = [number(t, f"{where}:{i + 1}", "rotation matrix element", problems) for i, t in enumerate(f)]
        if any(v is None for v in vals):
            header = None
            continue
        elements.extend(vals)
        if len(elements) == 9:
            pid, xyz, hline = header
            R = np.array(elements).reshape(3, 3)
            err = np.abs(R @ R.T - np.eye(3)).max()
            if err > ORTHONORMAL_TOLERANCE or np.linalg.det(R) < 0:
                problems.append(f"{path}:{hline}: photo {shorten(pid)}: the matrix is not a rotation (|R R^T - I| = {err:.2g}, "
                                f"det {np.linalg.det(R):.6f})")
            elif pid in out:
                problems.append(f"{path}:{hline}: photo {shorten(pid)} listed twice")
            else:
                M = R.T if matrix == "image_to_object" else R
                om, ph, ka = np.degrees(angles_from_matrix(M))
                out[pid] = (ExteriorOrientation(*xyz, float(om), float(ph), float(ka)), hline)
            header = None
    if header is not None:
        problems.append(f"{path}:{header[2]}: truncated block: photo {shorten(header[0])} has {len(elements)} of the 9 rotation elements")
    if problems:
        raise FormatError(problems)
    return out


def _control_fast(text: str, sig) -> Optional[list[GroundPoint]]:
    """``read_control``'s points when every record of the .con file is clean, else None; read a piece
    of the file at a time (``pieces``)."""
    points: list[GroundPoint] = []
    for piece, first_line in pieces(text):
        got = _control_rows(table(piece, None, first_line), sig)
        if got is None:
            return None
        points += got
    ids = list(map(attrgetter("id"), points))
    return points if points and len(set(ids)) == len(ids) else None


def _control_rows(t: Optional[Table], sig) -> Optional[list[GroundPoint]]:
    """The points of a ``Table`` of .con records when every one is clean, else None."""
    if t is None:
        return None
    first = t.first_fields()
    keep = ~(np.fromiter(map(END.__eq__, first), bool, len(first)) & (t.count == 1))  # -99 end marks
    count = t.count[keep]
    if not len(count):
        return []
    if not ((count == 4) | (count == 5)).all():
        return None
    ids = t.column(0, keep)
    xyz = [floats(t.column(j, keep)) for j in (1, 2, 3)]
    if any(v is None for v in xyz):
        return None
    coded = np.flatnonzero(count == 5)
    written = t.column(4, np.flatnonzero(keep)[coded])
    codes_written = {str(k) for k in CODE_ROLES}
    known = {c: int(c) for c in set(written) if c.lstrip("+") in codes_written}
    if len(known) < len(set(written)):
        return None
    codes = np.full(len(ids), 3)
    codes[coded] = list(map(known.__getitem__, written))
    X, Y, Z = (v.tolist() for v in xyz)
    for k in np.flatnonzero(codes == 1).tolist():  # horizontal: Z written 0 and ignored
        Z[k] = None
    for k in np.flatnonzero(codes == 2).tolist():  # vertical: X Y written 0 and ignored
        X[k] = Y[k] = None
    sigmas = {3: sig, 1: (sig[0], sig[1], None), 2: (None, None, sig[2]), 0: (None, None, None)}
    codes = codes.tolist()
    return list(map(GroundPoint, ids, X, Y, Z, map(sigmas.get, codes), map(CODE_ROLES.get, codes)))


def _orientations_fast(t: Optional[Table], matrix: str) -> Optional[dict[str, tuple[ExteriorOrientation, int]]]:
    """``read_orientations``'s result from the .ori file's ``Table`` when it is clean and written as
    PAT-B writes it (per photo a header and rows of 5 and 4 elements), else None."""
    if t is None or not len(t.count) or len(t.count) % 3 or not (t.count.reshape(-1, 3) == (4, 5, 4)).all():
        return None
    words = t.words  # 13 a photo: number, X0 Y0 Z0, then the nine elements
    photos = words[0::13]
    if not all(map(_is_int, photos)) or END in photos or len(set(photos)) != len(photos):
        return None
    centre = [floats(words[j::13]) for j in (1, 2, 3)]
    rows = [floats(words[j::13]) for j in range(4, 13)]
    if any(v is None for v in centre + rows):
        return None
    R = np.stack(rows, axis=-1).reshape(-1, 3, 3)
    err = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    if (err > ORTHONORMAL_TOLERANCE).any() or (np.linalg.det(R) < 0).any():
        return None
    M = R.transpose(0, 2, 1) if matrix == "image_to_object" else R
    angles = np.degrees(angles_from_matrix(M)).tolist()
    lines = t.lineno[0::3].tolist()
    return {pid: (ExteriorOrientation(x, y, z, *a), line)
            for pid, x, y, z, a, line in zip(photos, *(c.tolist() for c in centre), angles, lines)}


def read_photo_map(path) -> dict[str, str]:
    """{PAT-B number: id} of a map file: ``<number> <id>`` lines (ours, ``.map``) or ``<id> <number>``
    (PCI's ``AT_point_map.txt`` may list them either way); ``#`` comments and a header line skipped."""
    path = Path(path)
    out, problems = {}, []
    for lineno, text in data_lines(path):
        f = text.replace(",", " ").replace("\t", " ").split()
        if len(f) >= 2 and _is_int(f[0]) and len(f[0]) < 20:
            num, name = f[0], text.split(None, 1)[1].strip().strip(",").strip()
        elif len(f) == 2 and _is_int(f[1]) and len(f[1]) < 20:
            num, name = f[1], f[0]
        elif lineno == 1 and not any(_is_int(t) for t in f):
            continue  # a header line
        else:
            problems.append(f"{path}:{lineno}: expected '<number> <id>' (or '<id> <number>'), "
                            f"not {quoted(text)}")
            continue
        if num in out and out[num] != name:
            problems.append(f"{path}:{lineno}: number {num} mapped twice ({shorten(out[num])} and {shorten(name)})")
            continue
        out[num] = name
    if problems:
        raise FormatError(problems)
    return out


# PCI OrthoEngine names its PAT-B files patb_img.im, patb_cntl.con, patb_eo.txt (the orientation in .ori
# records) and AT_point_map.txt (PAT-B numbers and the project's ids); in a folder these are found too.
ORI_TEXT_PATTERNS = ("*_eo.txt", "*eo.txt", "*_ori.txt")
MAP_TEXT_PATTERNS = ("*point_map*.txt", "*_map.txt")


def patb_files(source) -> dict[str, Path]:
    """The PAT-B files of ``source``: a stem (``block`` for block.im ...), one of the files, or a folder holding
    one file of each kind (PCI's patb_eo.txt and AT_point_map.txt count as the .ori and the map). Only the files
    that exist are returned (keys 'im', 'con', 'ori', 'map')."""
    source = Path(source)
    if source.is_dir():
        found: dict[str, Path] = {}
        for ext in EXTENSIONS + (".map",):
            hits = sorted(h for h in source.glob(f"*{ext}") if h.is_file())
            if not hits and ext in (".ori", ".map"):
                patterns = ORI_TEXT_PATTERNS if ext == ".ori" else MAP_TEXT_PATTERNS
                hits = sorted({h for pat in patterns for h in source.glob(pat) if h.is_file()}
                              | {h for pat in patterns for h in source.glob(pat.upper()) if h.is_file()})
            if len(hits) > 1:
                raise FormatError(f"{source}: {len(hits)} {ext} files ({', '.join(h.name for h in hits)}); give the stem")
            if hits:
                found[ext[1:]] = hits[0]
        return found
    stem = source.with_suffix("") if source.suffix.lower() in EXTENSIONS + (".map",) else source
    return {ext[1:]: stem.with_name(stem.name + ext) for ext in EXTENSIONS + (".map",)
            if stem.with_name(stem.name + ext).is_file()}


def read(source, into: Optional[Project] = None, focal_mm: Optional[float] = None, matrix: str = "image_to_object",
         unit: str = "mm", sigma_m: Optional[tuple[float, float, float]] = None) -> Project:
    """A project from PAT-B files (any of .im, .con, .ori), or ``into`` with them merged (a new project).

    Photos get a camera with the header's camera constant (principal point 0, no
    distortion: the coordinates are refined); ``focal_mm`` serves headers without one.
    """
    files = patb_files(source)
    if not any(k in files for k in ("im", "con", "ori")):
        raise FormatError(f"{source}: no PAT-B file (.im, .con or .ori) found")
    names = read_photo_map(files["map"]) if "map" in files else {}
    point_names: dict[str, str] = {}
    if "map" in files and "point" in files["map"].name.lower():  # PCI's AT_point_map.txt: the points' ids
        point_names, names = names, {}
    piece = Project(name=Path(source).stem or "patb")
    into_photos = _by_id(into.photos) if into is not None else {}  # by id: linear in the photos
    problems: list[str] = []
    if "im" in files:
        blocks = read_image_coordinates(files["im"], unit)
        cams: dict[float, Camera] = {}
        for k, b in enumerate(blocks):
            c = b.focal_mm if b.focal_mm is not None else focal_mm
            pid = names.get(b.photo, b.photo)
            if c is None and into is not None:
                try:
                    c = into.cameras[into_photos[pid].camera_id].focal_mm
                except KeyError:
                    c = None
            if c is None:
                problems.append(f"{files['im']}:{b.line}: photo {b.photo} has no camera constant (give focal_mm)")
                continue
            if c not in cams:
                cams[c] = Camera(id=f"patb-{len(cams) + 1}", name=f"PAT-B camera c = {c:g} mm", focal_mm=c)
            piece.cameras[cams[c].id] = cams[c]
            for m in b.measurements if point_names else ():
                m.point_id = point_names.get(m.point_id, m.point_id)
            ph = Photo(id=pid, camera_id=cams[c].id, position=k, measurements=b.measurements)
            piece.photos.append(ph)
    if problems:
        raise FormatError(problems)
    if "con" in files:
        points = read_control(files["con"], sigma_m)
        for g in points if point_names else ():
            g.id = point_names.get(g.id, g.id)
        for g in points if sigma_m is None and into is not None and into.points else ():
            if g.id in into.points and g.role != "check" \
                    and into.points[g.id].role == g.role:  # PAT-B has no sigmas: keep the project's
                g.sigma_m = into.points[g.id].sigma_m
        piece.points.update(zip(map(attrgetter("id"), points), points))
    if "ori" in files:
        eos = read_orientations(files["ori"], matrix)
        piece_photos = _by_id(piece.photos)
        if not eos:
            problems.append(f"{files['ori']}: no orientation record read (expected per photo 'number X0 Y0 Z0' "
                            "and the nine rotation elements, as PAT-B .ori)")
        for num, (eo, line) in eos.items():
            pid = names.get(num, num)
            if pid in piece_photos:
                piece_photos[pid].approx_eo = eo
            else:
                if pid in into_photos:
                    piece.photos.append(Photo(id=pid, camera_id="", approx_eo=eo))
                elif "im" in files:
                    problems.append(f"{files['ori']}:{line}: photo {num} has no image coordinates in {files['im'].name}")
                else:
                    problems.append(f"{files['ori']}:{line}: photo {pid}: an orientation alone needs a project "
                                    f"with that photo (import --into)")
    if problems:
        raise FormatError(problems)
    if "map" in files:
        used = {p.id for p in piece.photos} | set(piece.points) | {m.point_id for p in piece.photos for m in p.measurements}
        mapping = point_names or names
        unused = [n for n, v in mapping.items() if v not in used]
        if unused and len(unused) == len(mapping):
            kind = "point" if point_names else "photo"
            raise FormatError(f"{files['map']}: none of its {len(mapping)} numbers is a {kind} of the PAT-B files")
        if unused:
            log.warning("%s: %d number(s) match no photo or point (%s)", files["map"], len(unused),
                        ", ".join(shorten(n, 12) for n in unused[:5]))
    set_measurement_kinds(piece, into)
    if into is None:
        return piece
    from ..merge import merge_projects

    return merge_projects(into, piece)


# -------------------------------------------------------------------------- write
def write(project: Project, report=None, out=None, matrix: str = "image_to_object", unit: str = "mm") -> list[Path]:
    """Write ``<stem>.im``, ``.con``, ``.ori`` (and ``.map`` if photo ids are not integers).

    ``out`` is a stem (a suffix .im/.con/.ori is dropped) or an existing folder
    (files named after the project). The orientation is the report's, else the
    photos' approx_eo; photos without one are left out of the .ori. Only active
    point measurements are written, as refined photo coordinates.
    """
    from ..refinement import refine_photo

    _check_convention(matrix)
    scale = _unit_scale(unit)
    stem = _stem(project, out)
    stem.parent.mkdir(parents=True, exist_ok=True)
    numbers = _photo_numbers(project)
    written: list[Path] = []
    files = AtomicBatch()  # all files together: a failure leaves the old set or none, never half of one

    def _write(path: Path, lines: list[str]) -> Path:
        files.add(path, "\n".join(lines) + "\n")
        return path

    digits = 6 if unit == "mm" else 3

    lines: list[str] = []
    for p in project.photos:
        cam = project.cameras[p.camera_id]
        refined = refine_photo(project, p)
        lines.append(f"{numbers[p.id]:>8s} {cam.focal_mm:14.6f}")
        for m, (x, y) in zip(refined.measurements, refined.xy_mm):
            if not m.active:
                continue
            check_token(m.point_id, "point id")
            lines.append(f"{m.point_id:>12s} {x / scale:16.{digits}f} {y / scale:16.{digits}f}")
        lines.append(f"{END:>8s}")
    written.append(_write(stem.with_name(stem.name + ".im"), lines))

    lines = []
    for g in sorted(project.points.values(), key=lambda g: g.id):
        if g.role not in ROLE_CODES:
            continue
        X, Y, Z = (v if v is not None else 0.0 for v in (g.X, g.Y, g.Z))
        if (g.role in ("control", "check") and not g.has_xyz()) or \
                (g.role == "horizontal" and (g.X is None or g.Y is None)) or (g.role == "vertical" and g.Z is None):
            log.warning("PAT-B: point %s (%s) lacks coordinates; not written", g.id, g.role)
            continue
        check_token(g.id, "point id")
        lines.append(f"{g.id:>12s} {X:16.4f} {Y:16.4f} {Z:16.4f} {ROLE_CODES[g.role]:3d}")
    lines.append(f"{END:>12s}")
    written.append(_write(stem.with_name(stem.name + ".con"), lines))

    eos = photo_orientations(project, report)
    lines = []
    for p in project.photos:
        eo = eos.get(p.id)
        if eo is None:
            continue
        M = rotation_matrix(np.radians([eo.omega_deg, eo.phi_deg, eo.kappa_deg]))
        R = (M.T if matrix == "image_to_object" else M).ravel()
        lines.append(f"{numbers[p.id]:>16s}{'':16s}{eo.X0:16.5f}{eo.Y0:16.5f}{eo.Z0:16.5f}")
        lines.append("".join(f"{v:16.12f}" for v in R[:5]))
        lines.append("".join(f"{v:16.12f}" for v in R[5:]))
    written.append(_write(stem.with_name(stem.name + ".ori"), lines))

    mapfile = stem.with_name(stem.name + ".map")
    if any(numbers[p.id] != p.id for p in project.photos):
        written.append(_write(mapfile, [f"{numbers[p.id]} {p.id}" for p in project.photos]))
    files.commit()
    if mapfile.exists() and mapfile not in written:
        mapfile.unlink()  # a stale map would rename the photos on import
    return written


# ------------------------------------------------------------------------ helpers
def _photo_numbers(project: Project) -> dict[str, str]:
    if all(_is_int(p.id) for p in project.photos):
        return {p.id: p.id for p in project.photos}
    return {p.id: str(k) for k, p in enumerate(project.photos, 1)}


def _stem(project: Project, out) -> Path:
    if out is None:
        raise FormatError("PAT-B export needs an output stem or folder")
    out = Path(out)
    if out.is_dir():
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in project.name) or "block"
        return out / safe
    return out.with_suffix("") if out.suffix.lower() in EXTENSIONS + (".map",) else out


def _check_convention(matrix: str) -> None:
    if matrix not in MATRIX_CONVENTIONS:
        raise FormatError(f"PAT-B matrix convention {matrix!r} is not one of {', '.join(MATRIX_CONVENTIONS)}")


def _unit_scale(unit: str) -> float:
    if unit not in UNIT_SCALE:
        raise FormatError(f"PAT-B image unit {unit!r} is not one of {', '.join(UNIT_SCALE)}")
    return UNIT_SCALE[unit]


def _by_id(photos) -> dict:
    """{id: the first photo with that id} (as ``Project.photo`` finds it), built once."""
    out: dict = {}
    for p in photos:
        out.setdefault(p.id, p)
    return out


def _is_int(token: str) -> bool:
    t = token[1:] if token[:1] in "+-" else token
    return t.isdigit()
