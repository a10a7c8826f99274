"""The operator's session in the real window, as found wrong in a first real X session: after
a solve the residual tables come forward with room; residual vectors on the photos (colour
by |w|, blunders labelled); the triplet side by side at equal widths; the solve summary with
the method's count table and warnings; the method combo at the project's method; no stray
dock tab bars; the next-fiducial status after an edit; missing values sorted last."""
from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QTabBar

from triplet_at.core.samples import SYNTHETIC_PROJECT, strasbourg_project

SAMPLE = Path(SYNTHETIC_PROJECT)


@pytest.fixture
def synthetic(window, tmp_path, qtbot):
    """The bundled synthetic strip (images included), copied so that autosave writes in tmp."""
    folder = tmp_path / "synthetic"
    shutil.copytree(SAMPLE.parent, folder, ignore=shutil.ignore_patterns("*.recovery"))
    assert window.open_path(folder / SAMPLE.name, offer_recovery=False)
    qtbot.wait(30)  # the window's deferred dock arrangement
    return window


def _solve(w, qtbot, method="triplets"):
    assert w.results.solve(method)
    qtbot.waitUntil(lambda: not w.results.is_running(), timeout=20000)
    qtbot.wait(30)
    assert w.controller.report is not None and w.controller.report.method == method
    return w.controller.report


def _tab_groups(w):
    return sorted(tuple(b.tabText(i) for i in range(b.count()))
                  for b in w.findChildren(QTabBar) if b.isVisible() and b.parent() is w)


def test_the_bottom_area_has_one_tab_bar_per_group(synthetic):
    groups = _tab_groups(synthetic)
    assert ("Image points", "Ground points", "Camera", "Image") in groups
    assert ("Residuals", "Plots", "3D model") in groups
    assert ("Undo history", "To measure") in groups
    assert len(groups) == 4 and any(g[:2] == ("Solve", "Log") and "Solution" in g for g in groups), groups
    d = synthetic.docks
    # the residual tables are on the left, the solve summary on the right, side by side
    assert d["residualsDock"].geometry().right() < d["resultsDock"].geometry().left()
    assert d["residualsDock"].width() > d["resultsDock"].width()


def test_after_a_solve_the_residual_tables_come_forward_with_room(synthetic, qtbot):
    w = synthetic
    d = w.docks["residualsDock"]
    before = d.height()
    w.docks["plotsDock"].raise_()
    _solve(w, qtbot)
    assert not d.visibleRegion().isEmpty(), "the Residuals tab is in front"
    assert d.height() >= 0.38 * w.height() > before
    table = w.analysis.residuals.views["observations"]
    rows_shown = table.viewport().height() / table.verticalHeader().defaultSectionSize()
    assert rows_shown >= 10, f"only {rows_shown:.1f} residual rows visible"
    assert table.hasFocus() or w.focusWidget() is table  # arrows and Space work on the table now
    # an automatic re-solve (after a reject) does not move the docks again
    w.docks["plotsDock"].raise_()
    w.analysis.resolver.start()
    qtbot.waitUntil(lambda: not w.analysis.resolver.is_running(), timeout=20000)
    qtbot.wait(30)
    assert d.visibleRegion().isEmpty()


def test_residual_vectors_on_the_photos_after_a_solve(synthetic, qtbot):
    from triplet_at.app.gui.measure_panel import RESIDUAL_PX_PER_UM
    from triplet_at.app.gui.plots import BLUNDER_COLOUR

    w = synthetic
    c = w.controller
    c.set_current_photo("1-06")
    assert all(m.residual_px is None for m in w.measure.views()[0].marks())
    rep = _solve(w, qtbot)
    view = w.measure.view_for("1-06")
    marks = {m.point_id: m for m in view.marks() if m.kind != "fiducial"}
    assert all(m.residual_px is not None for m in marks.values())
    # the planted blunder (1-06U, y: -150 um) is rejected: drawn in the blunder colour, labelled in um
    blunder = marks["1-06U"]
    assert blunder.residual_colour.getRgb()[:3] == BLUNDER_COLOUR
    i = next(k for k in range(len(rep.residuals)) if rep.residuals.photo_ids[k] == "1-06"
             and rep.residuals.point_ids[k] == "1-06U")
    v_um = math.hypot(*rep.residuals.v_um[i])
    assert v_um > 100 and blunder.residual_label == f"{v_um:.0f} µm"
    # length on screen: RESIDUAL_PX_PER_UM screen px per um, whatever the zoom
    drawn = view._residual_scale * math.hypot(*blunder.residual_px)
    assert drawn == pytest.approx(RESIDUAL_PX_PER_UM * v_um, rel=1e-6)
    assert not marks["1-06C"].residual_label  # an accepted observation: no label
    # V hides them, ] doubles them
    w.act_vectors.trigger()
    qtbot.wait(10)
    assert all(m.residual_px is None for m in w.measure.view_for("1-06").marks())
    w.act_longer.trigger()
    qtbot.wait(10)
    view = w.measure.view_for("1-06")
    m = next(m for m in view.marks() if m.point_id == "1-06U")
    assert view._residual_scale * math.hypot(*m.residual_px) == pytest.approx(2 * RESIDUAL_PX_PER_UM * v_um, rel=1e-6)


