"""The tables under the keyboard, as an operator uses a spreadsheet (issue 10, section 4): Tab and
the arrow keys move the current cell; typing over a cell and Enter commit one undoable command
(Tab commits and moves on); Escape cancels the edit and changes nothing. Real key events are sent
to the views (and to the editor the first key opens)."""
from __future__ import annotations

import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QAbstractItemView, QApplication

from triplet_at.core.project_file import dumps
from triplet_at.core.samples import strasbourg_project

K = Qt.Key


@pytest.fixture
def sxb(window):
    window.controller.replace_project(strasbourg_project(with_images=False), None)
    window.controller.set_current_photo("8937")
    return window


def _cell(view):
    i = view.currentIndex()
    return i.row(), i.column()


def _focus(qtbot, view, row, col):
    view.setFocus()
    view.setCurrentIndex(view.model().index(row, col))
    qtbot.waitUntil(view.hasFocus, timeout=2000)


def _type_over(qtbot, view, text: str, end=K.Key_Return):
    """Type ``text`` on the current cell (the first key opens the editor, as in a spreadsheet), then ``end``."""
    qtbot.keyClicks(view, text[0])
    editor = QApplication.focusWidget()
    assert view.state() == QAbstractItemView.State.EditingState and editor is not view, "typing opens the editor"
    assert editor.text() == text[0], "the first key is the editor's first character"
    qtbot.keyClicks(editor, text[1:])
    qtbot.keyClick(editor, end)
    qtbot.wait(30)  # the deferred reload after a commit


def test_ground_points_move_with_tab_and_arrows_and_commit_on_enter(sxb, qtbot):
    c = sxb.controller
    view, model = sxb.ground.view, sxb.ground.model
    _focus(qtbot, view, 1, 2)
    qtbot.keyClick(view, K.Key_Tab)
    assert _cell(view) == (1, 3), "Tab: the next column"
    qtbot.keyClick(view, K.Key_Backtab, Qt.KeyboardModifier.ShiftModifier)
    assert _cell(view) == (1, 2), "Shift+Tab: back"
    qtbot.keyClick(view, K.Key_Down)
    qtbot.keyClick(view, K.Key_Right)
    qtbot.keyClick(view, K.Key_Right)
    assert _cell(view) == (2, 4)
    qtbot.keyClick(view, K.Key_Up)
    qtbot.keyClick(view, K.Key_Left)
    assert _cell(view) == (1, 3)
    # type over Z and Enter: one undo step, the cell stays current
    _focus(qtbot, view, 2, 4)
    pid, z0 = model.ids[2], c.project.points[model.ids[2]].Z
    before = c.stack.index()
    _type_over(qtbot, view, "151.25")
    assert c.project.points[pid].Z == 151.25 and c.stack.index() == before + 1
    assert (model.ids[view.currentIndex().row()], view.currentIndex().column()) == (pid, 4)
    assert view.state() != QAbstractItemView.State.EditingState
    c.stack.undo()
    assert c.project.points[pid].Z == z0
    # Escape: the edit is dropped
    snapshot, count = dumps(c.project), c.stack.index()
    _type_over(qtbot, view, "999", end=K.Key_Escape)
    assert dumps(c.project) == snapshot and c.stack.index() == count
    assert view.state() != QAbstractItemView.State.EditingState and _cell(view)[1] == 4
    # Tab inside the editor commits and moves on to the next cell
    _focus(qtbot, view, 2, 2)
    x_pid = model.ids[2]
    _type_over(qtbot, view, "1000.5", end=K.Key_Tab)
    assert c.project.points[x_pid].X == 1000.5 and c.stack.index() == count + 1
    assert view.currentIndex().column() == 3, "Tab commits and moves right, as in a spreadsheet"
    # a bad entry is refused where it was typed, with no undo step
    _focus(qtbot, view, 2, 4)
    _type_over(qtbot, view, "12x")
    assert c.stack.index() == count + 1 and "Z" in sxb.ground.status.text()


