"""What an operator met setting up the Strasbourg job from its bare image files in the window:
each test drives the widget as the operator did and checks the fix."""
from __future__ import annotations

from pathlib import Path

import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QPushButton

STRASBOURG = Path(__file__).resolve().parents[2] / "resources" / "strasbourg"


@pytest.mark.parametrize("which, sigma", [("weighted", (0.02, 0.02, 0.04)), ("fixed", (0.0, 0.0, 0.0))])
def test_the_dbat_control_list_is_imported_as_it_comes(window, qtbot, which, sigma):
    """ctrlpts-*.txt 'id, name, X, Y, Z[, sX, sY, sZ]' (DBAT, PhotoModeler): "detect from the file" read the name
    column as X ("x 'B3.05' is not a number") and no flavour took it; now detect falls back to the DBAT list."""
    from triplet_at.app.gui.import_dialogs import ControlImportDialog

    c = window.controller
    dialog = ControlImportDialog(c, window)
    qtbot.addWidget(dialog)
    panel = dialog.panel
    assert panel.flavour.currentData() == "auto"
    qtbot.keyClicks(panel.path_edit, str(STRASBOURG / "control" / f"ctrlpts-{which}.txt"))
    preview = next(b for b in panel.findChildren(QPushButton) if b.text() == "Preview")
    qtbot.mouseClick(preview, Qt.MouseButton.LeftButton)
    assert panel.problem.text() == ""
    assert panel.preview.rowCount() == 16
    row = [panel.preview.item(0, k).text() for k in range(panel.preview.columnCount())]
    assert row[:3] == ["317", "B2.16", "control"]  # the surveyor's name of the point, to check against the list
    assert panel.apply()
    points = c.project.points
    assert len(points) == 16 and all(g.role == "control" for g in points.values())
    assert points["375"].name == "B3.05"
    assert (points["375"].X, points["375"].Y, points["375"].Z) == (999619.041, 112370.818, 138.97)
    assert points["375"].sigma_m == sigma
    c.stack.undo()
    assert not c.project.points


def test_a_file_no_reader_takes_still_says_what_is_wrong(window, qtbot, tmp_path):
    """The fall-back to the DBAT list does not hide the control CSV's message for a file that is neither."""
    from triplet_at.app.gui.import_dialogs import ControlImportPanel

    bad = tmp_path / "control.csv"
    bad.write_text("A, 1.0, 2.0, 3.0\nB, 1.0, two, 3.0\n")
    panel = ControlImportPanel(window.controller)
    qtbot.addWidget(panel)
    panel.path_edit.setText(str(bad))
    assert panel.run_preview() is None
    assert "control.csv:2" in panel.problem.text() and "two" in panel.problem.text()
    assert not window.controller.project.points


def _clipped_labels(widget) -> list[str]:
    """The word-wrapped labels of ``widget`` drawn shorter than their text needs."""
    from PySide6.QtWidgets import QLabel

    return [label.text() for label in widget.findChildren(QLabel)
            if label.isVisible() and label.wordWrap() and label.text()
            and label.height() < label.heightForWidth(label.width())]


def test_the_wizard_settings_page_shows_every_explanation_whole(window, qtbot):
    """The set-up wizard's Settings page squeezed the two-line explanations into one line's height
    ('cantilever adjustment: ... lowered automatically to what the control along the strip determines'
    cut in half) and grew the wizard past the screen; the form now scrolls, as Project -> Settings does."""
    from triplet_at.app.gui.setup_wizard import SetupWizard

    wizard = SetupWizard(window.controller, window)
    qtbot.addWidget(wizard)
    wizard.setStartId(wizard.pageIds()[3])
    wizard.restart()
    wizard.show()
    qtbot.waitExposed(wizard)
    qtbot.waitUntil(lambda: wizard.currentPage() is wizard.settings_page)
    qtbot.wait(50)
    editor = wizard.settings_page.editor
    assert editor.isVisible()
    assert _clipped_labels(editor) == []
    assert wizard.height() <= 760