def test_triplet_panes_have_equal_widths(synthetic, qtbot):
    w = synthetic
    w.controller.set_current_photo("1-05")
    w.act_triplet.trigger()
    qtbot.wait(30)
    panes = [p for p in w.measure.panes if not p.isHidden()]
    assert [p.photo_id for p in panes] == ["1-04", "1-05", "1-06"]
    widths = [p.width() for p in panes]
    assert max(widths) - min(widths) <= 3, widths
    w.controller.step_photo(+1)
    qtbot.wait(30)
    widths = [p.width() for p in w.measure.panes if not p.isHidden()]
    assert max(widths) - min(widths) <= 3, widths


def test_solve_summary_shows_the_count_table_and_warnings(synthetic, qtbot):
    w = synthetic
    assert w.results.method() == "triplets" == w.controller.project.settings.method
    rep = _solve(w, qtbot)
    text = w.results.text.toPlainText()
    assert "Unknowns" in text and "Equations" in text and "Total" in text  # the paper's count table
    # the sample's two blunders: 1-06U y is located on its photo; 1-09C's x error, on one of its three rays
    # (one x condition), is detected but not located: the control point is kept and its photos are named
    assert "flagged 1" in text and "1-06/1-06U y" in text
    assert "point 1-09C: an error in x detected" in text and "check 1-09C on 1-08, 1-09, 1-10" in text
    assert rep.warnings and rep.warnings[0][:40] in text
    assert f"σ0 {rep.sigma0:.4f}" in text
    assert w.solve_label.text().startswith("triplets: σ0") and "1 flagged" in w.solve_label.text()


def test_method_box_defaults_to_the_projects_method(window, tmp_path):
    from triplet_at.core.project_file import save_project

    p = strasbourg_project(with_images=False)
    assert p.settings.method == "bundle"
    save_project(p, tmp_path / "sxb.tat", keep_backup=False)
    assert window.open_path(tmp_path / "sxb.tat")
    assert window.results.method() == "bundle"


def test_next_fiducial_status_follows_the_edits(synthetic, qtbot):
    w = synthetic
    c = w.controller
    c.set_current_photo("1-03")
    w.act_fiducial.trigger()
    assert w.point_label.text() == "next fiducial: all measured"
    assert c.delete("1-03", "F2")
    assert w.point_label.text() == "next fiducial: F2"
    c.stack.undo()
    assert w.point_label.text() == "next fiducial: all measured"


def test_missing_values_sort_last_in_both_orders(synthetic, qtbot):
    w = synthetic
    _solve(w, qtbot)
    panel = w.analysis.residuals
    model = panel.models["observations"]
    col = [c.title for c in model.columns].index("|w|")
    proxy, view = panel.proxies["observations"], panel.views["observations"]
    for order in (Qt.SortOrder.AscendingOrder, Qt.SortOrder.DescendingOrder):
        view.sortByColumn(col, order)
        values = [proxy.index(r, col).data(Qt.ItemDataRole.UserRole + 1) for r in range(proxy.rowCount())]
        finite = [v for v in values if not math.isnan(v)]
        assert values[:len(finite)] == finite, "the '—' rows come after every number"
        assert finite == sorted(finite, reverse=order == Qt.SortOrder.DescendingOrder)
    # descending |w|: the worst accepted observation first; the rejected blunders show no r
    view.sortByColumn(col, Qt.SortOrder.DescendingOrder)
    rejected = [o for o in model.rows if o.flag == "blunder"]
    assert {(o.photo, o.point) for o in rejected} == {("1-06", "1-06U")}  # 1-09C's x error: not located, kept
    rx = [c.title for c in model.columns].index("rx")
    for r in range(proxy.rowCount()):
        if proxy.index(r, 0).data(Qt.ItemDataRole.UserRole + 2) == "blunder":
            assert proxy.index(r, rx).data() == "—"


def test_the_observation_table_lists_the_suspicious_first(synthetic, qtbot):
    w = synthetic
    _solve(w, qtbot)
    panel = w.analysis.residuals
    proxy = panel.proxies["observations"]
    classes = [proxy.index(r, 0).data(Qt.ItemDataRole.UserRole + 2) for r in range(proxy.rowCount())]
    keys = [proxy.index(r, 0).data(Qt.ItemDataRole.UserRole + 3) for r in range(proxy.rowCount())]
    assert keys[0] == ("1-06", "1-06U")  # the planted blunder located on its photo on top
    rank = {"blunder": 3, "warn": 2, "inactive": 1, "": 0}
    assert [rank[c] for c in classes] == sorted((rank[c] for c in classes), reverse=True)
    model = panel.models["observations"]
    col = [c.title for c in model.columns].index("|w|")
    plain = [proxy.index(r, col).data(Qt.ItemDataRole.UserRole + 1) for r, c in enumerate(classes) if c == ""]
    plain = [v for v in plain if not math.isnan(v)]
    assert plain == sorted(plain, reverse=True)  # then by |w|


