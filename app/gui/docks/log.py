"""The log dock: a ``logging`` handler whose records appear in a read-only text view.

Records may come from any thread (the solve worker logs); they cross to the GUI
thread through a queued signal. The handler is removed when the panel goes away.
"""
from __future__ import annotations

import logging

from PySide6.QtCore import QObject, Qt, Signal
from PySide6.QtGui import QFont
from PySide6.QtWidgets import QPlainTextEdit, QWidget

from triplet_at.app.gui.widgets import panel_layout

COLOURS = {logging.ERROR: "#c0392b", logging.WARNING: "#b9770e", logging.INFO: "#202020", logging.DEBUG: "#808080"}


class _Relay(QObject):
    record = Signal(int, str)


class QtLogHandler(logging.Handler):
    """Forwards formatted records to a Qt signal (thread-safe)."""

    def __init__(self, level=logging.INFO):
        super().__init__(level)
        self.relay = _Relay()
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s", "%H:%M:%S"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.relay.record.emit(record.levelno, self.format(record))
        except RuntimeError:  # the panel is gone
            pass
        except Exception:  # noqa: BLE001
            self.handleError(record)


class LogPanel(QWidget):
    MAX_LINES = 5000

    def __init__(self, parent=None, level=logging.INFO):
        super().__init__(parent)
        self.text = QPlainTextEdit(self)
        self.text.setReadOnly(True)
        self.text.setMaximumBlockCount(self.MAX_LINES)
        font = QFont("monospace")
        font.setStyleHint(QFont.StyleHint.Monospace)
        self.text.setFont(font)
        panel_layout(self).addWidget(self.text)
        self.handler = QtLogHandler(level)
        self.handler.relay.record.connect(self.append, Qt.ConnectionType.QueuedConnection)
        self.root = logging.getLogger()
        if self.root.level > level or self.root.level == logging.NOTSET:
            self.root.setLevel(level)
        self.root.addHandler(self.handler)
        self.lines: list[str] = []

    def append(self, level: int, text: str) -> None:
        colour = COLOURS.get(level, "#202020")
        safe = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace("\n", "<br>&nbsp;&nbsp;")
        self.text.appendHtml(f'<span style="color:{colour}">{safe}</span>')
        self.lines.append(text)
        del self.lines[:-self.MAX_LINES]

    def detach(self) -> None:
        """Remove the handler from the root logger (the window is closing)."""
        self.root.removeHandler(self.handler)
