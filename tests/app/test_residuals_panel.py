"""Residual tables: counts, numeric sorting, the flagged filter, row highlighting, a click
making the photo/point current, Space toggling an observation (undoable) and the automatic
background re-solve."""
from __future__ import annotations

import math

import pytest
from PySide6.QtCore import Qt

from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic import make_strip


@pytest.fixture
def controller(qtbot):
    from triplet_at.app.gui.controller import ProjectController

    strip = make_strip(10, n_blunders=2, extra_points=True, seed=0)
    c = ProjectController()
    c.replace_project(strip.project, None)
    c.report = solve_project(c.project, "triplets")
    c.blunders = strip.blunders
    return c


@pytest.fixture
def panel(qtbot, controller):
    from triplet_at.app.gui.residuals_panel import ResidualsPanel

    p = ResidualsPanel(controller)
    qtbot.addWidget(p)
    p.resize(1000, 500)
    p.show()
    return p


def _column(proxy, col, role=Qt.ItemDataRole.DisplayRole):
    return [proxy.index(r, col).data(role) for r in range(proxy.rowCount())]


def test_counts_of_the_four_tables(panel, controller):
    rep = controller.report
    assert panel.proxies["observations"].rowCount() == len(rep.residuals)
    assert panel.proxies["photos"].rowCount() == len(controller.project.photos)
    assert panel.proxies["windows"].rowCount() == rep.counts["windows"] == 8
    assert panel.proxies["points"].rowCount() == len({*rep.points, *rep.residuals.point_ids})
    # the photo table's shares of v'Pv add up to 100 %
    shares = _column(panel.proxies["photos"], 4, Qt.ItemDataRole.UserRole + 1)
    assert sum(shares) == pytest.approx(100.0)
    # join discrepancies: every window but the last has one, in metres
    joins = _column(panel.proxies["windows"], 6, Qt.ItemDataRole.UserRole + 1)
    assert all(0 < j < 2 for j in joins[:-1]) and math.isnan(joins[-1])  # the last: none (—)
    # a window's photos are told apart although their ids hold hyphens: "1-01, 1-02, 1-03", not "1-01-1-02-1-03"
    first = _column(panel.proxies["windows"], 1)[0]
    ids = rep.details["windows"][0]["photos"]
    assert first == ", ".join(ids) and all("-" in i for i in ids)


def test_sorting_is_numeric_and_the_flagged_filter_keeps_the_blunders(panel, controller):
    view, proxy = panel.views["observations"], panel.proxies["observations"]
    col = [c.title for c in panel.models["observations"].columns].index("vx µm")
    view.sortByColumn(col, Qt.SortOrder.DescendingOrder)
    vx = [v for v in _column(proxy, col, Qt.ItemDataRole.UserRole + 1) if math.isfinite(v)]
    assert vx == sorted(vx, reverse=True) and vx[0] > 50  # the rejected x blunder's residual on top
    panel.only_flagged.setChecked(True)
    flagged = {(proxy.index(r, 0).data(), proxy.index(r, 1).data()) for r in range(proxy.rowCount())}
    assert flagged == {(ph, pt) for ph, pt, _ in controller.report.residuals.flagged_axes}
    assert {pt for _, pt in flagged} == {b[1] for b in controller.blunders}
    # highlighted as blunders
    assert set(_column(proxy, 0, Qt.ItemDataRole.UserRole + 2)) == {"blunder"}
    assert proxy.index(0, 0).data(Qt.ItemDataRole.BackgroundRole).color().red() > 200
    panel.only_flagged.setChecked(False)
    panel.filter_edit.setText("1-03L")
    assert 2 <= proxy.rowCount() <= 4 and set(_column(proxy, 1)) == {"1-03L"}


def test_a_click_makes_the_photo_and_point_current_and_asks_to_centre(panel, controller, qtbot):
    proxy, view = panel.proxies["observations"], panel.views["observations"]
    row = next(r for r in range(proxy.rowCount()) if proxy.index(r, 0).data() == "1-05")
    seen = []
    panel.centre_requested.connect(lambda ph, pt: seen.append((ph, pt)))
    rect = view.visualRect(proxy.index(row, 1))
    view.scrollTo(proxy.index(row, 1))
    rect = view.visualRect(proxy.index(row, 1))
    qtbot.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, pos=rect.center())
    point = proxy.index(row, 1).data()
    assert controller.current_photo_id == "1-05" and controller.current_point_id == point
    assert seen[-1] == ("1-05", point)
    # the other way: a point chosen elsewhere is selected in the point table
    controller.set_current_point("1-07C")
    keys = panel.selected_keys("points")
    assert keys == [("", "1-07C")]


def test_space_toggles_an_observation_undoably(panel, controller, qtbot):
    proxy, view = panel.proxies["observations"], panel.views["observations"]
    row = next(r for r in range(proxy.rowCount()) if proxy.index(r, 0).data() == "1-04")
    photo, point = proxy.index(row, 0).data(), proxy.index(row, 1).data()
    m = controller.project.photo(photo).find(point)
    assert m.active
    view.setFocus()
    view.selectRow(row)
    qtbot.keyClick(view, Qt.Key.Key_Space)
    assert not m.active
    assert controller.stack.count() == 1 and controller.stack.undoText() == f"reject {point} on {photo}"
    qtbot.waitUntil(lambda: "inactive" in panel.models["observations"].rows[
        next(i for i, o in enumerate(panel.models["observations"].rows) if (o.photo, o.point) == (photo, point))].state)
    qtbot.keyClick(view, Qt.Key.Key_R)  # all of the selection is off: R switches it on again
    assert m.active
    controller.stack.undo()
    assert not m.active
    controller.stack.undo()
    assert m.active and controller.stack.index() == 0


