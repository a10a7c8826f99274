"""The one base class of every error the user should see as a message (not a traceback).

A :class:`TripletError` carries its ``problems`` (one line each, the first names the file, photo
or point); its text is the first few joined, "... (and N more)". The front ends catch this class:
the CLI prints ``triplet-at: error: ...`` and exits 1, the GUI shows a message; anything else is a
bug and is logged with its traceback.
"""
from __future__ import annotations

from typing import Iterable, Optional

SHOWN_PROBLEMS = 5  # problems joined into the one-line message


def format_problems(problems: Iterable[str], limit: int = SHOWN_PROBLEMS, separator: str = "; ") -> str:
    """The first ``limit`` problems joined, then "(and N more)"."""
    problems = list(problems)
    shown = separator.join(problems[:limit])
    more = f" (and {len(problems) - limit} more)" if len(problems) > limit else ""
    return shown + more


class TripletError(Exception):
    """A user-facing error: ``problems`` lists what is wrong, ``str()`` is the one-line message."""

    def __init__(self, message: Optional[str] = None, problems: Optional[Iterable[str]] = None):
        self.problems = list(problems) if problems is not None else ([message] if message else [])
        super().__init__(message if message is not None else format_problems(self.problems))
