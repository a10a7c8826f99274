"""QUndoCommand wrappers around the core's Qt-free commands (``core.commands``).

The controller applies a command once (``do``) to see whether the document accepts
it, then pushes the wrapper, whose first ``redo`` is therefore skipped. The result an
automatic re-solve stores after a command belongs to that command (``attach_result``):
undo takes it back to the result stored before, redo brings it again, so the stack's
clean state is the saved document, results included. Commands that
can merge (``MoveMeasurement`` with a ``merge_key``: a mouse drag) share one Qt id so
QUndoStack offers them to ``mergeWith``; the drag becomes one undo step.
"""
from __future__ import annotations

import logging
from typing import Optional

from PySide6.QtGui import QUndoCommand

from triplet_at.core.commands import Command, MoveMeasurement
from triplet_at.core.model import Change, ChangeKind, Project

log = logging.getLogger(__name__)

MERGEABLE_ID = 1001  # the Qt id of commands that may merge (a drag)


class CoreUndoCommand(QUndoCommand):
    """One core command on the undo stack."""

    def __init__(self, project: Project, command: Command, already_done: bool = True):
        super().__init__(command.text)
        self.project = project
        self.command = command
        self._skip_redo = already_done
        self._results_before: dict[str, Optional[dict]] = {}  # method -> stored summary before (None: none)
        self._results_after: dict[str, dict] = {}  # method -> the re-solve's summary after this command

    def attach_result(self, method: str, summary: dict) -> None:
        """Store ``summary`` (solved from the state this command leaves) as part of this command."""
        results = self.project.results
        self._results_before.setdefault(method, results.get(method))
        self._results_after[method] = summary
        results[method] = summary
        self.project.events.emit(Change(ChangeKind.RESULTS_CHANGED))

    def id(self) -> int:  # noqa: A003 - Qt's name
        if isinstance(self.command, MoveMeasurement) and self.command.merge_key is not None:
            return MERGEABLE_ID
        return -1

    def mergeWith(self, other: QUndoCommand) -> bool:  # noqa: N802 - Qt's name
        if not isinstance(other, CoreUndoCommand):
            return False
        if not self.command.merge_with(other.command):
            return False
        cmd = self.command
        if isinstance(cmd, MoveMeasurement) and cmd._old is not None and (cmd.x, cmd.y) == tuple(cmd._old):
            self.setObsolete(True)  # a drag cancelled back to where it started: no undo step
        return True

    def redo(self) -> None:
        if self._skip_redo:
            self._skip_redo = False
            return
        if self._guarded(self.command.do) and self._results_after:
            self.project.results.update(self._results_after)
            self.project.events.emit(Change(ChangeKind.RESULTS_CHANGED))

    def undo(self) -> None:
        if self._guarded(self.command.undo) and self._results_before:
            for method, summary in self._results_before.items():
                if summary is None:
                    self.project.results.pop(method, None)
                else:
                    self.project.results[method] = summary
            self.project.events.emit(Change(ChangeKind.RESULTS_CHANGED))

    def _guarded(self, step) -> bool:
        # An exception must not cross into Qt's C++ stack frame: log it and mark the
        # command obsolete so the stack drops it rather than replaying a broken step.
        try:
            step(self.project)
        except Exception:  # noqa: BLE001
            log.exception("cannot apply %r", self.command.text)
            self.setObsolete(True)
            return False
        return True
