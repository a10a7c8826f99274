"""Where the program keeps its per-user files: one rule for caches, logs and recovery copies.

Each folder is the platform's convention (``platformdirs``: XDG on Linux, ``~/Library`` on macOS,
``%LOCALAPPDATA%`` on Windows) unless an environment variable names another one -- which is how
the tests keep them out of the user's home:

=================  ============================  ===========================================
folder             variable                      default on Linux
=================  ============================  ===========================================
``cache_dir()``    ``TRIPLET_AT_CACHE_DIR``      ``~/.cache/triplet-at``
``log_dir()``      ``TRIPLET_AT_LOG_DIR``        ``~/.local/state/triplet-at/log``
``recovery_dir()`` ``TRIPLET_AT_RECOVERY_DIR``   ``~/.local/share/triplet-at/recovery``
=================  ============================  ===========================================

The folders are not created here; whoever writes into one creates it.
"""
from __future__ import annotations

import os
from pathlib import Path

import platformdirs

APP_NAME = "triplet-at"
CACHE_DIR_ENV = "TRIPLET_AT_CACHE_DIR"
LOG_DIR_ENV = "TRIPLET_AT_LOG_DIR"
RECOVERY_DIR_ENV = "TRIPLET_AT_RECOVERY_DIR"


def _override(variable: str) -> Path | None:
    value = os.environ.get(variable, "").strip()
    return Path(value).expanduser() if value else None


def cache_dir() -> Path:
    """Caches that can be rebuilt at any time (image pyramids): ``$TRIPLET_AT_CACHE_DIR`` or the
    user cache folder."""
    return _override(CACHE_DIR_ENV) or Path(platformdirs.user_cache_dir(APP_NAME, appauthor=False))


def log_dir() -> Path:
    """The rotating log file (``app.view.log_file``): ``$TRIPLET_AT_LOG_DIR`` or the user log folder."""
    return _override(LOG_DIR_ENV) or Path(platformdirs.user_log_dir(APP_NAME, appauthor=False))


def recovery_dir() -> Path:
    """Autosaved copies of projects never saved (``app.gui.autosave``): ``$TRIPLET_AT_RECOVERY_DIR``
    or ``recovery`` in the user data folder. A saved project's copy goes next to the project."""
    return _override(RECOVERY_DIR_ENV) or Path(platformdirs.user_data_dir(APP_NAME, appauthor=False)) / "recovery"
