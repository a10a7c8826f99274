"""Undoable changes of the project document (Qt-free; the GUI wraps them in QUndoCommand).

Every command has ``do(project)``, ``undo(project)`` and ``text``; applying ``do``
then ``undo`` leaves the document equal to what it was. A command emits the
document's change event after each step. ``MoveMeasurement`` commands with the
same ``merge_key`` merge, so that a mouse drag is one undo step.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Optional

from .errors import TripletError
from .model import Camera, Change, ChangeKind, GroundPoint, Measurement, Photo, Project


class CommandError(TripletError):
    """A command that cannot be applied to the document as it is."""


class Command:
    text = "change"

    def do(self, project: Project) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def undo(self, project: Project) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def merge_with(self, other: "Command") -> bool:
        """Absorb ``other`` (applied after self); True if merged."""
        return False


def _index(photo: Photo, point_id: str, fiducial: bool) -> int:
    for i, m in enumerate(photo.measurements):
        if m.point_id == point_id and (m.kind == "fiducial") == fiducial:
            return i
    raise CommandError(f"photo {photo.id}: no measurement of {point_id!r}")


@dataclass
class AddMeasurement(Command):
    photo_id: str
    measurement: Measurement

    @property
    def text(self):
        return f"measure {self.measurement.point_id} on {self.photo_id}"

    def do(self, project):
        photo = project.photo(self.photo_id)
        fid = self.measurement.kind == "fiducial"
        if photo.find(self.measurement.point_id, "fiducial" if fid else "tie") is not None:
            raise CommandError(f"photo {self.photo_id}: {self.measurement.point_id} is already measured")
        photo.measurements.append(copy.copy(self.measurement))
        project.events.emit(Change(ChangeKind.MEASUREMENT_ADDED, self.photo_id, self.measurement.point_id))

    def undo(self, project):
        photo = project.photo(self.photo_id)
        del photo.measurements[_index(photo, self.measurement.point_id, self.measurement.kind == "fiducial")]
        project.events.emit(Change(ChangeKind.MEASUREMENT_REMOVED, self.photo_id, self.measurement.point_id))


@dataclass
class RemoveMeasurement(Command):
    photo_id: str
    point_id: str
    fiducial: bool = False
    _removed: Optional[tuple[int, Measurement]] = field(default=None, repr=False)

    @property
    def text(self):
        return f"delete {self.point_id} on {self.photo_id}"

    def do(self, project):
        photo = project.photo(self.photo_id)
        i = _index(photo, self.point_id, self.fiducial)
        self._removed = (i, photo.measurements.pop(i))
        project.events.emit(Change(ChangeKind.MEASUREMENT_REMOVED, self.photo_id, self.point_id))

    def undo(self, project):
        i, m = self._removed
        project.photo(self.photo_id).measurements.insert(i, m)
        project.events.emit(Change(ChangeKind.MEASUREMENT_ADDED, self.photo_id, self.point_id))


@dataclass
class MoveMeasurement(Command):
    """Re-measure an image point; successive moves with one ``merge_key`` are one step."""

    photo_id: str
    point_id: str
    x: float
    y: float
    fiducial: bool = False
    merge_key: Any = None
    label: Optional[str] = None  # what the undo history shows (default "move P on photo")
    _old: Optional[tuple[float, float]] = field(default=None, repr=False)

    @property
    def text(self):
        return self.label or f"move {self.point_id} on {self.photo_id}"

    def do(self, project):
        photo = project.photo(self.photo_id)
        m = photo.measurements[_index(photo, self.point_id, self.fiducial)]
        if self._old is None:
            self._old = (m.x, m.y)
        m.x, m.y = float(self.x), float(self.y)
        project.events.emit(Change(ChangeKind.MEASUREMENT_MOVED, self.photo_id, self.point_id))

    def undo(self, project):
        photo = project.photo(self.photo_id)
        m = photo.measurements[_index(photo, self.point_id, self.fiducial)]
        m.x, m.y = self._old
        project.events.emit(Change(ChangeKind.MEASUREMENT_MOVED, self.photo_id, self.point_id))

    def merge_with(self, other):
        if (isinstance(other, MoveMeasurement) and self.merge_key is not None and other.merge_key == self.merge_key
                and (other.photo_id, other.point_id, other.fiducial) == (self.photo_id, self.point_id, self.fiducial)):
            self.x, self.y = other.x, other.y
            return True
        return False


@dataclass
class SetMeasurementActive(Command):
    """Accept or reject observations (blunder rejection); a list of (photo, point) at once."""

    items: list[tuple[str, str]]
    active: bool
    _old: list[bool] = field(default_factory=list, repr=False)

    @property
    def text(self):
        what = "activate" if self.active else "reject"
        if len(self.items) == 1:
            return f"{what} {self.items[0][1]} on {self.items[0][0]}"
        return f"{what} {len(self.items)} observations"

    def _ms(self, project):
        out = []
        for photo_id, point_id in self.items:
            photo = project.photo(photo_id)
            out.append(photo.measurements[_index(photo, point_id, False)])
        return out

    def do(self, project):
        ms = self._ms(project)
        self._old = [m.active for m in ms]
        for m in ms:
            m.active = self.active
        for photo_id, point_id in self.items:
            project.events.emit(Change(ChangeKind.MEASUREMENT_STATE, photo_id, point_id))

    def undo(self, project):
        for m, a in zip(self._ms(project), self._old):
            m.active = a
        for photo_id, point_id in self.items:
            project.events.emit(Change(ChangeKind.MEASUREMENT_STATE, photo_id, point_id))


@dataclass
class RenamePoint(Command):
    """Rename a point: on one photo (``photo_id``) or everywhere, ground point included."""

    old_id: str
    new_id: str
    photo_id: Optional[str] = None
    _renamed_ground: bool = field(default=False, repr=False)

    @property
    def text(self):
        return f"rename {self.old_id} to {self.new_id}"

    def _photos(self, project):
        return [project.photo(self.photo_id)] if self.photo_id else list(project.photos)

    def do(self, project):
        if not self.new_id.strip():
            raise CommandError("a point id cannot be empty")
        for photo in self._photos(project):
            if photo.find(self.new_id, "tie") is not None and photo.find(self.old_id, "tie") is not None:
                raise CommandError(f"photo {photo.id}: {self.new_id} is already measured")
        self._swap(project, self.old_id, self.new_id)

    def undo(self, project):
        self._swap(project, self.new_id, self.old_id)

    def _swap(self, project, a, b):
        for photo in self._photos(project):
            for m in photo.measurements:
                if m.point_id == a and m.kind != "fiducial":
                    m.point_id = b
                    project.events.emit(Change(ChangeKind.MEASUREMENT_RENAMED, photo.id, b))
        if self.photo_id is None and a in project.points and b not in project.points:
            gp = project.points.pop(a)
            gp.id = b
            project.points[b] = gp
            project.events.emit(Change(ChangeKind.POINT_CHANGED, None, b))


@dataclass
class SetGroundPoint(Command):
    """Add, replace (``point`` with an existing id) or remove (``point=None``) a ground point."""

    point_id: str
    point: Optional[GroundPoint]
    _old: Optional[GroundPoint] = field(default=None, repr=False)
    _had: bool = field(default=False, repr=False)

    @property
    def text(self):
        return f"{'delete' if self.point is None else 'set'} ground point {self.point_id}"

    def do(self, project):
        self._had = self.point_id in project.points
        self._old = project.points.get(self.point_id)
        if self.point is None:
            project.points.pop(self.point_id, None)
        else:
            project.points[self.point_id] = replace(self.point, id=self.point_id)
        project.events.emit(Change(ChangeKind.POINT_CHANGED, None, self.point_id))

    def undo(self, project):
        if self._had:
            project.points[self.point_id] = self._old
        else:
            project.points.pop(self.point_id, None)
        project.events.emit(Change(ChangeKind.POINT_CHANGED, None, self.point_id))


@dataclass(frozen=True)
class Target:
    """What :class:`SetAttributes` changes: the settings, a camera or a photo (by id)."""

    kind: Literal["settings", "camera", "photo"]
    id: Optional[str] = None

    @classmethod
    def parse(cls, text: "str | Target") -> "Target":
        """``"settings"``, ``"camera:<id>"`` or ``"photo:<id>"`` (or a Target) as a Target."""
        if isinstance(text, Target):
            return text
        kind, _, ident = str(text).partition(":")
        if kind == "settings" and not ident:
            return cls("settings")
        if kind in ("camera", "photo") and ident:
            return cls(kind, ident)
        raise CommandError(f"unknown target {text!r} (settings, camera:<id> or photo:<id>)")

    @property
    def change(self) -> ChangeKind:
        return TARGET_CHANGES[self.kind]

    def __str__(self) -> str:
        return self.kind if self.id is None else f"{self.kind}:{self.id}"


TARGET_CHANGES = {"settings": ChangeKind.SETTINGS_CHANGED, "camera": ChangeKind.CAMERA_CHANGED,
                  "photo": ChangeKind.PHOTO_CHANGED}


@dataclass
class SetAttributes(Command):
    """Change fields of the settings, a camera or a photo: ``target`` is a :class:`Target`
    (or its text ``"settings"``, ``"camera:<id>"``, ``"photo:<id>"``); ``values`` field -> new value."""

    target: Target
    values: dict
    _old: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self.target = Target.parse(self.target)

    @property
    def text(self):
        """The undo history's line: 'change image sigma (µm) of the settings', 'change principal point (mm)
        of camera sxb' (the fields as the dialogs name them, not their names in the file)."""
        from .field_names import field_phrase

        t = self.target
        where = "the settings" if t.kind == "settings" else f"{t.kind} {t.id}"
        return f"change {', '.join(field_phrase(k) for k in self.values)} of {where}"

    def _obj(self, project):
        t = self.target
        if t.kind == "settings":
            return project.settings
        if t.kind == "camera":
            if t.id not in project.cameras:
                raise CommandError(f"no camera {t.id!r}")
            return project.cameras[t.id]
        return project.photo(t.id)

    def _emit(self, project):
        project.events.emit(Change(self.target.change, self.target.id))  # the id rides in the first id field

    def do(self, project):
        obj = self._obj(project)
        for k in self.values:
            if not hasattr(obj, k):
                raise CommandError(f"{self.target} has no field {k!r}")
        self._old = {k: copy.deepcopy(getattr(obj, k)) for k in self.values}
        for k, v in self.values.items():
            setattr(obj, k, copy.deepcopy(v))
        if self.target.kind == "photo" and ("strip" in self.values or "position" in self.values):
            project.sort_photos()
        self._emit(project)

    def undo(self, project):
        obj = self._obj(project)
        for k, v in self._old.items():
            setattr(obj, k, v)
        if self.target.kind == "photo":
            project.sort_photos()
        self._emit(project)


