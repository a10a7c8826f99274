"""Run a solve off the GUI thread: a QObject worker moved to a QThread.

The worker solves a deep copy of the project (``Project.copy()``), so the operator
may keep editing while it runs; the result comes back as a signal and the window
stores it through ``SetResults``. ``progress(fraction, text)`` is relayed from the
core's stage boundaries; Cancel sets a flag the core polls (``cancelled()``).
Any exception becomes ``failed(message)``: never a crash, never a frozen window.
"""
from __future__ import annotations

import logging
import threading
from typing import Callable, Optional

from PySide6.QtCore import QObject, QThread, Signal, Slot

from triplet_at.core.errors import TripletError
from triplet_at.core.model import Project

log = logging.getLogger(__name__)


def _default_solve(project, method, progress=None, cancelled=None):
    from triplet_at.core.solve import solve_project

    return solve_project(project, method, progress=progress, cancelled=cancelled)


class SolveWorker(QObject):
    """Does the solve in whatever thread it lives in; talks only through signals."""

    progress = Signal(float, str)
    finished = Signal(object)  # the SolveReport
    failed = Signal(str)
    cancelled = Signal()

    def __init__(self, project: Project, method: str, solve: Optional[Callable] = None):
        super().__init__()
        self.project = project
        self.method = method
        self.solve = solve or _default_solve
        self._cancel = threading.Event()

    def cancel(self) -> None:
        """Thread-safe: the solve stops at its next stage boundary."""
        self._cancel.set()

    @Slot()
    def run(self) -> None:
        try:
            report = self.solve(self.project, self.method,
                                progress=lambda f, text="": self.progress.emit(float(f), str(text)),
                                cancelled=self._cancel.is_set)
        except Exception as exc:  # noqa: BLE001 - every failure reaches the operator as a message
            if self._cancel.is_set():
                self.cancelled.emit()
                return
            name = type(exc).__name__
            text = str(exc) or name
            if not isinstance(exc, TripletError):  # a bug: logged with its traceback
                log.exception("solve %s failed", self.method)
                text = f"{name}: {text}"
            self.failed.emit(text)
            return
        if self._cancel.is_set():
            self.cancelled.emit()
        else:
            self.finished.emit(report)


class SolveRunner(QObject):
    """Owns one worker and its thread; emits ``done`` after the thread has stopped."""

    progress = Signal(float, str)
    succeeded = Signal(str, object)  # method, report
    failed = Signal(str, str)  # method, message
    cancelled = Signal(str)
    done = Signal()

    def __init__(self, project: Project, method: str, solve: Optional[Callable] = None, parent=None):
        super().__init__(parent)
        self.method = method
        self.thread = QThread()
        self.thread.setObjectName(f"solve-{method}")
        self.worker = SolveWorker(project.copy(), method, solve)
        self.worker.moveToThread(self.thread)
        self.thread.started.connect(self.worker.run)
        # Bound slots of this GUI-thread object: the worker's signals arrive queued.
        self.worker.progress.connect(self._on_progress)
        self.worker.finished.connect(self._on_finished)
        self.worker.failed.connect(self._on_failed)
        self.worker.cancelled.connect(self._on_cancelled)
        self.running = False

    def start(self) -> None:
        self.running = True
        self.thread.start()

    def cancel(self) -> None:
        self.worker.cancel()

    @Slot(float, str)
    def _on_progress(self, fraction: float, text: str) -> None:
        self.progress.emit(fraction, text)

    @Slot(object)
    def _on_finished(self, report) -> None:
        self._end(self.succeeded.emit, self.method, report)

    @Slot(str)
    def _on_failed(self, text: str) -> None:
        self._end(self.failed.emit, self.method, text)

    @Slot()
    def _on_cancelled(self) -> None:
        self._end(self.cancelled.emit, self.method)

    def _end(self, emit, *args) -> None:
        self.thread.quit()
        self.thread.wait()
        self.running = False
        emit(*args)
        self.done.emit()

    def wait(self, ms: int = 10000) -> bool:
        """Block until the thread stops (closing the window while a solve runs)."""
        self.worker.cancel()
        self.thread.quit()
        return self.thread.wait(ms)
