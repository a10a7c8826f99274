"""JSON Schemas of the project file, one a schema version (``project-v<N>.schema.json``, draft
2020-12), shipped as package data. They document the format for other programs
(``docs/project-file.md``); the loader itself is ``core.project_file``, which checks more than a
schema can say (unique ids, references between objects) and needs no schema library."""
from __future__ import annotations

import json
from importlib.resources import files


def project_schema(version: int = 1) -> dict:
    """The JSON Schema of the project file of schema ``version`` (a dict)."""
    resource = files(__name__) / f"project-v{int(version)}.schema.json"
    return json.loads(resource.read_text(encoding="utf-8"))
