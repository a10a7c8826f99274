"""The camera editor: every value of a calibration certificate, with its unit, checked field by field.

``CameraEditor`` edits one ``core.model.Camera``: id and name, focal length, principal
point, pixel size, image size, format, the calibrated fiducial coordinates (a table;
rows pasted from a certificate, whitespace, tab or comma separated), radial distortion
as K-coefficients or as the certificate's table of (r, Δr), and decentering.
``camera()`` returns the edited camera, or None after showing each refused entry next
to its field. ``CamerasEditor`` holds several cameras (a list with New / Remove) and
turns the edits into one undoable step of ``SetCamera`` commands
(``commands(project)``); ``CameraDialog`` is it in a dialog (Project -> Cameras…,
the Camera dock's Edit button, the set-up wizard's camera page).
"""
from __future__ import annotations

import copy
from typing import Optional

from PySide6.QtCore import Qt
from PySide6.QtGui import QGuiApplication, QKeySequence
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QDialog,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QStackedWidget,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from triplet_at.core.commands import Macro, SetCamera
from triplet_at.core.model import Camera, Distortion, Project

from triplet_at.app.gui.form_fields import EntryField, number_field, values_of
from triplet_at.app.view.numeric_entry import EntryError, parse_number, parse_point_id, split_cells
from triplet_at.app.gui.widgets import PROBLEM_COLOUR, button_row, compact_table, problem_label, ok_cancel_layout


def parse_table(text: str, n_cols: int, what: str, first_is_id: bool) -> list[list]:
    """Rows of a pasted certificate table: ``id x y`` (``first_is_id``) or ``r dr``.

    Cells are whitespace, tab, semicolon or comma separated; a header line (a first row
    whose numbers do not parse) is skipped; any other bad cell is an ``EntryError``
    naming its line."""
    rows: list[list] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = split_cells(line)
        try:
            if len(cells) < n_cols:
                raise EntryError(f"{what} line {lineno}: {len(cells)} value(s), {n_cols} expected")
            row: list = []
            for k, cell in enumerate(cells[:n_cols]):
                if first_is_id and k == 0:
                    row.append(parse_point_id(cell, f"{what} line {lineno}"))
                else:
                    row.append(parse_number(cell, f"{what} line {lineno} column {k + 1}"))
        except EntryError:
            if not rows and lineno == _first_line(text):
                continue  # a header
            raise
        rows.append(row)
    if not rows:
        raise EntryError(f"{what}: no rows in the pasted text")
    return rows


PIXEL_FRAME_HINT = ("Scans measured in pixels without fiducials: the frame starts at the image's top-left corner, "
                    "x right, y up, so the principal point's y is negative.")


def principal_point_problem(cam: Camera) -> Optional[tuple[int, str]]:
    """(axis 0 or 1, why) when the principal point lies outside the image of a camera whose photos are
    measured in pixels without fiducials (its frame: the image's top-left corner, x right, y up, so the image
    spans x 0..width and y -height..0 mm), else None. The usual slip is the certificate's 'from the top-left
    corner' y typed positive: the solves then start far off and fail without saying why."""
    if cam.fiducials_mm or not cam.pixel_size_mm:
        return None
    if cam.image_size_px:
        width, height = (n * cam.pixel_size_mm for n in cam.image_size_px)
    elif cam.format_mm:
        width, height = cam.format_mm
    else:
        return None
    x, y = cam.principal_point_mm
    if not 0.0 <= x <= width:
        return 0, (f"{x:g} mm is outside the image (x 0 to {width:.6g} mm from its left edge: pixels without "
                   f"fiducials are measured from the top-left corner)")
    if not -height <= y <= 0.0:
        guess = f" (did you mean {-y:g}?)" if 0.0 < y <= height else ""
        return 1, (f"{y:g} mm is outside the image (y 0 to {-height:.6g} mm: pixels without fiducials are measured "
                   f"from the top-left corner, y up){guess}")
    return None