@dataclass
class SetResults(Command):
    """Store the summary of a solve (``method`` -> summary dict) in the document."""

    method: str
    summary: Optional[dict]
    _old: Optional[dict] = field(default=None, repr=False)
    _had: bool = field(default=False, repr=False)

    text = "store solve results"

    def do(self, project):
        self._had = self.method in project.results
        self._old = project.results.get(self.method)
        if self.summary is None:
            project.results.pop(self.method, None)
        else:
            project.results[self.method] = self.summary
        project.events.emit(Change(ChangeKind.RESULTS_CHANGED))

    def undo(self, project):
        if self._had:
            project.results[self.method] = self._old
        else:
            project.results.pop(self.method, None)
        project.events.emit(Change(ChangeKind.RESULTS_CHANGED))


# --------------------------------------------------------------------------- set-up of a project
STRUCTURE_CHANGES = ("photos_changed", "cameras_changed", "content_replaced")  # views rebuild on these


@dataclass
class AddPhotos(Command):
    """Add photos (each with a camera id the project has, or one of ``cameras``, added with them)."""

    photos: list[Photo]
    cameras: list[Camera] = field(default_factory=list)
    _added_cameras: list[str] = field(default_factory=list, repr=False)

    @property
    def text(self):
        return f"add {len(self.photos)} photo(s)" if len(self.photos) != 1 else f"add photo {self.photos[0].id}"

    def do(self, project):
        have = set(project.photo_ids())
        new_cams = {c.id: c for c in self.cameras if c.id not in project.cameras}
        for p in self.photos:
            if not p.id.strip():
                raise CommandError("a photo id cannot be empty")
            if p.id in have:
                raise CommandError(f"photo {p.id} is already in the project")
            if p.camera_id not in project.cameras and p.camera_id not in new_cams:
                raise CommandError(f"photo {p.id}: no camera {p.camera_id!r}")
            have.add(p.id)
        self._added_cameras = list(new_cams)
        for c in new_cams.values():
            project.cameras[c.id] = copy.deepcopy(c)
        project.photos.extend(copy.deepcopy(p) for p in self.photos)
        project.sort_photos()
        project.events.emit(Change(ChangeKind.PHOTOS_CHANGED))

    def undo(self, project):
        ids = {p.id for p in self.photos}
        project.photos[:] = [p for p in project.photos if p.id not in ids]
        for cid in self._added_cameras:
            project.cameras.pop(cid, None)
        project.events.emit(Change(ChangeKind.PHOTOS_CHANGED))