def _type_field(qtbot, field, text: str) -> None:
    field.edit.selectAll()
    qtbot.keyClicks(field.edit, text)


def test_a_principal_point_typed_as_the_certificate_gives_it_is_refused_with_the_sign_to_use(window, qtbot):
    """The report gives the principal point '26.577 mm, 38.811 mm measured from the top-left corner'; typed so
    into the wizard's camera page (y positive: above the image in the frame of pixel scans without fiducials)
    it was taken silently and every solve started far off. Now Next refuses it and says the sign."""
    from PySide6.QtWidgets import QWizard

    from triplet_at.app.gui.setup_wizard import SetupWizard

    wizard = SetupWizard(window.controller, window)
    qtbot.addWidget(wizard)
    wizard.show()
    qtbot.waitExposed(wizard)
    editor = wizard.cameras_page.editor.editor
    for field, text in ((editor.focal, "123.939"), (editor.ppx, "26.577"), (editor.ppy, "38.811"),
                        (editor.pixel, "6"), (editor.format_w, "53.148"), (editor.format_h, "77.976")):
        _type_field(qtbot, field, text)
    next_button = wizard.button(QWizard.WizardButton.NextButton)
    qtbot.mouseClick(next_button, Qt.MouseButton.LeftButton)
    assert wizard.currentPage() is wizard.cameras_page
    assert editor.ppy.problem.text() == "outside the image"
    assert "did you mean -38.811?" in editor.pp_hint.text()
    assert _clipped_labels(editor) == []  # the whole reason, at the form's width (beside the field it was cut)
    assert not window.controller.project.cameras
    _type_field(qtbot, editor.ppy, "-38.811")
    qtbot.mouseClick(next_button, Qt.MouseButton.LeftButton)
    assert wizard.currentPage() is wizard.photos_page
    assert "did you mean" not in editor.pp_hint.text()
    (cam,) = window.controller.project.cameras.values()
    assert cam.principal_point_mm == (26.577, -38.811)


def _camera_dock_with_strasbourg(window):
    """The Camera dock showing the Strasbourg camera, put into the document as one command; (panel, camera id)."""
    from triplet_at.app.gui.docks.camera import CameraPanel
    from triplet_at.core.commands import SetCamera
    from triplet_at.core.samples import strasbourg_camera

    cam = strasbourg_camera()
    assert window.controller.push(SetCamera(cam.id, cam))
    panel = window.findChild(CameraPanel)
    panel.reload_cameras()
    return panel, cam.id


def test_the_camera_dock_refuses_a_principal_point_outside_the_image(window, qtbot):
    """The same slip in the Camera dock's field: not applied, the reason under the dock."""
    c = window.controller
    panel, cam_id = _camera_dock_with_strasbourg(window)
    edit = panel.edits["ppy"]
    edit.setFocus()
    edit.selectAll()
    qtbot.keyClicks(edit, "38.811")
    qtbot.keyClick(edit, Qt.Key.Key_Return)
    assert c.project.cameras[cam_id].principal_point_mm == (26.577, -38.811)
    assert "did you mean -38.811?" in panel.status.text()
    assert edit.text() == "-38.811"
    assert panel.status.isVisible() and panel.status.y() < panel.fiducials.y()  # under the fields, not below the fold
    edit.selectAll()
    qtbot.keyClicks(edit, "-38.9")
    qtbot.keyClick(edit, Qt.Key.Key_Return)
    assert c.project.cameras[cam_id].principal_point_mm == (26.577, -38.9)
    assert panel.status.text() == ""


