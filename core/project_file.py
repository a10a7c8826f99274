"""The project file: JSON with a schema version, validated on load, saved atomically.

* ``load_project(path)`` reads, migrates (``core.migrations``) and validates the
  file, collecting *every* problem with its location
  (``photos[3].measurements[12].x: not a number``) into one ``ProjectFileError``.
  It never modifies the file.
* ``save_project(project, path)`` writes a temporary file in the same folder
  (``core.atomic``), flushes and fsyncs it, keeps the previous file as ``<name>.bak``
  and renames the new file over the old one, so a crash or a full disk never leaves
  half a file nor a stray temporary; a symbolic link is followed, a read-only file
  refused, and with ``expect_fingerprint`` a file changed on disk meanwhile is not
  overwritten. ``update_project`` is the locked read-modify-write of ``solve --save``.
"""
from __future__ import annotations

import gc
import hashlib
import json
import logging
import math
import operator
import os
import typing
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Optional

from . import atomic, migrations
from .model import (
    IO_MODELS,
    NUMBER_LIST_SETTINGS,
    number_list,
    MEASUREMENT_KINDS,
    MEASUREMENT_SOURCES,
    METHODS,
    POINT_ROLES,
    UNITS,
    Camera,
    Distortion,
    ExteriorOrientation,
    GroundPoint,
    Measurement,
    Photo,
    Project,
    Settings,
)

log = logging.getLogger(__name__)
from .errors import TripletError, format_problems

SETTING_CHOICES = {"method": METHODS, "io_model": IO_MODELS}  # str settings with a closed vocabulary


def _unwrap_optional(tp):
    """(X, True) for Optional[X], else (tp, False)."""
    if typing.get_origin(tp) is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False

SCHEMA_VERSION = migrations.CURRENT_VERSION
MAX_SIGMA_M = 1e6  # a control sigma beyond 1000 km makes its weight underflow (and its square overflow)
MAX_SIGMA_UM = 1e6  # an image sigma beyond 1 m
MAX_PROJECT_BYTES = 2 * 1024 ** 3  # far larger than any real project: refused with a message
FORMAT_NAME = "triplet-at project"


class ProjectFileError(TripletError):
    """A project file that cannot be read; ``problems`` lists every problem found."""

    def __init__(self, path, problems: list[str]):
        from .formats import one_line

        self.path = str(path)
        problems = [one_line(p) for p in problems]
        super().__init__(f"{one_line(self.path)}: {format_problems(problems)}", problems)


# --------------------------------------------------------------------------- write
def project_to_dict(project: Project) -> dict:
    """The JSON document of a project (plain dicts and lists)."""

    def eo(e: Optional[ExteriorOrientation]):
        if e is None:
            return None
        return {"X0": e.X0, "Y0": e.Y0, "Z0": e.Z0, "omega_deg": e.omega_deg, "phi_deg": e.phi_deg, "kappa_deg": e.kappa_deg}

    cams = []
    for c in project.cameras.values():
        d = c.distortion
        cams.append(
            {
                "id": c.id,
                "name": c.name,
                "focal_mm": c.focal_mm,
                "principal_point_mm": list(c.principal_point_mm),
                "format_mm": list(c.format_mm) if c.format_mm else None,
                "pixel_size_mm": c.pixel_size_mm,
                "image_size_px": list(c.image_size_px) if c.image_size_px else None,
                "fiducials_mm": {k: list(v) for k, v in c.fiducials_mm.items()},
                "distortion": {
                    "k0": d.k0, "k1": d.k1, "k2": d.k2, "k3": d.k3, "p1": d.p1, "p2": d.p2,
                    "radial_table": [list(r) for r in d.radial_table],
                },
            }
        )
    photos = []
    for p in project.photos:
        photos.append(
            {
                "id": p.id,
                "camera": p.camera_id,
                "image": p.image,
                "strip": p.strip,
                "position": p.position,
                "approx_eo": eo(p.approx_eo),
                "measurements": [
                    {
                        "point": m.point_id, "x": m.x, "y": m.y, "unit": m.unit,
                        "sigma_um": m.sigma_um, "active": m.active, "kind": m.kind,
                        "source": m.source, "correlation": m.correlation, "match_sigma_px": m.match_sigma_px,
                    }
                    for m in p.measurements
                ],
            }
        )
    points = [
        {
            "id": g.id, "name": g.name, "role": g.role, "X": g.X, "Y": g.Y, "Z": g.Z,
            "sigma_m": list(g.sigma_m),
        }
        for g in project.points.values()
    ]
    s = project.settings
    settings = {f: getattr(s, f) for f in Settings.__dataclass_fields__}
    return {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "name": project.name,
        "control_crs": project.control_crs,
        "settings": settings,
        "cameras": cams,
        "photos": photos,
        "points": points,
        "results": project.results,
    }


def dumps(project: Project) -> str:
    """The text of a project file: ``project_to_dict`` as JSON (no NaN: ValueError), laid out by ``json_text``."""
    return json_text(project_to_dict(project)) + "\n"


INLINE_CHARS = 240  # a container whose JSON is at most this long is written on one line
_CONTAINERS = (dict, list, tuple)
_encode = json.JSONEncoder(ensure_ascii=False, allow_nan=False).encode  # the C encoder (no indent)