@dataclass
class RemovePhotos(Command):
    """Remove photos (with their measurements)."""

    photo_ids: list[str]
    _removed: list[tuple[int, Photo]] = field(default_factory=list, repr=False)

    @property
    def text(self):
        return f"remove {len(self.photo_ids)} photo(s)" if len(self.photo_ids) != 1 else f"remove photo {self.photo_ids[0]}"

    def do(self, project):
        for pid in self.photo_ids:
            project.photo(pid)  # KeyError names the photo
        ids = set(self.photo_ids)
        self._removed = [(i, p) for i, p in enumerate(project.photos) if p.id in ids]
        project.photos[:] = [p for p in project.photos if p.id not in ids]
        project.events.emit(Change(ChangeKind.PHOTOS_CHANGED))

    def undo(self, project):
        for i, p in self._removed:
            project.photos.insert(i, p)
        project.events.emit(Change(ChangeKind.PHOTOS_CHANGED))


@dataclass
class SetCamera(Command):
    """Add, replace (``camera`` with an existing id) or remove (``camera=None``) a camera.

    A camera still used by a photo cannot be removed; a camera's id is its key, so a
    renamed id is a new camera (``replaces`` moves the photos of the old id over to it)."""

    camera_id: str
    camera: Optional[Camera]
    replaces: Optional[str] = None  # an old id whose photos now use ``camera_id`` (a renamed camera)
    _old: dict = field(default_factory=dict, repr=False)
    _moved: list[str] = field(default_factory=list, repr=False)

    @property
    def text(self):
        if self.camera is None:
            return f"remove camera {self.camera_id}"
        return f"{'edit' if self.replaces or self._old.get(self.camera_id) else 'set'} camera {self.camera_id}"

    def do(self, project):
        if self.camera is None:
            users = [p.id for p in project.photos if p.camera_id == self.camera_id]
            if users:
                raise CommandError(f"camera {self.camera_id} is used by photo(s) {', '.join(users[:5])}")
            if self.camera_id not in project.cameras:
                raise CommandError(f"no camera {self.camera_id!r}")
        if not self.camera_id.strip():
            raise CommandError("a camera id cannot be empty")
        if self.replaces and self.replaces != self.camera_id and self.camera_id in project.cameras:
            raise CommandError(f"camera {self.camera_id} already exists")
        self._old = {k: project.cameras.get(k) for k in {self.camera_id, self.replaces} - {None}}
        if self.camera is None:
            del project.cameras[self.camera_id]
        else:
            if self.replaces and self.replaces != self.camera_id:
                project.cameras.pop(self.replaces, None)
                self._moved = [p.id for p in project.photos if p.camera_id == self.replaces]
                for p in project.photos:
                    if p.camera_id == self.replaces:
                        p.camera_id = self.camera_id
            project.cameras[self.camera_id] = replace(copy.deepcopy(self.camera), id=self.camera_id)
        project.events.emit(Change(ChangeKind.CAMERAS_CHANGED))

    def undo(self, project):
        for k, v in self._old.items():
            if v is None:
                project.cameras.pop(k, None)
            else:
                project.cameras[k] = v
        for pid in self._moved:
            project.photo(pid).camera_id = self.replaces
        self._moved = []
        project.events.emit(Change(ChangeKind.CAMERAS_CHANGED))


