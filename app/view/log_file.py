"""The log file: every front end's log records, and any uncaught exception, in a rotating file.

``install_log_file()`` is called once by each entry point (``triplet-at``: ``app.cli.main.main``;
``triplet-at-gui``: ``app.gui.main.main``). It adds a ``RotatingFileHandler`` on the root logger
writing ``triplet-at.log`` in ``paths.log_dir()`` (1 MB, the three previous files kept as
``triplet-at.log.1`` .. ``.3``) at INFO, without making the console more talkative. A folder that
cannot be written costs the log file, never the program.
"""
from __future__ import annotations

import logging
import logging.handlers
import platform
import sys
from pathlib import Path
from typing import Optional

from triplet_at.app.view.paths import log_dir

log = logging.getLogger(__name__)

LOG_FILE_NAME = "triplet-at.log"
MAX_BYTES = 1_000_000
BACKUP_COUNT = 3
FORMAT = "%(asctime)s %(levelname)s [%(process)d] %(name)s: %(message)s"


class LogFileHandler(logging.handlers.RotatingFileHandler):
    """The program's log file (a type of its own, so that a second install replaces it)."""


def install_log_file(level: int = logging.INFO, folder=None) -> Optional[Path]:
    """Log to ``folder/triplet-at.log`` (default ``paths.log_dir()``), rotating; its path, or None
    if the file cannot be opened. Calling it again replaces the previous log file handler."""
    folder = Path(folder) if folder is not None else log_dir()
    path = folder / LOG_FILE_NAME
    root = logging.getLogger()
    for old in [h for h in root.handlers if isinstance(h, LogFileHandler)]:
        root.removeHandler(old)
        old.close()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handler = LogFileHandler(path, maxBytes=MAX_BYTES, backupCount=BACKUP_COUNT, encoding="utf-8")
    except OSError as exc:
        log.warning("no log file: cannot write %s (%s)", path, exc.strerror or exc)
        return None
    handler.setLevel(level)
    handler.setFormatter(logging.Formatter(FORMAT))
    if root.getEffectiveLevel() > level:
        # the root must let `level` through; the console (basicConfig's handler) keeps its level
        for h in root.handlers:
            if type(h) is logging.StreamHandler and h.level == logging.NOTSET:
                h.setLevel(root.getEffectiveLevel())
        root.setLevel(level)
    root.addHandler(handler)
    _log_uncaught_exceptions()
    from triplet_at import __version__

    log.info("triplet-at %s, Python %s: %s", __version__, platform.python_version(), " ".join(sys.argv))
    return path


def _log_uncaught_exceptions() -> None:
    """Uncaught exceptions (a crash, or an exception in a Qt slot) go to the log too, then to the
    previous hook (the traceback on stderr)."""
    previous = sys.excepthook
    if getattr(previous, "_triplet_at_log", False):
        return

    def hook(exc_type, exc, tb):
        if not issubclass(exc_type, KeyboardInterrupt):
            logging.getLogger("triplet_at").critical("uncaught exception", exc_info=(exc_type, exc, tb))
        previous(exc_type, exc, tb)

    hook._triplet_at_log = True
    sys.excepthook = hook
