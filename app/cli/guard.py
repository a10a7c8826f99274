"""Limits and safe saves for the command line's `solve`: a time limit the user sets
(``--max-seconds``) and the locked compare-and-swap store of ``--save``.

* ``time_limit(seconds)`` yields a ``cancelled()`` for the solver's stage boundaries
  and, as a backstop inside a long stage, an alarm that interrupts the main thread a
  little after the deadline; either ends in ``SolveTimeout`` (one line, nothing written).
* ``store_results(path, loaded, method, summary)`` reads the project again under the
  folder lock (unless the file's bytes are still those the solve read), checks that its
  data (all but the stored results) is still what was solved, adds the results and saves:
  two ``solve --save`` at once both keep their results, and a project edited meanwhile is
  not overwritten by an outdated solve.
"""
from __future__ import annotations

import copy

import signal
import threading
import time
from contextlib import contextmanager
from typing import Optional

GRACE_S = 2.0  # the alarm strikes this long after the deadline when no stage boundary came


class SolveTimeout(Exception):
    """The solve ran past ``--max-seconds``; nothing was saved or exported."""


@contextmanager
def time_limit(seconds: Optional[float]):
    """``with time_limit(s) as cancelled: solve_project(..., cancelled=cancelled)``."""
    if seconds is None:
        yield None
        return
    if not seconds > 0:
        raise SolveTimeout(f"--max-seconds {seconds} must be a positive number of seconds")
    deadline = time.monotonic() + seconds

    def cancelled() -> bool:
        return time.monotonic() > deadline

    def on_alarm(signum, frame):
        raise SolveTimeout(f"the solve ran past --max-seconds {seconds:g} s and was stopped; nothing saved")

    use_alarm = threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer")
    if use_alarm:
        old = signal.signal(signal.SIGALRM, on_alarm)
        signal.setitimer(signal.ITIMER_REAL, seconds + GRACE_S)
    try:
        yield cancelled
    except SolveTimeout:
        raise
    except Exception as exc:
        if cancelled():  # the solver stopped at a stage boundary because of the deadline
            raise SolveTimeout(f"the solve ran past --max-seconds {seconds:g} s and was stopped "
                               f"({exc}); nothing saved") from None
        raise
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)


def store_results(path, loaded: dict, method: str, summary: dict, settings=None, commands=(), solved=None):
    """Store ``summary`` as the ``method`` results of the project file ``path`` (locked
    read-modify-write); ProjectFileError if its data changed since it was ``loaded``
    (``core.project_file.content_without_results`` of the solved project). ``settings``: the
    settings the solve ran with (the expert options of ``solve``), stored with the results; ``commands``:
    further ``core.commands`` applied with them (e.g. the calibrated cameras written back).

    ``solved``: (fingerprint, project) -- the solved project itself and the fingerprint of the file
    it was loaded from (``load_project_with_fingerprint``): while the file is unchanged, that project is
    stored (its data checked against ``loaded`` all the same) and the file is not read again."""
    from triplet_at.core.commands import SetResults
    from triplet_at.core.project_file import ProjectChangedError, content_without_results, update_project

    def change(fresh):
        now = content_without_results(fresh)
        if solved is not None and fresh is solved[1] and settings is not None:
            now["settings"] = loaded.get("settings")  # its settings are this solve's, stored below
        if now != loaded:
            raise ProjectChangedError(path, ["changed on disk while it was being solved; the results are not "
                                             "saved (solve again)"])
        if settings is not None:
            fresh.settings = copy.deepcopy(settings)
        SetResults(method, summary).do(fresh)
        for command in commands:
            command.do(fresh)

    return update_project(path, change, known=solved)