def json_text(value) -> str:
    """JSON of ``value`` with one-space indentation, except that a container of scalars (and lists of
    scalars) that fits in ``INLINE_CHARS`` is one line, and a list of such records (the measurements of
    a photo, the points) has one record a line: readable and diffable, and written mostly by the C encoder
    (``json.dumps(indent=...)`` runs in Python: 2-3x slower on a large project). Same value as
    ``json.dumps(value)``; NaN or infinity raise ValueError."""
    out: list[str] = []
    _write_json(value, 0, out)
    return "".join(out)


def _flat(value) -> bool:
    """A container of scalars and of lists of scalars."""
    for y in (value.values() if type(value) is dict else value):
        ty = type(y)
        if ty is dict:
            return False
        if (ty is list or ty is tuple) and any(type(z) in _CONTAINERS for z in y):
            return False
    return True


def _write_json(v, indent: int, out: list[str]) -> None:
    t = type(v)
    if t not in _CONTAINERS:
        out.append(_encode(v))
        return
    if not v:
        out.append("{}" if t is dict else "[]")
        return
    pad = "\n" + " " * (indent + 1)
    if len(v) <= 64 and _flat(v):
        text = _encode(v)
        if len(text) <= INLINE_CHARS:
            out.append(text)
            return
    if t is not dict and type(v[0]) is dict and _flat(v[0]) and all(type(x) is dict for x in v):
        text = _encode(v)  # records, one a line: split where one ends and the next begins ...
        if text.count("}, {") == len(v) - 1:  # ... when no string holds that sequence
            out.append("[" + pad + text[1:-1].replace("}, {", "}," + pad + "{") + "\n" + " " * indent + "]")
            return
    out.append("{" if t is dict else "[")
    sep = pad
    if t is dict:
        for k, x in v.items():
            key = _encode(k) if type(k) is str else json.dumps({k: 0}, ensure_ascii=False)[1:-4]  # json's key rules
            out.append(sep + key + ": ")
            _write_json(x, indent + 1, out)
            sep = "," + pad
    else:
        for x in v:
            out.append(sep)
            _write_json(x, indent + 1, out)
            sep = "," + pad
    out.append("\n" + " " * indent + ("}" if t is dict else "]"))


class ProjectChangedError(ProjectFileError):
    """The file changed on disk since it was read: saving would silently replace someone's work."""


_UNSET = object()


def file_fingerprint(path) -> Optional[str]:
    """The SHA-256 of a file's bytes (None when there is no file): what a save compares against."""
    try:
        return _fingerprint(Path(path).read_bytes())
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise ProjectFileError(path, [f"cannot read: {exc.strerror or exc}"]) from None


def _fingerprint(raw: bytes) -> str:
    return hashlib.sha256(raw).hexdigest()


@contextmanager
def project_lock(path, timeout_s: float = 60.0):
    """An exclusive lock on the project's folder for one read-modify-write (``flock`` on the
    folder; a no-op where there is none). Two writers take turns and never lose each other's save."""
    folder = Path(path).parent if str(Path(path).parent) else Path(".")
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        yield
        return
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise ProjectFileError(path, [f"another program has been saving in {folder} for "
                                                  f"{timeout_s:.0f} s; not saved"]) from None
                time.sleep(0.02)
            except OSError:  # a file system without locks
                break
        yield
    finally:
        os.close(fd)  # closing releases the lock


