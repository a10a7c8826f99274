"""Display enhancement of a photo: brightness, contrast and gamma (the pixels on screen only).

``Enhancement`` maps a displayed grey (or colour channel) value v in [0, 1] to
``clip(((v - 0.5) * contrast + 0.5 + brightness), 0, 1) ** (1 / gamma)``; it is applied to
the view's rendered image through a 256-entry lookup table, so measuring is unaffected (the
measurements, snapping and the pyramid cache all see the original pixels). Each photo keeps
its own setting for the session. ``EnhancementPanel`` is the "Image" dock: three sliders and
Reset for the current photo.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QImage
from PySide6.QtWidgets import QFormLayout, QLabel, QPushButton, QSlider, QWidget

from triplet_at.app.gui.widgets import panel_layout


@dataclass(frozen=True)
class Enhancement:
    brightness: float = 0.0  # added to the normalised value, -1 .. 1
    contrast: float = 1.0  # slope about mid-grey, > 0
    gamma: float = 1.0  # > 1 brightens the darks

    def is_identity(self) -> bool:
        return self.brightness == 0.0 and self.contrast == 1.0 and self.gamma == 1.0

    def lut(self) -> np.ndarray:
        v = np.arange(256, dtype=np.float64) / 255.0
        v = np.clip((v - 0.5) * self.contrast + 0.5 + self.brightness, 0.0, 1.0) ** (1.0 / self.gamma)
        return np.round(v * 255.0).astype(np.uint8)

    def apply(self, img: QImage) -> None:
        """Apply in place to an RGB32 / ARGB32 image (alpha untouched)."""
        if self.is_identity():
            return
        if img.format() not in (QImage.Format.Format_RGB32, QImage.Format.Format_ARGB32,
                                QImage.Format.Format_ARGB32_Premultiplied):
            raise ValueError(f"enhancement of a {img.format()} image")
        ptr = img.bits()
        a = np.frombuffer(ptr, dtype=np.uint8, count=img.sizeInBytes()).reshape(img.height(), img.bytesPerLine())
        px = a[:, : img.width() * 4].reshape(img.height(), img.width(), 4)
        lut = self.lut()
        px[..., :3] = lut[px[..., :3]]


# slider positions -> values (contrast and gamma on a log scale: 0 = 1.0, +-100 = x/÷ 4)
def _from_slider(pos: int, kind: str) -> float:
    if kind == "brightness":
        return pos / 100.0
    return float(4.0 ** (pos / 100.0))


def _to_slider(value: float, kind: str) -> int:
    if kind == "brightness":
        return int(round(value * 100))
    return int(round(100 * math.log(value, 4.0)))


class EnhancementPanel(QWidget):
    """Brightness, contrast and gamma of the current photo, display only."""

    KINDS = ("brightness", "contrast", "gamma")

    def __init__(self, controller, measure, parent=None):
        super().__init__(parent)
        self.controller = controller
        self.measure = measure
        self.sliders: dict[str, QSlider] = {}
        self.values: dict[str, QLabel] = {}
        form = QFormLayout()
        for kind in self.KINDS:
            s = QSlider(Qt.Orientation.Horizontal)
            s.setObjectName(f"enhance_{kind}")
            s.setRange(-100, 100)
            s.valueChanged.connect(self._changed)
            self.sliders[kind] = s
            label = QLabel()
            label.setMinimumWidth(44)
            self.values[kind] = label
            row = QWidget()
            from PySide6.QtWidgets import QHBoxLayout

            rl = QHBoxLayout(row)
            rl.setContentsMargins(0, 0, 0, 0)
            rl.addWidget(s, 1)
            rl.addWidget(label)
            form.addRow(kind.capitalize(), row)
        self.reset_button = QPushButton("Reset")
        self.reset_button.clicked.connect(self.reset)
        note = QLabel("Display only: measuring and snapping use the original pixels.")
        note.setWordWrap(True)
        note.setStyleSheet("color: #555;")
        lay = panel_layout(self)
        lay.addLayout(form)
        lay.addWidget(self.reset_button)
        lay.addWidget(note)
        lay.addStretch(1)
        self._filling = False
        controller.current_photo_changed.connect(lambda _p: self.show_current())
        self.show_current()

    def current(self) -> Enhancement:
        return self.measure.enhancements.get(self.controller.current_photo_id, Enhancement())

    def show_current(self) -> None:
        e = self.current()
        self._filling = True
        for kind in self.KINDS:
            self.sliders[kind].setValue(_to_slider(getattr(e, kind), kind))
        self._filling = False
        self._labels(e)

    def _labels(self, e: Enhancement) -> None:
        self.values["brightness"].setText(f"{e.brightness:+.2f}")
        self.values["contrast"].setText(f"× {e.contrast:.2f}")
        self.values["gamma"].setText(f"{e.gamma:.2f}")

    def _changed(self, _v=None) -> None:
        if self._filling:
            return
        e = Enhancement(*(_from_slider(self.sliders[k].value(), k) for k in self.KINDS))
        self._labels(e)
        self.measure.set_enhancement(self.controller.current_photo_id, e)

    def set(self, brightness: float = 0.0, contrast: float = 1.0, gamma: float = 1.0) -> None:
        """Set the current photo's enhancement (as the sliders would)."""
        self._filling = True
        for kind, v in zip(self.KINDS, (brightness, contrast, gamma)):
            self.sliders[kind].setValue(_to_slider(v, kind))
        self._filling = False
        self._changed()

    def reset(self) -> None:
        self.set()
