"""Guidance while measuring (issue 10, section 2): drive-to at one zoom, zoom synchronised across the
triplet, prediction from one ray and the terrain height on the other panes."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from PySide6.QtCore import QPoint, QPointF, QRect, Qt

from triplet_at.core.samples import SYNTHETIC_PROJECT

SAMPLE = Path(SYNTHETIC_PROJECT)


@pytest.fixture
def synthetic(window, tmp_path, qtbot):
    folder = tmp_path / "synthetic"
    shutil.copytree(SAMPLE.parent, folder, ignore=shutil.ignore_patterns("*.recovery"))
    assert window.open_path(folder / SAMPLE.name, offer_recovery=False)
    window.act_triplet.setChecked(True)
    window.measure.set_triplet(True)
    window.controller.set_current_photo("1-05")
    qtbot.wait(30)
    return window


def _centre(view):
    return view.widget_to_image(view.width() / 2, view.height() / 2)


def test_drive_to_centres_every_pane_at_one_zoom_and_zoom_follows(synthetic, qtbot):
    w, c = synthetic, synthetic.controller
    ids = w.measure.visible_photo_ids()
    assert ids == ["1-04", "1-05", "1-06"]
    c.set_current_point("1-05C")  # on all three
    w.measure.view_for("1-05").centre_on(100, 100, 3.0)
    done = w.drive_to()
    assert set(done) == set(ids)
    for pid in ids:
        v = w.measure.view_for(pid)
        m = c.project.photo(pid).find("1-05C")
        assert v.scale == pytest.approx(3.0)
        assert _centre(v) == pytest.approx((m.x, m.y), abs=0.5)
    # a zoom in one pane: the others take the same scale about their own centres
    v = w.measure.view_for("1-04")
    before = _centre(w.measure.view_for("1-06"))
    v.zoom_at(QPointF(v.width() / 2, v.height() / 2), 2.0)
    for pid in ids:
        assert w.measure.view_for(pid).scale == pytest.approx(6.0)
    assert _centre(w.measure.view_for("1-06")) == pytest.approx(before, abs=0.5)


def test_a_point_on_one_photo_is_predicted_on_the_others_and_driven_to(synthetic, qtbot):
    w, c = synthetic, synthetic.controller
    assert w.results.solve("triplets")
    qtbot.waitUntil(lambda: not w.results.is_running() and c.report is not None, timeout=30000)
    c.project.settings.terrain_height_m = 200.0  # (the README's mean terrain)
    c.set_mode("measure")
    c.set_current_point("N1")
    view = w.measure.view_for("1-05")
    assert c.place("1-05", 1210.0, 1000.0)  # a new point near the photo's centre, one ray
    w.measure.refresh()
    predicted = [m for pid in ("1-04", "1-06") for m in w.measure.view_for(pid).marks()
                 if m.point_id == "N1" and m.predicted]
    assert len(predicted) == 2, "drawn on both neighbours"
    done = w.drive_to()
    assert set(done) == {"1-04", "1-05", "1-06"}
    assert view.scale == pytest.approx(w.measure.view_for("1-06").scale)
    c.set_current_point("nowhere")
    assert w.drive_to() == {} and "neither measured nor predicted" in w.last_message[1]


def test_next_and_previous_flagged_and_the_adjusted_positions(synthetic, qtbot):
    w, c = synthetic, synthetic.controller
    assert w.step_flagged(+1) is None and "no solve" in w.last_message[1]
    assert w.results.solve("triplets")
    qtbot.waitUntil(lambda: not w.results.is_running() and c.report is not None, timeout=30000)
    items = w.flagged_observations()
    assert ("1-06", "1-06U") in items or ("1-08", "1-09C") in items, items  # the planted blunders
    first = w.step_flagged(+1)
    assert first == items[0] and (c.current_photo_id, c.current_point_id) == first
    if len(items) > 1:
        assert w.step_flagged(+1) == items[1]
        assert w.step_flagged(-1) == items[0]
    assert w.step_flagged(-1) == items[-1], "it wraps round"
    # the photo shows the adjusted position, and a legend says which is which -- on a line under the
    # panes, outside the images, where it covers no mark
    view = w.measure.view_for(c.current_photo_id)
    marks = [m for m in view.marks() if m.residual_px is not None]
    assert marks, "residual vectors after the solve"
    legend = w.measure.legend
    assert "adjusted" in legend.text() and "µm" in legend.text(), "the full form: the line is the panel's width"
    assert legend.isVisible()
    for pane in w.measure.panes:
        if pane.isVisible():
            area = QRect(pane.view.mapTo(w.measure, QPoint(0, 0)), pane.view.size())
            assert not legend.geometry().intersects(area), "the legend is outside every photo"
    w.measure.set_residual_px_per_um(0.0)  # vectors off: no legend
    assert legend.text() == "" and not legend.isVisible()


def test_solution_tables_show_the_adjusted_points_and_orientations_with_sigmas(synthetic, qtbot):
    w, c = synthetic, synthetic.controller
    assert "No solution" in w.solution.note.text()
    assert w.results.solve("bundle")
    qtbot.waitUntil(lambda: not w.results.is_running() and c.report is not None, timeout=60000)
    qtbot.waitUntil(lambda: w.solution.photos.rowCount() == 10, timeout=5000)
    rep = c.report
    pts = w.solution.points
    assert pts.rowCount() == len(rep.points)
    row = next(r for r in range(pts.rowCount()) if pts.item(r, 0).text() == "1-05C")
    assert float(pts.item(row, 4).text()) == pytest.approx(rep.points["1-05C"][2], abs=1e-3)
    assert rep.point_sigmas, "the bundle gives standard deviations"
    assert float(pts.item(row, 7).text()) == pytest.approx(rep.point_sigmas["1-05C"][2], abs=1e-3)
    ph = w.solution.photos
    r0 = next(r for r in range(ph.rowCount()) if ph.item(r, 0).text() == "1-01")
    assert float(ph.item(r0, 6).text()) == pytest.approx(rep.photos["1-01"].kappa_deg, abs=1e-5)
    assert float(ph.item(r0, 7).text()) == pytest.approx(rep.photo_sigmas["1-01"][0], abs=1e-3)
    ph.cellDoubleClicked.emit(r0, 0)
    assert c.current_photo_id == "1-01"


def test_one_vector_scale_control_for_the_plots_and_the_photos(synthetic, qtbot):
    """] doubles the plots' exaggeration box and the photos' vectors follow it: one control."""
    from triplet_at.app.gui.measure_panel import RESIDUAL_PX_PER_UM

    w = synthetic
    box = w.vector_exaggeration_box()
    assert box.value() == 3000.0 and w.measure.residual_px_per_um == RESIDUAL_PX_PER_UM
    w.act_longer.trigger()
    assert box.value() == 6000.0 and w.measure.residual_px_per_um == pytest.approx(2 * RESIDUAL_PX_PER_UM)
    box.setValue(1500.0)  # typed in the box: the photos follow
    assert w.measure.residual_px_per_um == pytest.approx(RESIDUAL_PX_PER_UM / 2)
    assert w.analysis.plots.residuals.exaggeration == 1500.0


def test_brightness_contrast_gamma_change_the_display_only(synthetic, qtbot):
    import numpy as np

    from triplet_at.app.gui.enhancement import Enhancement
    from triplet_at.core.project_file import dumps

    lut = Enhancement(0.1, 2.0, 1.0).lut()
    assert lut[128] == round(255 * min(1, (128 / 255 - 0.5) * 2 + 0.6)) and lut[0] == 0
    assert np.array_equal(Enhancement().lut(), np.arange(256))
    w, c = synthetic, synthetic.controller
    view = w.measure.view_for("1-05")
    qtbot.waitUntil(lambda: view.pyramid is not None and view.pyramid.finest_available is not None, timeout=20000)
    view.centre_on(1200, 1200, 1.0)
    before = view.grab().toImage()
    doc = dumps(c.project)
    w.enhance.set(brightness=0.3, contrast=1.5, gamma=1.4)
    after = view.grab().toImage()
    x, y = view.width() // 2 + 7, view.height() // 2 + 5  # a pixel of the photo, away from marks
    assert after.pixelColor(x, y).lightness() > before.pixelColor(x, y).lightness(), "brighter on screen"
    assert dumps(c.project) == doc and c.stack.count() == 0, "the document is untouched"
    c.set_current_photo("1-04")
    assert w.enhance.sliders["brightness"].value() == 0, "each photo has its own"
    c.set_current_photo("1-05")
    assert w.enhance.sliders["brightness"].value() == 30
    w.enhance.reset()
    assert view.enhancement is None


def test_the_snap_template_is_the_chosen_or_the_best_checked_ray(synthetic, qtbot):
    from triplet_at.app.view.snapping import template_photo

    w, c = synthetic, synthetic.controller
    # no solve: the photo nearest in flight order to the target (1-05C is on 1-04, 1-05, 1-06)
    assert template_photo(c, "1-05C", "1-06").id == "1-05"
    assert template_photo(c, "1-05C", "1-04").id == "1-05"
    assert w.results.solve("triplets")
    qtbot.waitUntil(lambda: not w.results.is_running() and c.report is not None, timeout=30000)
    res = c.report.residuals
    r = {res.photo_ids[i]: min(res.r[i]) for i in range(len(res)) if res.point_ids[i] == "1-05C"}
    best = max((p for p in r if p != "1-06"), key=r.get)
    assert template_photo(c, "1-05C", "1-06").id == best, "the best-checked measurement"
    other = next(p for p in ("1-04", "1-05") if p != best)
    w.choose_snap_template(other)
    assert template_photo(c, "1-05C", "1-06").id == other, "the operator's choice"
    w.choose_snap_template("")
    # a click too near the edge: said, not silently ignored
    from triplet_at.app.view.snapping import make_snapper

    c.set_current_point("1-05C")
    snap = make_snapper(c, w.measure)
    c.project.photo("1-06").measurements = [m for m in c.project.photo("1-06").measurements if m.point_id != "1-05C"]
    assert snap("1-06", 3.0, 1200.0) is None
    assert "edge of the image" in w.last_message[1]


def test_the_work_list_names_what_is_left_and_drives_to_it(synthetic, qtbot):
    from triplet_at.app.gui.work_list import missing_measurements

    w, c = synthetic, synthetic.controller
    assert w.results.solve("triplets")
    qtbot.waitUntil(lambda: not w.results.is_running() and c.report is not None, timeout=30000)
    w.docks["workDock"].show()
    w.docks["workDock"].raise_()
    before = {r.point: r.missing for r in missing_measurements(c.project, c.report)}
    assert "1-05C" not in before, "measured on every photo that sees it"
    c.delete("1-06", "1-05C")  # one ray less
    qtbot.waitUntil(lambda: any(r.point == "1-05C" for r in w.work_list.rows), timeout=5000)
    row = next(i for i, r in enumerate(w.work_list.rows) if r.point == "1-05C")
    assert w.work_list.rows[row].missing == ["1-06"]
    assert w.work_list.drive_to(row)
    assert (c.current_photo_id, c.current_point_id) == ("1-06", "1-05C")


def test_a_click_on_a_point_in_the_residual_plot_selects_it_everywhere(synthetic, qtbot):
    w, c = synthetic, synthetic.controller
    assert w.results.solve("triplets")
    qtbot.waitUntil(lambda: not w.results.is_running() and c.report is not None, timeout=30000)
    plot = w.analysis.plots.residuals
    qtbot.waitUntil(lambda: bool(plot._shown_points), timeout=5000)
    pid, x, y = plot._shown_points[0]
    assert plot.point_at(x + 0.1, y - 0.1, tolerance_mm=1.0) == pid
    assert plot.point_at(x + 50, y + 50, tolerance_mm=1.0) != pid
    plot.point_clicked.emit(plot.photo_id, pid)
    assert c.current_point_id == pid
    w.measure.refresh()
    assert any(m.selected and m.point_id == pid for m in w.measure.view_for(plot.photo_id).marks()), \
        "the photo view shows it selected"


def test_solution_tables_list_points_by_id_and_photos_in_flight_order(synthetic, qtbot):
    """Until the operator clicks a header: the adjusted points A to Z, the photos as flown."""
    from triplet_at.core.solve import solve_project

    w, c = synthetic, synthetic.controller
    c.report = solve_project(c.project, "triplets")
    c.report_changed.emit()
    qtbot.waitUntil(lambda: w.solution.photos.rowCount() == 10, timeout=5000)
    pts, ph = w.solution.points, w.solution.photos
    ids = [pts.item(r, 0).text() for r in range(pts.rowCount())]
    assert ids == sorted(ids) and len(ids) > 10
    flown = [p.id for strip in c.project.strips() for p in strip]
    assert [ph.item(r, 0).text() for r in range(ph.rowCount())] == flown
    ph.sortItems(0, Qt.SortOrder.DescendingOrder)  # a header clicked: sorted as asked
    assert [ph.item(r, 0).text() for r in range(ph.rowCount())] == sorted(flown, reverse=True)
