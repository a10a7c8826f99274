"""Autosave to a recovery file, and the offer to recover after a crash.

While the document has unsaved edits it is written (atomically, by
``core.project_file.save_project``) every ``interval_s`` seconds and after every
``every_edits`` edits to ``<project>.recovery`` next to the project file -- or, for a
project never saved, to ``untitled.recovery.tat`` in the per-user recovery folder
(``app.view.paths.recovery_dir()``, ``$TRIPLET_AT_RECOVERY_DIR`` in tests).
Saving or closing cleanly deletes it; so a recovery file found when a project is
opened is the trace of a crash, and is offered if it is newer than the project.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

from PySide6.QtCore import QObject, QTimer, Signal

from triplet_at.app.view.paths import recovery_dir
from triplet_at.core.project_file import ProjectFileError, save_project

log = logging.getLogger(__name__)


def recovery_path_for(project_path: Optional[Path]) -> Path:
    """Where the recovery copy of a project goes."""
    if project_path is not None:
        p = Path(project_path)
        return p.with_name(p.name + ".recovery")
    return recovery_dir() / "untitled.recovery.tat"


def pending_recovery(project_path) -> Optional[Path]:
    """A recovery file left by a crash for ``project_path`` (newer than the project), or None."""
    rec = recovery_path_for(Path(project_path) if project_path else None)
    if not rec.is_file():
        return None
    if project_path and Path(project_path).is_file() and rec.stat().st_mtime < Path(project_path).stat().st_mtime:
        return None  # the project was saved after the recovery copy: nothing to recover
    return rec


class Autosaver(QObject):
    """Writes the controller's document to its recovery file when there is unsaved work."""

    saved = Signal(str)

    def __init__(self, controller, interval_s: float = 60.0, every_edits: int = 20, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.every_edits = every_edits
        self._edits = 0
        self.timer = QTimer(self)
        self.timer.setInterval(int(interval_s * 1000))
        self.timer.timeout.connect(self.autosave)
        self.timer.start()
        controller.stack.indexChanged.connect(self._on_edit)
        controller.modified_changed.connect(self._on_modified)

    def recovery_path(self) -> Path:
        return recovery_path_for(self.controller.path)

    def _on_edit(self, _index: int) -> None:
        self._edits += 1
        if self.every_edits and self._edits >= self.every_edits:
            self.autosave()

    def _on_modified(self, modified: bool) -> None:
        if not modified:
            self.discard()

    def autosave(self) -> Optional[Path]:
        """Write the recovery file now if there is unsaved work; its path, or None."""
        self._edits = 0
        if not self.controller.is_modified():
            return None
        target = self.recovery_path()
        try:
            save_project(self.controller.project, target, keep_backup=False)
        except ProjectFileError as exc:
            log.warning("autosave failed: %s", exc)
            return None
        log.info("autosaved to %s", target)
        self.saved.emit(str(target))
        return target

    def discard(self) -> None:
        """Delete the recovery file (after a save, or on a clean close)."""
        target = self.recovery_path()
        try:
            target.unlink()
            log.debug("removed %s", target)
        except FileNotFoundError:
            pass
        except OSError as exc:
            log.warning("cannot remove %s: %s", target, exc)

    def stop(self) -> None:
        self.timer.stop()
