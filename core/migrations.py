"""Schema versions of the project file and the registry of migrations between them.

Each migration takes the JSON document of version ``n`` and returns that of
``n + 1``; ``migrate`` applies them in turn up to ``CURRENT_VERSION``. A file
written by a newer program is refused with a clear message, never guessed at.
A fixture of every version lives in ``tests/fixtures/`` and must keep loading.

History:
  1  the first format (2026-12): cameras, photos with their measurements, ground
     points with a sigma per axis, settings, results of the last solves.
  2  measurements carry ``source`` ("manual" or "automatic"), and automatic ones their
     matching ``correlation`` and ``match_sigma_px`` (core.auto); version 1 measurements
     were all placed by hand.
  3  settings of self-calibration (``interior``, ``camera_model``, ``calibrate``) and of GNSS/INS
     observations (``prior_eo_sigma``, ``gnss_lever_arm_m``, ``gnss_drift``); a version-2 file has none
     of them and solves as before (fixed camera, no GNSS).

To change the format: bump ``CURRENT_VERSION``, register a ``@migration(old)``
function, and add ``tests/fixtures/project_v<old>.json`` written by the old code.
"""
from __future__ import annotations

import copy
from typing import Callable
from .errors import TripletError

CURRENT_VERSION = 3


class MigrationError(TripletError):
    pass


MIGRATIONS: dict[int, Callable[[dict], dict]] = {}


def migration(from_version: int):
    """Register the migration from ``from_version`` to ``from_version + 1``."""

    def register(func):
        MIGRATIONS[from_version] = func
        return func

    return register


def migrate(doc: dict, registry: dict[int, Callable[[dict], dict]] | None = None,
            current: int = CURRENT_VERSION, copy_input: bool = True) -> dict:
    """Bring a document to the current schema version (a copy; the input is untouched). A reader
    that owns ``doc`` passes ``copy_input=False``: it is then migrated in place, and a current document
    is returned as it is (a copy of a 200 MB document costs more than reading it)."""
    registry = MIGRATIONS if registry is None else registry
    version = doc.get("schema_version")
    if version is None:
        raise MigrationError("schema_version: missing (is this a triplet-at project file?)")
    if isinstance(version, bool) or not isinstance(version, int):
        raise MigrationError(f"schema_version: {version!r} is not an integer")
    if version > current:
        raise MigrationError(
            f"schema_version: the file has version {version}, this program reads up to {current}; "
            "it was written by a newer triplet-at, update the program to open it")
    if version < 1:
        raise MigrationError(f"schema_version: {version} is not a valid version")
    if copy_input:
        doc = copy.deepcopy(doc)
    while version < current:
        step = registry.get(version)
        if step is None:
            raise MigrationError(f"schema_version: no migration from version {version}")
        doc = step(doc)
        version += 1
        doc["schema_version"] = version
    return doc


@migration(1)
def _measurement_source(doc: dict) -> dict:
    """1 -> 2: every measurement of a version-1 file was placed by the operator."""
    for photo in doc.get("photos", []) if isinstance(doc.get("photos"), list) else []:
        if not isinstance(photo, dict) or not isinstance(photo.get("measurements"), list):
            continue
        for m in photo["measurements"]:
            if isinstance(m, dict):
                m.setdefault("source", "manual")
                m.setdefault("correlation", None)
                m.setdefault("match_sigma_px", None)
    return doc


@migration(2)
def _self_calibration_settings(doc: dict) -> dict:
    """2 -> 3: nothing to change -- the new settings are optional and default to the version-2 behaviour."""
    return doc
