"""Numeric entry and the editable tables: typed and pasted coordinates, ground points, camera."""
from __future__ import annotations

import pytest
from PySide6.QtGui import QGuiApplication

from triplet_at.core.project_file import dumps
from triplet_at.core.samples import strasbourg_project

from triplet_at.app.view.numeric_entry import EntryError, parse_number, parse_rows


def test_parse_rows_reports_each_bad_cell_with_its_line():
    rows, problems = parse_rows("point\tx\ty\n101\t12.5\t-3\n102, 1e3, 4,5\n103 7 l2\n104 1 2 0 tie\n105 1\n101 0 0\n")
    assert [(r.point_id, r.x, r.y) for r in rows] == [("101", 12.5, -3.0), ("102", 1000.0, 4.0), ("101", 0.0, 0.0)]
    assert any(p.startswith("line 4, y:") and "'l2'" in p for p in problems)
    assert any(p.startswith("line 5, sigma_um: must be positive") for p in problems)
    assert any(p.startswith("line 6:") for p in problems)
    assert "point 101 is given more than once" in problems
    rows, problems = parse_rows("7 1,5 2,25 3 check")
    assert problems == [] and (rows[0].x, rows[0].y, rows[0].sigma_um, rows[0].kind) == (1.5, 2.25, 3.0, "check")


@pytest.mark.parametrize("text", ["", "nan", "inf", "1..2", "abc"])
def test_parse_number_refuses(text):
    with pytest.raises(EntryError):
        parse_number(text, "x")


@pytest.fixture
def sxb(window):
    window.controller.replace_project(strasbourg_project(with_images=False), None)
    window.controller.set_current_photo("8937")
    return window


def test_typed_entry_and_paste_are_one_step_each(sxb, qtbot):
    w, c = sxb, sxb.controller
    photo = c.project.photo("8937")
    panel = w.points
    panel.entry_point.setText("5001")
    panel.entry_x.setText("100.25")
    panel.entry_y.setText("200,5")
    assert panel.add_typed()
    assert photo.find("5001").x == 100.25 and photo.find("5001").y == 200.5
    assert panel.entry_point.text() == ""
    existing = photo.points()[0].point_id
    QGuiApplication.clipboard().setText(f"5002\t1\t2\n5003\t3\t4\t2.5\n{existing}\t10\t20\n")
    before = c.stack.count()
    panel.paste_button.click()
    assert c.stack.count() == before + 1, "a pasted block is one undo step"
    assert photo.find("5003").sigma_um == 2.5
    assert (photo.find(existing).x, photo.find(existing).y) == (10.0, 20.0), "a pasted existing point is re-measured"
    # a block with one bad cell changes nothing and says where
    snapshot = dumps(c.project)
    assert not panel.add_text("5004 1 2\n5005 x 3\n")
    assert "line 2, x" in panel.status.text()
    assert dumps(c.project) == snapshot
    c.stack.undo()
    assert photo.find("5002") is None and photo.find(existing).x != 10.0
    qtbot.waitUntil(lambda: panel.model.row_of("5001") >= 0)
    assert panel.model.row_of("5002") == -1