@dataclass
class SetStripOrder(Command):
    """The flight order: ``strips`` lists the photo ids of each strip in order (every photo once)."""

    strips: list[list[str]]
    _old: dict = field(default_factory=dict, repr=False)

    text = "change the strip order"

    def do(self, project):
        given = [pid for s in self.strips for pid in s]
        have = set(project.photo_ids())
        from .model import unique_ids

        dup = unique_ids(given)
        if dup:
            raise CommandError(f"photo(s) {', '.join(dup)} given twice in the strip order")
        unknown = [pid for pid in given if pid not in have]
        if unknown:
            raise CommandError(f"no photo(s) {', '.join(unknown)}")
        left = [pid for pid in project.photo_ids() if pid not in set(given)]
        if left:
            raise CommandError(f"photo(s) {', '.join(left)} are in no strip")
        self._old = {p.id: (p.strip, p.position) for p in project.photos}
        for k, strip in enumerate(s for s in self.strips if s):
            for j, pid in enumerate(strip):
                photo = project.photo(pid)
                photo.strip, photo.position = k, j
        project.sort_photos()
        project.events.emit(Change(ChangeKind.PHOTOS_CHANGED))

    def undo(self, project):
        for p in project.photos:
            p.strip, p.position = self._old[p.id]
        project.sort_photos()
        project.events.emit(Change(ChangeKind.PHOTOS_CHANGED))


