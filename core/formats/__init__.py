"""Readers and writers of exchange formats (no Qt). Each raises ``FormatError``
naming the file and line of the first problems it finds."""
import re

LONG_RUN = re.compile(r"[^\s,;:()'\"]{121,}")  # a run of text no message should quote whole
MAX_PROBLEM_CHARS = 400


def one_line(problem: str) -> str:
    """A problem as one line of at most a few hundred characters: newlines become spaces, runs
    longer than 120 characters (a 400-digit number, a 5000-character id) are cut with an ellipsis."""
    text = " ".join(str(problem).split())
    text = LONG_RUN.sub(lambda m: f"{m.group()[:40]}… ({len(m.group())} characters)", text)
    return text if len(text) <= MAX_PROBLEM_CHARS else text[:MAX_PROBLEM_CHARS] + "…"



class FormatError(Exception):
    """A malformed exchange file; ``problems`` are 'file:line[:column]: message' strings."""

    def __init__(self, problems):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = [one_line(p) for p in problems]
        shown = "; ".join(self.problems[:5])
        more = f" (and {len(self.problems) - 5} more)" if len(self.problems) > 5 else ""
        super().__init__(shown + more)
