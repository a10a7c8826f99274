"""New project (Ctrl+N): the set-up flow from image files to a project ready to measure.

Pages, each applied to the document when the operator presses Next (so every step is
on the undo stack, and Back + Next changes only what was edited):

1. Cameras -- ``app.camera_editor.CamerasEditor`` (several cameras; certificate paste).
2. Photos -- ``app.photo_list.PhotoListEditor`` (file dialog or drag-and-drop; ids editable);
   a camera without an image size takes the first photo's.
3. Strips and order -- ``app.strip_order.StripOrderEditor``.
4. Settings -- ``app.settings_dialog.SettingsEditor`` (every field of ``Settings``).
5. Control and orientation -- ``app.import_dialogs.ControlImportPanel`` and an optional
   omega-phi-kappa file; the project's name and, optionally, the file to save it to.

A refused page stays, with the reason next to the field. The same editors are the
Project menu's dialogs, for changes later.
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtWidgets import (
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QVBoxLayout,
    QWizard,
    QWizardPage,
)

from triplet_at.core.commands import Macro, SetAttributes
from triplet_at.core.formats.registry import importer

from triplet_at.app.gui.camera_editor import CamerasEditor
from triplet_at.app.gui.form_fields import EntryField
from triplet_at.app.gui.import_dialogs import ControlImportPanel, import_opk
from triplet_at.app.view.numeric_entry import EntryError
from triplet_at.app.gui.photo_list import PhotoListEditor, add_photos_command
from triplet_at.app.gui.settings_dialog import SettingsEditor, settings_scroll_area
from triplet_at.app.gui.strip_order import StripOrderEditor
from triplet_at.app.gui.widgets import problem_label


class _Page(QWizardPage):
    def __init__(self, wizard: "SetupWizard", title: str, subtitle: str):
        super().__init__()
        self.w = wizard
        self.setTitle(title)
        self.setSubTitle(subtitle)
        self.lay = QVBoxLayout(self)


class CamerasPage(_Page):
    def __init__(self, wizard):
        super().__init__(wizard, "Cameras", "The calibration certificate of each camera: values with their units, "
                                            "fiducials pasted from the certificate.")
        self.editor = CamerasEditor(wizard.controller.project)
        self.lay.addWidget(self.editor)

    def initializePage(self):  # noqa: N802
        self.editor.project = self.w.controller.project

    def validatePage(self):  # noqa: N802
        return self.editor.apply(self.w.controller)


class PhotosPage(_Page):
    def __init__(self, wizard):
        super().__init__(wizard, "Photos", "The image files of the job, in flight order where possible.")
        self.editor = PhotoListEditor(wizard.controller.project)
        self.done_label = QLabel()
        self.lay.addWidget(self.editor, 1)
        self.lay.addWidget(self.done_label)

    def initializePage(self):  # noqa: N802
        c = self.w.controller
        self.editor.project = c.project
        self.editor.set_camera_ids(list(c.project.cameras))
        n = len(c.project.photos)
        self.done_label.setText(f"The project has {n} photo(s)." if n else "")

    def validatePage(self):  # noqa: N802
        c = self.w.controller
        photos = self.editor.photos(c.project_folder() if c.path else None)
        if photos is None:
            return False
        if not photos:
            if c.project.photos:
                return True
            self.editor.problem.setText("add at least one image")
            return False
        commands = [add_photos_command(c.project, photos)]
        sizes = dict(zip((p.id for p in photos), self.editor.sizes()))
        for cid, cam in c.project.cameras.items():
            first = next((p for p in photos if p.camera_id == cid), None)
            if first is not None and cam.image_size_px is None:
                commands.append(SetAttributes(f"camera:{cid}", {"image_size_px": tuple(sizes[first.id])}))
            elif first is not None and tuple(cam.image_size_px) != tuple(sizes[first.id]):
                self.editor.problem.setText(
                    f"photo {first.id} is {sizes[first.id][0]} × {sizes[first.id][1]} px, camera {cid} says "
                    f"{cam.image_size_px[0]} × {cam.image_size_px[1]} px: correct the camera (Back) or the file")
                return False
        ok = c.push(commands[0] if len(commands) == 1 else Macro(commands, label=commands[0].text))
        if not ok:
            self.editor.problem.setText(c.last_refusal)
            return False
        self.editor.table.setRowCount(0)
        return True


class StripsPage(_Page):
    def __init__(self, wizard):
        super().__init__(wizard, "Strips and order", "The order the windows, Page Up/Down and the triplets use.")
        self.editor = StripOrderEditor(wizard.controller.project)
        self.lay.addWidget(self.editor)

    def initializePage(self):  # noqa: N802
        self.editor.load(self.w.controller.project)

    def validatePage(self):  # noqa: N802
        cmd = self.editor.command(self.w.controller.project)
        if cmd is None:
            return True
        if not self.w.controller.push(cmd):
            self.editor.problem.setText(self.w.controller.last_refusal)
            return False
        return True


class SettingsPage(_Page):
    def __init__(self, wizard):
        super().__init__(wizard, "Settings", "How the solves weigh, test and correct the measurements.")
        self.scroll = settings_scroll_area()  # the wizard keeps its size; the explanations are not squeezed
        self.lay.addWidget(self.scroll)
        self.editor = None

    def initializePage(self):  # noqa: N802
        self.editor = SettingsEditor(self.w.controller.project.settings)
        self.scroll.setWidget(self.editor)  # (the previous form is deleted)

    def validatePage(self):  # noqa: N802
        try:
            cmd = self.editor.command(self.w.controller.project.settings)
        except EntryError:
            return False
        return cmd is None or self.w.controller.push(cmd)


class ControlPage(_Page):
    def __init__(self, wizard):
        super().__init__(wizard, "Control, orientation and name",
                         "Control points from a CSV (optional: they can be typed or pasted into the ground-points "
                         "table later), approximate orientation from GNSS/INS (optional), and where to save.")
        c = wizard.controller
        self.control = ControlImportPanel(c)
        self.opk = QLineEdit()
        self.opk.setObjectName("opkFile")
        self.opk.setPlaceholderText("omega-phi-kappa file (optional)")
        browse_opk = QPushButton("Browse…")
        browse_opk.clicked.connect(self._browse_opk)
        self.opk_problem = problem_label()
        self.name = EntryField("project_name", "", lambda t: t.strip() or "untitled")
        self.save_path = QLineEdit()
        self.save_path.setObjectName("savePath")
        self.save_path.setPlaceholderText("project file (optional; File → Save As later)")
        browse_save = QPushButton("Browse…")
        browse_save.clicked.connect(self._browse_save)
        self.save_problem = problem_label()
        opk_row = QHBoxLayout()
        opk_row.addWidget(self.opk, 1)
        opk_row.addWidget(browse_opk)
        save_row = QHBoxLayout()
        save_row.addWidget(self.save_path, 1)
        save_row.addWidget(browse_save)
        form = QFormLayout()
        form.addRow("Approximate orientation", opk_row)
        form.addRow("", self.opk_problem)
        form.addRow("Project name", self.name)
        form.addRow("Save as", save_row)
        form.addRow("", self.save_problem)
        self.lay.addWidget(self.control, 1)
        self.lay.addLayout(form)

    def initializePage(self):  # noqa: N802
        self.name.set_value(self.w.controller.project.name)

    def _browse_opk(self):
        path, _ = QFileDialog.getOpenFileName(self, "Omega-phi-kappa file", "",
                                              importer("opk").file_filter + ";;All files (*)")
        if path:
            self.opk.setText(path)

    def _browse_save(self):
        from triplet_at.app.gui.main_window import PROJECT_FILTER

        path, _ = QFileDialog.getSaveFileName(self, "Save project as", "", PROJECT_FILTER)
        if path:
            self.save_path.setText(path)

    def validatePage(self):  # noqa: N802
        c = self.w.controller
        if not self.control.apply(optional=True):
            return False
        if self.opk.text().strip():
            ok, text = import_opk(c, self.opk.text().strip())
            if not ok:
                self.opk_problem.setText(text)
                return False
            self.opk.clear()
            self.opk_problem.clear()
        name = self.name.value()
        if name != c.project.name:
            c.project.name = name  # the name is not an undoable edit: it titles the document
        target = self.save_path.text().strip()
        if target:
            if not self.w.save(Path(target)):
                self.save_problem.setText(c.last_message if hasattr(c, "last_message") else f"cannot save {target}")
                return False
        return True


class SetupWizard(QWizard):
    """The set-up flow; ``save(path)`` is the window's Save As (a hook)."""

    def __init__(self, controller, parent=None, save=None):
        super().__init__(parent)
        self.controller = controller
        self.save = save or (lambda path: controller.save(path))
        self.setWindowTitle("New project")
        self.setWizardStyle(QWizard.WizardStyle.ClassicStyle)
        self.setOption(QWizard.WizardOption.NoBackButtonOnStartPage, True)
        self.cameras_page = CamerasPage(self)
        self.photos_page = PhotosPage(self)
        self.strips_page = StripsPage(self)
        self.settings_page = SettingsPage(self)
        self.control_page = ControlPage(self)
        for p in (self.cameras_page, self.photos_page, self.strips_page, self.settings_page, self.control_page):
            self.addPage(p)
        self.resize(1000, 720)
