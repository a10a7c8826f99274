"""Shared pieces of the exchange formats: reading text with line numbers, numbers
with 'file:line:column' problems, the orientation and ground points to export,
and pixel <-> photo-coordinate conversions (no Qt)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from itertools import compress, repeat
from operator import attrgetter, ne
from pathlib import Path, PurePath
from typing import Iterator, Optional

import numpy as np

from ..model import CONTROL_ROLES, ExteriorOrientation, Measurement, Photo, Project
from . import FormatError

MAX_INPUT_BYTES = 2 * 1024 ** 3  # far larger than any real exchange file: refused with a message
MESSAGE_VALUE_CHARS = 40  # a value quoted in a message is cut to this with an ellipsis


def shorten(value, limit: int = MESSAGE_VALUE_CHARS) -> str:
    """``value`` as text cut to ``limit`` characters with an ellipsis (and its length) when longer,
    newlines shown as spaces: what a one-line message quotes."""
    text = " ".join(str(value).split()) if ("\n" in str(value) or "\r" in str(value)) else str(value)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}… ({len(text)} characters)"


def quoted(value, limit: int = MESSAGE_VALUE_CHARS) -> str:
    """``repr``-like quoting of a value for a message, cut by ``shorten``."""
    text = str(value)
    if len(text) <= limit:
        return repr(text)
    return repr(text[:limit])[:-1] + "…' (" + f"{len(text)} characters)"


def check_size(path) -> None:
    """FormatError for an input far larger than any real one (``MAX_INPUT_BYTES``)."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError:
        return  # the read that follows says why
    if size > MAX_INPUT_BYTES:
        raise FormatError(f"{path}: {size / 1024 ** 3:.1f} GB is far larger than any real input "
                          f"(the limit is {MAX_INPUT_BYTES / 1024 ** 3:.0f} GB); not read")


