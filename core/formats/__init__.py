"""Readers and writers of exchange formats (no Qt). Each raises ``FormatError``
naming the file and line of the first problems it finds."""
from ..errors import MAX_PROBLEM_CHARS, LONG_RUN, TripletError, one_line  # noqa: F401 - re-exported


class FormatError(TripletError):
    """A malformed exchange file; ``problems`` are 'file:line[:column]: message' strings."""

    def __init__(self, problems):
        if isinstance(problems, str):
            problems = [problems]
        super().__init__(problems=problems)
