"""The project file: JSON with a schema version, validated on load, saved atomically.

* ``load_project(path)`` reads, migrates (``core.migrations``) and validates the
  file, collecting *every* problem with its location
  (``photos[3].measurements[12].x: not a number``) into one ``ProjectFileError``.
  It never modifies the file.
* ``save_project(project, path)`` writes a temporary file in the same folder,
  flushes and fsyncs it, keeps the previous file as ``<name>.bak`` and renames the
  new file over the old one, so a crash or a full disk never leaves half a file.
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Optional

from . import migrations
from .model import (
    IO_MODELS,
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

SCHEMA_VERSION = migrations.CURRENT_VERSION
FORMAT_NAME = "triplet-at project"


class ProjectFileError(Exception):
    """A project file that cannot be read; ``problems`` lists every problem found."""

    def __init__(self, path, problems: list[str]):
        self.path = str(path)
        self.problems = list(problems)
        shown = "; ".join(self.problems[:5])
        more = f" (and {len(self.problems) - 5} more)" if len(self.problems) > 5 else ""
        super().__init__(f"{self.path}: {shown}{more}")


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
    return json.dumps(project_to_dict(project), indent=1, ensure_ascii=False, allow_nan=False) + "\n"


def save_project(project: Project, path, keep_backup: bool = True) -> Path:
    """Save atomically; the previous file becomes ``path + '.bak'``."""
    path = Path(path)
    try:
        text = dumps(project)
    except ValueError as exc:  # NaN or infinity somewhere in the document
        raise ProjectFileError(path, [f"cannot save: {exc}"]) from exc
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp makes the file 0600: give the project the previous file's mode, or the umask's
        if path.exists():
            os.chmod(tmp, path.stat().st_mode & 0o7777)
        else:
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)
        if keep_backup and path.exists():
            backup = path.with_name(path.name + ".bak")
            fdb, tmpb = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".bak.tmp", dir=folder)
            os.close(fdb)
            shutil.copy2(path, tmpb)
            os.replace(tmpb, backup)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise ProjectFileError(path, [f"cannot save: {exc.strerror or exc}"]) from exc
    _fsync_dir(folder)
    log.info("saved %s", path)
    return path


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- read
def load_project(path) -> Project:
    """Read, migrate and validate a project file; raise ProjectFileError listing every problem."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ProjectFileError(path, [f"cannot read: {exc.strerror or exc}"]) from None
    return loads(raw, path)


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
        doc = migrations.migrate(doc)
    except migrations.MigrationError as exc:
        raise ProjectFileError(path, [str(exc)]) from None
    v = _Validator()
    project = v.project(doc)
    if v.problems:
        raise ProjectFileError(path, v.problems)
    return project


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
            self.bad(where, f"{val!r} is not one of {', '.join(choices)}")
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
                    self.bad(f"cameras[{i}].id", f"duplicate camera id {cam.id!r}")
                p.cameras[cam.id] = cam
        self.camera_ids = set(p.cameras) | {c.get("id") for c in doc.get("cameras", []) if isinstance(c, dict)} \
            if isinstance(doc.get("cameras"), list) else set(p.cameras)
        seen_photos: set[str] = set()
        for i, ph in enumerate(self.lst(doc, "photos", "photos")):
            photo = self.photo(ph, f"photos[{i}]", p)
            if photo is not None:
                if photo.id in seen_photos:
                    self.bad(f"photos[{i}].id", f"duplicate photo id {photo.id!r}")
                seen_photos.add(photo.id)
                p.photos.append(photo)
        for i, g in enumerate(self.lst(doc, "points", "points")):
            gp = self.point(g, f"points[{i}]")
            if gp is not None:
                if gp.id in p.points:
                    self.bad(f"points[{i}].id", f"duplicate point id {gp.id!r}")
                p.points[gp.id] = gp
        res = self.obj(doc, "results", "results", required=False)
        p.results = res if res is not None else {}
        return p

    def settings(self, d: dict) -> Settings:
        s = Settings()
        for name, f in Settings.__dataclass_fields__.items():
            if name not in d:
                continue
            where = f"settings.{name}"
            default = getattr(s, name)
            if f.type in ("float", float):
                val = self.num(d, name, where, default=default)
            elif f.type in ("Optional[float]",):
                val = self.num(d, name, where, optional_null=True, default=default)
            elif f.type in ("int", int):
                val = self.integer(d, name, where, default=default)
            elif f.type in ("bool", bool):
                val = self.boolean(d, name, where, default)
            else:
                choices = {"method": METHODS, "io_model": IO_MODELS}.get(name)
                val = self.string(d, name, where, choices=choices, default=default)
            setattr(s, name, val)
        if s.image_sigma_um <= 0:
            self.bad("settings.image_sigma_um", "must be positive")
            s.image_sigma_um = Settings.image_sigma_um
        if not 0 < s.snooping_alpha < 1:
            self.bad("settings.snooping_alpha", "must lie between 0 and 1")
            s.snooping_alpha = Settings.snooping_alpha
        if s.max_iterations < 1:
            self.bad("settings.max_iterations", "must be at least 1")
        if s.strip_polynomial_degree not in (0, 1, 2, 3):
            self.bad("settings.strip_polynomial_degree", "must be 0, 1, 2 or 3")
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
            self.bad(f"{where}.camera", f"no camera {cam!r}")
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
            mm = self.measurement(m, f"{where}.measurements[{j}]")
            if mm is not None:
                key = (mm.point_id, mm.kind == "fiducial")
                if key in seen:
                    self.bad(f"{where}.measurements[{j}].point", f"point {mm.point_id!r} measured twice on photo {pid!r}")
                seen.add(key)
                photo.measurements.append(mm)
        return photo

    def measurement(self, m, where) -> Optional[Measurement]:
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
                sig[i] = v
        need = {"control": (0, 1, 2), "check": (0, 1, 2), "horizontal": (0, 1), "vertical": (2,), "tie": ()}.get(role, ())
        for i in need:
            if xyz[i] is None and f"{where}.{'XYZ'[i]}: not a number" not in self.problems:
                self.bad(f"{where}.{'XYZ'[i]}", f"a {role} point needs this coordinate")
        if len(self.problems) > n:
            return None
        return GroundPoint(id=gid, X=xyz[0], Y=xyz[1], Z=xyz[2], sigma_m=tuple(sig), role=role,
                           name=self.string(g, "name", f"{where}.name", required=False))


def load_or_none(path) -> tuple[Optional[Project], Optional[str]]:
    """Convenience for front ends: (project, None) or (None, message)."""
    try:
        return load_project(path), None
    except ProjectFileError as exc:
        return None, str(exc)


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
