"""Help -> Keyboard shortcuts: every action of the window with its keys, read from the actions
themselves (so the list is never out of date), plus the keys of the photo view."""
from __future__ import annotations

from PySide6.QtGui import QKeySequence
from PySide6.QtWidgets import QDialog, QDialogButtonBox, QHeaderView, QTableWidget, QTableWidgetItem, QVBoxLayout

from triplet_at.app.gui.widgets import compact_table

PHOTO_VIEW_KEYS = [  # app.photo_view.PhotoView.keyPressEvent
    ("Wheel, + / -", "photo: zoom at the cursor"),
    ("1", "photo: zoom to one image pixel per screen pixel"),
    ("F", "photo: fit the whole photo"),
    ("Space + drag", "photo: pan"),
    ("Arrow keys", "photo: nudge the selected mark (Shift: a bigger step); pan when none is selected"),
    ("L", "photo: loupe on/off"),
    ("Delete, Backspace", "photo: delete the selected mark"),
    ("F2", "photo: rename the selected point"),
    ("Escape", "photo: cancel a drag, or deselect"),
]


def shortcut_rows(window) -> list[tuple[str, str]]:
    rows = []
    for a in window.actions():
        keys = ", ".join(k.toString(QKeySequence.SequenceFormat.NativeText) for k in a.shortcuts() if not k.isEmpty())
        if keys and a.text():
            rows.append((keys, a.text().replace("&", "")))
    for dock in window.docks.values():
        a = dock.toggleViewAction()
        if not a.shortcut().isEmpty():
            rows.append((a.shortcut().toString(QKeySequence.SequenceFormat.NativeText), f"show/hide {a.text()}"))
    seen, out = set(), []
    for r in rows:
        if r not in seen:
            seen.add(r)
            out.append(r)
    return sorted(out, key=lambda r: r[1].lower()) + PHOTO_VIEW_KEYS


class ShortcutsDialog(QDialog):
    def __init__(self, window):
        super().__init__(window)
        self.setWindowTitle("Keyboard shortcuts")
        rows = shortcut_rows(window)
        table = QTableWidget(len(rows), 2)
        table.setObjectName("shortcutTable")
        table.setHorizontalHeaderLabels(["Keys", "Action"])
        compact_table(table, QHeaderView.ResizeMode.ResizeToContents)
        table.horizontalHeader().setStretchLastSection(True)
        for r, (keys, text) in enumerate(rows):
            table.setItem(r, 0, QTableWidgetItem(keys))
            table.setItem(r, 1, QTableWidgetItem(text))
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close)
        buttons.rejected.connect(self.reject)
        lay = QVBoxLayout(self)
        lay.addWidget(table)
        lay.addWidget(buttons)
        self.resize(520, 640)