def read_text(path) -> str:
    """The text of a UTF-8 file (a byte-order mark dropped); FormatError if unreadable, not UTF-8 or huge."""
    path = Path(path)
    check_size(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        col = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise FormatError(f"{path}:{line}:{col}: not UTF-8 text (byte {exc.start}: 0x{data[exc.start]:02x}); "
                          "save the file as UTF-8") from None


def load_json(path, text: str):
    """The JSON document of ``text`` (from ``path``); FormatError 'file:line:column' when it is not
    JSON, uses NaN/Infinity or nests deeper than Python's recursion allows (a camera file has 3 levels)."""
    import json

    def constant(name):
        raise ValueError(f"{name} is not allowed")

    try:
        return json.loads(text, parse_constant=constant)
    except json.JSONDecodeError as exc:
        raise FormatError(f"{path}:{exc.lineno}:{exc.colno}: invalid JSON ({exc.msg})") from None
    except ValueError as exc:
        raise FormatError(f"{path}: invalid JSON ({shorten(exc, 80)})") from None
    except RecursionError:
        raise FormatError(f"{path}: invalid JSON (nested too deeply)") from None


def csv_rows(text: str):
    """``csv.reader`` over ``text`` with the field limit raised to the text's length, so that
    a long line is read (or reported by the caller) instead of ending in ``_csv.Error``."""
    import csv
    import io

    if len(text) + 1 > csv.field_size_limit():
        csv.field_size_limit(min(len(text) + 1, 2 ** 31 - 1))
    return csv.reader(io.StringIO(text))


def read_lines(path, text: Optional[str] = None) -> list[tuple[int, str]]:
    """(line number from 1, text without the newline) of a UTF-8 text file (or of its ``text`` when
    already read); FormatError if unreadable."""
    return list(enumerate((read_text(path) if text is None else text).splitlines(), 1))


def iter_lines(text: str, chunk: int = 1 << 16) -> Iterator[tuple[int, str]]:
    """``enumerate(text.splitlines(), 1)`` split a piece at a time (each cut after a "\n", where
    ``splitlines`` cuts too): a reader that looks at the first lines only splits only those."""
    lineno, pos = 0, 0
    while pos < len(text):
        end = text.find("\n", pos + chunk) + 1 or len(text)
        for line in text[pos:end].splitlines():
            lineno += 1
            yield lineno, line
        pos = end


def data_lines(path, comments: Optional[list[str]] = None, text: Optional[str] = None) -> Iterator[tuple[int, str]]:
    """(line number, stripped text) of the lines that are neither blank nor ``#`` comments (of ``text``
    when the file is already read); the stripped comment lines are appended to ``comments`` when given."""
    for lineno, text in read_lines(path, text):
        s = text.strip()
        if not s:
            continue
        if s.startswith("#"):
            if comments is not None:
                comments.append(s)
            continue
        yield lineno, s


def field_lines(path, text: Optional[str] = None) -> Iterator[tuple[int, str, list[str]]]:
    """(line number, 'file:line', whitespace-separated fields) of the non-blank lines (of ``text``
    when the file is already read)."""
    for lineno, text in read_lines(path, text):
        f = text.split()
        if f:
            yield lineno, f"{path}:{lineno}", f


# Line breaks of ``str.splitlines`` other than "\n" (and "\r\n"): a text holding one is read the slow way,
# so that the fast path numbers lines exactly as the line-by-line reader does.
OTHER_LINE_BREAKS = ("\r", "\x0b", "\x0c", "\x1c", "\x1d", "\x1e", "\x85", "\u2028", "\u2029")


@dataclass
class Table:
    """The fields of a text's non-blank lines, flat: what a reader's fast path converts column by
    column (C-level maps, numpy) instead of one Python step a line. Built by ``table``."""

    words: list  # every field of every row, in order (str)
    lineno: np.ndarray  # the file's line number (from 1) of each row
    count: np.ndarray  # fields of each row
    bare: bool = True  # no field has white space to strip (split at white space, or a text without any)

    @cached_property
    def tokens(self) -> np.ndarray:
        """``words`` as an object array (indexed by ``start``)."""
        out = np.empty(len(self.words), dtype=object)
        out[:] = self.words
        return out

    @cached_property
    def start(self) -> np.ndarray:
        """Index in ``tokens`` of each row's first field."""
        start = np.zeros(len(self.count), np.intp)
        np.cumsum(self.count[:-1], out=start[1:])
        return start

    def first_fields(self) -> list[str]:
        """The first field of each row."""
        return list(map(self.words.__getitem__, self.start.tolist()))

    def column(self, j: int, rows=None, strip: bool = False) -> list[str]:
        """Field ``j`` of the given rows (a boolean mask, indices or a slice; all rows when None), as a
        list; ``strip``: each field ``str.strip``-ped (as the line-by-line readers strip CSV fields)."""
        out = self._sliced(j, rows)
        if out is None:
            start = self.start if rows is None else self.start[rows]
            out = self.tokens[start + j].tolist()
        return list(map(str.strip, out)) if strip and not self.bare else out

    def _sliced(self, j: int, rows) -> Optional[list[str]]:
        """``column(j, rows)`` as slices of ``words`` when the rows have one width and lie in few runs of
        consecutive rows (every row of a CSV, the points of a PAT-B block): no object array, no index
        array a field; None otherwise."""
        n = len(self.count)
        if rows is None or isinstance(rows, slice):
            first, stop, step = (0, n, 1) if rows is None else rows.indices(n)
            if step != 1:
                return None
            runs = [(first, stop)] if stop > first else []
        else:
            at = np.asarray(rows)
            at = np.flatnonzero(at) if at.dtype == bool else at
            cuts = np.flatnonzero(np.diff(at) != 1) + 1
            if len(cuts) > max(64, len(at) // 256):
                return None
            runs = list(zip(at[np.r_[0, cuts]].tolist(), (at[np.r_[cuts - 1, len(at) - 1]] + 1).tolist())) \
                if len(at) else []
        if not runs:
            return []
        width = int(self.count[runs[0][0]])
        if j >= width or any((self.count[a:b] != width).any() for a, b in runs):
            return None
        out: list[str] = []
        for a, b in runs:
            at = int(self.start[a])
            out += self.words[at + j:at + width * (b - a):width]
        return out


ASCII_SPACE = " \t\r\x0b\x0c\x1c\x1d\x1e\x1f"  # what ``str.strip`` strips of an ASCII text, but "\n"
FAST_PATH = True  # False: every reader goes line by line (the tests compare the two ways on mutated files)


def table(text: str, sep: Optional[str] = None, first_line: int = 1) -> Optional[Table]:
    """The ``Table`` of ``text`` split at runs of whitespace (``sep`` None, as ``str.split``) or at
    ``sep``, one character (fields not stripped, as ``csv.reader`` without quotes gives them); a row is
    a line that is not blank; ``first_line`` is the file's line number of the text's first line. None
    when the text has what only the line-by-line reader handles (other line breaks; quotes or NUL with
    a ``sep``)."""
    from itertools import repeat

    if not FAST_PATH:
        return None
    if "\r\n" in text:
        text = text.replace("\r\n", "\n")
    if any(c in text for c in OTHER_LINE_BREAKS) or (sep is not None and ('"' in text or "\x00" in text)):
        return None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    if sep is None:  # each line's fields counted (its split freed at once), then all split in one pass
        count = np.fromiter(map(len, map(str.split, lines)), np.intp, len(lines))
        del lines
        keep = np.flatnonzero(count)
        words = text.split()
    else:
        assert len(sep) == 1, sep
        keep = np.arange(len(lines))
        if "" in lines or any(map(str.isspace, lines)):  # blank lines are no rows
            keep = np.flatnonzero([bool(t) and not t.isspace() for t in lines])
            lines = [lines[k] for k in keep.tolist()]
        count = np.fromiter(map(str.count, lines, repeat(sep)), np.intp, len(lines)) + 1
        words = sep.join(lines).split(sep) if lines else []  # (one character: no separator across a join)
    bare = sep is None or text.isascii() and not any(c in text for c in ASCII_SPACE)
    return Table(words, keep + first_line, count[keep] if sep is None else count, bare)


PIECE_CHARS = 1 << 20  # a fast path makes the fields of a large text a piece of about this many characters at a time


def pieces(text: str, first_line: int = 1, size: int = PIECE_CHARS) -> Iterator[tuple[str, int]]:
    """(piece, the file's line number of its first line): ``text`` cut after the first "\n" past every
    ``size`` characters. A fast path reads a piece at a time: the strings of one piece's fields are
    alive at once, not the whole file's tens of millions (which made a 200 MB file several times
    slower than ten 20 MB ones: memory the machine must first map)."""
    pos, line = 0, first_line
    while pos < len(text):
        end = text.find("\n", pos + size) + 1 or len(text)
        piece = text[pos:end]
        yield piece, line
        line += piece.count("\n")
        pos = end


def data_table(text: str, sep: Optional[str] = None, first_line: int = 1) -> Optional[tuple[Table, list[str]]]:
    """(``table`` of the lines that are not ``#`` comments, the stripped comment lines) as ``data_lines``
    sees them, line numbers kept; None where ``table`` declines or a ``#`` is left in a data line."""
    found = _comment_lines(text)
    if found is None:
        return None
    body, comments = found
    t = table(body, sep, first_line)
    return (t, comments) if t is not None else None


COMMENT_SEARCH_LIMIT = 64  # a text with more '#' than this has its comment lines found by a regex


def _comment_lines(text: str) -> Optional[tuple[str, list[str]]]:
    """(``text`` with its ``#`` comment lines made blank, the comments without the space around them),
    or None when a '#' is in a data line. A few comments (a header block: the usual case) are found
    from the '#' themselves, without a scan of the whole text by a regex."""
    import re

    if "#" not in text:
        return text, []
    if text.count("#") > COMMENT_SEARCH_LIMIT:
        comments = re.findall(r"(?m)^[ \t]*(#[^\n]*?)[ \t\r]*$", text)
        body = re.sub(r"(?m)^[ \t]*#[^\n]*$", "", text)
        return (body, comments) if "#" not in body else None
    comments, pieces, done = [], [], 0  # done: where the text not yet copied begins
    at = text.find("#")
    while at >= 0:
        start = text.rfind("\n", 0, at) + 1
        if text[start:at].strip(" \t"):
            return None  # a '#' in a data line
        end = text.find("\n", at)
        end = len(text) if end < 0 else end
        comments.append(text[at:end].rstrip(" \t\r"))
        pieces.append(text[done:start])
        done = end
        at = text.find("#", end)
    pieces.append(text[done:])
    return "".join(pieces), comments


def floats(tokens: list[str]) -> Optional[np.ndarray]:
    """The tokens as finite floats read by ``float`` (as ``number`` reads them), or None when one is
    not (the line-by-line reader then names it)."""
    try:
        values = np.fromiter(map(float, tokens), float, len(tokens))
    except (ValueError, OverflowError):
        return None
    return values if np.isfinite(values).all() else None


def is_number(token: str) -> bool:
    """True when ``float`` reads ``token`` (a header word is not a number)."""
    try:
        float(token)
        return True
    except ValueError:
        return False


def number(token: str, where: str, what: str, problems: list[str]) -> Optional[float]:
    """A finite float from ``token``, or None with a problem 'where: what ... is not a number'."""
    try:
        v = float(token)
    except (ValueError, OverflowError):
        problems.append(f"{where}: {what} {quoted(token)} is not a number")
        return None
    if not math.isfinite(v):
        problems.append(f"{where}: {what} {quoted(token)} is not a finite number")
        return None
    return v


def split_fields(line: str) -> list[str]:
    """Fields of a line separated by commas, tabs or runs of spaces (the first of these found)."""
    if "," in line:
        return [f.strip() for f in line.split(",")]
    if "\t" in line:
        return [f.strip() for f in line.split("\t") if f.strip() != ""] if line.strip() else []
    return line.split()


def photo_orientations(project: Project, report=None) -> dict[str, ExteriorOrientation]:
    """The orientation to export: the report's adjusted photos, else the photos' approx_eo."""
    if report is not None and getattr(report, "photos", None):
        return {pid: eo for pid, eo in report.photos.items()}
    return {p.id: p.approx_eo for p in project.photos if p.approx_eo is not None}


def ground_coordinates(project: Project, report=None) -> dict[str, np.ndarray]:
    """Ground points to export (m): the report's adjusted points, else those of the project with X, Y, Z."""
    out: dict[str, np.ndarray] = {}
    if report is not None and getattr(report, "points", None):
        for pid, xyz in report.points.items():
            out[pid] = np.asarray(xyz, float).reshape(3)
        return out
    for g in project.points.values():
        if g.has_xyz():
            out[g.id] = np.array([g.X, g.Y, g.Z], float)
    return out


def measurement_kind(role: str) -> str:
    """The measurement kind that goes with a ground point role."""
    if role in CONTROL_ROLES:
        return "control"
    if role == "check":
        return "check"
    return "tie"


def set_measurement_kinds(piece: Project, into: Optional[Project] = None) -> None:
    """Each measurement of ``piece``'s photos gets the kind of its point's role in ``piece`` (else in
    ``into``, else tie). Measurements are read as ties: with no control or check point nothing is visited."""
    if not any(p.measurements for p in piece.photos):
        return
    kinds = {g.id: measurement_kind(g.role) for g in (into.points.values() if into is not None else ())}
    kinds.update((g.id, measurement_kind(g.role)) for g in piece.points.values())
    kinds = {pid: kind for pid, kind in kinds.items() if kind != "tie"}  # the others are ties
    for p in piece.photos if kinds else ():
        ms = p.measurements
        now = list(map(attrgetter("kind"), ms))
        if now.count("tie") == len(now):  # the usual case (read as ties): only the marks of kinds' points change
            for m in compress(ms, map(kinds.__contains__, map(attrgetter("point_id"), ms))):
                m.kind = kinds[m.point_id]
            continue
        wanted = list(map(kinds.get, map(attrgetter("point_id"), ms), repeat("tie")))
        for m, kind in compress(zip(ms, wanted), map(ne, wanted, now)):  # only those that change
            m.kind = kind


def photo_name(photo: Photo) -> str:
    """The name other systems know a photo by: its image file name, else its id."""
    return PurePath(photo.image).name if photo.image else photo.id


class PhotoMatcher:
    """``match_photo`` for many names: the project's photos indexed once (a file naming every photo
    of a large block is then read in linear time). Same rules and precedence as ``match_photo``."""

    def __init__(self, project: Project):
        from operator import attrgetter

        backwards = project.photos[::-1]  # the first photo of an id is put in last: it wins, as in match_photo
        self.by_id: dict[str, Photo] = dict(zip(map(attrgetter("id"), backwards), backwards))
        self.by_image: dict[str, Photo] = {}
        for p in project.photos:
            if p.image:
                self.by_image.setdefault(PurePath(p.image).name, p)
                self.by_image.setdefault(PurePath(p.image).stem, p)

    def __call__(self, name: str) -> Optional[Photo]:
        hit = self.by_id.get(name)
        if hit is None:
            hit = self.by_image.get(name)
        if hit is None:
            hit = self.by_id.get(PurePath(name).stem)
        return hit

    def find_all(self, names: list[str]) -> list[Optional[Photo]]:
        """The photo of each name (``self(name)`` of each), names that are ids found in one C-level pass."""
        from operator import is_

        hits = list(map(self.by_id.get, names))
        for k in compress(range(len(hits)), map(is_, hits, repeat(None))):
            hits[k] = self(names[k])
        return hits


def match_photo(project: Project, name: str) -> Optional[Photo]:
    """The photo called ``name`` by another system: its id, image file name or image stem."""
    stem = PurePath(name).stem
    for p in project.photos:
        if p.id == name:
            return p
    for p in project.photos:
        if p.image and (PurePath(p.image).name == name or PurePath(p.image).stem == name):
            return p
    for p in project.photos:
        if p.id == stem:
            return p
    return None


def measurement_pixels(project: Project, photo: Photo, m: Measurement) -> Optional[tuple[float, float]]:
    """(column, row) of a measurement: as stored if in px; from fiducial-frame mm by the inverse
    interior orientation of the photo (its fiducials) or else the pixel size; None when neither exists."""
    if m.unit == "px":
        return (m.x, m.y)
    cam = project.cameras.get(photo.camera_id)
    if cam is None:
        return None
    from ..interior import RefinementError
    from ..refinement import photo_interior_orientation

    try:
        io = photo_interior_orientation(project, photo)
    except RefinementError:  # fiducials that cannot be fitted: fall back on the pixel size
        io = None
    if io is not None:
        col, row = io.inverse(np.array([[m.x, m.y]]))[0]
        return (float(col), float(row))
    if not cam.pixel_size_mm:
        return None
    return (m.x / cam.pixel_size_mm, -m.y / cam.pixel_size_mm)


def check_token(value: str, what: str) -> str:
    """An id written into a whitespace-separated format must be one non-empty token."""
    if not value or any(c.isspace() for c in value):
        raise FormatError(f"{what} {quoted(value)} cannot be written: ids in this format are single words")
    return value
