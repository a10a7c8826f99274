"""Ids, names and paths from a project file shown as plain text, never as markup (issue 16).

Qt renders a label's or a tooltip's text as rich text when it *looks* like HTML
(``Qt.AutoText``): an id ``<img src="/etc/passwd">`` would be drawn as an image that
Qt tries to load. Labels that show data get ``Qt.PlainText``; tooltips and message
boxes get the text escaped; long paths are elided in the middle; a path the file
system refuses (5000 characters) counts as a missing file, never a traceback.
"""
from __future__ import annotations

import html
import os
from typing import Optional

from PySide6.QtCore import Qt

MAX_SHOWN_CHARS = 160  # a path or id in a label is elided in the middle beyond this


def plain(label):
    """``label`` set to show its text as typed (``Qt.PlainText``); returned for chaining."""
    label.setTextFormat(Qt.TextFormat.PlainText)
    return label


def tip(text: Optional[str]) -> str:
    """Tooltip text that Qt shows literally (escaped inside ``<qt>``; newlines kept)."""
    if not text:
        return ""
    return "<qt>" + html.escape(elide(str(text), 2000)).replace("\n", "<br>") + "</qt>"


def elide(text: str, limit: int = MAX_SHOWN_CHARS) -> str:
    """``text`` with its middle replaced by an ellipsis when longer than ``limit`` characters."""
    text = str(text)
    if len(text) <= limit:
        return text
    keep = (limit - 1) // 2
    return f"{text[:keep]}…{text[-keep:]}"


def is_file(path) -> bool:
    """``Path.is_file`` that is False, not an OSError, for a name too long or otherwise refused."""
    if path is None:
        return False
    try:
        return os.path.isfile(path)
    except (OSError, ValueError):
        return False