CONTENT_FIELDS = ("control_crs", "cameras", "photos", "points", "settings", "results")


@dataclass
class ReplaceContent(Command):
    """Make the document's content that of ``new`` (an import's merged copy): one undo step."""

    new: Project
    label: str = "import"
    _old: dict = field(default_factory=dict, repr=False)

    @property
    def text(self):
        return self.label

    def do(self, project):
        self._old = {k: getattr(project, k) for k in CONTENT_FIELDS}
        for k in CONTENT_FIELDS:
            setattr(project, k, copy.deepcopy(getattr(self.new, k)))
        project.events.emit(Change(ChangeKind.CONTENT_REPLACED))

    def undo(self, project):
        for k, v in self._old.items():
            setattr(project, k, v)
        project.events.emit(Change(ChangeKind.CONTENT_REPLACED))


@dataclass
class Macro(Command):
    """Several commands as one undo step."""

    commands: list[Command]
    label: str = "edit"

    @property
    def text(self):
        return self.label

    def do(self, project):
        done = []
        try:
            for c in self.commands:
                c.do(project)
                done.append(c)
        except Exception:
            for c in reversed(done):
                c.undo(project)
            raise

    def undo(self, project):
        for c in reversed(self.commands):
            c.undo(project)


class CommandStack:
    """A Qt-free undo stack (the CLI and tests; the GUI uses QUndoStack)."""

    def __init__(self, project: Project):
        self.project = project
        self._done: list[Command] = []
        self._undone: list[Command] = []
        self.clean_index = 0

    def push(self, command: Command) -> None:
        command.do(self.project)
        self._undone.clear()
        if len(self._done) < self.clean_index:
            self.clean_index = -1  # the saved state can no longer be reached
        if self._done and self._done[-1].merge_with(command):
            return
        self._done.append(command)

    def undo(self) -> bool:
        if not self._done:
            return False
        c = self._done.pop()
        c.undo(self.project)
        self._undone.append(c)
        return True

    def redo(self) -> bool:
        if not self._undone:
            return False
        c = self._undone.pop()
        c.do(self.project)
        self._done.append(c)
        return True

    @property
    def dirty(self) -> bool:
        return len(self._done) != self.clean_index

    def set_clean(self) -> None:
        self.clean_index = len(self._done)
