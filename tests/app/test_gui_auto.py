"""The automatic-measurement dock: fiducials through the worker thread, Cancel, the review queue's keys."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QApplication

from triplet_at.core.auto.images import ArrayImage
from triplet_at.core.model import Measurement
from triplet_at.core.project_file import load_project, save_project

ROOT = Path(__file__).resolve().parents[2]
SYN = ROOT / "resources" / "synthetic"


@pytest.fixture
def opened(window, tmp_path):
    """The synthetic strip with hand fiducials on the first photo only, opened in the window."""
    p = load_project(SYN / "synthetic-strip.tat")
    for ph in p.photos:
        ph.image = str(SYN / ph.image)
    for ph in p.photos[1:]:
        ph.measurements = [m for m in ph.measurements if m.kind != "fiducial"]
    path = tmp_path / "syn.tat"
    save_project(p, path, keep_backup=False)
    assert window.open_path(path)
    images = {}

    def opener(photo):  # in-memory photos: no pyramid build in the test
        if photo.id not in images:
            images[photo.id] = ArrayImage.from_file(SYN / f"images/{photo.id}.jpg")
        return images[photo.id]

    window.auto_panel.opener = opener
    return window


def test_fiducials_run_in_the_worker_and_undo_as_one_step(opened, qtbot):
    w = opened
    panel = w.auto_panel
    dock = w.docks["autoDock"]
    assert not dock.isVisible()  # hidden until asked for: the default layout is unchanged
    size = w.size()
    dock.toggleViewAction().trigger()
    qtbot.wait(20)
    assert dock.isVisible() and w.size() == size  # a tab behind the camera dock: the window does not grow
    assert any(a.text().startswith("Measure fiducials") for a in w.auto_actions)
    panel.scope.setCurrentText("all photos")
    with qtbot.waitSignal(panel.finished, timeout=60000) as sig:
        assert panel.measure_fiducials()
        assert panel.btn_cancel.isEnabled() and not panel.btn_fiducials.isEnabled()
    what, run = sig.args
    assert what == "fiducials" and len(run.photos) == 10
    proj = w.controller.project
    auto = [m for ph in proj.photos for m in ph.fiducials() if m.automatic]
    assert len(auto) == 72  # 9 photos x 8; the first photo's hand marks kept
    assert all(m.source == "manual" for m in proj.photos[0].fiducials())
    assert "0 photo(s) to review" in panel.status.text() and panel.review_list.count() == 0
    assert panel.progress.value() == 1000 and not panel.btn_cancel.isEnabled()
    w.controller.stack.undo()
    assert not any(m.automatic for ph in proj.photos for m in ph.fiducials())
    w.controller.stack.redo()
    assert sum(1 for ph in proj.photos for m in ph.fiducials() if m.automatic) == 72


def test_cancel_changes_nothing(opened, qtbot):
    w = opened
    panel = w.auto_panel
    slow = panel.opener

    def slow_opener(photo):
        time.sleep(0.3)
        return slow(photo)

    panel.opener = slow_opener
    before = [len(ph.measurements) for ph in w.controller.project.photos]
    assert panel.measure_fiducials()
    qtbot.waitUntil(lambda: panel.progress.value() > 0, timeout=20000)  # running, the window responsive
    panel.cancel()
    qtbot.waitUntil(lambda: not panel.btn_cancel.isEnabled(), timeout=20000)
    assert "cancelled" in panel.status.text()
    assert [len(ph.measurements) for ph in w.controller.project.photos] == before


def test_a_bad_photo_is_listed_for_review(opened, qtbot):
    w = opened
    panel = w.auto_panel
    good = panel.opener
    panel.opener = lambda ph: ArrayImage(np.full((2420, 2420), 50.0)) if ph.id == "1-03" else good(ph)
    w.controller.set_current_photo("1-02")
    panel.scope.setCurrentText("current triplet")
    with qtbot.waitSignal(panel.finished, timeout=60000):
        panel.measure_fiducials()
    assert panel.review_list.count() == 1
    item = panel.review_list.item(0)
    assert "1-03" in item.text() and "matches none" in item.text()
    # the reason ends a long line: the list wraps it in the dock's width (no sideways scrolling), and
    # the tooltip holds it whole
    assert panel.review_list.wordWrap() and "matches none" in item.toolTip()
    assert panel.review_list.horizontalScrollBar().maximum() == 0
    panel.review_list.itemClicked.emit(item)
    assert w.controller.current_photo_id == "1-03"


def _add_automatic_points(w):
    """Three automatic points on the first triplet (correlations 0.95, 0.7, 0.9) and a hand ray of the second."""
    from triplet_at.core.commands import AddMeasurement, Macro

    cmds = []
    for k, (pid, corr) in enumerate((("A1", 0.95), ("A2", 0.7), ("A3", 0.9))):
        for j, ph in enumerate(("1-01", "1-02", "1-03")):
            cmds.append(AddMeasurement(ph, Measurement(pid, 1500.0 + 100 * k - 900 * j, 600.0 + 300 * k, "px",
                                                       source="automatic", correlation=corr)))
    cmds.append(AddMeasurement("1-04", Measurement("A2", 100.0, 100.0, "px")))
    w.controller.push(Macro(cmds, "test points"))


def test_review_queue_orders_shows_chips_and_obeys_the_keys(opened, qtbot):
    w = opened
    q = w.auto_review
    q.chip_source = lambda photo, x, y, half: ArrayImage.from_file(SYN / f"images/{photo.id}.jpg").region(
        0, int(x) - half, int(y) - half, int(x) + half + 1, int(y) + half + 1).astype(np.uint8)
    _add_automatic_points(w)

    def settle():
        qtbot.waitUntil(lambda: not q.schedule_refresh.pending, timeout=2000)

    settle()
    assert [it.point_id for it in q.items] == ["A2", "A3", "A1"]  # lowest correlation first
    q.table.setCurrentCell(0, 0)
    chips = q.chip_labels()
    assert len(chips) == 3 and all(c.pixmap().width() == (2 * 24 + 1) * 3 for c in chips)
    img = chips[0].pixmap().toImage()
    # the crosshair on the ray: (1500.0, 600.0) is chip pixel corner (24, 24), screen (72, 72); its right arm
    assert img.pixelColor(72 + 8, 72).red() == 255 and img.pixelColor(72 + 8, 72).blue() == 0
    assert img.pixelColor(72, 72).blue() != 0  # the gap at the centre shows the image
    # R rejects A2's automatic rays, its hand ray stays
    qtbot.keyClick(q.table, Qt.Key.Key_R)
    settle()
    proj = w.controller.project
    assert [m.point_id for _, m in proj.iter_measurements() if m.point_id == "A2"] == ["A2"]
    assert proj.photo("1-04").find("A2").source == "manual"
    assert [it.point_id for it in q.items] == ["A3", "A1"]
    # A accepts A3: its rays become hand measurements and leave the queue
    qtbot.keyClick(q.table, Qt.Key.Key_A)
    settle()
    assert all(m.source == "manual" for _, m in proj.iter_measurements() if m.point_id == "A3")
    assert [it.point_id for it in q.items] == ["A1"]
    # M re-measures A1 by hand
    qtbot.keyClick(q.table, Qt.Key.Key_M)
    assert w.controller.current_point_id == "A1" and w.controller.mode == "measure"
    # undo brings A3 back to the queue as automatic; bulk reject below 0.92 takes A3, not A1
    w.controller.stack.undo()
    settle()
    assert [it.point_id for it in q.items] == ["A3", "A1"]
    assert q.reject_below(0.92) == 1
    settle()
    assert [it.point_id for it in q.items] == ["A1"]
    w.controller.stack.undo()
    w.controller.stack.undo()
    settle()
    assert [it.point_id for it in q.items] == ["A2", "A3", "A1"]


def test_queue_puts_large_solve_residuals_first(opened):
    from triplet_at.app.gui.auto_review import automatic_points
    from triplet_at.core.report import ObservationResiduals

    w = opened
    _add_automatic_points(w)

    class Report:
        residuals = ObservationResiduals(["1-01", "1-02"], ["A1", "A3"], np.zeros((2, 2)),
                                         np.array([[5.0, 0.1], [0.5, np.nan]]), np.ones((2, 2)), ["", ""])

    items = automatic_points(w.controller.project, Report())
    assert [it.point_id for it in items] == ["A1", "A3", "A2"] and items[0].max_w == 5.0


def test_check_of_hand_measurements_lists_the_photo_at_fault_and_changes_nothing(opened, qtbot):
    w = opened
    panel = w.auto_panel
    before = [(m.point_id, m.x, m.y, m.active) for ph in w.controller.project.photos for m in ph.measurements]
    with qtbot.waitSignal(panel.finished, timeout=120000) as sig:
        assert panel.check_hand()
        assert not panel.btn_check.isEnabled()
    what, run = sig.args
    assert what == "check" and "2 suspect" in panel.status.text()
    items = [panel.review_list.item(i) for i in range(panel.review_list.count())]
    assert sorted(i.data(Qt.ItemDataRole.UserRole) for i in items) == ["1-06", "1-08"]  # the planted blunders
    assert any("point 1-09C on 1-08: SUSPECT" in i.text() for i in items)
    after = [(m.point_id, m.x, m.y, m.active) for ph in w.controller.project.photos for m in ph.measurements]
    assert after == before and not w.controller.stack.canUndo()
    next(i for i in items if i.data(Qt.ItemDataRole.UserRole) == "1-08").setSelected(True)
    panel.review_list.itemClicked.emit(next(i for i in items if i.data(Qt.ItemDataRole.UserRole) == "1-08"))
    assert w.controller.current_photo_id == "1-08"


def test_the_chips_of_a_point_with_many_rays_do_not_widen_the_dock(opened, qtbot):
    """Three rays' chips (147 px each) side by side are wider than the dock's column: they scroll
    sideways in their strip, and the panel keeps the dock's width (its buttons are not cut off)."""
    w = opened
    q = w.auto_review
    q.chip_source = lambda photo, x, y, half: np.full((2 * half + 1, 2 * half + 1), 128, np.uint8)
    _add_automatic_points(w)
    dock = w.docks["autoDock"]
    dock.show()
    dock.raise_()
    qtbot.waitUntil(lambda: not q.schedule_refresh.pending, timeout=2000)
    q.table.setCurrentCell(0, 0)
    assert len(q.chip_labels()) == 3
    area = dock.widget()
    qtbot.waitUntil(lambda: area.viewport().width() > 0, timeout=2000)
    assert area.viewport().width() < 3 * (2 * 24 + 1) * 3, "the case: the chips are wider than the dock"
    QApplication.processEvents()
    assert area.widget().minimumSizeHint().width() <= area.viewport().width()
    assert area.horizontalScrollBar().maximum() == 0, "the panel does not scroll sideways"
    assert q.btn_bulk.mapTo(area.viewport(), q.btn_bulk.rect().topRight()).x() <= area.viewport().width()
