"""How the document's field names read to the operator: ``image_sigma_um`` -> "Image sigma" with its unit
"µm" (the Settings dialog's labels, the undo history's "change image sigma (µm) of the settings")."""
from __future__ import annotations

import re

UNIT_SUFFIXES = (("_um", "µm"), ("_mm", "mm"), ("_m", "m"), ("_deg", "°"), ("_px", "px"), ("_s", "s"))


def field_unit(name: str) -> str:
    for suffix, unit in UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return ""


def field_label(name: str) -> str:
    """'image_sigma_um' -> 'Image sigma' (the unit is shown beside the entry)."""
    base = name
    for suffix, _unit in UNIT_SUFFIXES:
        if base.endswith(suffix):
            base = base[: -len(suffix)]
            break
    text = base.replace("_", " ")
    text = re.sub(r"\bio\b", "interior orientation", text)
    text = re.sub(r"\beo\b", "exterior orientation", text)
    text = re.sub(r"\bgnss\b", "GNSS", text)
    return text[:1].upper() + text[1:]


def field_phrase(name: str) -> str:
    """The field in a sentence: 'image sigma (µm)', 'GNSS drift', 'principal point (mm)'."""
    label = field_label(name)
    if not label.startswith("GNSS"):
        label = label[:1].lower() + label[1:]
    unit = field_unit(name)
    return f"{label} ({unit})" if unit else label