def test_fiducial_mode_shows_where_the_missing_fiducials_are(synthetic, qtbot):
    w = synthetic
    c = w.controller
    c.set_current_photo("1-03")
    photo = c.project.photo("1-03")
    measured = {m.point_id: (m.x, m.y) for m in photo.fiducials()}
    w.act_fiducial.trigger()
    for f in ("F1", "F2", "F3", "F4", "F5", "F6", "F7", "F8"):
        assert c.delete("1-03", f)
    qtbot.wait(10)

    def predicted():
        return {m.point_id: m for m in w.measure.view_for("1-03").marks() if m.predicted and m.kind == "fiducial"}

    # none measured: the calibrated positions about the image centre (each scan is shifted ~2 px, turned ~0.1 deg)
    guess = predicted()
    assert set(guess) == set(measured) and guess["F1"].selected and not guess["F2"].selected
    assert max(abs(guess[f].x - x) + abs(guess[f].y - y) for f, (x, y) in measured.items()) < 15
    # three measured: through their interior orientation, within a pixel of the measurement
    for f in ("F1", "F2", "F3"):
        assert c.place("1-03", *measured[f])
    qtbot.wait(10)
    guess = predicted()
    assert set(guess) == {"F4", "F5", "F6", "F7", "F8"} and guess["F4"].selected
    for f in guess:
        assert abs(guess[f].x - measured[f][0]) < 1.0 and abs(guess[f].y - measured[f][1]) < 1.0
    w.act_navigate.trigger()
    qtbot.wait(10)
    assert not predicted()


def test_every_plot_tab_fits_its_dock_after_a_solve(synthetic, qtbot):
    w = synthetic
    _solve(w, qtbot)
    w.docks["plotsDock"].raise_()
    plots = w.analysis.plots
    plots.comparison.set_results(plots.comparison.results)  # the note as after a comparison
    area = w.docks["plotsDock"].widget()
    for i in range(plots.tabs.count()):
        plots.tabs.setCurrentIndex(i)
        qtbot.wait(10)
        assert area.widget().height() <= area.viewport().height(), f"tab {plots.tabs.tabText(i)} scrolls"


def test_keyboard_only_rejection_after_a_solve(synthetic, qtbot):
    """F5, Down (the worst observation), Space (switch it off), the automatic re-solve."""
    w = synthetic
    _solve(w, qtbot)
    table = w.analysis.residuals.views["observations"]
    qtbot.keyClick(table, Qt.Key.Key_Down)
    qtbot.keyClick(table, Qt.Key.Key_Home)
    key = table.currentIndex().data(Qt.ItemDataRole.UserRole + 3)
    assert key in {("1-06", "1-06U"), ("1-08", "1-09C")}
    assert w.controller.current_photo_id == key[0] and w.controller.current_point_id == key[1]
    runs = w.analysis.resolver.runs
    qtbot.keyClick(table, Qt.Key.Key_Space)
    assert not w.controller.project.photo(key[0]).find(key[1], "tie").active
    qtbot.waitUntil(lambda: w.analysis.resolver.runs > runs and not w.analysis.resolver.is_running(), timeout=20000)
    w.controller.stack.undo()
    assert w.controller.project.photo(key[0]).find(key[1], "tie").active


def test_a_fresh_comparison_is_dropped_when_another_project_opens(synthetic, qtbot, tmp_path):
    from triplet_at.core.comparison import from_results
    from triplet_at.core.project_file import save_project

    w = synthetic
    plots = w.analysis.plots
    _solve(w, qtbot)
    plots.set_comparison(from_results(w.controller.project))
    assert plots.comparison.results
    save_project(strasbourg_project(with_images=False), tmp_path / "sxb.tat", keep_backup=False)
    assert w.open_path(tmp_path / "sxb.tat")
    qtbot.wait(10)
    assert plots.comparison.results == list(from_results(w.controller.project) or [])
    assert not plots.comparison.results  # the Strasbourg file has no stored results


def test_garbage_is_collected_in_the_gui_thread_only(window):
    """Once a window exists, automatic collection is off and the GUI thread's timer collects, so that a
    solve or pyramid thread never frees Qt objects (a deadlock seen in PySide)."""
    import gc

    from triplet_at.app.gui import gc_guard

    assert not gc.isenabled() and gc_guard._guard is not None and gc_guard._guard.timer.isActive()