def test_the_camera_dock_says_a_principal_point_set_outside_the_image_before(window, qtbot):
    """A camera entered before the check (or read from a file) with the slip: the dock says it when shown."""
    from dataclasses import replace

    from triplet_at.core.commands import SetCamera
    from triplet_at.core.samples import strasbourg_camera

    from triplet_at.app.gui.docks.camera import CameraPanel

    cam = replace(strasbourg_camera(), principal_point_mm=(26.577, 38.811))
    assert window.controller.push(SetCamera(cam.id, cam))
    panel = window.findChild(CameraPanel)
    qtbot.waitUntil(lambda: panel.camera() is not None)
    panel.refresh()
    assert "principal point y: 38.811 mm is outside the image" in panel.status.text()


def test_no_two_actions_of_the_window_share_a_shortcut(window, qtbot):
    """Alt+9 was both the Solution dock's and the Automatic measurement dock's: an ambiguous shortcut does
    nothing at all. Every window-wide shortcut now names one action; Alt+A shows the automatic measurement."""
    from PySide6.QtGui import QAction

    owners: dict[str, list[str]] = {}
    for action in window.findChildren(QAction):
        for key in action.shortcuts():
            owners.setdefault(key.toString(), []).append(action.text())
    assert {k: v for k, v in owners.items() if len(v) > 1} == {}
    dock = window.docks["autoDock"]
    assert dock.isHidden()
    qtbot.keyClick(window, Qt.Key.Key_A, Qt.KeyboardModifier.AltModifier)
    qtbot.waitUntil(dock.isVisible)


def test_a_long_run_summary_does_not_squeeze_the_automatic_panel(window, qtbot):
    """After 'Find tie points automatically' the three-line summary took the height of the 'Per area' and
    'Max per photo' spin boxes (drawn 13 px high, their numbers cut): the panel now grows and its dock scrolls."""
    window.resize(1500, 950)
    dock = window.docks["autoDock"]
    dock.show()
    dock.raise_()
    panel = window.auto_panel
    qtbot.waitUntil(panel.isVisible)
    qtbot.wait(20)
    panel.status.setText("automatic tie points: 74 points (63 on three or more photos), 39-60 per photo; of 154 "
                         "candidates confirmed by LSM (205 rays rejected)")
    qtbot.wait(50)
    for box in (panel.per_area, panel.max_per_photo):
        assert box.height() >= box.minimumSizeHint().height()
    assert _clipped_labels(panel) == []


def test_the_residuals_header_follows_the_window_re_solver(window):
    """The window's residual panel asks its re-solver whether a re-solve runs or is due."""
    a = window.analysis
    assert a.residuals.resolving() is False
    a.resolver.timer.start()
    assert a.residuals.resolving() is True
    a.resolver.timer.stop()


@pytest.mark.parametrize("name", ["plotsDock", "model3dDock"])
def test_a_floated_plot_or_3d_model_opens_big(window, qtbot, name):
    """Docked, the plots and the 3D model share the bottom strip (about 650 x 230 px in a 1500 x 950 window);
    the float button gave a window of that same small size. Floated now, they take three quarters of the window."""
    from PySide6.QtWidgets import QAbstractButton

    window.resize(1500, 950)
    dock = window.docks[name]
    qtbot.waitUntil(dock.isVisible)
    dock.raise_()
    small = dock.size()
    assert small.height() < 0.5 * window.height()
    button = dock.findChild(QAbstractButton, "qt_dockwidget_floatbutton")
    qtbot.mouseClick(button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: dock.isFloating() and dock.height() >= 0.7 * window.height())
    assert dock.width() >= 0.7 * window.width()
    dock.setFloating(False)
    qtbot.waitUntil(lambda: not dock.isFloating())


