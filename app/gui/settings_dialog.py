"""The project settings, every field of ``core.model.Settings``, with its unit and explanation.

The form is derived from the dataclass, so a field added to ``Settings`` appears here
without a change to this module:

* the widget follows the field's type: a check box for ``bool``, a choice for a ``str``
  with a list of allowed values in ``core.model`` (``method`` -> ``METHODS``,
  ``io_model`` -> ``IO_MODELS``: the upper-case plural of the name), a checked entry for
  numbers (``Optional`` ones may be left empty);
* the unit comes from the name's suffix (``_um`` µm, ``_m`` m, ``_mm`` mm, ``_deg`` °,
  ``_px`` px, ``_s`` s);
* the one-line explanation is the field's comment in ``core/model.py`` (the convention
  there is one comment an option), read from the source.

``SettingsEditor.command(project)`` is one undoable ``SetAttributes("settings", ...)``
of the changed fields; a refused entry is said next to its field (the comma-separated number lists
of ``core.model.NUMBER_LIST_SETTINGS`` and the self-calibration's parameters of the chosen camera
model are checked here, not first by the solve).
"""
from __future__ import annotations

import dataclasses
import inspect
import io
import re
import tokenize
import typing
from typing import Optional

from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDialog,
    QFrame,
    QGridLayout,
    QLabel,
    QScrollArea,
    QVBoxLayout,
    QWidget,
)

import triplet_at.core.model as model
from triplet_at.core.commands import SetAttributes
from triplet_at.core.field_names import field_label, field_unit
from triplet_at.core.model import NUMBER_LIST_SETTINGS, Settings, number_list
from triplet_at.core.report import SolveError
from triplet_at.core.self_calibration import calibrate_names

from triplet_at.app.gui.form_fields import EntryField, number_field
from triplet_at.app.view.numeric_entry import EntryError
from triplet_at.app.gui.widgets import ok_cancel_layout

