"""Choosing a coordinate reference system by EPSG code or by name, searched through pyproj.

``search_crs(text)`` looks the text up in pyproj's database: an EPSG code (``2056``,
``EPSG:2056``, a compound ``EPSG:2056+5728``) is checked directly, any other text is
matched against the names of the projected, geographic and compound systems (every
word must occur). ``CrsPicker`` is a search line with the list of matches; the chosen
CRS is ``crs()`` ("" for a local system).
"""
from __future__ import annotations

import re
from functools import lru_cache
from typing import Optional

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import QHBoxLayout, QLabel, QLineEdit, QListWidget, QListWidgetItem, QVBoxLayout, QWidget

from triplet_at.app.gui.widgets import problem_label

MAX_MATCHES = 200
_CODE = re.compile(r"^(?:epsg:?)?\s*(\d{4,6})(?:\s*\+\s*(?:epsg:?)?\s*(\d{4,6}))?$", re.IGNORECASE)


@lru_cache(maxsize=1)
def _catalogue() -> list[tuple[str, str]]:
    """(EPSG:code, name) of pyproj's non-deprecated projected, geographic 2D/3D and compound systems."""
    from pyproj.database import query_crs_info
    from pyproj.enums import PJType

    types = [PJType.PROJECTED_CRS, PJType.GEOGRAPHIC_2D_CRS, PJType.GEOGRAPHIC_3D_CRS, PJType.COMPOUND_CRS]
    rows = query_crs_info(auth_name="EPSG", pj_types=types, allow_deprecated=False)
    return sorted(((f"EPSG:{r.code}", r.name) for r in rows), key=lambda t: int(t[0][5:]))


def crs_name(code: str) -> Optional[str]:
    """The name of a CRS given as 'EPSG:n' or 'EPSG:n+m', None if pyproj does not know it."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    try:
        return CRS.from_user_input(code).name
    except CRSError:
        return None


def search_crs(text: str, limit: int = MAX_MATCHES) -> list[tuple[str, str]]:
    """[(code, name)] matching ``text`` (an EPSG code, or words of the name)."""
    t = text.strip()
    if not t:
        return []
    m = _CODE.match(t)
    if m:
        code = f"EPSG:{m.group(1)}" + (f"+{m.group(2)}" if m.group(2) else "")
        name = crs_name(code)
        exact = [(code, name)] if name else []
        if m.group(2):
            return exact
        return exact + [(c, n) for c, n in _catalogue() if c[5:].startswith(m.group(1)) and c != code][: limit - 1]
    words = t.lower().split()
    return [(c, n) for c, n in _catalogue() if all(w in n.lower() for w in words)][:limit]


class CrsPicker(QWidget):
    """A search line (EPSG code or name) and the matches; empty means a local system."""

    changed = Signal(str)

    def __init__(self, crs: str = "", parent=None):
        super().__init__(parent)
        self.search = QLineEdit()
        self.search.setObjectName("crsSearch")
        self.search.setPlaceholderText("EPSG code (2056, 32632, 2056+5728) or words of the name (CH1903+ LV95)")
        self.list = QListWidget()
        self.list.setObjectName("crsMatches")
        self.list.setMaximumHeight(90)
        self.chosen = QLabel()
        self.problem = problem_label()
        self._crs = ""
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(250)
        self._timer.timeout.connect(self.run_search)
        self.search.textEdited.connect(lambda _t: self._timer.start())
        self.search.returnPressed.connect(self.run_search)
        self.list.currentItemChanged.connect(self._on_item)
        row = QHBoxLayout()
        row.addWidget(QLabel("CRS"))
        row.addWidget(self.search, 1)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addLayout(row)
        lay.addWidget(self.list)
        lay.addWidget(self.chosen)
        lay.addWidget(self.problem)
        self.set_crs(crs)

    def crs(self) -> str:
        return self._crs

    def set_crs(self, crs: str) -> None:
        self._crs = crs or ""
        name = crs_name(crs) if crs else None
        self.chosen.setText(f"Chosen: {crs} — {name}" if crs and name else
                            f"Chosen: {crs}" if crs else "Chosen: none (a local system)")
        self.changed.emit(self._crs)

    def run_search(self) -> list[tuple[str, str]]:
        self._timer.stop()
        text = self.search.text()
        try:
            matches = search_crs(text)
        except Exception as exc:  # noqa: BLE001 - pyproj's database problems are shown, not raised
            self.problem.setText(f"CRS search failed: {exc}")
            return []
        self.list.clear()
        for code, name in matches:
            item = QListWidgetItem(f"{code}  {name}")
            item.setData(Qt.ItemDataRole.UserRole, code)
            self.list.addItem(item)
        if text.strip() and not matches:
            self.problem.setText(f"no CRS matches {text.strip()!r}")
        else:
            self.problem.clear()
        if len(matches) >= 1:
            self.list.setCurrentRow(0)
        return matches

    def _on_item(self, item, _prev=None) -> None:
        if item is not None:
            self.set_crs(item.data(Qt.ItemDataRole.UserRole))