def test_reject_flagged_switches_off_both_blunders_in_one_step(panel, controller):
    assert panel.reject_flagged()
    off = {(p.id, m.point_id) for p, m in controller.project.iter_measurements() if not m.active}
    assert off == {(ph, pt) for ph, pt, _ in controller.report.residuals.flagged_axes}
    assert controller.stack.count() == 1
    controller.stack.undo()
    assert all(m.active for _, m in controller.project.iter_measurements())


def test_rejection_re_solves_in_the_background(panel, controller, qtbot):
    from triplet_at.app.gui.analysis import AutoResolver

    resolver = AutoResolver(controller, delay_ms=20)
    before = controller.report
    assert panel.reject_flagged()
    qtbot.waitUntil(lambda: controller.report is not before and not resolver.is_running(), timeout=5000)
    rep = controller.report
    assert rep.method == "triplets"
    # the rejected observations (the y blunder, and the three images of the tie point whose x error was
    # detected but not located) are now switched off in the solve; nothing is flagged any more
    assert sorted(f for f in rep.residuals.flags if f) == ["inactive"] * 4
    assert rep.residuals.flagged_axes == []
    assert controller.stack.count() == 1  # the re-solve is not an undo step
    qtbot.waitUntil(lambda: "0 flagged" in panel.status.text() and "4 switched off" in panel.status.text())
    # undo: the document is restored and solved again
    controller.stack.undo()
    qtbot.waitUntil(lambda: controller.report is not rep and not resolver.is_running(), timeout=5000)
    assert len(controller.report.residuals.flagged_axes) == 4  # as before the rejection
    assert resolver.runs == 2
    resolver.shutdown()


def test_in_the_main_window_solve_click_reject_export(window, qtbot, tmp_path):
    """The docks in the real window: a triplet solve fills the tables, a click moves the
    measurement view, a rejection re-solves, File -> Export report writes the HTML."""
    from triplet_at.app.gui.analysis import install_analysis_docks
    from triplet_at.core.project_file import save_project

    a = getattr(window, "analysis", None) or install_analysis_docks(window, window.controller)
    qtbot.wait(10)  # menus are completed after the window's own
    strip = make_strip(10, n_blunders=2, extra_points=True, seed=0)
    path = tmp_path / "strip.tat"
    save_project(strip.project, path, keep_backup=False)
    assert window.open_path(path)
    for name in ("residualsDock", "plotsDock", "model3dDock"):
        assert name in window.docks
    file_menu = next(act.menu() for act in window.menuBar().actions() if act.text().replace("&", "") == "File")
    assert a.act_export in file_menu.actions()
    assert window.results.solve("triplets")
    qtbot.waitUntil(lambda: window.controller.report is not None, timeout=5000)
    qtbot.waitUntil(lambda: a.residuals.proxies["observations"].rowCount() == len(window.controller.report.residuals))
    proxy, view = a.residuals.proxies["observations"], a.residuals.views["observations"]
    row = next(r for r in range(proxy.rowCount()) if proxy.index(r, 0).data() == "1-06")
    view.selectRow(row)
    assert window.controller.current_photo_id == "1-06"
    assert window.controller.current_point_id == proxy.index(row, 1).data()
    assert window.measure.visible_photo_ids()[0] == "1-06"
    n_undo = window.controller.stack.count()
    assert a.residuals.reject_flagged()
    qtbot.waitUntil(lambda: window.controller.report.residuals.flagged_axes == [] and not a.resolver.is_running(),
                    timeout=5000)
    assert window.controller.stack.count() == n_undo + 1
    out = a.export_report(tmp_path / "report.html", with_3d=False)
    html = out.read_text(encoding="utf-8")
    assert "<h2>Solve: triplets</h2>" in html and "Flagged observations (4)" in html  # the 4 switched off


def test_the_header_says_re_solving_only_while_a_re_solve_is_due(panel, controller):
    """A point the bundle itself left out ('after removing blunders, point(s) A00072 are no longer determined')
    is active in the document and inactive in the solve: its row reads 'active (re-solve pending)', and the
    header said '— re-solving…' for ever, with nothing running. It says so now only while a re-solve runs or
    is due (the analysis re-solver's state)."""
    from dataclasses import replace

    rows = panel.models["observations"].rows
    rows[0] = replace(rows[0], flag="inactive", active=True)
    assert rows[0].state == "active (re-solve pending)"
    due = [False]
    panel.resolving = lambda: due[0]
    panel.refresh_status()
    assert "re-solving" not in panel.status.text() and panel.status.text().startswith("triplets: σ0")
    due[0] = True
    panel.refresh_status()
    assert panel.status.text().endswith("— re-solving…")
