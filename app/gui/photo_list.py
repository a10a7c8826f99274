"""Adding photos: image files by file dialog or drag-and-drop, ids from the file names, editable.

``PhotoListEditor`` is a table of the image files to add (id, camera, size, file).
Files come from Add images… (several at once) or are dropped onto it (or onto the main
window, which opens it). JPEG, PNG and TIFF (16-bit and tiled/BigTIFF scans too) are
read by Pillow for their size only, so adding a 1 GB scan is instant; a file that cannot
be read is said in the problem line and not added. ``photos(project)`` checks the ids
(not empty, no blanks, not twice, not already in the project) and returns the new
``Photo`` objects; ``PhotosDialog`` pushes them as one ``AddPhotos`` command.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

from PySide6.QtCore import QSettings, Qt, Signal
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QDialog,
    QFileDialog,
    QHeaderView,
    QLabel,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from triplet_at.core.commands import AddPhotos
from triplet_at.core.model import Photo, Project

from triplet_at.app.gui.widgets import button_row, compact_table, problem_label, ok_cancel_layout

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")
IMAGE_FILTER = "Images (*.jpg *.jpeg *.png *.tif *.tiff *.bmp);;All files (*)"
COLUMNS = ["Photo id", "Camera", "Size (px)", "File"]


def image_size(path) -> tuple[int, int]:
    """(width, height) in px of an image file, from its header (Pillow; raises OSError naming the file)."""
    from PIL import Image

    Image.MAX_IMAGE_PIXELS = None  # aerial scans are large on purpose
    try:
        with Image.open(path) as img:
            return int(img.size[0]), int(img.size[1])
    except Exception as exc:  # noqa: BLE001 - Pillow raises many kinds
        raise OSError(f"{path}: not a readable image ({exc})") from None


def photo_id_from_file(path) -> str:
    """The file's stem, blanks replaced by '_' (ids have no blanks)."""
    return "_".join(Path(path).stem.split()) or "photo"