def test_image_points_move_with_tab_and_arrows_and_commit_on_enter(sxb, qtbot):
    c = sxb.controller
    photo = c.project.photo("8937")
    view, model = sxb.points.view, sxb.points.model
    _focus(qtbot, view, 0, 1)
    qtbot.keyClick(view, K.Key_Tab)
    assert _cell(view) == (0, 2)
    qtbot.keyClick(view, K.Key_Down)
    qtbot.keyClick(view, K.Key_Down)
    qtbot.keyClick(view, K.Key_Left)
    assert _cell(view) == (2, 1)
    key = model.rows[2]
    pid, fiducial = key
    m0 = photo.find(pid, "fiducial" if fiducial else None)
    x0 = m0.x
    before = c.stack.index()
    _type_over(qtbot, view, "1234.5")
    assert photo.find(pid, "fiducial" if fiducial else None).x == 1234.5 and c.stack.index() == before + 1, "one undo step"
    assert model.rows[view.currentIndex().row()] == key and view.currentIndex().column() == 1
    c.stack.undo()
    assert photo.find(pid, "fiducial" if fiducial else None).x == x0
    snapshot, count = dumps(c.project), c.stack.index()
    _focus(qtbot, view, 2, 2)
    _type_over(qtbot, view, "77", end=K.Key_Escape)
    assert dumps(c.project) == snapshot and c.stack.index() == count


def test_residual_tables_follow_the_arrow_keys(window, qtbot):
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic import make_strip

    c = window.controller
    c.replace_project(make_strip(5, seed=12).project, None)
    c.report = solve_project(c.project, "triplets")
    c.report_changed.emit()
    panel = window.analysis.residuals
    view = panel.views["points"]
    panel.tabs.setCurrentWidget(view)
    qtbot.waitUntil(lambda: view.model().rowCount() > 3, timeout=5000)
    _focus(qtbot, view, 0, 0)
    qtbot.keyClick(view, K.Key_Down)
    qtbot.keyClick(view, K.Key_Down)
    assert view.currentIndex().row() == 2
    point = view.model().index(2, 0).data()
    assert c.current_point_id == point, "the row under the cursor is the current point everywhere"
    qtbot.keyClick(view, K.Key_Tab)
    assert _cell(view) == (2, 1)
    count = c.stack.index()
    qtbot.keyClicks(view, "5")
    assert view.state() != QAbstractItemView.State.EditingState and c.stack.index() == count, "read only"


def test_work_list_moves_with_the_arrows_and_drives_on_enter(window, qtbot):
    from triplet_at.core.project_file import load_project
    from triplet_at.core.samples import SYNTHETIC_PROJECT
    from triplet_at.core.solve import solve_project

    c = window.controller
    project = load_project(SYNTHETIC_PROJECT)
    report = solve_project(project, "triplets")
    for photo in project.photos[3:6]:  # take measurements away after the solve: they are left to measure
        gone = photo.points()[:2]
        photo.measurements = [m for m in photo.measurements if m not in gone]
    c.replace_project(project, None)
    c.report = report
    c.report_changed.emit()
    panel = window.work_list
    panel.refresh(force=True)
    table = panel.table
    assert table.rowCount() >= 2
    _focus(qtbot, table, 0, 0)
    qtbot.keyClick(table, K.Key_Down)
    assert table.currentRow() == 1
    row = panel.rows[1]
    qtbot.keyClick(table, K.Key_Return)
    assert c.current_point_id == row.point and c.current_photo_id == row.missing[0], "Enter drives to the row"
    first = panel.rows[0]
    rect = table.visualRect(table.model().index(0, 0))
    qtbot.mouseClick(table.viewport(), Qt.MouseButton.LeftButton, pos=rect.center())  # a double-click's first press
    qtbot.mouseDClick(table.viewport(), Qt.MouseButton.LeftButton, pos=rect.center())
    assert (c.current_point_id, c.current_photo_id) == (first.point, first.missing[0]), "and so does a double-click"


def test_photo_list_of_the_wizard_edits_ids_with_the_keyboard(qtbot, tmp_path):
    from PIL import Image

    from triplet_at.app.gui.photo_list import PhotoListEditor
    from triplet_at.core.model import Project

    for name in ("a.png", "b.png", "c.png"):
        Image.new("L", (64, 48)).save(tmp_path / name)
    editor = PhotoListEditor(Project())
    qtbot.addWidget(editor)
    editor.show()
    qtbot.waitExposed(editor)
    assert editor.add_files([tmp_path]) == 3
    view = editor.table
    _focus(qtbot, view, 0, 0)
    qtbot.keyClick(view, K.Key_Down)
    assert _cell(view) == (1, 0)
    _type_over(qtbot, view, "P2")
    assert editor.table.item(1, 0).text() == "P2" and _cell(view) == (1, 0)
    _type_over(qtbot, view, "zzz", end=K.Key_Escape)
    assert editor.table.item(1, 0).text() == "P2", "Escape keeps the id"
    qtbot.keyClick(view, K.Key_Down)
    _type_over(qtbot, view, "P3", end=K.Key_Tab)
    assert editor.table.item(2, 0).text() == "P3" and _cell(view)[0] == 2 and _cell(view)[1] > 0
