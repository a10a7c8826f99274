"""Omega-phi-kappa text: one photo a line, ``name X Y Z omega phi kappa`` (m, degrees),
as Pix4D (``*_calibrated_external_camera_parameters.txt``, header ``imageName X Y Z
Omega Phi Kappa``) and Metashape (Export Cameras -> Omega Phi Kappa, header comment
``# PhotoID, X, Y, Z, Omega, Phi, Kappa, r11, ..., r33``) write it.

Separators: commas, tabs or spaces (one per line, the first found). ``#`` lines are
comments; a first line whose second field is not a number is a header. Columns
after kappa (Metashape's r11..r33) are ignored. A ``# CRS: <crs>`` comment, which
the writer adds when the project has a control CRS, is read back.

Angle convention -- the same as ``core.geometry``: Pix4D defines omega, phi, kappa
as the rotations about X, Y, Z that carry the ground axes onto the image axes
(x right, y up, z back), with R = Rx(omega) Ry(phi) Rz(kappa) mapping image to
object coordinates. That R is exactly ``rotation_matrix(angles).T`` (tested in
``tests/test_formats_opk.py``), so the angles are exchanged unchanged.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional


from ..atomic import write_atomic
from ..model import ExteriorOrientation, Project
from . import FormatError
from .lines import (
    PhotoMatcher,
    data_lines,
    data_table,
    floats,
    is_number,
    number,
    photo_name,
    photo_orientations,
    pieces,
    read_text,
    shorten,
    split_fields,
)

log = logging.getLogger(__name__)

SEPARATORS = {"comma": ", ", "tab": "\t", "space": " "}
FIELDS = ("X", "Y", "Z", "omega", "phi", "kappa")


def read_orientations(path) -> tuple[list[tuple[str, ExteriorOrientation, int]], Optional[str]]:
    """([(image name, orientation, line)], CRS or None) of an omega-phi-kappa file."""
    path = Path(path)
    text = read_text(path)
    fast = _orientations_fast(text)
    if fast is not None:
        return fast
    problems: list[str] = []
    out: list[tuple[str, ExteriorOrientation, int]] = []
    comments: list[str] = []
    seen: dict[str, int] = {}
    first = True
    for lineno, s in data_lines(path, comments, text):
        f = split_fields(s)
        where = f"{path}:{lineno}"
        if first:
            first = False
            if len(f) >= 2 and not is_number(f[1]):
                continue  # header line
        if len(f) < 7:
            problems.append(f"{where}: {len(f)} fields, expected at least 7 (name X Y Z omega phi kappa)")
            continue
        vals = [number(t, f"{where}:{i + 2}", a, problems) for i, (t, a) in enumerate(zip(f[1:7], FIELDS))]
        if any(v is None for v in vals):
            continue
        name = f[0]
        if not name:
            problems.append(f"{where}:1: empty image name")
            continue
        if name in seen:
            problems.append(f"{where}: image {name} already given at line {seen[name]}")
            continue
        seen[name] = lineno
        out.append((name, ExteriorOrientation(*vals), lineno))
    if problems:
        raise FormatError(problems)
    return out, _comment_crs(comments)


def _comment_crs(comments: list[str]) -> Optional[str]:
    """The CRS of the last '# CRS: ...' comment."""
    crs = None
    for c in comments:
        body = c.lstrip("#").strip()
        if body.lower().startswith("crs:"):
            crs = body[4:].strip() or None
    return crs


def _orientations_fast(text: str) -> Optional[tuple[list[tuple[str, ExteriorOrientation, int]], Optional[str]]]:
    """``read_orientations``'s result column by column, a piece of the file at a time (``pieces``), for
    a clean file separated by commas on every line or by spaces on every line; None otherwise (the
    line-by-line reader names every problem)."""
    sep = "," if "," in text else None
    if sep is None and "\t" in text:
        return None
    out: list[tuple[str, ExteriorOrientation, int]] = []
    every: list[str] = []  # the names
    comments: list[str] = []
    first = True  # the file's first data row may be a header
    for piece, first_line in pieces(text):
        parsed = data_table(piece, sep, first_line)
        if parsed is None:
            return None
        t, found = parsed
        comments += found
        rows = slice(None)
        if first and len(t.count):
            first = False
            if t.count[0] >= 2 and not is_number(t.words[1].strip()):
                rows = slice(1, None)  # a header line
        if (t.count[rows] < 7).any():
            return None
        names = t.column(0, rows, strip=True)
        values = [floats(t.column(j, rows, strip=True)) for j in range(1, 7)]
        if not all(names) or any(v is None for v in values):
            return None
        out += zip(names, map(ExteriorOrientation, *(v.tolist() for v in values)), t.lineno[rows].tolist())
        every += names
    if not out or len(set(every)) != len(every):
        return None
    return out, _comment_crs(comments)


def read(source, into: Optional[Project] = None, strict: str = "no") -> Project:
    """A copy of ``into`` whose photos named in the file get the file's orientation as ``approx_eo``.

    Names match a photo's id, image file name or image stem. Unmatched names are
    logged (an error with ``strict="yes"``); a file matching no photo is an error.
    """
    if into is None:
        raise FormatError("opk import sets the approximate orientation of an existing project's photos")
    rows, crs = read_orientations(source)
    new = into.copy()
    problems, unmatched, done = [], [], 0
    photos = PhotoMatcher(new).find_all([name for name, _, _ in rows])
    for (name, eo, line), photo in zip(rows, photos):
        if photo is None:
            unmatched.append(name)
            if strict.lower() in ("yes", "true", "1"):
                problems.append(f"{source}:{line}: image {name} matches no photo of the project")
            continue
        photo.approx_eo = eo
        done += 1
    if problems:
        raise FormatError(problems)
    if rows and done == 0:
        raise FormatError(f"{source}: no image name matches a photo of the project "
                          f"(first: {rows[0][0]}; photos: {', '.join(new.photo_ids()[:5])})")
    if unmatched:
        log.warning("opk: %d image(s) match no photo: %s", len(unmatched), ", ".join(shorten(u) for u in unmatched[:10]))
    if crs and not new.control_crs:
        new.control_crs = crs
    elif crs and new.control_crs != crs:
        log.warning("opk: the file's CRS %s differs from the project's %s", crs, new.control_crs)
    return new


def write(project: Project, report=None, out=None, separator: str = "comma", names: str = "id") -> list[Path]:
    """Write the orientation (the report's, else the photos' approx_eo) to ``out``.

    X, Y, Z to 0.1 mm, angles to 1e-8 degree. ``names``: ``id`` writes photo ids,
    ``image`` the image file names (as Pix4D and Metashape know the photos).
    """
    if separator not in SEPARATORS:
        raise FormatError(f"opk separator {separator!r} is not one of {', '.join(SEPARATORS)}")
    if names not in ("id", "image"):
        raise FormatError(f"opk names {names!r} is not id or image")
    sep = SEPARATORS[separator]
    eos = photo_orientations(project, report)
    if not eos:
        raise FormatError("the project has no orientation to export (solve it, or set approximate orientations)")
    lines = []
    if project.control_crs:
        lines.append(f"# CRS: {project.control_crs}")
    lines.append("# " + sep.join(("PhotoID",) + tuple(f.capitalize() if len(f) > 1 else f for f in FIELDS)))
    for p in project.photos:
        eo = eos.get(p.id)
        if eo is None:
            continue
        name = p.id if names == "id" else photo_name(p)
        if separator != "comma" and any(c.isspace() for c in name) or "," in name:
            raise FormatError(f"photo name {name!r} cannot be written with separator {separator}")
        vals = [f"{eo.X0:.4f}", f"{eo.Y0:.4f}", f"{eo.Z0:.4f}",
                f"{eo.omega_deg:.8f}", f"{eo.phi_deg:.8f}", f"{eo.kappa_deg:.8f}"]
        lines.append(sep.join([name] + vals))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, "\n".join(lines) + "\n")
    return [out]