def save_project(project: Project, path, keep_backup: bool = True, expect_fingerprint=_UNSET) -> Path:
    """Save atomically (``core.atomic``); the previous file becomes ``path + '.bak'``.

    A symbolic link is followed (its target is replaced); a read-only file is refused.
    ``expect_fingerprint`` (from ``file_fingerprint`` when the file was read; None for a
    file that did not exist) makes the save a compare-and-swap: if the file changed on
    disk meanwhile, ``ProjectChangedError`` and nothing is written.
    """
    path = Path(path)
    try:
        text = dumps(project)
    except ValueError as exc:  # NaN or infinity somewhere in the document
        raise ProjectFileError(path, [f"cannot save: {exc}"]) from exc
    folder = path.parent if str(path.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ProjectFileError(path, [f"cannot save: {exc.strerror or exc}"]) from None
    with project_lock(path):
        if expect_fingerprint is not _UNSET and file_fingerprint(path) != expect_fingerprint:
            raise ProjectChangedError(path, ["changed on disk since it was opened; not overwritten "
                                             "(reload it, or save under another name)"])
        _write_project_text(text, path, keep_backup)
    log.info("saved %s", path)
    return path


def _write_project_text(text: str, path: Path, keep_backup: bool) -> None:
    try:
        target = atomic.resolve_target(path)
    except atomic.OutputError as exc:
        raise ProjectFileError(path, [exc.reason]) from None
    folder = target.parent
    atomic.clean_orphans(folder, target.name)
    atomic.clean_orphans(folder, target.name + ".bak")
    tmp = atomic.temp_name(target)
    tmpb = None
    try:
        atomic._write_temp(tmp, text.encode("utf-8"), atomic._mode_for(target))
        if keep_backup and target.exists():
            backup = target.with_name(target.name + ".bak")
            tmpb = atomic.temp_name(backup)
            atomic._write_temp(tmpb, target.read_bytes(), atomic._mode_for(target))
            atomic._ops.replace(str(tmpb), str(backup))
            tmpb = None
        atomic._ops.replace(str(tmp), str(target))
        tmp = None
    except OSError as exc:
        raise ProjectFileError(path, [atomic._reason(exc)]) from None
    finally:
        for t in (tmp, tmpb):
            if t is not None:
                atomic._remove(t)
    atomic.fsync_folder(folder)


def update_project(path, change, timeout_s: float = 60.0, known: Optional[tuple[str, Project]] = None) -> Project:
    """Read, ``change(project)`` and save ``path`` under the folder lock, so that two programs
    updating one file (two ``solve --save``) each keep the other's change. The saved project.

    ``known``: (fingerprint, project) -- a project this program read from ``path`` when the file had
    that fingerprint (``load_project_with_fingerprint``). While the file still has it, ``change`` gets
    that project instead of a fresh read: the file's bytes are the ones read, so reading and validating
    them again (most of the time of a save of a large project) would only build the same project."""
    with project_lock(path, timeout_s):
        project = None
        if known is not None and known[0] is not None and file_fingerprint(path) == known[0]:
            project = known[1]
        if project is None:
            project = load_project(path)
        change(project)
        try:
            text = dumps(project)
        except ValueError as exc:
            raise ProjectFileError(path, [f"cannot save: {exc}"]) from exc
        _write_project_text(text, Path(path), keep_backup=True)
    log.info("updated %s", path)
    return project


def content_without_results(project: Project) -> dict:
    """The document minus its stored results: what a solve's results depend on."""
    d = project_to_dict(project)
    d.pop("results", None)
    return d


# --------------------------------------------------------------------------- read
def load_project(path) -> Project:
    """Read, migrate and validate a project file; raise ProjectFileError listing every problem."""
    return load_project_with_fingerprint(path, fingerprint=False)[0]


def load_project_with_fingerprint(path, fingerprint: bool = True) -> tuple[Project, Optional[str]]:
    """``load_project`` and the ``file_fingerprint`` of the very bytes it read (None unless
    ``fingerprint``): what a later compare-and-swap (``update_project(known=...)``) compares against."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError:
        size = 0
    if size > MAX_PROJECT_BYTES:
        raise ProjectFileError(path, [f"{size / 1024 ** 3:.1f} GB is far larger than any real project "
                                      f"(the limit is {MAX_PROJECT_BYTES / 1024 ** 3:.0f} GB); not read"])
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ProjectFileError(path, [f"cannot read: {exc.strerror or exc}"]) from None
    gc_was_on = gc.isenabled()
    gc.disable()  # a large document is millions of small objects: no collector passes while they are built
    try:
        return loads(raw, path), (_fingerprint(raw) if fingerprint else None)
    finally:
        if gc_was_on:
            gc.enable()


def loads(raw, path="<project>") -> Project:
    try:
        text = raw.decode("utf-8") if isinstance(raw, (bytes, bytearray)) else raw
    except UnicodeDecodeError as exc:
        raise ProjectFileError(path, [f"not UTF-8 text (byte {exc.start})"]) from None
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise ProjectFileError(path, [f"line {exc.lineno} column {exc.colno}: invalid JSON ({exc.msg})"]) from None
    except ValueError as exc:
        raise ProjectFileError(path, [str(exc)]) from None
    except RecursionError:
        raise ProjectFileError(path, ["invalid JSON (nested too deeply)"]) from None
    if not isinstance(doc, dict):
        raise ProjectFileError(path, ["the top level is not a JSON object"])
    try:
        doc = migrations.migrate(doc, copy_input=False)  # the document was parsed here: no copy needed
    except migrations.MigrationError as exc:
        raise ProjectFileError(path, [str(exc)]) from None
    v = _Validator()
    project = v.project(doc)
    if v.problems:
        raise ProjectFileError(path, v.problems)
    return project


def validate_project(project: Project, source="<import>") -> Project:
    """The project as the loader would read it back, or ProjectFileError naming ``source`` and every
    problem: importers call it so that they never write a project that ``load_project`` refuses."""
    v = _Validator()  # the loader's validator, on the document the save would write
    doc = project_to_dict(project)
    loaded = v.project(doc)
    if v.problems:
        raise ProjectFileError(source, [_named(doc, p, index=False) for p in v.problems])
    return loaded


def _named(doc: dict, problem: str, index: bool = True) -> str:
    """'points[3].sigma_m[0]: ...' with the point's (photo's, camera's) id: the user knows ids.
    ``index``: keep the location in the file first ('points[3].sigma_m[0]: ... (point 'A12')')."""
    import re

    m = re.match(r"^(points|photos|cameras)\[(\d+)\](.*)$", problem)
    items = doc.get(m.group(1)) if m and isinstance(doc, dict) else None
    if not isinstance(items, list) or int(m.group(2)) >= len(items) or not isinstance(items[int(m.group(2))], dict):
        return problem
    kind, i, rest = m.group(1), int(m.group(2)), m.group(3)
    item_id = items[i].get("id")
    if not isinstance(item_id, str) or not item_id:
        return problem
    what = {"points": "point", "photos": "photo", "cameras": "camera"}[kind]
    from .formats.lines import quoted

    if index:
        return f"{problem} ({what} {quoted(item_id)})"
    rest = rest.lstrip(".")
    return f"{what} {quoted(item_id)}" + (f" {rest}" if rest else "")


def _q(value) -> str:
    """A value quoted in a problem, cut to a few dozen characters (``core.formats.lines.quoted``)."""
    from .formats.lines import quoted

    return quoted(value)


def _reject_constant(name):
    raise ValueError(f"invalid JSON: {name} is not allowed")


class _Validator:
    """Reads a JSON document into a Project, collecting every problem with its path."""

    def __init__(self):
        self.problems: list[str] = []

    def bad(self, where: str, msg: str):
        self.problems.append(f"{where}: {msg}")

    # primitives -------------------------------------------------------------
    def obj(self, d, key, where, required=True) -> Optional[dict]:
        if not isinstance(d, dict):
            return None
        if key not in d:
            if required:
                self.bad(where, "missing")
            return None
        val = d[key]
        if val is None and not required:
            return None
        if not isinstance(val, dict):
            self.bad(where, "not an object")
            return None
        return val

    def lst(self, d, key, where, required=True) -> list:
        if not isinstance(d, dict) or key not in d:
            if required:
                self.bad(where, "missing")
            return []
        val = d[key]
        if not isinstance(val, list):
            self.bad(where, "not a list")
            return []
        return val

    def num(self, d, key, where, required=True, positive=False, optional_null=False, default=None):
        if not isinstance(d, dict) or key not in d:
            if required:
                self.bad(where, "missing")
            return default
        val = d[key]
        if val is None and optional_null:
            return None
        out = self._item_num(val, where, positive)
        return default if out is None else out

    def integer(self, d, key, where, required=True, default=0):
        if not isinstance(d, dict) or key not in d:
            if required:
                self.bad(where, "missing")
            return default
        val = d[key]
        if isinstance(val, bool) or not isinstance(val, int):
            self.bad(where, "not an integer")
            return default
        return val

    def string(self, d, key, where, required=True, optional_null=False, choices=None, default=""):
        if not isinstance(d, dict) or key not in d:
            if required:
                self.bad(where, "missing")
            return default
        val = d[key]
        if val is None and optional_null:
            return None
        if not isinstance(val, str):
            self.bad(where, "not a string")
            return default
        if required and not optional_null and choices is None and val == "" and where.endswith(".id"):
            self.bad(where, "empty")
        if choices is not None and val not in choices:
            self.bad(where, f"{_q(val)} is not one of {', '.join(choices)}")
            return default
        return val

    def boolean(self, d, key, where, default):
        if not isinstance(d, dict) or key not in d:
            return default
        val = d[key]
        if not isinstance(val, bool):
            self.bad(where, "not true or false")
            return default
        return val

    def pair(self, d, key, where, required=True, positive=False, integer=False):
        if not isinstance(d, dict) or key not in d or d[key] is None:
            if required:
                self.bad(where, "missing")
            return None
        val = d[key]
        if not isinstance(val, list) or len(val) != 2:
            self.bad(where, "not a pair of numbers")
            return None
        out = []
        for i in range(2):
            x = self._item_num(val[i], f"{where}[{i}]", positive)
            if x is None:
                return None
            if integer:
                if x != int(x):
                    self.bad(f"{where}[{i}]", "not an integer")
                    return None
                x = int(x)
            out.append(x)
        return tuple(out)

    def _item_num(self, val, where, positive=False):
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            self.bad(where, "not a number")
            return None
        try:
            fval = float(val)
        except OverflowError:  # a JSON integer beyond the range of a double
            fval = math.inf
        if not math.isfinite(fval):
            self.bad(where, "not a finite number")
            return None
        if positive and fval <= 0:
            self.bad(where, "must be positive")
            return None
        return fval

    # the document -------------------------------------------------------------
    def project(self, doc: dict) -> Project:
        p = Project()
        p.name = self.string(doc, "name", "name", required=False, default="untitled")
        p.control_crs = self.string(doc, "control_crs", "control_crs", required=False, optional_null=True, default=None)
        p.settings = self.settings(self.obj(doc, "settings", "settings", required=False) or {})
        for i, c in enumerate(self.lst(doc, "cameras", "cameras")):
            cam = self.camera(c, f"cameras[{i}]")
            if cam is not None:
                if cam.id in p.cameras:
                    self.bad(f"cameras[{i}].id", f"duplicate camera id {_q(cam.id)}")
                p.cameras[cam.id] = cam
        self.camera_ids = set(p.cameras) | {c.get("id") for c in doc.get("cameras", []) if isinstance(c, dict)} \
            if isinstance(doc.get("cameras"), list) else set(p.cameras)
        seen_photos: set[str] = set()
        for i, ph in enumerate(self.lst(doc, "photos", "photos")):
            photo = self.photo(ph, f"photos[{i}]", p)
            if photo is not None:
                if photo.id in seen_photos:
                    self.bad(f"photos[{i}].id", f"duplicate photo id {_q(photo.id)}")
                seen_photos.add(photo.id)
                p.photos.append(photo)
        for i, g in enumerate(self.lst(doc, "points", "points")):
            gp = self.point(g, f"points[{i}]")
            if gp is not None:
                if gp.id in p.points:
                    self.bad(f"points[{i}].id", f"duplicate point id {_q(gp.id)}")
                p.points[gp.id] = gp
        res = self.obj(doc, "results", "results", required=False)
        p.results = res if res is not None else {}
        return p

    def settings(self, d: dict) -> Settings:
        """Every field of :class:`Settings`, checked by its type (``typing.get_type_hints``):
        bool, int, float, ``Optional[...]`` (null allowed), str with the named choices, Literal."""
        s = Settings()
        hints = typing.get_type_hints(Settings)
        for name in Settings.__dataclass_fields__:
            if name not in d:
                continue
            where = f"settings.{name}"
            default = getattr(s, name)
            kind, optional = _unwrap_optional(hints[name])
            if optional and d[name] is None:
                setattr(s, name, None)
                continue
            if kind is bool:
                val = self.boolean(d, name, where, default)
            elif kind is int:
                val = self.integer(d, name, where, default=default)
            elif kind is float:
                val = self.num(d, name, where, default=default)
            elif typing.get_origin(kind) is typing.Literal:
                val = self.string(d, name, where, choices=typing.get_args(kind), default=default)
            else:
                val = self.string(d, name, where, choices=SETTING_CHOICES.get(name), default=default)
            setattr(s, name, val)
        if not 0 < s.image_sigma_um <= MAX_SIGMA_UM:
            self.bad("settings.image_sigma_um", f"must be positive and at most {MAX_SIGMA_UM:g}")
            s.image_sigma_um = Settings.image_sigma_um
        if not 0 < s.snooping_alpha < 1:
            self.bad("settings.snooping_alpha", "must lie between 0 and 1")
            s.snooping_alpha = Settings.snooping_alpha
        if not 0 < s.global_test_alpha < 1:
            self.bad("settings.global_test_alpha", "must lie between 0 and 1")
            s.global_test_alpha = Settings.global_test_alpha
        if s.max_iterations < 1:
            self.bad("settings.max_iterations", "must be at least 1")
        if s.strip_polynomial_degree not in (0, 1, 2, 3):
            self.bad("settings.strip_polynomial_degree", "must be 0, 1, 2 or 3")
        for name, (sizes, non_negative) in NUMBER_LIST_SETTINGS.items():
            try:
                number_list(getattr(s, name), sizes, name, non_negative)
            except ValueError as exc:
                self.bad(f"settings.{name}", str(exc).split(": ", 1)[1])
                setattr(s, name, getattr(Settings, name))
        if not [p for p in s.calibrate.split(",") if p.strip()]:
            self.bad("settings.calibrate", "names no camera parameter (e.g. \"c,pp,k1\")")
            s.calibrate = Settings.calibrate
        return s

    def camera(self, c, where) -> Optional[Camera]:
        if not isinstance(c, dict):
            self.bad(where, "not an object")
            return None
        cid = self.string(c, "id", f"{where}.id")
        focal = self.num(c, "focal_mm", f"{where}.focal_mm", positive=True, default=None)
        pp = self.pair(c, "principal_point_mm", f"{where}.principal_point_mm", required=False) or (0.0, 0.0)
        fmt = self.pair(c, "format_mm", f"{where}.format_mm", required=False, positive=True)
        pix = self.num(c, "pixel_size_mm", f"{where}.pixel_size_mm", required=False, positive=True, optional_null=True)
        size = self.pair(c, "image_size_px", f"{where}.image_size_px", required=False, positive=True, integer=True)
        fids = {}
        fd = self.obj(c, "fiducials_mm", f"{where}.fiducials_mm", required=False) or {}
        for k, v in fd.items():
            xy = self.pair(fd, k, f"{where}.fiducials_mm.{k}")
            if xy is not None:
                fids[k] = xy
        dist = Distortion()
        dd = self.obj(c, "distortion", f"{where}.distortion", required=False)
        if dd is not None:
            for k in ("k0", "k1", "k2", "k3", "p1", "p2"):
                setattr(dist, k, self.num(dd, k, f"{where}.distortion.{k}", required=False, default=0.0))
            table = []
            for j, row in enumerate(self.lst(dd, "radial_table", f"{where}.distortion.radial_table", required=False)):
                if not isinstance(row, list) or len(row) != 2:
                    self.bad(f"{where}.distortion.radial_table[{j}]", "not a pair [r_mm, dr_um]")
                    continue
                r = self._item_num(row[0], f"{where}.distortion.radial_table[{j}][0]")
                dr = self._item_num(row[1], f"{where}.distortion.radial_table[{j}][1]")
                if r is not None and dr is not None:
                    if r < 0:
                        self.bad(f"{where}.distortion.radial_table[{j}][0]", "radial distance must not be negative")
                    table.append((r, dr))
            rs = [r for r, _ in table]
            if rs != sorted(rs) or len(set(rs)) != len(rs):
                self.bad(f"{where}.distortion.radial_table", "radial distances must increase")
            dist.radial_table = table
        if focal is None:
            return None
        return Camera(id=cid, focal_mm=focal, principal_point_mm=pp, format_mm=fmt, pixel_size_mm=pix,
                      image_size_px=size, fiducials_mm=fids, distortion=dist,
                      name=self.string(c, "name", f"{where}.name", required=False))

    def photo(self, ph, where, project: Project) -> Optional[Photo]:
        if not isinstance(ph, dict):
            self.bad(where, "not an object")
            return None
        pid = self.string(ph, "id", f"{where}.id")
        cam = self.string(ph, "camera", f"{where}.camera")
        if cam and cam not in self.camera_ids:
            self.bad(f"{where}.camera", f"no camera {_q(cam)}")
        image = self.string(ph, "image", f"{where}.image", required=False, optional_null=True, default=None)
        strip = self.integer(ph, "strip", f"{where}.strip", required=False)
        position = self.integer(ph, "position", f"{where}.position", required=False)
        eo = None
        e = self.obj(ph, "approx_eo", f"{where}.approx_eo", required=False)
        if e is not None:
            vals = [self.num(e, k, f"{where}.approx_eo.{k}") for k in ("X0", "Y0", "Z0", "omega_deg", "phi_deg", "kappa_deg")]
            if all(v is not None for v in vals):
                eo = ExteriorOrientation(*vals)
        photo = Photo(id=pid, camera_id=cam, image=image, strip=strip, position=position, approx_eo=eo)
        seen = set()
        for j, m in enumerate(self.lst(ph, "measurements", f"{where}.measurements", required=False)):
            mm = _clean_measurement(m)  # the common case, without a location string for it
            if mm is None:
                mm = self.measurement(m, f"{where}.measurements[{j}]")
            if mm is not None:
                key = (mm.point_id, mm.kind == "fiducial")
                if key in seen:
                    self.bad(f"{where}.measurements[{j}].point", f"point {_q(mm.point_id)} measured twice on photo {_q(pid)}")
                seen.add(key)
                photo.measurements.append(mm)
        return photo

    def measurement(self, m, where) -> Optional[Measurement]:
        """The measurement of record ``m``, every field checked (``photo`` tries ``_clean_measurement`` first)."""
        if not isinstance(m, dict):
            self.bad(where, "not an object")
            return None
        n = len(self.problems)
        pid = self.string(m, "point", f"{where}.point")
        if isinstance(pid, str) and not pid.strip() and f"{where}.point: missing" not in self.problems:
            self.bad(f"{where}.point", "empty")
        x = self.num(m, "x", f"{where}.x")
        y = self.num(m, "y", f"{where}.y")
        unit = self.string(m, "unit", f"{where}.unit", choices=UNITS, default="px")
        sigma = self.num(m, "sigma_um", f"{where}.sigma_um", required=False, optional_null=True, positive=True)
        if sigma is not None and sigma > MAX_SIGMA_UM:
            self.bad(f"{where}.sigma_um", f"{sigma:g} is beyond {MAX_SIGMA_UM:g} um")
        active = self.boolean(m, "active", f"{where}.active", True)
        kind = self.string(m, "kind", f"{where}.kind", required=False, choices=MEASUREMENT_KINDS, default="tie")
        source = self.string(m, "source", f"{where}.source", required=False, choices=MEASUREMENT_SOURCES,
                             default="manual")
        corr = self.num(m, "correlation", f"{where}.correlation", required=False, optional_null=True)
        if corr is not None and not -1.0 <= corr <= 1.0:
            self.bad(f"{where}.correlation", f"{corr} is not a correlation coefficient (-1..1)")
        msig = self.num(m, "match_sigma_px", f"{where}.match_sigma_px", required=False, optional_null=True,
                        positive=True)
        if len(self.problems) > n:
            return None
        return Measurement(point_id=pid, x=x, y=y, unit=unit, sigma_um=sigma, active=active, kind=kind,
                           source=source, correlation=corr, match_sigma_px=msig)

    def point(self, g, where) -> Optional[GroundPoint]:
        fast = _clean_point(g)
        if fast is not None:
            return fast
        if not isinstance(g, dict):
            self.bad(where, "not an object")
            return None
        n = len(self.problems)
        gid = self.string(g, "id", f"{where}.id")
        role = self.string(g, "role", f"{where}.role", choices=POINT_ROLES, default="tie")
        xyz = [self.num(g, k, f"{where}.{k}", required=False, optional_null=True) for k in ("X", "Y", "Z")]
        sig = [None, None, None]
        raw = g.get("sigma_m", [None, None, None])
        if not isinstance(raw, list) or len(raw) != 3:
            self.bad(f"{where}.sigma_m", "not a list of three sigmas (or nulls)")
        else:
            for i, s in enumerate(raw):
                if s is None:
                    continue
                v = self._item_num(s, f"{where}.sigma_m[{i}]")
                if v is not None and v < 0:
                    self.bad(f"{where}.sigma_m[{i}]", "must not be negative")
                elif v is not None and v > MAX_SIGMA_M:
                    self.bad(f"{where}.sigma_m[{i}]", f"{v:g} m is beyond {MAX_SIGMA_M:g} m: a coordinate that free "
                             "controls nothing (leave it out: role horizontal, vertical, check or tie)")
                sig[i] = v
        need = {"control": (0, 1, 2), "check": (0, 1, 2), "horizontal": (0, 1), "vertical": (2,), "tie": ()}.get(role, ())
        for i in need:
            if xyz[i] is None and f"{where}.{'XYZ'[i]}: not a number" not in self.problems:
                self.bad(f"{where}.{'XYZ'[i]}", f"a {role} point needs this coordinate")
        if len(self.problems) > n:
            return None
        return GroundPoint(id=gid, X=xyz[0], Y=xyz[1], Z=xyz[2], sigma_m=tuple(sig), role=role,
                           name=self.string(g, "name", f"{where}.name", required=False))


_INF = math.inf


def _finite(v) -> bool:
    return type(v) is float and math.isfinite(v)


_ROLE_NEEDS = {"control": (0, 1, 2), "check": (0, 1, 2), "horizontal": (0, 1), "vertical": (2,), "tie": ()}


def _clean_measurement(m) -> Optional[Measurement]:
    """The measurement of a record that the full check would pass without a problem, else None
    (then ``_Validator.measurement`` looks at it field by field). Only a speed-up: it accepts a
    subset of what the full check accepts and builds the same Measurement. (A comparison with
    nan is false, so ``-inf < x < inf`` is the finiteness test of a float.)"""
    if type(m) is not dict:
        return None
    get = m.get
    pid, x, y, unit = get("point"), get("x"), get("y"), get("unit")
    sigma, active, kind = get("sigma_um"), get("active", True), get("kind", "tie")
    source, corr, msig = get("source", "manual"), get("correlation"), get("match_sigma_px")
    if not (type(pid) is str and type(x) is float and -_INF < x < _INF and type(y) is float and -_INF < y < _INF
            and unit in UNITS and type(active) is bool and type(kind) is str and kind in MEASUREMENT_KINDS
            and type(source) is str and source in MEASUREMENT_SOURCES and pid.strip()):
        return None
    if sigma is not None and not (type(sigma) is float and 0 < sigma <= MAX_SIGMA_UM):
        return None
    if corr is not None and not (type(corr) is float and -1.0 <= corr <= 1.0):
        return None
    if msig is not None and not (type(msig) is float and 0 < msig < _INF):
        return None
    return Measurement(pid, x, y, unit, sigma, active, kind, source, corr, msig)


_TEXT_FIELDS = ("unit", "kind", "source")  # the str fields of a measurement (of few distinct values)
_NUMBER_FIELDS = ("active", "sigma_um", "correlation", "match_sigma_px")  # the bool and optional float ones
_NUMBER_TYPES = ({bool}, {float, type(None)}, {float, type(None)}, {float, type(None)})
_CHECKED_FIELDS = operator.attrgetter("point_id", "x", "y", *_TEXT_FIELDS, *_NUMBER_FIELDS)


def clean_measurements(measurements) -> bool:
    """True when every Measurement of a photo's list would pass the loader's check without a problem
    and no point is measured twice on it (``_Validator.photo``), looked at field by field over the
    whole list: what lets an import of millions of measurements be validated in C-level passes (the
    fields taken in one pass over the objects: measurements spread over a large heap are each
    visited once). Only a speed-up, as ``_clean_measurement``: False sends the photo through the
    full check."""
    if not measurements:
        return True
    ids, xs, ys, *columns = zip(*map(_CHECKED_FIELDS, measurements))
    if not (set(map(type, ids)) == {str} and all(map(str.strip, ids)) and set(map(type, xs)) == {float}
            and set(map(type, ys)) == {float} and math.isfinite(sum(xs)) and math.isfinite(sum(ys))):
        return False  # (a sum is finite only if every term is)
    for column, types in zip(columns[len(_TEXT_FIELDS):], _NUMBER_TYPES):
        if column.count(None) != len(column) and not set(map(type, column)) <= types:
            return False  # (else a set of values could hide a True behind a 1.0; all None is seen at once)
    # these fields take few distinct values: each combination goes through the record check once
    if not _combinations_pass(columns, _few_valued_pass):
        return False
    kinds = columns[1]
    if "fiducial" in kinds:  # a fiducial may have a point's id
        return len(set(zip(ids, (k == "fiducial" for k in kinds)))) == len(ids)
    return len(set(ids)) == len(ids)


def _few_valued_pass(combination) -> bool:
    """Whether a measurement with these ``_TEXT_FIELDS`` and ``_NUMBER_FIELDS`` passes the record check."""
    record = dict(zip(_TEXT_FIELDS + _NUMBER_FIELDS, combination), point="p", x=0.0, y=0.0)
    return _clean_measurement(record) is not None


def _combinations_pass(columns: list[list], passes) -> bool:
    """True when ``passes`` holds for each combination of values the rows of ``columns`` (lists of
    equal length, hashable values of few distinct) have. Tried first on every combination of each
    column's distinct values when there are few (a superset of the rows', found without a tuple a
    row), else, or when one of those fails, on the combinations that occur."""
    from itertools import product

    distinct = [set(c) for c in columns]
    if math.prod(map(len, distinct)) <= 64 and all(map(passes, product(*distinct))):
        return True
    return all(map(passes, set(zip(*columns))))


def _clean_point(g) -> Optional[GroundPoint]:
    """As ``_clean_measurement``, for a ground point."""
    if type(g) is not dict:
        return None
    gid, role, sig, name = g.get("id"), g.get("role"), g.get("sigma_m", [None, None, None]), g.get("name", "")
    if not (type(gid) is str and gid and type(role) is str and role in POINT_ROLES and type(name) is str
            and type(sig) is list and len(sig) == 3):
        return None
    xyz = (g.get("X"), g.get("Y"), g.get("Z"))
    for v in xyz:
        if v is not None and not _finite(v):
            return None
    for s in sig:
        if s is not None and not (_finite(s) and 0 <= s <= MAX_SIGMA_M):
            return None
    if any(xyz[i] is None for i in _ROLE_NEEDS[role]):
        return None
    return GroundPoint(id=gid, X=xyz[0], Y=xyz[1], Z=xyz[2], sigma_m=tuple(sig), role=role, name=name)


_POINT_CHECKED = operator.attrgetter("id", "X", "Y", "Z", "sigma_m", "role", "name")


def clean_points(points) -> bool:
    """As ``clean_measurements``, for a project's GroundPoints (a list, or the project's dict: its keys
    then show most ids unique at once): True when each would pass the loader's check without a problem
    and no id is given twice; False sends them through the full check."""
    from itertools import chain, compress, repeat

    keys = list(points) if isinstance(points, dict) else None
    points = list(points.values()) if isinstance(points, dict) else list(points)
    if not points:
        return True
    ids, X, Y, Z, sigmas, roles, names = zip(*map(_POINT_CHECKED, points))  # one visit a point
    if not (set(map(type, ids)) == {str} and all(ids)
            and (keys is not None and all(map(operator.eq, keys, ids)) or len(set(ids)) == len(ids))
            and set(map(type, sigmas)) <= {tuple}
            and set(map(type, chain.from_iterable(sigmas))) <= {float, type(None)}):
        return False  # (a sigma's type checked here: a set of sigmas could hide a True behind a 1.0)
    missing = []
    for c in (X, Y, Z):
        none = c.count(None)  # at once: only None is None's equal
        given = c if not none else list(compress(c, map(operator.is_not, c, repeat(None))))
        if not set(map(type, given)) <= {float} or not math.isfinite(sum(given)):
            return False  # (a sum is finite only if every term is)
        missing.append(list(map(operator.is_, c, repeat(None))) if none else [False] * len(c))

    # roles, sigmas, names and which coordinates are given take few distinct values: each once through the record check
    def passes(combination) -> bool:
        role, no_x, no_y, no_z, sigma, name = combination
        return _clean_point({"id": "p", "role": role, "X": None if no_x else 0.0, "Y": None if no_y else 0.0,
                             "Z": None if no_z else 0.0, "sigma_m": list(sigma), "name": name}) is not None

    return _combinations_pass([roles, *missing, sigmas, names], passes)


def clean_photos(photos, camera_ids) -> bool:
    """As ``clean_measurements``, for a project's Photos without their measurements: True when each
    would pass ``_Validator.photo`` without a problem (a string id, not empty and not given twice, a
    camera empty or one of ``camera_ids``, an image null or a string, integer strip and position, an
    orientation of six finite floats or none); False sends them through the full check."""
    from itertools import chain
    from operator import attrgetter

    photos = list(photos)
    if not photos:
        return True
    ids, cams, images, strips, positions, eos = (list(map(attrgetter(f), photos)) for f in (
        "id", "camera_id", "image", "strip", "position", "approx_eo"))
    if not (set(map(type, ids)) == {str} and all(ids) and len(set(ids)) == len(ids)
            and set(map(type, cams)) == {str} and set(cams) - {""} <= set(camera_ids)
            and set(map(type, images)) <= {str, type(None)} and set(map(type, chain(strips, positions))) == {int}):
        return False
    given = [e for e in eos if e is not None]
    if not set(map(type, given)) <= {ExteriorOrientation}:
        return False
    values = list(chain.from_iterable(map(attrgetter("X0", "Y0", "Z0", "omega_deg", "phi_deg", "kappa_deg"), given)))
    return set(map(type, values)) <= {float} and math.isfinite(sum(values))  # finite only if every term is


def load_or_none(path) -> tuple[Optional[Project], Optional[str]]:
    """Convenience for front ends: (project, None) or (None, message)."""
    try:
        return load_project(path), None
    except ProjectFileError as exc:
        return None, str(exc)


def images_outside_folder(project: Project, project_path) -> list[tuple[str, str]]:
    """(photo id, image path) of the photos whose image lies outside the project file's folder
    (absolute, or relative with '..'): legitimate or not, a project that reads files elsewhere
    says so when it opens (the GUI's message, ``info``)."""
    if project_path is None:
        return []
    folder = Path(os.path.abspath(Path(project_path).parent))
    out = []
    for p in project.photos:
        if not p.image:
            continue
        full = Path(os.path.abspath(folder / p.image))
        if full != folder and folder not in full.parents:
            out.append((p.id, p.image))
    return out


def outside_images_message(outside: list[tuple[str, str]], shown: int = 5) -> str:
    """One line: how many images lie outside the project folder, the first few named (cut)."""
    from .formats.lines import shorten

    names = ", ".join(f"{shorten(pid, 40)}: {shorten(img, 80)}" for pid, img in outside[:shown])
    more = f" and {len(outside) - shown} more" if len(outside) > shown else ""
    return f"{len(outside)} image path(s) point outside the project's folder ({names}{more})"


def as_json_value(value: Any) -> Any:
    """Make numpy scalars and tuples JSON-friendly (for results)."""
    try:
        import numpy as np
    except ImportError:  # pragma: no cover
        np = None
    if isinstance(value, dict):
        return {str(k): as_json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [as_json_value(v) for v in value]
    if np is not None and isinstance(value, np.ndarray):
        return as_json_value(value.tolist())
    if np is not None and isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