def test_the_dock_tabs_show_whole_titles(window, qtbot):
    """With the automatic measurement shown the right column's tabs read 'Image ...', 'Ground ...', 'Ca...',
    'I...': the tab bars now keep whole titles (and scroll when they do not fit)."""
    from PySide6.QtWidgets import QTabBar

    window.resize(1500, 950)
    dock = window.docks["autoDock"]
    dock.show()
    dock.raise_()
    qtbot.waitUntil(dock.isVisible)
    qtbot.wait(50)
    bars = [b for b in window.findChildren(QTabBar) if b.parent() is window and b.isVisible() and b.count()]
    titles = {b.tabText(i) for b in bars for i in range(b.count())}
    assert {"Image points", "Ground points", "Camera", "Image", "Automatic measurement"} <= titles
    for bar in bars:
        for i in range(bar.count()):
            if bar.isTabVisible(i):
                text = bar.fontMetrics().horizontalAdvance(bar.tabText(i))
                assert bar.tabRect(i).width() >= text + 20, bar.tabText(i)  # the text and the tab's padding


def _fiducial_project():
    """One photo of a metric camera with eight calibrated fiducials, all measured (px, 20 µm, a little noise)."""
    from triplet_at.core.model import Camera, Measurement, Photo, Project

    corners = [(-106.0, -106.0), (106.0, -106.0), (106.0, 106.0), (-106.0, 106.0),
               (-110.0, 0.0), (110.0, 0.0), (0.0, -110.0), (0.0, 110.0)]
    fids = {f"F{i + 1}": xy for i, xy in enumerate(corners)}
    cam = Camera(id="rc30", focal_mm=153.0, fiducials_mm=fids, image_size_px=(12000, 12000))
    noise = [0.3, -0.2, 0.1, 0.4, -0.3, 0.2, -0.1, 0.25]
    marks = [Measurement(f, 6000 + x / 0.02 + noise[i], 6000 - y / 0.02 - noise[-1 - i], "px", kind="fiducial")
             for i, (f, (x, y)) in enumerate(fids.items())]
    return Project(name="fiducials", cameras={"rc30": cam}, photos=[Photo(id="p1", camera_id="rc30",
                                                                          measurements=marks)])


def test_the_interior_orientation_dock_shows_every_fiducial(window, qtbot):
    """The Interior orientation dock showed about two rows of its table in the default layout: the eight
    fiducials of a metric camera now all show; a camera without fiducials (the Strasbourg scans) gets the
    one-line summary and no empty table."""
    from triplet_at.app.gui.docks.interior import InteriorPanel

    c = window.controller
    c.replace_project(_fiducial_project(), None)
    c.set_current_photo("p1")
    panel = window.findChild(InteriorPanel)
    qtbot.waitUntil(lambda: panel.table.rowCount() == 8)
    qtbot.wait(50)
    table = panel.table
    last = table.rowViewportPosition(7) + table.rowHeight(7)
    assert table.isVisible() and 0 < last <= table.viewport().height()
    from triplet_at.core.samples import strasbourg_project

    c.replace_project(strasbourg_project(with_images=False), None)
    c.set_current_photo(c.project.photo_ids()[0])
    qtbot.waitUntil(lambda: not table.isVisible())
    assert "no interior orientation" in panel.summary.text()
    assert panel.summary.alignment() & Qt.AlignmentFlag.AlignTop  # the line at the dock's top, not in its middle


def test_recent_projects_of_one_name_are_told_apart(window, tmp_path):
    """File -> Open recent listed 'strasbourg-op0.tat' and 'strasbourg.tat' (or two 'strasbourg.tat' of two
    folders) by name only; each entry now names its folder."""
    from triplet_at.app.gui.main_window import recent_entry

    a, b = tmp_path / "job A" / "strasbourg.tat", tmp_path / "job&B" / "strasbourg.tat"
    assert recent_entry(str(a)) == f"strasbourg.tat   ({a.parent})"
    assert recent_entry(str(b)).endswith("job&&B)")  # shown as '&', not taken for a mnemonic
    home = Path.home() / "jobs" / "x.tat"
    assert recent_entry(str(home)) == "x.tat   (~/jobs)"


