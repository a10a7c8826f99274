"""The one base class of every error the user should see as a message (not a traceback).

A :class:`TripletError` carries its ``problems`` (one line each, the first names the file, photo
or point); its text is the first few joined, "... (and N more)". The front ends catch this class:
the CLI prints ``triplet-at: error: ...`` and exits 1, the GUI shows a message; anything else is a
bug and is logged with its traceback.
"""
from __future__ import annotations

import re
from typing import Iterable, Optional

SHOWN_PROBLEMS = 5  # problems joined into the one-line message
LONG_RUN = re.compile(r"[^\s,;:()'\"]{121,}")  # a run of text no message should quote whole
MAX_PROBLEM_CHARS = 400


def one_line(problem: str) -> str:
    """A problem as one line of at most a few hundred characters: newlines become spaces, runs
    longer than 120 characters (a 400-digit number, a 5000-character id) are cut with an ellipsis."""
    text = " ".join(str(problem).split())
    text = LONG_RUN.sub(lambda m: f"{m.group()[:40]}… ({len(m.group())} characters)", text)
    return text if len(text) <= MAX_PROBLEM_CHARS else text[:MAX_PROBLEM_CHARS] + "…"


def format_problems(problems: Iterable[str], limit: int = SHOWN_PROBLEMS, separator: str = "; ") -> str:
    """The first ``limit`` problems joined, then "(and N more)"."""
    problems = list(problems)
    shown = separator.join(problems[:limit])
    more = f" (and {len(problems) - limit} more)" if len(problems) > limit else ""
    return shown + more


class TripletError(Exception):
    """A user-facing error: ``problems`` lists what is wrong, ``str()`` is the one-line message."""

    def __init__(self, message: Optional[str] = None, problems: Optional[Iterable[str]] = None):
        problems = list(problems) if problems is not None else ([message] if message else [])
        self.problems = [one_line(p) for p in problems]
        super().__init__(message if message is not None else format_problems(self.problems))