def field_comments(cls=Settings) -> dict[str, str]:
    """{field: its comment} from the class source: the comment on the field's line and the
    comment lines continuing it (indented '#' lines that follow)."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    names = {f.name for f in dataclasses.fields(cls)}
    out: dict[str, list[str]] = {}
    current: Optional[str] = None
    line_field: dict[int, str] = {}
    for line_no, line in enumerate(source.splitlines(), 1):
        m = re.match(r"\s+(\w+)\s*:", line)
        if m and m.group(1) in names:
            line_field[line_no] = m.group(1)
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            row = tok.start[0]
            text = tok.string.lstrip("#").strip()
            if row in line_field:
                current = line_field[row]
                out.setdefault(current, []).append(text)
            elif current is not None and tok.line.strip().startswith("#"):
                out[current].append(text)
        elif tok.type == tokenize.NAME and tok.start[0] in line_field and line_field[tok.start[0]] != current:
            current = None
    return {k: " ".join(v).strip() for k, v in out.items()}


def field_choices(name: str) -> Optional[tuple]:
    """Allowed values of a text setting: ``core.model.<NAME>S`` (METHODS, IO_MODELS), if any."""
    v = getattr(model, name.upper() + "S", None)
    return tuple(v) if isinstance(v, (tuple, list)) else None


def _base_type(tp):
    """(type, optional) of an annotation such as Optional[float]."""
    origin = typing.get_origin(tp)
    if origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return (args[0] if len(args) == 1 else str), True
    return tp, False


class SettingsEditor(QWidget):
    """One row a setting: label, entry (with unit and problem), explanation."""

    def __init__(self, settings: Settings, parent=None):
        super().__init__(parent)
        self.widgets: dict[str, QWidget] = {}
        self.kinds: dict[str, str] = {}
        comments = field_comments()
        hints = typing.get_type_hints(Settings)
        grid = QGridLayout(self)
        grid.setColumnStretch(1, 1)
        grid.setColumnStretch(2, 2)
        for row, f in enumerate(dataclasses.fields(Settings)):
            tp, optional = _base_type(hints.get(f.name, str))
            label = field_label(f.name)
            unit = field_unit(f.name)
            value = getattr(settings, f.name)
            if typing.get_origin(tp) is typing.Literal:  # a closed vocabulary (core.model): its words
                choices, tp = typing.get_args(tp), str
            else:
                choices = field_choices(f.name) if tp is str else None
            if tp is bool:
                w = QCheckBox()
                w.setChecked(bool(value))
                kind = "bool"
            elif choices:
                w = QComboBox()
                w.addItems(list(choices))
                w.setCurrentText(str(value))
                kind = "choice"
            elif tp in (int, float):
                w = number_field(f.name, label.lower(), unit, allow_empty=optional, integer=tp is int)
                w.set_value(value)
                kind = "number"
            else:
                w = EntryField(f.name, unit)
                w.set_value(value)
                kind = "text"
            w.setObjectName(f"setting_{f.name}")
            self.widgets[f.name] = w
            self.kinds[f.name] = kind
            grid.addWidget(QLabel(label), row, 0)
            grid.addWidget(w, row, 1)
            explanation = comments.get(f.name, "")
            if optional and kind == "number":
                explanation += " (empty: not given)"
            note = QLabel(explanation)
            note.setWordWrap(True)
            note.setStyleSheet("color: #555;")
            cell = QVBoxLayout()
            cell.setSpacing(0)
            cell.addWidget(note)
            if kind in ("number", "text"):  # a refused entry is said under the explanation, at its width
                w.layout().removeWidget(w.problem)
                cell.addWidget(w.problem)
            grid.addLayout(cell, row, 2)

    def set_value(self, name: str, value) -> None:
        w = self.widgets[name]
        kind = self.kinds[name]
        if kind == "bool":
            w.setChecked(bool(value))
        elif kind == "choice":
            w.setCurrentText(str(value))
        else:
            w.set_value(value)

    def values(self) -> Optional[dict]:
        """{field: value} of every setting, or None when an entry is refused (said next to it)."""
        out, ok = {}, True
        for name, w in self.widgets.items():
            kind = self.kinds[name]
            if kind == "bool":
                out[name] = w.isChecked()
            elif kind == "choice":
                out[name] = w.currentText()
            else:
                try:
                    out[name] = w.value()
                except EntryError:
                    ok = False
        if ok:
            ok = self._check_ranges(out)
        return out if ok else None

    def _check_ranges(self, v: dict) -> bool:
        """Values the solvers cannot use, said next to the field."""
        ok = True

        def bad(name, text):
            nonlocal ok
            if name in self.widgets and self.kinds[name] in ("number", "text"):
                self.widgets[name].show_problem(text)
            ok = False

        for name, val in v.items():
            if not isinstance(val, (int, float)) or isinstance(val, bool):
                continue
            if name.startswith("sigma") or "_sigma" in name or name.endswith("tolerance") or name.startswith("max_"):
                if val <= 0:
                    bad(name, f"must be positive, not {val:g}")
            if name.endswith("alpha") and not 0 < val < 1:
                bad(name, f"a significance level between 0 and 1, not {val:g}")
            if name == "strip_polynomial_degree" and val not in (0, 1, 2, 3):
                bad(name, "0, 1, 2 or 3")
        for name, (sizes, non_negative) in NUMBER_LIST_SETTINGS.items():
            if name in v:
                try:
                    number_list(v[name], sizes, name, non_negative)
                except ValueError as exc:
                    counts = " or ".join(map(str, sizes))
                    bad(name, f"{str(exc).split(': ', 1)[1]}: give {counts} comma-separated numbers")
        if v.get("interior") == "self-calibration" and "calibrate" in v:
            try:
                calibrate_names(v.get("camera_model", Settings.camera_model), v["calibrate"])
            except SolveError as exc:
                bad("calibrate", str(exc).removeprefix("bundle: "))
        return ok

    def command(self, settings: Settings):
        """``SetAttributes`` of the changed settings; None if nothing changed; raises EntryError if refused."""
        v = self.values()
        if v is None:
            raise EntryError("a setting is refused")
        changed = {k: val for k, val in v.items() if getattr(settings, k) != val}
        return SetAttributes("settings", changed) if changed else None


def settings_scroll_area() -> QScrollArea:
    """The scroll area the settings form sits in: its rows as tall as their wrapped explanations and problems need."""
    scroll = QScrollArea()
    scroll.setWidgetResizable(True)
    scroll.setFrameShape(QFrame.Shape.NoFrame)
    return scroll


class SettingsDialog(QDialog):
    """Project -> Settings…; OK applies the changed settings as one undo step."""

    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Project settings")
        self.controller = controller
        self.editor = SettingsEditor(controller.project.settings)
        scroll = settings_scroll_area()
        scroll.setWidget(self.editor)
        ok_cancel_layout(self, scroll, self._ok)
        screen = self.screen().availableGeometry() if self.screen() is not None else None
        self.resize(1100, min(900, screen.height() - 80) if screen is not None else 900)

    def _ok(self) -> None:
        try:
            cmd = self.editor.command(self.controller.project.settings)
        except EntryError:
            return
        if cmd is None or self.controller.push(cmd):
            self.accept()