def _first_line(text: str) -> int:
    for i, line in enumerate(text.splitlines(), 1):
        if line.strip() and not line.lstrip().startswith("#"):
            return i
    return 0


class _PasteTable(QTableWidget):
    """A table whose Ctrl+V pastes rows of text (``on_paste(text)``)."""

    def __init__(self, rows: int, headers: list[str], on_paste):
        super().__init__(rows, len(headers))
        self.setHorizontalHeaderLabels(headers)
        compact_table(self, QHeaderView.ResizeMode.Stretch)
        self.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self._on_paste = on_paste

    def keyPressEvent(self, event):  # noqa: N802
        if event.matches(QKeySequence.StandardKey.Paste):
            self._on_paste(QGuiApplication.clipboard().text())
            return
        super().keyPressEvent(event)

    def cells(self) -> list[list[str]]:
        return [[(self.item(r, c).text() if self.item(r, c) else "") for c in range(self.columnCount())]
                for r in range(self.rowCount())]

    def set_rows(self, rows) -> None:
        self.setRowCount(0)
        for row in rows:
            r = self.rowCount()
            self.insertRow(r)
            for c, v in enumerate(row):
                self.setItem(r, c, QTableWidgetItem(v if isinstance(v, str) else f"{v:.12g}"))


class CameraEditor(QWidget):
    """The fields of one camera."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.id_field = EntryField("camera_id", "", lambda t: parse_point_id(t, "camera id"),
                                   "the camera's id (photos refer to it)")
        self.name_field = EntryField("camera_name", "", lambda t: t.strip(), "a free description")
        self.focal = number_field("focal_mm", "focal length", "mm", positive=True, tip="the calibrated focal length c")
        self.ppx = number_field("ppx_mm", "principal point x", "mm", tip="in the fiducial frame (x right)")
        self.ppy = number_field("ppy_mm", "principal point y", "mm", tip="in the fiducial frame (y up)")
        self.pixel = number_field("pixel_um", "pixel size", "µm", allow_empty=True, positive=True,
                                  tip="the scan's pixel size (needed for pixel measurements without fiducials)")
        self.width_px = number_field("width_px", "image width", "px", allow_empty=True, positive=True, integer=True)
        self.height_px = number_field("height_px", "image height", "px", allow_empty=True, positive=True, integer=True)
        self.format_w = number_field("format_w_mm", "format width", "mm", allow_empty=True, positive=True)
        self.format_h = number_field("format_h_mm", "format height", "mm", allow_empty=True, positive=True)
        self.k = [number_field(f"k{i}", f"K{i}", u, tip=t) for i, (u, t) in enumerate((
            ("", "linear ('balanced') term: dr = K0 r"), ("mm⁻²", "dr = K1 r³"), ("mm⁻⁴", "dr = K2 r⁵"),
            ("mm⁻⁶", "dr = K3 r⁷")))]
        self.p = [number_field(f"p{i}", f"P{i}", "mm⁻¹", tip="decentering (Brown)") for i in (1, 2)]
        self.fields = [self.id_field, self.name_field, self.focal, self.ppx, self.ppy, self.pixel, self.width_px,
                       self.height_px, self.format_w, self.format_h, *self.k, *self.p]

        form = QFormLayout()
        form.addRow("Id", self.id_field)
        form.addRow("Name", self.name_field)
        form.addRow("Focal length", self.focal)
        form.addRow("Principal point x", self.ppx)
        form.addRow("Principal point y", self.ppy)
        self.pp_hint = QLabel(PIXEL_FRAME_HINT)  # the frame; a principal point outside the image is said here
        self.pp_hint.setObjectName("principalPointHint")
        self.pp_hint.setWordWrap(True)
        self._say_frame(None)
        form.addRow("", self.pp_hint)
        form.addRow("Pixel size", self.pixel)
        form.addRow("Image width", self.width_px)
        form.addRow("Image height", self.height_px)
        form.addRow("Format width", self.format_w)
        form.addRow("Format height", self.format_h)

        self.fiducials = _PasteTable(0, ["Fiducial", "x (mm)", "y (mm)"], self.paste_fiducials)
        self.fiducials.setObjectName("fiducialTable")
        self.fid_problem = problem_label()
        paste_fid = QPushButton("Paste from certificate")
        paste_fid.setToolTip("rows 'id x y' (mm), whitespace, tab or comma separated, from the clipboard")
        paste_fid.clicked.connect(lambda: self.paste_fiducials(QGuiApplication.clipboard().text()))
        add_fid = QPushButton("Add row")
        add_fid.clicked.connect(lambda: self.fiducials.insertRow(self.fiducials.rowCount()))
        del_fid = QPushButton("Remove rows")
        del_fid.clicked.connect(lambda: _remove_selected_rows(self.fiducials))
        fid_box = QGroupBox("Calibrated fiducials (fiducial frame: x right, y up, mm)")
        fl = QVBoxLayout(fid_box)
        fl.addWidget(self.fiducials)
        fl.addLayout(button_row(paste_fid, add_fid, del_fid))
        fl.addWidget(self.fid_problem)

        self.radial_mode = QComboBox()
        self.radial_mode.setObjectName("radialMode")
        self.radial_mode.addItem("K-coefficients", "k")
        self.radial_mode.addItem("Certificate table (r, Δr)", "table")
        self.radial_stack = QStackedWidget()
        self.radial_stack.setSizePolicy(self.radial_stack.sizePolicy().horizontalPolicy(),
                                        self.radial_stack.sizePolicy().verticalPolicy().Maximum)
        kw = QWidget()
        kf = QFormLayout(kw)
        kf.setContentsMargins(0, 0, 0, 0)
        for i, f in enumerate(self.k):
            kf.addRow(f"K{i}", f)
        tw = QWidget()
        tl = QVBoxLayout(tw)
        tl.setContentsMargins(0, 0, 0, 0)
        self.radial_table = _PasteTable(0, ["r (mm)", "Δr (µm)"], self.paste_radial)
        self.radial_table.setObjectName("radialTable")
        paste_r = QPushButton("Paste from certificate")
        paste_r.clicked.connect(lambda: self.paste_radial(QGuiApplication.clipboard().text()))
        add_r = QPushButton("Add row")
        add_r.clicked.connect(lambda: self.radial_table.insertRow(self.radial_table.rowCount()))
        del_r = QPushButton("Remove rows")
        del_r.clicked.connect(lambda: _remove_selected_rows(self.radial_table))
        tl.addWidget(QLabel("Distorted minus ideal radial distance Δr at r, interpolated linearly"))
        tl.addWidget(self.radial_table)
        tl.addLayout(button_row(paste_r, add_r, del_r))
        self.radial_stack.addWidget(kw)
        self.radial_stack.addWidget(tw)
        self.radial_mode.currentIndexChanged.connect(self.radial_stack.setCurrentIndex)
        self.radial_problem = problem_label()
        dist_box = QGroupBox("Lens distortion (distorted minus ideal, r in mm)")
        dl = QVBoxLayout(dist_box)
        row = QHBoxLayout()
        row.addWidget(QLabel("Radial distortion given as"))
        row.addWidget(self.radial_mode, 1)
        dl.addLayout(row)
        dl.addWidget(self.radial_stack)
        dl.addWidget(self.radial_problem)
        pf = QFormLayout()
        pf.addRow("Decentering P1", self.p[0])
        pf.addRow("Decentering P2", self.p[1])
        dl.addLayout(pf)
        dl.addStretch(1)

        lay = QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        left = QVBoxLayout()
        left.addLayout(form)
        left.addWidget(fid_box, 1)
        lay.addLayout(left, 1)
        lay.addWidget(dist_box, 1)
        self.load(Camera("camera", 152.0))

    # ------------------------------------------------------------------ in
    def load(self, cam: Camera) -> None:
        self.id_field.set_value(cam.id)
        self.name_field.set_value(cam.name)
        self.focal.set_value(cam.focal_mm)
        self.ppx.set_value(cam.principal_point_mm[0])
        self.ppy.set_value(cam.principal_point_mm[1])
        self.pixel.set_value(None if cam.pixel_size_mm is None else cam.pixel_size_mm * 1000.0)
        w, h = cam.image_size_px or (None, None)
        self.width_px.set_value(w)
        self.height_px.set_value(h)
        fw, fh = cam.format_mm or (None, None)
        self.format_w.set_value(fw)
        self.format_h.set_value(fh)
        d = cam.distortion
        for f, v in zip(self.k, (d.k0, d.k1, d.k2, d.k3)):
            f.set_value(v)
        self.p[0].set_value(d.p1)
        self.p[1].set_value(d.p2)
        self.fiducials.set_rows([(fid, x, y) for fid, (x, y) in cam.fiducials_mm.items()])
        self.radial_table.set_rows(d.radial_table)
        self.radial_mode.setCurrentIndex(1 if d.radial_table and not (d.k0 or d.k1 or d.k2 or d.k3) else 0)
        self.fid_problem.clear()
        self.radial_problem.clear()

    def set_image_size(self, width: int, height: int) -> None:
        """Fill the image size (from the photos) where it is empty."""
        if not self.width_px.text().strip() and not self.height_px.text().strip():
            self.width_px.set_value(int(width))
            self.height_px.set_value(int(height))

    def paste_fiducials(self, text: str) -> bool:
        try:
            rows = parse_table(text, 3, "fiducials", first_is_id=True)
        except EntryError as exc:
            self.fid_problem.setText(str(exc))
            return False
        self.fiducials.set_rows(rows)
        self.fid_problem.clear()
        return True

    def paste_radial(self, text: str) -> bool:
        try:
            rows = parse_table(text, 2, "distortion table", first_is_id=False)
        except EntryError as exc:
            self.radial_problem.setText(str(exc))
            return False
        self.radial_table.set_rows(rows)
        self.radial_mode.setCurrentIndex(1)
        self.radial_problem.clear()
        return True

    # ------------------------------------------------------------------ out
    def camera(self) -> Optional[Camera]:
        """The edited camera, or None (each refused entry says why next to its field)."""
        v = values_of(self.fields)
        fiducials = self._fiducials()
        radial = self._radial_table() if self.radial_mode.currentData() == "table" else []
        if v is None or fiducials is None or radial is None:
            return None
        if (v["width_px"] is None) != (v["height_px"] is None):
            (self.height_px if v["height_px"] is None else self.width_px).show_problem("give both width and height")
            return None
        if (v["format_w_mm"] is None) != (v["format_h_mm"] is None):
            (self.format_h if v["format_h_mm"] is None else self.format_w).show_problem("give both width and height")
            return None
        ks = [v[f"k{i}"] for i in range(4)] if self.radial_mode.currentData() == "k" else [0.0] * 4
        cam = Camera(
            id=v["camera_id"], name=v["camera_name"], focal_mm=v["focal_mm"],
            principal_point_mm=(v["ppx_mm"], v["ppy_mm"]),
            format_mm=None if v["format_w_mm"] is None else (v["format_w_mm"], v["format_h_mm"]),
            pixel_size_mm=None if v["pixel_um"] is None else v["pixel_um"] / 1000.0,
            image_size_px=None if v["width_px"] is None else (v["width_px"], v["height_px"]),
            fiducials_mm=fiducials,
            distortion=Distortion(*ks, p1=v["p1"], p2=v["p2"], radial_table=radial))
        problem = principal_point_problem(cam)
        self._say_frame(problem)
        if problem is not None:
            (self.ppx, self.ppy)[problem[0]].show_problem("outside the image")
            return None
        return cam

    def _say_frame(self, problem: Optional[tuple[int, str]]) -> None:
        """Under the principal point: its frame, or (in red, the width of the form) why it is refused."""
        if problem is None:
            self.pp_hint.setText(PIXEL_FRAME_HINT)
            self.pp_hint.setStyleSheet("color: #555;")
        else:
            self.pp_hint.setText(f"Principal point {'xy'[problem[0]]}: {problem[1]}")
            self.pp_hint.setStyleSheet(f"color: {PROBLEM_COLOUR};")

    def _fiducials(self) -> Optional[dict]:
        out: dict = {}
        try:
            for r, cells in enumerate(self.fiducials.cells(), 1):
                if not any(c.strip() for c in cells):
                    continue
                fid = parse_point_id(cells[0], f"fiducial row {r}")
                if fid in out:
                    raise EntryError(f"fiducial {fid} is given twice (row {r})")
                out[fid] = (parse_number(cells[1], f"fiducial {fid} x"), parse_number(cells[2], f"fiducial {fid} y"))
        except EntryError as exc:
            self.fid_problem.setText(str(exc))
            return None
        self.fid_problem.clear()
        return out

    def _radial_table(self) -> Optional[list]:
        out = []
        try:
            for r, cells in enumerate(self.radial_table.cells(), 1):
                if not any(c.strip() for c in cells):
                    continue
                rr = parse_number(cells[0], f"distortion table row {r}: r")
                if rr < 0:
                    raise EntryError(f"distortion table row {r}: r must not be negative")
                if out and rr <= out[-1][0]:
                    raise EntryError(f"distortion table row {r}: r must increase ({rr:g} after {out[-1][0]:g})")
                out.append((rr, parse_number(cells[1], f"distortion table row {r}: Δr")))
        except EntryError as exc:
            self.radial_problem.setText(str(exc))
            return None
        self.radial_problem.clear()
        return out


def _remove_selected_rows(table: QTableWidget) -> None:
    for r in sorted({i.row() for i in table.selectedIndexes()}, reverse=True):
        table.removeRow(r)


class CamerasEditor(QWidget):
    """Several cameras: a list, New / Remove, the editor of the selected one."""

    def __init__(self, project: Project, parent=None):
        super().__init__(parent)
        self.project = project
        # working copies: [(original id or None, camera)] -- a renamed camera keeps its original id here
        self.items: list[list] = [[cid, copy.deepcopy(cam)] for cid, cam in project.cameras.items()]
        self.removed: list[str] = []
        self.box = QComboBox()
        self.box.setObjectName("cameraList")
        self.new_button = QPushButton("New camera")
        self.remove_button = QPushButton("Remove camera")
        self.new_button.clicked.connect(self.new_camera)
        self.remove_button.clicked.connect(self.remove_camera)
        self.editor = CameraEditor()
        self.problem = problem_label()
        top = QHBoxLayout()
        top.addWidget(QLabel("Camera"))
        top.addWidget(self.box, 1)
        top.addWidget(self.new_button)
        top.addWidget(self.remove_button)
        lay = QVBoxLayout(self)
        lay.addLayout(top)
        lay.addWidget(self.editor, 1)
        lay.addWidget(self.problem)
        self._shown = -1
        self.box.currentIndexChanged.connect(self._switch)
        if not self.items:
            self.items.append([None, Camera("camera", 152.0)])
        self._fill_box(0)

    def _fill_box(self, index: int) -> None:
        self.box.blockSignals(True)
        self.box.clear()
        for _orig, cam in self.items:
            self.box.addItem(f"{cam.id}  {cam.name}".strip())
        self.box.blockSignals(False)
        self._shown = -1
        self.box.setCurrentIndex(index)
        self._switch(index)

    def _switch(self, index: int) -> None:
        if self._shown >= 0 and self._shown != index and not self._keep_shown():
            self.box.blockSignals(True)
            self.box.setCurrentIndex(self._shown)
            self.box.blockSignals(False)
            return
        self._shown = index
        if 0 <= index < len(self.items):
            self.editor.load(self.items[index][1])

    def _keep_shown(self) -> bool:
        """Take the editor's camera into the working list; False if an entry is refused."""
        if self._shown < 0 or self._shown >= len(self.items):
            return True
        cam = self.editor.camera()
        if cam is None:
            return False
        self.items[self._shown][1] = cam
        self.box.setItemText(self._shown, f"{cam.id}  {cam.name}".strip())
        return True

    def new_camera(self) -> None:
        if not self._keep_shown():
            return
        ids = {c.id for _o, c in self.items}
        n = len(self.items) + 1
        while f"camera{n}" in ids:
            n += 1
        self.items.append([None, Camera(f"camera{n}", 152.0)])
        self._fill_box(len(self.items) - 1)

    def remove_camera(self) -> None:
        i = self.box.currentIndex()
        if not (0 <= i < len(self.items)):
            return
        orig, cam = self.items[i]
        if orig is not None:
            users = [p.id for p in self.project.photos if p.camera_id == orig]
            if users:
                self.problem.setText(f"camera {orig} is used by photo(s) {', '.join(users[:5])}: it cannot be removed")
                return
            self.removed.append(orig)
        del self.items[i]
        self._shown = -1
        if not self.items:
            self.items.append([None, Camera("camera", 152.0)])
        self._fill_box(max(0, i - 1))

    def cameras(self) -> Optional[list[Camera]]:
        if not self._keep_shown():
            return None
        ids = [c.id for _o, c in self.items]
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            self.problem.setText(f"camera id(s) {', '.join(sorted(dup))} given twice")
            return None
        self.problem.clear()
        return [c for _o, c in self.items]

    def current_camera_id(self) -> str:
        i = self.box.currentIndex()
        return self.items[i][1].id if 0 <= i < len(self.items) else ""

    def commands(self) -> Optional[list]:
        """The ``SetCamera`` commands of the edits (empty: nothing changed); None if an entry is refused."""
        if self.cameras() is None:
            return None
        out = []
        for orig, cam in self.items:
            if orig is None:
                out.append(SetCamera(cam.id, cam))
            elif orig != cam.id:
                out.append(SetCamera(cam.id, cam, replaces=orig))
            elif self.project.cameras.get(orig) != cam:
                out.append(SetCamera(cam.id, cam))
        out.extend(SetCamera(cid, None) for cid in self.removed)
        return out

    def apply(self, controller) -> bool:
        """Push the edits as one undo step; False (with the reason shown) if refused."""
        cmds = self.commands()
        if cmds is None:
            return False
        if not cmds:
            return True
        cmd = cmds[0] if len(cmds) == 1 else Macro(cmds, label=f"edit {len(cmds)} cameras")
        ok = controller.push(cmd)
        if not ok:
            self.problem.setText(getattr(controller, "last_refusal", "") or "the change was refused")
        else:
            self.project = controller.project
            self.items = [[cid, copy.deepcopy(cam)] for cid, cam in controller.project.cameras.items()]
            self.removed = []
        return ok


class CameraDialog(QDialog):
    """Project -> Cameras…: edit the cameras; OK applies them as one undo step."""

    def __init__(self, controller, parent=None, select: str = ""):
        super().__init__(parent)
        self.setWindowTitle("Cameras")
        self.controller = controller
        self.cameras = CamerasEditor(controller.project)
        if select:
            for i, (_o, cam) in enumerate(self.cameras.items):
                if cam.id == select:
                    self.cameras.box.setCurrentIndex(i)
        ok_cancel_layout(self, self.cameras, self._ok)
        self.resize(980, 620)

    def _ok(self) -> None:
        if self.cameras.apply(self.controller):
            self.accept()


__all__ = ["CameraEditor", "CamerasEditor", "CameraDialog", "parse_table", "Qt"]
