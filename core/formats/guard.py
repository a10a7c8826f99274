"""The guard every import runs in: an unexpected exception inside a reader becomes one line naming
the file, inputs too large are refused, and an imported project is checked by the loader's own
validator (an importer never writes a project that ``load_project`` refuses). Used by the format
registry and by ``csv_import``; imports no reader."""
from __future__ import annotations

import csv
import gc
import logging
from contextlib import contextmanager
from operator import attrgetter
from pathlib import Path
from typing import Callable, Optional

from ..model import Project
from . import FormatError

log = logging.getLogger(__name__)


# What a reader's own checks may miss, turned into one line naming the file (never a traceback).
UNEXPECTED_READ_ERRORS = (ValueError, TypeError, KeyError, IndexError, ArithmeticError, RecursionError,
                          UnicodeError, MemoryError, csv.Error)


@contextmanager
def reader_errors(source):
    """Turn an unexpected exception inside a reader into a one-line FormatError naming ``source``."""
    from .lines import check_size, shorten

    if source is not None and Path(source).is_file():
        check_size(source)
    gc_was_on = gc.isenabled()
    gc.disable()  # millions of small objects and no cycles: the collector's passes would make reading superlinear
    try:
        yield
    except FormatError:
        raise
    except UNEXPECTED_READ_ERRORS as exc:
        log.debug("reading %s", source, exc_info=True)
        what = "too large" if isinstance(exc, MemoryError) else shorten(exc, 100) or type(exc).__name__
        raise FormatError(f"{source}: cannot read ({what})") from None
    finally:
        if gc_was_on:
            # the objects made meanwhile go straight to the oldest generation (freeze, unfreeze): enabled with
            # them in the youngest, the collector's next pass would visit every one of them at once
            gc.freeze()
            gc.unfreeze()
            gc.enable()


@contextmanager
def line_by_line():
    """Every reader inside reads line by line (``lines.FAST_PATH`` off), as it does for a file with a problem."""
    from . import lines

    was = lines.FAST_PATH
    lines.FAST_PATH = False
    try:
        yield
    finally:
        lines.FAST_PATH = was


def checked_import(project: Project, source, reread: Optional[Callable[[], object]] = None) -> Project:
    """``project`` if the loader would accept it, else FormatError with the loader's problems named;
    but first, with ``reread`` (the read that gave ``project``), the file is read again line by line:
    a problem of the file (a point twice on a photo, which a reader's fast path leaves to this check)
    is then named as the reader names it, at its line.
    A photo whose measurements pass ``clean_measurements`` (column by column) goes through the loader's
    check without them, and the points without the points when they pass ``clean_points``: the same
    verdict in a fraction of the time for millions of measurements; and no photo at all when every photo
    passes ``clean_photos`` too (an orientation import of millions of photos)."""
    import dataclasses

    from ..project_file import ProjectFileError, clean_measurements, clean_photos, clean_points, validate_project

    clean = list(map(clean_measurements, map(attrgetter("measurements"), project.photos)))
    if all(clean) and clean_photos(project.photos, {c.id for c in project.cameras.values()}):
        photos = []  # every photo passes as it is: the loader's check is left the cameras, points and settings
    else:
        photos = [dataclasses.replace(p, measurements=[]) if ok else p for p, ok in zip(project.photos, clean)]
    shell = dataclasses.replace(project, photos=photos,
                                points={} if clean_points(project.points) else project.points)
    try:
        validate_project(shell, source)
    except ProjectFileError as exc:
        if reread is not None:
            with line_by_line():
                reread()
        raise FormatError([f"{source}: the import would give a project that cannot be loaded: {p}"
                           for p in exc.problems]) from None
    return project
