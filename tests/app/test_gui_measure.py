"""Measuring with the real widgets: mouse clicks, drags, keys on the PhotoView, checked in the document."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from PySide6.QtCore import QPoint, Qt



def _open_synthetic(window, qtbot, synthetic_photo, drop_fiducials=False, drop_point=None):
    strip, folder, path, photo_id = synthetic_photo
    project = strip.project.copy()
    photo = project.photo(photo_id)
    photo.image = str(folder / "photo1.png")
    if drop_fiducials:
        photo.measurements = [m for m in photo.measurements if m.kind != "fiducial"]
    if drop_point:
        photo.measurements = [m for m in photo.measurements if m.point_id != drop_point]
    window.controller.replace_project(project, None)
    view = window.measure.view_for(photo_id)
    assert view is not None
    qtbot.waitUntil(lambda: view.pyramid is not None and view.pyramid.finest_available is not None, timeout=10000)
    return strip, project, photo_id, view


def _widget_pos(view, x, y) -> QPoint:
    wx, wy = view.image_to_widget(x, y)
    return QPoint(int(np.floor(wx)), int(np.floor(wy)))


def _click_at(qtbot, view, x, y, zoom=16.0):
    """Zoom on (x, y) and click the screen pixel that shows it (as an operator aims at a target)."""
    view.centre_on(x, y, zoom)
    qtbot.mouseClick(view, Qt.MouseButton.LeftButton, pos=_widget_pos(view, x, y))


def test_click_places_a_measurement_and_undo_redo(window, qtbot, synthetic_photo):
    _, project, photo_id, view = _open_synthetic(window, qtbot, synthetic_photo)
    c = window.controller
    window.act_measure.trigger()
    assert c.mode == "measure" and view.mode() == "measure"
    window.point_edit.setText("T1")
    window.point_edit.editingFinished.emit()
    view.centre_on(500.0, 500.0, 4.0)
    pos = QPoint(200, 150)
    expected = view.widget_to_image(200.5, 150.5)
    qtbot.mouseClick(view, Qt.MouseButton.LeftButton, pos=pos)
    m = project.photo(photo_id).find("T1")
    assert m is not None and m.unit == "px" and m.kind == "tie"
    assert (m.x, m.y) == pytest.approx(expected, abs=1e-9)
    assert window.isWindowModified()
    # a second click on the same photo re-measures the current point (one step), no new id
    qtbot.mouseClick(view, Qt.MouseButton.LeftButton, pos=QPoint(260, 170))
    assert c.current_point_id == "T1"
    moved = project.photo(photo_id).find("T1")
    assert (moved.x, moved.y) == pytest.approx(view.widget_to_image(260.5, 170.5), abs=1e-9)
    assert len([m for m in project.photo(photo_id).points() if m.point_id == "T1"]) == 1
    assert c.stack.count() == 2
    c.stack.undo()
    assert (project.photo(photo_id).find("T1").x, project.photo(photo_id).find("T1").y) == pytest.approx(expected)
    c.stack.undo()
    assert project.photo(photo_id).find("T1") is None
    assert not window.isWindowModified()
    c.stack.redo()
    m = project.photo(photo_id).find("T1")
    assert (m.x, m.y) == pytest.approx(expected, abs=1e-9)
    # Ctrl+I continues with the next free id: the next click measures a new point
    window.act_next_id.trigger()
    assert c.current_point_id != "T1"
    new_id = c.current_point_id
    qtbot.mouseClick(view, Qt.MouseButton.LeftButton, pos=QPoint(300, 170))
    assert project.photo(photo_id).find(new_id) is not None
    # the marks the view shows follow the document
    qtbot.waitUntil(lambda: view.find_mark("T1") is not None)


def test_drag_is_one_undo_step_and_delete_and_nudge(window, qtbot, synthetic_photo):
    _, project, photo_id, view = _open_synthetic(window, qtbot, synthetic_photo)
    c = window.controller
    photo = project.photo(photo_id)
    target = photo.points()[0]
    pid, x0, y0 = target.point_id, target.x, target.y
    window.act_measure.trigger()
    view.centre_on(x0, y0, 4.0)
    start = _widget_pos(view, x0, y0)
    qtbot.mousePress(view, Qt.MouseButton.LeftButton, pos=start)
    assert c.current_point_id == pid  # pressing on a mark selects it
    for k in range(1, 6):
        qtbot.mouseMove(view, start + QPoint(4 * k, 2 * k))
    qtbot.mouseRelease(view, Qt.MouseButton.LeftButton, pos=start + QPoint(20, 10))
    m = photo.find(pid)
    assert (m.x, m.y) == pytest.approx((x0 + 20 / 4.0, y0 + 10 / 4.0), abs=1e-9)
    assert c.stack.count() == 1, "a drag is one undo step"
    c.stack.undo()
    assert (photo.find(pid).x, photo.find(pid).y) == (x0, y0)
    c.stack.redo()
    assert photo.find(pid).x == pytest.approx(x0 + 5.0)
    # arrow keys nudge the selected point by 0.1 px, each an undo step
    qtbot.waitUntil(lambda: view.selected_id() == pid)
    qtbot.keyClick(view, Qt.Key.Key_Right)
    qtbot.keyClick(view, Qt.Key.Key_Up)
    assert photo.find(pid).x == pytest.approx(x0 + 5.1)
    assert photo.find(pid).y == pytest.approx(y0 + 2.4)
    assert c.stack.count() == 3
    assert c.stack.text(2) == f"nudge {pid} on {photo.id} by (+0, -0.1) px"  # the undo history says what it was
    # Delete removes it; undo puts it back where it was
    qtbot.keyClick(view, Qt.Key.Key_Delete)
    assert photo.find(pid) is None
    qtbot.waitUntil(lambda: view.find_mark(pid, include_predicted=False) is None)
    window.act_undo.trigger()
    assert photo.find(pid).x == pytest.approx(x0 + 5.1)
    window.act_redo.trigger()
    assert photo.find(pid) is None


def test_click_on_rendered_target_lands_within_half_a_pixel(window, qtbot, synthetic_photo):
    strip = synthetic_photo[0]
    photo_id = synthetic_photo[3]
    pid = next(m.point_id for m in strip.project.photo(photo_id).points())
    _, project, _, view = _open_synthetic(window, qtbot, synthetic_photo, drop_point=pid)
    truth = strip.truth_image[(photo_id, pid)]
    # the rendered target (a bright disc in a dark ring) is centred on the truth: its
    # brightness centroid in a small window agrees within a small fraction of a pixel
    img = np.asarray(Image.open(synthetic_photo[1] / "photo1.png").convert("L"), float)
    r = 4
    c0, r0 = int(truth[0]) - r, int(truth[1]) - r
    win = img[r0:r0 + 2 * r + 1, c0:c0 + 2 * r + 1]
    w = np.clip(win - np.percentile(win, 60), 0, None)
    cols, rows = np.meshgrid(np.arange(c0, c0 + 2 * r + 1) + 0.5, np.arange(r0, r0 + 2 * r + 1) + 0.5)
    centroid = np.array([(w * cols).sum() / w.sum(), (w * rows).sum() / w.sum()])
    assert np.hypot(*(centroid - truth)) < 0.5
    # the operator aims at the target centre at zoom 8 and clicks
    c = window.controller
    window.act_measure.trigger()
    c.set_current_point(pid)
    _click_at(qtbot, view, *centroid, zoom=8.0)
    m = project.photo(photo_id).find(pid)
    assert m is not None
    err = np.hypot(m.x - truth[0], m.y - truth[1])
    assert err < 0.5, f"measured {pid} {err:.3f} px from the truth"


def test_fiducial_mode_measures_in_order_and_computes_interior_orientation(window, qtbot, synthetic_photo):
    strip, project, photo_id, view = _open_synthetic(window, qtbot, synthetic_photo, drop_fiducials=True)
    c = window.controller
    cam = project.cameras[project.photo(photo_id).camera_id]
    window.act_fiducial.trigger()
    assert c.mode == "fiducial"
    assert window.interior.result is None
    fids = list(cam.fiducials_mm)
    for fid in fids:
        assert c.next_fiducial(photo_id) == fid
        _click_at(qtbot, view, *strip.truth_image[(photo_id, fid)], zoom=16.0)
    photo = project.photo(photo_id)
    assert [m.point_id for m in photo.fiducials()] == fids
    assert all(m.kind == "fiducial" for m in photo.fiducials())
    qtbot.waitUntil(lambda: window.interior.result is not None and len(window.interior.result.residuals_um) == 8)
    io = window.interior.result
    # clicks quantised to 1/32 px of 250 um: residuals of a few um, none flagged
    res = np.array(list(io.residuals_um.values()))
    assert np.abs(res).max() < 12.0
    assert window.interior.bad == []
    # the fitted transform reproduces the scan geometry: truth pixels -> calibrated mm
    truth_px = np.array([strip.truth_image[(photo_id, f)] for f in fids])
    calibrated = np.array([cam.fiducials_mm[f] for f in fids])
    assert np.abs(io.transform(truth_px) - calibrated).max() * 1000 < 8.0
    # a mis-pointed fiducial (2 px = 500 um) stands out
    f3 = photo.find("F3", "fiducial")
    c.move(photo_id, "F3", f3.x + 2.0, f3.y, final=True)
    qtbot.waitUntil(lambda: "F3" in window.interior.bad)
    assert "F3" in window.interior.summary.text()
    c.stack.undo()
    qtbot.waitUntil(lambda: window.interior.bad == [])
    # all measured: another click measures nothing and says so
    n = len(photo.measurements)
    _click_at(qtbot, view, 100.0, 100.0, zoom=2.0)
    assert len(photo.measurements) == n
    assert "all fiducials" in window.statusBar().currentMessage()


def test_predicted_position_on_the_other_photos(window, qtbot, synthetic_photo):
    """With approximate (here: true) EO, the current point is predicted on the photos without it."""
    strip, folder, path, photo_id = synthetic_photo
    project = strip.project.copy()
    for p in project.photos:
        p.approx_eo = strip.truth_eo[p.id]
    second = project.photos[1]
    pid = next(m.point_id for m in project.photos[0].points() if second.find(m.point_id) is not None)
    second.measurements = [m for m in second.measurements if m.point_id != pid]
    c = window.controller
    c.replace_project(project, None)
    window.act_triplet.setChecked(True)
    window.measure.set_triplet(True)
    c.set_current_point(pid)
    view = window.measure.view_for(second.id)
    qtbot.waitUntil(lambda: view.find_mark(pid) is not None)
    mark = view.find_mark(pid)
    assert mark.predicted
    truth = strip.truth_image[(second.id, pid)]
    # truth EO, ground point given (control) or intersected: a fraction of a pixel off (image noise only)
    assert np.hypot(mark.x - truth[0], mark.y - truth[1]) < 1.0


def test_rename_from_table_and_refused_edit(window, qtbot, synthetic_photo):
    _, project, photo_id, _ = _open_synthetic(window, qtbot, synthetic_photo)
    c = window.controller
    table = window.points
    photo = project.photo(photo_id)
    pid = photo.points()[0].point_id
    row = table.model.row_of(pid)
    assert row >= 0
    model = table.model
    assert not model.setData(model.index(row, 1), "12,5x")
    assert "not a number" in table.status.text()
    assert model.setData(model.index(row, 1), "123,25")  # decimal comma accepted
    assert photo.find(pid).x == 123.25
    assert model.setData(model.index(row, 4), "3.5")
    assert photo.find(pid).sigma_um == 3.5
    assert not model.setData(model.index(row, 4), "-1")
    assert model.setData(model.index(row, 6), Qt.CheckState.Unchecked.value, Qt.ItemDataRole.CheckStateRole)
    assert photo.find(pid).active is False
    n = c.stack.count()
    for _ in range(n):
        c.stack.undo()
    m = photo.find(pid)
    assert m.active and m.sigma_um is None and m.x != 123.25


def test_a_tie_renamed_to_a_control_point_is_shown_as_control(window, qtbot):
    """The marks and the image-point table show a measurement as its point's role (what the solve
    reads), not the kind it was stored with: an automatic tie renamed to a control id is control."""
    from PySide6.QtCore import Qt

    from triplet_at.core.commands import SetGroundPoint
    from triplet_at.core.model import GroundPoint, Measurement
    from triplet_at.core.samples import strasbourg_project

    c = window.controller
    project = strasbourg_project(with_images=False)
    photo = project.photo("8937")
    photo.measurements.append(Measurement("A00057", 1000.0, 2000.0, unit="px", kind="tie"))
    project.points["GCP9"] = GroundPoint("GCP9", 1.0, 2.0, 3.0, (0.05, 0.05, 0.1), "control")
    c.replace_project(project, None)
    c.set_current_photo(photo.id)
    c.confirm = lambda question: True
    assert c.rename(None, "A00057", "GCP9"), c.last_refusal
    assert photo.find("GCP9").kind == "tie", "the stored kind is left as it was"
    window.measure.refresh()
    mark = next(m for m in window.measure.view_for(photo.id).marks() if m.point_id == "GCP9")
    assert mark.kind == "control"
    model = window.points.model
    qtbot.waitUntil(lambda: "GCP9" in [r[0] for r in model.rows], timeout=3000)
    row = [r[0] for r in model.rows].index("GCP9")
    assert model.index(row, 5).data() == "control"
    # the role changed in the ground-points table: every view follows
    assert c.push(SetGroundPoint("GCP9", GroundPoint("GCP9", 1.0, 2.0, 3.0, (0.05, 0.05, 0.1), "check")))
    window.measure.refresh()
    assert next(m for m in window.measure.view_for(photo.id).marks() if m.point_id == "GCP9").kind == "check"
    qtbot.waitUntil(lambda: model.index([r[0] for r in model.rows].index("GCP9"), 5).data() == "check", timeout=3000)
    assert not model.flags(model.index(row, 5)) & Qt.ItemFlag.ItemIsEditable, "edited as the ground point's role"