def image_files(paths) -> list[Path]:
    """The image files among ``paths`` (a folder gives its images, sorted)."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES))
        elif p.suffix.lower() in IMAGE_SUFFIXES:
            out.append(p)
    return out


LAST_IMAGE_FOLDER_KEY = "photos/last_folder"  # QSettings: where Add images… opens next


class PhotoListEditor(QWidget):
    """The table of image files to add as photos."""

    sizes_read = Signal(int, int)  # the first image's (width, height): the camera page fills it in

    def __init__(self, project: Project, parent=None):
        super().__init__(parent)
        self.project = project
        self.setAcceptDrops(True)
        self.table = QTableWidget(0, len(COLUMNS))
        self.table.setObjectName("photoList")
        self.table.setHorizontalHeaderLabels(COLUMNS)
        compact_table(self.table, QHeaderView.ResizeMode.ResizeToContents)
        self.table.horizontalHeader().setStretchLastSection(True)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.add_button = QPushButton("Add images…")
        self.add_button.clicked.connect(self.add_dialog)
        self.remove_button = QPushButton("Remove")
        self.remove_button.clicked.connect(self.remove_selected)
        self.problem = problem_label()
        hint = QLabel("Add image files (several at once) or drop them here. JPEG, PNG, TIFF (16-bit, tiled, "
                      "BigTIFF). The photo id comes from the file name; double-click it to edit.")
        hint.setWordWrap(True)
        lay = QVBoxLayout(self)
        lay.addWidget(hint)
        lay.addWidget(self.table, 1)
        lay.addLayout(button_row(self.add_button, self.remove_button))
        lay.addWidget(self.problem)

    # ------------------------------------------------------------------ files in
    def add_dialog(self) -> None:
        """The file dialog, in the folder images were last added from (it opened in the working folder)."""
        settings = QSettings()
        start = str(settings.value(LAST_IMAGE_FOLDER_KEY, "") or "")
        files, _ = QFileDialog.getOpenFileNames(self, "Add images", start if Path(start).is_dir() else "",
                                                IMAGE_FILTER)
        if files:
            settings.setValue(LAST_IMAGE_FOLDER_KEY, str(Path(files[0]).parent))
            self.add_files(files)

    def add_files(self, paths) -> int:
        """Add rows for the image files (folders give their images); returns how many were added."""
        problems, added = [], 0
        have = {self._cell(r, 3) for r in range(self.table.rowCount())}
        for path in image_files(paths):
            path = path.resolve()
            if str(path) in have:
                continue
            try:
                w, h = image_size(path)
            except OSError as exc:
                problems.append(str(exc))
                continue
            r = self.table.rowCount()
            self.table.insertRow(r)
            self.table.setItem(r, 0, QTableWidgetItem(self._free_id(photo_id_from_file(path))))
            cams = QComboBox()
            for cid in self.camera_ids():
                cams.addItem(cid)
            self.table.setCellWidget(r, 1, cams)
            for col, text in ((2, f"{w} × {h}"), (3, str(path))):
                item = QTableWidgetItem(text)
                item.setFlags(item.flags() & ~Qt.ItemFlag.ItemIsEditable)
                self.table.setItem(r, col, item)
            self.table.item(r, 2).setData(Qt.ItemDataRole.UserRole, (w, h))
            if added == 0 and r == 0:
                self.sizes_read.emit(w, h)
            added += 1
            have.add(str(path))
        self.problem.setText("; ".join(problems[:3]) + (f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""))
        return added

    def _free_id(self, base: str) -> str:
        taken = set(self.project.photo_ids()) | {self._cell(r, 0) for r in range(self.table.rowCount())}
        if base not in taken:
            return base
        k = 2
        while f"{base}-{k}" in taken:
            k += 1
        return f"{base}-{k}"

    def dragEnterEvent(self, event):  # noqa: N802
        if event.mimeData().hasUrls():
            event.acceptProposedAction()

    def dropEvent(self, event):  # noqa: N802
        self.add_files([u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()])
        event.acceptProposedAction()

    def remove_selected(self) -> None:
        for r in sorted({i.row() for i in self.table.selectedIndexes()}, reverse=True):
            self.table.removeRow(r)

    # ------------------------------------------------------------------ cameras
    def camera_ids(self) -> list[str]:
        return list(self._camera_ids) if hasattr(self, "_camera_ids") else list(self.project.cameras)

    def set_camera_ids(self, ids: list[str]) -> None:
        """The cameras a photo can use (the wizard's camera page may have new ones)."""
        self._camera_ids = list(ids)
        for r in range(self.table.rowCount()):
            box: QComboBox = self.table.cellWidget(r, 1)
            cur = box.currentText()
            box.clear()
            box.addItems(self._camera_ids)
            if cur in self._camera_ids:
                box.setCurrentText(cur)

    # ------------------------------------------------------------------ out
    def _cell(self, r: int, c: int) -> str:
        item = self.table.item(r, c)
        return item.text().strip() if item else ""

    def row_count(self) -> int:
        return self.table.rowCount()

    def set_id(self, row: int, photo_id: str) -> None:
        self.table.item(row, 0).setText(photo_id)

    def photos(self, folder: Optional[Path] = None) -> Optional[list[Photo]]:
        """The photos of the rows, or None with the first problems said (ids, cameras).

        Image paths are relative to ``folder`` (the project's) when given."""
        problems, out, seen = [], [], {}
        existing = set(self.project.photo_ids())
        for r in range(self.table.rowCount()):
            pid = self._cell(r, 0)
            where = f"row {r + 1}"
            if not pid:
                problems.append(f"{where}: the photo id is empty")
            elif any(ch.isspace() for ch in pid):
                problems.append(f"{where}: photo id {pid!r} has blanks")
            elif pid in seen:
                problems.append(f"{where}: photo id {pid} is already used in row {seen[pid] + 1}")
            elif pid in existing:
                problems.append(f"{where}: photo {pid} is already in the project")
            seen.setdefault(pid, r)
            box = self.table.cellWidget(r, 1)
            cam = box.currentText() if box else ""
            if not cam:
                problems.append(f"{where}: no camera (add one first)")
            image = self._cell(r, 3)
            if folder is not None:
                try:
                    image = os.path.relpath(image, folder)
                except ValueError:  # another drive
                    pass
            out.append(Photo(id=pid, camera_id=cam, image=image))
        if problems:
            self.problem.setText("; ".join(problems[:4]) + (f" (and {len(problems) - 4} more)" if len(problems) > 4 else ""))
            return None
        self.problem.clear()
        return out

    def sizes(self) -> list[tuple[int, int]]:
        return [self.table.item(r, 2).data(Qt.ItemDataRole.UserRole) for r in range(self.table.rowCount())]


def add_photos_command(project: Project, photos: list[Photo]) -> AddPhotos:
    """One ``AddPhotos`` step: the new photos continue the last strip, in the given order."""
    strip = max((p.strip for p in project.photos), default=0)
    start = max((p.position + 1 for p in project.photos if p.strip == strip), default=0)
    for i, p in enumerate(photos):
        p.strip, p.position = strip, start + i
    return AddPhotos(photos)


class PhotosDialog(QDialog):
    """Project -> Add photos…: the file list; OK adds the photos as one undo step."""

    def __init__(self, controller, parent=None, files=None):
        super().__init__(parent)
        self.setWindowTitle("Add photos")
        self.controller = controller
        self.editor = PhotoListEditor(controller.project)
        ok_cancel_layout(self, self.editor, self._ok)
        self.resize(760, 480)
        if files:
            self.editor.add_files(files)

    def _ok(self) -> None:
        c = self.controller
        photos = self.editor.photos(c.project_folder() if c.path else None)
        if photos is None:
            return
        if not photos or c.push(add_photos_command(c.project, photos)):
            self.accept()
        else:
            self.editor.problem.setText(c.last_refusal)
