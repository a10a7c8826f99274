"""The controller: owns the Project and its QUndoStack; widgets request, it decides.

Widgets never touch the document. They call the controller's request methods
(``place``, ``move``, ``delete``, ``rename``, ``push``...); the controller turns each
into a ``core.commands`` command, applies it once to check that the document accepts
it, and pushes it on the undo stack. The document's own events
(``project.events``) are re-emitted as the Qt signal ``document_changed``, from
which every view refreshes.
"""
from __future__ import annotations

import logging
import os
from dataclasses import replace
from pathlib import Path
from typing import Callable, Optional

from PySide6.QtCore import QObject, Signal
from PySide6.QtGui import QUndoStack

from triplet_at.core.commands import (
    AddMeasurement,
    Command,
    CommandError,
    Macro,
    MoveMeasurement,
    RemoveMeasurement,
    RenamePoint,
    SetAttributes,
    SetResults,
    STRUCTURE_CHANGES,
)
from triplet_at.core.formats.lines import measurement_kind
from triplet_at.core.model import Change, ChangeKind, Measurement, Photo, Project
from triplet_at.core.project_file import (
    ProjectChangedError,
    ProjectFileError,
    file_fingerprint,
    images_outside_folder,
    load_project,
    outside_images_message,
    save_project,
)

from triplet_at.app.gui.plain_text import elide, is_file
from triplet_at.app.gui.undo import CoreUndoCommand

log = logging.getLogger(__name__)

MODES = ("navigate", "measure", "fiducial")


