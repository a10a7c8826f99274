"""Form rows of the set-up dialogs: an entry, its unit, and the problem said next to it.

Every field of the camera editor and of the settings dialog is one of these. A field
parses its own text (``app.numeric_entry``) and, when it is refused, shows the
one-line reason in red beside the entry, so the operator sees which field is wrong
and why. ``value()`` raises ``EntryError`` after showing it; ``check()`` is the
True/False form used by dialogs before they apply anything.
"""
from __future__ import annotations

from typing import Callable, Optional

from PySide6.QtWidgets import QHBoxLayout, QLabel, QLineEdit, QWidget

from triplet_at.app.view.numeric_entry import EntryError, parse_number
from triplet_at.app.gui.widgets import PROBLEM_COLOUR

EDIT_WIDTH_PX = 170  # every entry alike; the problem, when there is one, takes the rest of the row


class EntryField(QWidget):
    """A line edit with a unit label and a problem label; ``parse(text)`` gives the value."""

    def __init__(self, name: str, unit: str = "", parse: Optional[Callable[[str], object]] = None,
                 tip: str = "", parent=None):
        super().__init__(parent)
        self.name = name
        self.edit = QLineEdit()
        self.edit.setObjectName(f"field_{name}")
        self.edit.setFixedWidth(EDIT_WIDTH_PX)
        self.unit = QLabel(unit)
        self.unit.setMinimumWidth(34)
        self.problem = QLabel()
        self.problem.setObjectName(f"problem_{name}")
        self.problem.setStyleSheet(f"color: {PROBLEM_COLOUR};")
        self.problem.setWordWrap(True)
        self.problem.hide()
        if tip:
            self.edit.setToolTip(tip)
        self._parse = parse or (lambda t: t.strip())
        row = QHBoxLayout(self)
        row.setContentsMargins(0, 0, 0, 0)
        row.addWidget(self.edit)
        row.addWidget(self.unit)
        row.addWidget(self.problem, 1)
        self.edit.textEdited.connect(lambda _t: self.clear_problem())

    def text(self) -> str:
        return self.edit.text()

    def set_text(self, text: str) -> None:
        self.edit.setText(text)
        self.clear_problem()

    def set_value(self, v) -> None:
        if v is None:
            self.set_text("")
        elif isinstance(v, float):
            self.set_text(f"{v:.12g}")
        else:
            self.set_text(str(v))

    def show_problem(self, text: str) -> None:
        self.problem.setText(text)
        self.problem.show()
        self.edit.setStyleSheet(f"border: 1px solid {PROBLEM_COLOUR};")

    def clear_problem(self) -> None:
        self.problem.clear()
        self.problem.hide()
        self.edit.setStyleSheet("")

    def value(self):
        try:
            v = self._parse(self.edit.text())
        except EntryError as exc:
            self.show_problem(str(exc))
            raise
        self.clear_problem()
        return v

    def check(self) -> bool:
        try:
            self.value()
            return True
        except EntryError:
            return False


def number_field(name: str, label: str, unit: str = "", allow_empty: bool = False, positive: bool = False,
                 tip: str = "", integer: bool = False) -> EntryField:
    """An ``EntryField`` of a number (``label`` names it in the problem text)."""

    def parse(text: str):
        v = parse_number(text, label, allow_empty=allow_empty, positive=positive)
        if integer and v is not None:
            if v != int(v):
                raise EntryError(f"{label}: a whole number is needed, not {text.strip()!r}")
            return int(v)
        return v

    return EntryField(name, unit, parse, tip)


def values_of(fields) -> Optional[dict]:
    """{name: value} of the fields, or None when one is refused (each refused field shows why)."""
    out, ok = {}, True
    for f in fields:
        try:
            out[f.name] = f.value()
        except EntryError:
            ok = False
    return out if ok else None
