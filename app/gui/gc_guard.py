"""Python's cyclic garbage collector, run from the GUI thread only.

A collection that starts in a worker thread (the solve, an image pyramid's build) can free Qt objects
there: PySide then destroys a QObject off its thread and waits for the GIL inside the destructor, which
deadlocked the test suite (seen: the solve worker in ``QObject::~QObject`` while the pyramid thread held
libvips' lock). As pyqtgraph recommends, automatic collection is switched off once a window exists and
the generations are collected on a timer of the GUI thread (``pyqtgraph.util.garbage_collector``).
"""
from __future__ import annotations

_guard = None


def install(interval_s: float = 1.0):
    """Start the GUI-thread collector (once per process); returns it."""
    global _guard
    if _guard is None:
        from pyqtgraph.util.garbage_collector import GarbageCollector

        _guard = GarbageCollector(interval=interval_s)
    return _guard


def collect_now() -> None:
    """Collect what the thresholds call for, now, in the calling (GUI) thread."""
    if _guard is not None:
        _guard.check()