class ProjectController(QObject):
    """The document, its undo stack, the current photo/point/mode and the last solve."""

    project_replaced = Signal()
    document_changed = Signal(object)  # core.model.Change
    current_photo_changed = Signal(str)
    current_point_changed = Signal(str)
    mode_changed = Signal(str)
    modified_changed = Signal(bool)
    path_changed = Signal(str)
    message = Signal(str, str)  # level ("info", "warning", "error"), text
    report_changed = Signal()

    def __init__(self, parent: Optional[QObject] = None):
        super().__init__(parent)
        self.project = Project()
        self.path: Optional[Path] = None
        self.stack = QUndoStack(self)
        self.stack.cleanChanged.connect(self._on_clean_changed)
        self.report = None  # the last SolveReport of this session (in memory: EO for predictions)
        self.current_photo_id: str = ""
        self.current_point_id: str = ""
        self.mode = "navigate"
        self._drag_serial = 0
        self._disk_fingerprint: Optional[str] = None  # the file's SHA-256 when opened or saved (compare-and-swap)
        self._results_unsaved = False  # an automatic re-solve stored its results after the last save
        self.snap_template_photo = ""  # the photo whose ray snapping matches from ("": the best-checked)
        self.last_refusal = ""  # why the last refused command was refused (dialogs show it next to their fields)
        self._recovered = False  # the document came from a recovery file: unsaved although the stack is clean
        # Asked before a destructive step; the window installs a dialog, tests a stub.
        self.confirm: Callable[[str], bool] = lambda question: True
        self._attach(self.project)

    # ------------------------------------------------------------------ document
    def _attach(self, project: Project) -> None:
        project.events.connect(self._on_change)

    def _on_change(self, change: Change) -> None:
        self.document_changed.emit(change)
        if change.what in STRUCTURE_CHANGES:  # photos, cameras or the whole content: the views rebuild
            if self.current_photo_id not in self.project.photo_ids():
                self.current_photo_id = self.project.photos[0].id if self.project.photos else ""
                self.current_photo_changed.emit(self.current_photo_id)
            self.project_replaced.emit()

    def replace_project(self, project: Project, path: Optional[Path], recovered: bool = False) -> None:
        """Make ``project`` the document (a fresh undo stack)."""
        try:
            self.project.events.disconnect(self._on_change)
        except ValueError:
            pass
        self.stack.clear()
        self.project = project
        self.path = Path(path) if path else None
        self.report = None
        self._recovered = recovered
        self._results_unsaved = False
        self._attach(project)
        self.current_photo_id = project.photos[0].id if project.photos else ""
        self.current_point_id = ""
        self.project_replaced.emit()
        self.path_changed.emit(str(self.path or ""))
        self.modified_changed.emit(self.is_modified())
        self.current_photo_changed.emit(self.current_photo_id)
        self.current_point_changed.emit("")

    def _on_clean_changed(self, _clean: bool) -> None:
        try:
            self.modified_changed.emit(self.is_modified())
        except RuntimeError:  # the stack emits while it is destroyed with the window
            pass

    def is_modified(self) -> bool:
        return self._recovered or self._results_unsaved or not self.stack.isClean()

    def new_project(self) -> None:
        self.replace_project(Project(), None)

    def open_project(self, path, recovered_from: Optional[Path] = None) -> bool:
        """Load ``path`` (or its recovery file); False with an error message if it cannot be read."""
        path = Path(path)
        source = recovered_from or path
        try:
            project = load_project(source)
        except ProjectFileError as exc:
            problems = "\n".join(f"• {p}" for p in exc.problems[:30])
            more = f"\n… and {len(exc.problems) - 30} more" if len(exc.problems) > 30 else ""
            self.message.emit("error", f"Cannot open {source}:\n{problems}{more}")
            log.error("cannot open %s: %s", source, exc)
            return False
        self.replace_project(project, path, recovered=recovered_from is not None)
        self._disk_fingerprint = _fingerprint_or_none(path)
        outside = images_outside_folder(project, path)
        if outside:
            self.message.emit("warning", outside_images_message(outside))
        log.info("opened %s%s", path, f" (recovered from {recovered_from})" if recovered_from else "")
        missing = self.missing_images()
        if missing:
            names = ", ".join(f"{elide(pid, 60)} ({elide(img, 100)})" for pid, img in missing[:20])
            log.warning("images not found: %s", names)
        return True

    def save(self, path=None) -> bool:
        """Save atomically to ``path`` (or the current path); errors become a message."""
        target = Path(path) if path else self.path
        if target is None:
            self.message.emit("error", "The project has no file name yet: use Save As.")
            return False
        project = self.project
        if path is not None and self.path is not None and Path(path).resolve().parent != self.path.resolve().parent:
            project = self._rebased_copy(Path(path))
        same_file = self.path is not None and _same_file(target, self.path)
        expect = {"expect_fingerprint": self._disk_fingerprint} if same_file and self._disk_fingerprint else {}
        try:
            try:
                save_project(project, target, **expect)
            except ProjectChangedError:
                if not self.confirm(f"{target} was changed on disk by another program since it was opened.\n"
                                    "Overwrite it with this version?"):
                    self.message.emit("warning", f"{target} changed on disk: not saved (reopen it, or Save As)")
                    return False
                save_project(project, target)
        except ProjectFileError as exc:
            self.message.emit("error", str(exc))
            log.error("%s", exc)
            return False
        self._disk_fingerprint = _fingerprint_or_none(target)
        if project is not self.project:  # image paths rebased to the new folder: reload that document
            self.project.events.disconnect(self._on_change)
            self.project = project
            self._attach(project)
            self.stack.clear()
            self.project_replaced.emit()
        self.path = target
        self._recovered = False
        self._results_unsaved = False
        self.stack.setClean()
        self.modified_changed.emit(False)
        self.path_changed.emit(str(target))
        log.info("saved %s", target)
        return True

    def _rebased_copy(self, new_path: Path) -> Project:
        """A copy whose relative image paths still point at the same files from ``new_path``'s folder."""
        copy = self.project.copy()
        for photo in copy.photos:
            resolved = self.image_path(photo)
            if resolved is not None and photo.image and not os.path.isabs(photo.image):
                photo.image = os.path.relpath(resolved, new_path.resolve().parent)
        return copy

    # ------------------------------------------------------------------ commands
    def push(self, command: Command) -> bool:
        """Apply ``command`` and put it on the undo stack; a refused command becomes a message."""
        try:
            command.do(self.project)
        except (CommandError, KeyError, ValueError) as exc:
            text = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
            self.last_refusal = f"{command.text}: {text}"
            self.message.emit("warning", self.last_refusal)
            log.warning("%s refused: %s", command.text, text)
            return False
        self.stack.push(CoreUndoCommand(self.project, command))
        return True

    # ------------------------------------------------------------------ current state
    def set_current_photo(self, photo_id: str) -> None:
        if photo_id != self.current_photo_id and (not photo_id or photo_id in self.project.photo_ids()):
            self.current_photo_id = photo_id
            self.current_photo_changed.emit(photo_id)

    def current_photo(self) -> Optional[Photo]:
        try:
            return self.project.photo(self.current_photo_id)
        except KeyError:
            return None

    def step_photo(self, delta: int) -> None:
        """Next (+1) or previous (-1) photo in flight order, strip after strip."""
        ids = [p.id for strip in self.project.strips() for p in strip]
        if not ids:
            return
        i = ids.index(self.current_photo_id) if self.current_photo_id in ids else 0
        self.set_current_photo(ids[max(0, min(len(ids) - 1, i + delta))])

    def neighbours(self, photo_id: str) -> list[str]:
        """The photo and its neighbours in its strip (a triplet where there are three)."""
        for strip in self.project.strips():
            ids = [p.id for p in strip]
            if photo_id in ids:
                i = ids.index(photo_id)
                lo = max(0, min(i - 1, len(ids) - 3))
                return ids[lo:lo + 3]
        return [photo_id] if photo_id else []

    def set_current_point(self, point_id: str) -> None:
        point_id = point_id.strip()
        if point_id != self.current_point_id:
            self.current_point_id = point_id
            self.current_point_changed.emit(point_id)

    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r} (one of {', '.join(MODES)})")
        if mode != self.mode:
            self.mode = mode
            self.mode_changed.emit(mode)

    def next_free_point_id(self) -> str:
        """One more than the largest numeric point id (measured or ground); '1' if none."""
        ids = {m.point_id for _, m in self.project.iter_measurements()} | set(self.project.points)
        numbers = [int(i) for i in ids if i.isdigit()]
        n = max(numbers) + 1 if numbers else 1
        while str(n) in ids:
            n += 1
        return str(n)

    # ------------------------------------------------------------------ measuring
    def place(self, photo_id: str, x: float, y: float) -> bool:
        """A click on a photo: a measurement in measure mode, the next fiducial in fiducial mode."""
        if self.mode == "fiducial":
            return self.place_fiducial(photo_id, x, y)
        if self.mode != "measure":
            return False
        photo = self.project.photo(photo_id)
        point_id = self.current_point_id
        if point_id and photo.find(point_id, "tie") is not None:
            # the photo holds the current point already: the click re-measures it (one undo step),
            # never a new id behind the operator's back (Ctrl+I continues with the next free id)
            self._drag_serial += 1
            return self.push(MoveMeasurement(photo_id, point_id, float(x), float(y),
                                             label=f"re-measure {point_id} on {photo_id}"))
        if not point_id:
            point_id = self.next_free_point_id()
            self.set_current_point(point_id)
        m = Measurement(point_id=point_id, x=float(x), y=float(y), unit="px",
                        kind=measurement_kind(self.project.point_role(point_id)))
        return self.push(AddMeasurement(photo_id, m))

    def next_fiducial(self, photo_id: str) -> Optional[str]:
        photo = self.project.photo(photo_id)
        cam = self.project.cameras.get(photo.camera_id)
        if cam is None:
            return None
        for fid in cam.fiducials_mm:
            if photo.find(fid, "fiducial") is None:
                return fid
        return None

    def place_fiducial(self, photo_id: str, x: float, y: float) -> bool:
        fid = self.next_fiducial(photo_id)
        if fid is None:
            photo = self.project.photo(photo_id)
            cam = self.project.cameras.get(photo.camera_id)
            if cam is None or not cam.fiducials_mm:
                self.message.emit("warning", f"camera of photo {photo_id} has no calibrated fiducials")
            else:
                self.message.emit("info", f"all fiducials of photo {photo_id} are measured (drag one to re-measure)")
            return False
        m = Measurement(point_id=fid, x=float(x), y=float(y), unit="px", kind="fiducial")
        return self.push(AddMeasurement(photo_id, m))

    def _is_fiducial(self, photo_id: str, point_id: str) -> bool:
        photo = self.project.photo(photo_id)
        has_fid = photo.find(point_id, "fiducial") is not None
        has_point = photo.find(point_id, "tie") is not None
        return has_fid and (self.mode == "fiducial" or not has_point)

    def move(self, photo_id: str, point_id: str, x: float, y: float, final: bool = True) -> bool:
        """A drag of a mark: every move of one drag merges into one undo step; ``final`` ends it."""
        ok = self.push(MoveMeasurement(photo_id, point_id, float(x), float(y),
                                       fiducial=self._is_fiducial(photo_id, point_id),
                                       merge_key=("drag", self._drag_serial)))
        if final:
            self._drag_serial += 1
        return ok

    def nudge(self, photo_id: str, point_id: str, dx: float, dy: float) -> bool:
        photo = self.project.photo(photo_id)
        fid = self._is_fiducial(photo_id, point_id)
        m = photo.find(point_id, "fiducial" if fid else "tie")
        if m is None:
            return False
        self._drag_serial += 1  # a nudge never merges with a drag before it
        return self.push(MoveMeasurement(photo_id, point_id, m.x + dx, m.y + dy, fiducial=fid,
                                         label=f"nudge {point_id} on {photo_id} by ({dx:+.2g}, {dy:+.2g}) px"))

    def delete(self, photo_id: str, point_id: str) -> bool:
        return self.push(RemoveMeasurement(photo_id, point_id, fiducial=self._is_fiducial(photo_id, point_id)))

    def rename(self, photo_id: Optional[str], old_id: str, new_id: str) -> bool:
        """Rename a point (on one photo, or everywhere), after asking: it says where the point is measured."""
        on = [p.id for p in self.project.photos if p.find(old_id, "tie") is not None]
        if photo_id is None and (on or old_id in self.project.points):
            ground = " and is a ground point" if old_id in self.project.points else ""
            question = (f"Rename point {old_id} to {new_id.strip()} everywhere?\n\nIt is measured on {len(on)} "
                        f"photo(s){': ' + ', '.join(on[:8]) + (' …' if len(on) > 8 else '') if on else ''}{ground}.")
        elif photo_id is not None:
            question = (f"Rename point {old_id} to {new_id.strip()} on photo {photo_id} only?\n\n{old_id} is "
                        f"measured on {len(on)} photo(s); the others keep the old id.")
        else:
            question = ""
        if question and not self.confirm(question):
            self.message.emit("info", f"rename of {old_id} cancelled")
            return False
        ok = self.push(RenamePoint(old_id, new_id.strip(), photo_id))
        if ok and self.current_point_id == old_id:
            self.set_current_point(new_id.strip())
        return ok

    def edit_measurement(self, photo_id: str, point_id: str, fiducial: bool, **fields) -> bool:
        """Change fields of a measurement other than x, y (unit, sigma, kind): remove + add as one step."""
        photo = self.project.photo(photo_id)
        m = photo.find(point_id, "fiducial" if fiducial else "tie")
        if m is None:
            return False
        new = replace(m, **fields)
        what = ", ".join(fields)
        return self.push(Macro([RemoveMeasurement(photo_id, point_id, fiducial), AddMeasurement(photo_id, new)],
                               label=f"change {what} of {point_id} on {photo_id}"))

    # ------------------------------------------------------------------ interior orientation
    def interior(self, photo_id: str):
        """The interior orientation of a photo from its measured fiducials, or (None, reason)."""
        try:
            photo = self.project.photo(photo_id)
        except KeyError:
            return None, "no photo"
        cam = self.project.cameras.get(photo.camera_id)
        if cam is None or not cam.fiducials_mm:
            return None, "the camera has no calibrated fiducials"
        fids = [m for m in photo.fiducials() if m.active and m.point_id in cam.fiducials_mm]
        needed = {"similarity": 2, "affine": 3, "projective": 4}.get(self.project.settings.io_model, 3)
        if len(fids) < needed:
            return None, f"{len(fids)} of {len(cam.fiducials_mm)} fiducials measured ({needed} needed for {self.project.settings.io_model})"
        try:
            from triplet_at.core.interior import interior_orientation
        except ImportError:
            return None, "interior orientation is not available in this build"
        try:
            return interior_orientation(cam, photo, self.project.settings.io_model), ""
        except Exception as exc:  # noqa: BLE001 - any failure is shown, not raised
            return None, str(exc)

    # ------------------------------------------------------------------ images
    def project_folder(self) -> Path:
        return self.path.resolve().parent if self.path else Path.cwd()

    def image_path(self, photo: Photo) -> Optional[Path]:
        if not photo.image:
            return None
        p = Path(photo.image)
        return p if p.is_absolute() else self.project_folder() / p

    def missing_images(self) -> list[tuple[str, str]]:
        """(photo id, image path) of every photo whose image file is not found."""
        out = []
        for photo in self.project.photos:
            p = self.image_path(photo)
            if p is not None and not is_file(p):  # a 5000-character path is missing, not a traceback
                out.append((photo.id, photo.image))
        return out

    def relocate_images(self, folder) -> int:
        """Point every missing image at a file of the same name in ``folder``; one undo step."""
        folder = Path(folder)
        commands = []
        for photo_id, image in self.missing_images():
            candidate = folder / Path(image.replace("\\", "/")).name
            if candidate.is_file():
                new = os.path.relpath(candidate.resolve(), self.project_folder()) if self.path else str(candidate.resolve())
                commands.append(SetAttributes(f"photo:{photo_id}", {"image": new}))
        if not commands:
            self.message.emit("warning", f"none of the missing images is in {folder}")
            return 0
        self.push(Macro(commands, label=f"relocate {len(commands)} image(s) to {folder}"))
        still = self.missing_images()
        if still:
            self.message.emit("warning", "still missing: " + ", ".join(pid for pid, _ in still))
        return len(commands)

    # ------------------------------------------------------------------ solve results
    def store_report(self, method: str, report) -> None:
        """Keep the report (EO for predictions) and store its summary in the document, undoably.

        The summary carries the document's input digest (``core.solve_state``), so that a later
        edit marks it stale."""
        from triplet_at.core.solve_state import stamp

        self.report = report
        self.push(SetResults(method, stamp(self.project, report.summary())))
        self.report_changed.emit()

    def store_quietly(self, method: str, report) -> None:
        """Store an automatic re-solve's summary in the document, not as an undo step of its own:
        it belongs to the edit on top of the stack that caused it (undoing that edit brings back
        the result stored before). A stored result solved from this very state is kept as it is
        (same input, same solution): so undoing back to the saved state leaves the document clean."""
        from triplet_at.core.solve_state import DIGEST_KEY, stamp

        summary = stamp(self.project, report.summary())
        stored = self.project.results.get(method)
        if isinstance(stored, dict) and stored.get(DIGEST_KEY) == summary[DIGEST_KEY]:
            return
        if self.stack.isClean():  # the file holds another result for this state: modified until saved
            self._results_unsaved = True
        top = self.stack.command(self.stack.index() - 1) if self.stack.index() > 0 else None
        if isinstance(top, CoreUndoCommand):
            top.attach_result(method, summary)
        else:
            self.project.results[method] = summary
            self.project.events.emit(Change(ChangeKind.RESULTS_CHANGED))
        self.modified_changed.emit(self.is_modified())

    def result_states(self) -> dict:
        """{method: stale True/False/None} of the stored results (``core.solve_state``)."""
        from triplet_at.core.solve_state import result_states

        return result_states(self.project)


def _fingerprint_or_none(path) -> Optional[str]:
    try:
        return file_fingerprint(path) if path else None
    except ProjectFileError:
        return None


def _same_file(a: Path, b: Path) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False