def test_ground_point_cells_are_validated_and_undoable(sxb, qtbot):
    w, c = sxb, sxb.controller
    model = w.ground.model
    pid = model.ids[0]
    row = 0
    g0 = c.project.points[pid]
    assert model.setData(model.index(row, 4), "150.25")
    assert c.project.points[pid].Z == 150.25
    assert model.setData(model.index(row, 1), "check")
    assert c.project.points[pid].role == "check"
    assert not model.setData(model.index(row, 1), "benchmark")
    assert "not one of" in w.ground.status.text()
    assert not model.setData(model.index(row, 5), "-0.1")
    assert model.setData(model.index(row, 7), "")
    assert c.project.points[pid].sigma_m[2] is None
    other = model.ids[1]
    assert not model.setData(model.index(row, 0), other), "an id already used is refused"
    asked = []
    w.ask = lambda title, question: asked.append(question) or False
    assert not model.setData(model.index(row, 0), "X" + pid), "declined: nothing renamed"
    assert "measured on" in asked[0] and pid in c.project.points
    w.ask = lambda title, question: True
    assert model.setData(model.index(row, 0), "X" + pid)
    assert "X" + pid in c.project.points and pid not in c.project.points
    assert all(m.point_id != pid for _, m in c.project.iter_measurements())
    for _ in range(4):
        c.stack.undo()
    assert c.project.points[pid] == g0
    c.set_current_point("")
    expected = c.next_free_point_id()
    w.ground.add_button.click()
    assert c.project.points[expected].role == "control" and not c.project.points[expected].has_xyz()
    qtbot.waitUntil(lambda: expected in model.ids)
    c.stack.undo()
    assert expected not in c.project.points


def test_camera_fields_go_through_commands(sxb, qtbot):
    w, c = sxb, sxb.controller
    cam = c.project.cameras["sxb"]
    edit = w.camera.edits["focal"]
    edit.setText("124.5")
    edit.editingFinished.emit()
    assert cam.focal_mm == 124.5
    edit.setText("-3")
    edit.editingFinished.emit()
    assert cam.focal_mm == 124.5 and "positive" in w.camera.status.text()
    w.camera.edits["k1"].setText("1e-5")
    w.camera.edits["k1"].editingFinished.emit()
    assert cam.distortion.k1 == 1e-5
    w.camera.add_fiducial()
    assert list(cam.fiducials_mm) == ["1"]
    qtbot.waitUntil(lambda: w.camera.fiducials.rowCount() == 1)
    w.camera.fiducials.item(0, 1).setText("-26.5")
    assert cam.fiducials_mm["1"] == (-26.5, 0.0)
    w.camera.fiducials.item(0, 2).setText("abc")
    assert cam.fiducials_mm["1"] == (-26.5, 0.0) and "not a number" in w.camera.status.text()
    for _ in range(4):
        c.stack.undo()
    assert cam.focal_mm == 123.939 and cam.distortion.k1 == 0.0 and cam.fiducials_mm == {}


def test_strip_panel_and_photo_navigation(sxb, qtbot):
    w, c = sxb, sxb.controller
    tree = w.strip.tree
    assert tree.topLevelItemCount() == 3
    assert [tree.topLevelItem(1).child(i).text(0) for i in range(3)] == ["8936", "8937", "8938"]
    assert w.strip._items["8937"].isSelected()
    assert w.strip._items["8937"].text(2) == str(len(c.project.photo("8937").points()))
    w.act_next.trigger()
    assert c.current_photo_id == "8938"
    w.act_next.trigger()
    assert c.current_photo_id == "9111"
    w.act_prev.trigger()
    w.act_prev.trigger()
    w.act_prev.trigger()
    assert c.current_photo_id == "8936"
    tree.setCurrentItem(w.strip._items["8811"])  # what a click does
    assert c.current_photo_id == "8811"
    assert "Photo 8811" in w.points.title.text()
    w.act_triplet.setChecked(True)
    w.act_triplet.trigger()  # toggles off again and calls the slot
    w.act_triplet.trigger()
    c.set_current_photo("8937")
    assert w.measure.visible_photo_ids() == ["8936", "8937", "8938"]
    assert [p.photo_id for p in w.measure.panes] == ["8936", "8937", "8938"]


