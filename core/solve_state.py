"""Whether a stored solve belongs to the document as it is: the input digest of a solve.

A solve's summary (``Project.results[method]``) carries ``input_digest``: a SHA-1 of
everything a solve reads -- cameras, photos (camera, strip, order, approximate
orientation, every measurement with its state and sigma), ground points, settings and
the control CRS -- in a canonical JSON form. The name, the results themselves and
image paths and the default method do not count. A stored result whose digest differs from the document's is
*stale*: the GUI, the project file and ``triplet-at info`` say so. Summaries written
before the digest existed have none: their state is unknown (``None``).
"""
from __future__ import annotations

import hashlib
import json
from typing import Optional

from .model import Project

DIGEST_KEY = "input_digest"


def input_digest(project: Project) -> str:
    """SHA-1 (hex) of what a solve of ``project`` reads."""
    from .project_file import project_to_dict

    doc = project_to_dict(project)
    for key in ("name", "results", "format", "schema_version"):
        doc.pop(key, None)
    for photo in doc.get("photos", []):
        photo.pop("image", None)
    doc.get("settings", {}).pop("method", None)  # the default method does not change a solve of a given one
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True, default=str)
    return hashlib.sha1(text.encode("utf-8")).hexdigest()


def stamp(project: Project, summary: dict) -> dict:
    """``summary`` with the document's digest (the summary a solve of ``project`` stores)."""
    out = dict(summary)
    out[DIGEST_KEY] = input_digest(project)
    return out


def is_stale(project: Project, summary) -> Optional[bool]:
    """True if ``summary`` was solved from another state of the document, None if it cannot say."""
    if not isinstance(summary, dict) or not isinstance(summary.get(DIGEST_KEY), str):
        return None
    return summary[DIGEST_KEY] != input_digest(project)


def result_states(project: Project) -> dict[str, Optional[bool]]:
    """{method: stale (True / False / None unknown)} of every stored result."""
    digest = None
    out = {}
    for method, s in (project.results or {}).items():
        if not isinstance(s, dict) or not isinstance(s.get(DIGEST_KEY), str):
            out[method] = None
            continue
        digest = digest or input_digest(project)
        out[method] = s[DIGEST_KEY] != digest
    return out


def describe(project: Project) -> list[str]:
    """One line a stored result: 'triplets: sigma0 0.98, solved 2026-12-15T04:10:00 -- current' or '-- STALE ...'."""
    lines = []
    for method, stale in result_states(project).items():
        s = project.results[method]
        sigma0 = s.get("sigma0")
        head = f"{method}: sigma0 {sigma0:.4f}" if isinstance(sigma0, (int, float)) else f"{method}:"
        when = f", solved {s.get('solved_at')}" if s.get("solved_at") else ""
        state = {False: "current", True: "STALE (the document changed after this solve)",
                 None: "state unknown (stored before input digests)"}[stale]
        lines.append(f"{head}{when} -- {state}")
    return lines