def test_the_strip_order_says_one_photo_and_how_to_start_a_strip(window, qtbot):
    """'Strip 1  (1 photos)'; and the hint named dragging only, while New strip takes the selected photos."""
    from PySide6.QtWidgets import QLabel

    from triplet_at.app.gui.strip_order import StripOrderEditor
    from triplet_at.core.samples import strasbourg_project

    editor = StripOrderEditor(strasbourg_project(with_images=False))
    qtbot.addWidget(editor)
    titles = [editor.tree.topLevelItem(i).text(0) for i in range(editor.tree.topLevelItemCount())]
    assert titles == ["Strip 1  (1 photo)", "Strip 2  (3 photos)", "Strip 3  (1 photo)"]
    assert any("New strip" in label.text() for label in editor.findChildren(QLabel))


def test_the_camera_dock_gives_the_pixel_size_in_micrometres(window, qtbot):
    """The wizard's camera page asks the pixel size in µm (6), the Camera dock showed it in mm (0.006): one unit,
    µm, in both; retyping the same value makes no undo step."""
    c = window.controller
    panel, cam_id = _camera_dock_with_strasbourg(window)
    edit = panel.edits["pixel"]
    assert edit.text() == "6"
    steps = c.stack.count()
    for text, expected in (("6", 0.006), ("7", 0.007)):
        edit.setFocus()
        edit.selectAll()
        qtbot.keyClicks(edit, text)
        qtbot.keyClick(edit, Qt.Key.Key_Return)
        assert c.project.cameras[cam_id].pixel_size_mm == pytest.approx(expected)
    assert c.stack.count() == steps + 1


def test_a_new_project_leaves_nothing_of_the_last_solve_shown(window, qtbot):
    """File -> New project after a solve: the 3D model kept the last project's stations and points, and the
    status bar its 'bundle: σ0 0.890, 0 flagged'; both are cleared now."""
    from triplet_at.core.samples import strasbourg_project
    from triplet_at.core.solve import solve_project

    c = window.controller
    c.replace_project(strasbourg_project(with_images=False), None)
    window.docks["model3dDock"].show()
    window.docks["model3dDock"].raise_()
    view = window.analysis.model3d
    qtbot.waitUntil(view.isVisible)
    c.report = solve_project(c.project, "bundle")
    c.report_changed.emit()
    window.solve_label.setText("bundle: σ0 0.890, 0 flagged, 112 ms")
    qtbot.waitUntil(lambda: view.static_image is not None, timeout=20000)
    assert view.static is not None and not view.static.pixmap().isNull()
    c.new_project()
    qtbot.waitUntil(lambda: view.info.text() == "no solve yet")
    assert view.static.pixmap().isNull() and view.static_image is None
    assert window.solve_label.text() == "idle"


def test_add_images_opens_where_the_last_images_came_from(window, qtbot, monkeypatch, tmp_path):
    """'Add images…' opened in the working folder every time (here /tmp, among every other job's folders):
    it opens where images were last added from."""
    from PIL import Image
    from PySide6.QtWidgets import QFileDialog, QPushButton

    from triplet_at.app.gui.photo_list import PhotoListEditor

    folder = tmp_path / "job"
    folder.mkdir()
    Image.new("L", (64, 48)).save(folder / "101.png")
    Image.new("L", (64, 48)).save(folder / "102.png")
    asked = []

    def dialog(parent, title, start, filters):
        asked.append(start)
        return [str(folder / "101.png")] if len(asked) == 1 else [str(folder / "102.png")], filters

    monkeypatch.setattr(QFileDialog, "getOpenFileNames", staticmethod(dialog))
    editor = PhotoListEditor(window.controller.project)
    qtbot.addWidget(editor)
    button = next(b for b in editor.findChildren(QPushButton) if b.text().startswith("Add images"))
    qtbot.mouseClick(button, Qt.MouseButton.LeftButton)
    qtbot.mouseClick(button, Qt.MouseButton.LeftButton)
    assert asked == ["", str(folder)]
    assert editor.table.rowCount() == 2