def test_ground_point_table_shows_the_control_tests(window, qtbot):
    """After a solve, the control coordinates' w and the rejected axis, as plain text in the table."""
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic_cases import control_blunder

    s, q = control_blunder()
    c = window.controller
    c.replace_project(s.project, None)
    c.store_report("triplets", solve_project(c.project, "triplets"))
    model = window.ground.model
    qtbot.waitUntil(lambda: model.tests.get(q, "").endswith("rejected Z"))
    text = model.data(model.index(model.ids.index(q), 9))
    import re

    assert text.startswith("w X ") and re.search(r" Z [1-9][0-9]{3,}\.", text) and text.endswith("rejected Z")
    other = next(g for g in c.project.points.values() if g.role == "control" and g.id != q).id
    assert "rejected" not in model.data(model.index(model.ids.index(other), 9))
    assert model.data(model.index(model.ids.index(next(p for p, g in c.project.points.items() if g.role == "tie")), 9)) == ""


def test_tables_keep_the_current_cell_and_ground_points_take_pasted_rows(sxb, qtbot):
    w, c = sxb, sxb.controller
    view, model = w.ground.view, w.ground.model
    row = 2
    pid = model.ids[row]
    view.setCurrentIndex(model.index(row, 4))
    assert model.setData(model.index(row, 4), "151.5")
    qtbot.wait(20)  # the deferred reload
    cur = view.currentIndex()
    assert (model.ids[cur.row()], cur.column()) == (pid, 4), "the current cell stays after a commit"
    before = c.stack.count()
    assert w.ground.paste_rows("id\tX\tY\tZ\nP900\t1000.5\t2000.25\t300\t0.02\t0.02\t0.05\tcheck\n"
                               "P901; 1001; 2001; 301\n")
    assert c.stack.count() == before + 1, "a pasted block is one undo step"
    g = c.project.points["P900"]
    assert (g.X, g.Y, g.Z, g.sigma_m, g.role) == (1000.5, 2000.25, 300.0, (0.02, 0.02, 0.05), "check")
    assert c.project.points["P901"].role == "control"
    assert not w.ground.paste_rows("P902 1 2\n")
    assert "X, Y and Z" in w.ground.status.text() and "P902" not in c.project.points
    c.stack.undo()
    assert "P900" not in c.project.points
    # the image-point table keeps its cell too
    pview, pmodel = w.points.view, w.points.model
    r = 1
    key = pmodel.rows[r]
    pview.setCurrentIndex(pmodel.index(r, 2))
    assert pmodel.setData(pmodel.index(r, 2), "1234.5")
    qtbot.wait(20)
    assert pmodel.rows[pview.currentIndex().row()] == key and pview.currentIndex().column() == 2


def test_camera_dock_shows_the_self_calibration_and_writes_it_back(window, qtbot):
    """After a self-calibrating bundle the dock shows the estimated camera; its button writes it into the
    project in one undoable step."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
    from test_bundle_gnss_selfcal_synthetic import SELFCAL_GNSS, gnss_block

    from triplet_at.core.bundle import BundleConfig, run
    from triplet_at.core.synthetic_block import with_camera_error

    s = gnss_block(3, 10)
    with_camera_error(s, 0.020, (0.010, -0.015), k1=-4e-9)
    c = window.controller
    c.replace_project(s.project, None)
    panel = window.camera
    assert not panel.use_estimated.isVisibleTo(panel)
    report = run(c.project, BundleConfig(**SELFCAL_GNSS))
    c.store_report("bundle", report)
    qtbot.waitUntil(lambda: panel.use_estimated.isVisibleTo(panel))
    table = panel.estimated
    assert table.item(0, 0).text() == "c" and table.item(0, 1).text().startswith("152.0")
    assert float(table.item(0, 2).text()) > 0  # its sigma
    est = report.cameras[0]
    panel.use_estimated.click()
    cam = c.project.cameras["synthetic"]
    assert cam.focal_mm == pytest.approx(est.value("c")) and cam.principal_point_mm == pytest.approx(
        (est.value("x0"), est.value("y0")))
    qtbot.waitUntil(lambda: panel.edits["focal"].text() == f"{est.value('c'):.12g}")
    assert not panel.use_estimated.isEnabled()
    c.stack.undo()
    assert c.project.cameras["synthetic"].focal_mm == 152.0
