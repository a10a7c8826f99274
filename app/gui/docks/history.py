"""The undo history: a QUndoView of the controller's stack (click a line to go back to it)."""
from __future__ import annotations

from PySide6.QtWidgets import QUndoView, QWidget

from triplet_at.app.gui.widgets import panel_layout


class HistoryPanel(QWidget):
    def __init__(self, controller, parent=None):
        super().__init__(parent)
        self.view = QUndoView(controller.stack, self)
        self.view.setEmptyLabel("<opened>")
        panel_layout(self).addWidget(self.view)
