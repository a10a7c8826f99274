"""The GUI side of self-calibration and GNSS/INS (issue 15): the settings that need a comma list or camera
parameters are refused next to their field, the camera dock's table of the estimated camera (values,
sigmas, units, t-tests, parameters held with the reason), its button after undo, and the GNSS/INS
observations with their w-tests and data snooping's removals in the residual tables."""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
from test_bundle_gnss_selfcal_synthetic import K1, SELFCAL_GNSS, gnss_block  # noqa: E402

from triplet_at.core.bundle import BundleConfig, run  # noqa: E402
from triplet_at.core.model import Settings  # noqa: E402
from triplet_at.core.synthetic_block import with_camera_error  # noqa: E402


def _problem(editor, name: str) -> str:
    w = editor.widgets[name]
    return w.problem.text() if w.problem.isVisibleTo(editor) else ""


@pytest.mark.parametrize("name, text, expected", [
    ("prior_eo_sigma", "0.05,0.05,abc", "'0.05,0.05,abc' is not a list of numbers: give 3 or 6 comma-separated numbers"),
    ("prior_eo_sigma", "0.05,0.05", "2 numbers, expected 3 or 6: give 3 or 6 comma-separated numbers"),
    ("prior_eo_sigma", "0.05,-0.05,0.1", "has a negative value"),
    ("gnss_lever_arm_m", "0.1,0.2", "2 numbers, expected 3"),
])
def test_settings_refuse_a_bad_number_list_next_to_its_field(qtbot, name, text, expected):
    from triplet_at.app.gui.settings_dialog import SettingsEditor

    ed = SettingsEditor(Settings())
    qtbot.addWidget(ed)
    ed.show()
    ed.set_value(name, text)
    assert ed.values() is None
    assert expected in _problem(ed, name)
    assert all(not _problem(ed, other) for other in ("prior_eo_sigma", "gnss_lever_arm_m", "calibrate") if other != name)
    ed.set_value(name, "0.05, 0.05, 0.10" if name == "prior_eo_sigma" else "0.1 0.2 -0.3")
    v = ed.values()
    assert v is not None and not _problem(ed, name)


def test_settings_check_the_self_calibration_parameters_of_the_chosen_model(qtbot):
    from triplet_at.app.gui.settings_dialog import SettingsEditor

    ed = SettingsEditor(Settings())
    qtbot.addWidget(ed)
    ed.show()
    ed.set_value("calibrate", "c,zz")
    assert ed.values() is not None  # the camera fixed: the list is not used
    ed.set_value("interior", "self-calibration")
    assert ed.values() is None
    assert "has no parameter 'zz'" in _problem(ed, "calibrate") and "k1" in _problem(ed, "calibrate")
    ed.set_value("calibrate", "c,pp,k1")
    ed.set_value("camera_model", "ebner")  # Ebner's set has no k1
    assert ed.values() is None and "no parameter 'k1'" in _problem(ed, "calibrate")
    ed.set_value("calibrate", "c, pp, b1")
    assert ed.values()["calibrate"] == "c, pp, b1"
    ed.set_value("calibrate", " , ")
    assert ed.values() is None and "names no camera parameter" in _problem(ed, "calibrate")


def _store(window, qtbot, project, config):
    c = window.controller
    c.replace_project(project, None)
    report = run(c.project, config)
    c.store_report("bundle", report)
    qtbot.waitUntil(lambda: window.camera.estimate() is not None or not report.cameras)
    return report


def test_camera_dock_table_of_the_estimate_and_the_button_after_undo(window, qtbot):
    s = gnss_block(3, 10)
    with_camera_error(s, 0.020, (0.010, -0.015), k1=K1)
    report = _store(window, qtbot, s.project, BundleConfig(**SELFCAL_GNSS))
    est, = report.cameras
    panel, table = window.camera, window.camera.estimated
    cells = [[table.item(r, c).text() for c in range(table.columnCount())] for r in range(table.rowCount())]
    headers = [table.horizontalHeaderItem(c).text() for c in range(table.columnCount())]
    assert headers == ["parameter", "value", "σ", "unit", "change", "t", "test"]
    assert [row[0] for row in cells] == ["c", "x0", "y0", "k1"]
    assert table.height() >= table.verticalHeader().length() + table.horizontalHeader().sizeHint().height()  # all rows
    by_name = {row[0]: row for row in cells}
    assert float(by_name["c"][1]) == pytest.approx(est.value("c"), abs=1e-3)
    assert float(by_name["c"][2]) == pytest.approx(est.sigma("c"), rel=1e-2) and by_name["c"][3] == "mm"
    t_c = next(t for t in est.tests if t.name == "c")
    assert float(by_name["c"][5]) == pytest.approx(t_c.t, abs=0.01)
    assert by_name["c"][6] == ("significant" if t_c.significant else "not significant")
    assert "critical" in table.item(0, 6).toolTip()
    assert panel.use_estimated.isEnabled()
    from triplet_at.core.solve_state import result_states

    assert result_states(window.controller.project) == {"bundle": False}
    panel.use_estimated.click()
    qtbot.waitUntil(lambda: not panel.use_estimated.isEnabled())
    assert window.controller.project.cameras["synthetic"] == est.camera
    # the result was solved with this camera as unknowns: with the estimate written back it is still current
    assert result_states(window.controller.project) == {"bundle": False}
    window.controller.stack.undo()
    qtbot.waitUntil(lambda: panel.use_estimated.isEnabled())  # the nominal camera is back: the estimate can be used
    assert window.controller.project.cameras["synthetic"].focal_mm == 152.0
    assert result_states(window.controller.project) == {"bundle": False}
    window.controller.stack.redo()
    qtbot.waitUntil(lambda: not panel.use_estimated.isEnabled())


def test_camera_dock_says_which_parameters_are_held_and_why(window, qtbot):
    """A strip without GNSS cannot determine c and the principal point: held rows with the reason."""
    s = gnss_block(1, 15)
    with_camera_error(s, 0.020, (0.010, -0.015), k1=K1)
    report = _store(window, qtbot, s.project, BundleConfig(interior="self-calibration", calibrate=("c", "pp", "k1")))
    est, = report.cameras
    table = window.camera.estimated
    rows = {table.item(r, 0).text(): [table.item(r, c).text() for c in range(table.columnCount())]
            for r in range(table.rowCount())}
    assert sorted(rows) == ["c", "k1", "x0", "y0"]
    assert est.held
    warnings = window.camera.estimated_warnings
    assert warnings.isVisibleTo(window.camera)
    for name in est.held:
        assert rows[name][2] == "—" and rows[name][6] == "held"
        reason = f"{name}: not determinable by this block"
        assert reason in warnings.text() and "depends on" in warnings.text()
    assert rows["k1"][6] in ("significant", "not significant")
    for c in est.correlations:
        assert c.line() in warnings.text()


def test_gnss_observations_with_their_tests_and_snooping_removal_in_the_residuals(window, qtbot):
    """A 1 m error of one photo's GNSS X: the GNSS/INS tab lists every observed centre element with its
    w-test, the planted one rejected (red) by data snooping; the status line counts them."""
    s = gnss_block(3, 10)
    p = s.project.photos[5]
    p.approx_eo = replace(p.approx_eo, X0=p.approx_eo.X0 + 1.0)
    report = _store(window, qtbot, s.project, BundleConfig(**SELFCAL_GNSS))
    panel = window.analysis.residuals
    qtbot.waitUntil(lambda: bool(panel.models["orientation"].rows))
    model = panel.models["orientation"]
    assert panel.tabs.isTabVisible(panel.TABLES.index("orientation"))
    assert panel.tabs.tabText(panel.TABLES.index("orientation")) == "GNSS/INS"
    assert model.rowCount() == len(report.orientation_tests) == 3 * len(s.project.photos)
    titles = [col.title for col in model.columns]
    rows = {(model.index(r, 0).data(), model.index(r, 1).data()): r for r in range(model.rowCount())}
    r = rows[(p.id, "X0 (GNSS)")]
    assert model.index(r, titles.index("flag")).data() == "rejected"
    assert model.row_class(model.rows[r]) == "blunder"
    assert float(model.index(r, titles.index("v")).data()) == pytest.approx(1.0, abs=0.15)
    ok = rows[(p.id, "Y0 (GNSS)")]
    assert model.index(ok, titles.index("w")).data() not in ("", "—")
    view = panel.views["orientation"]  # sorted by severity: the rejected ones first, then by |w|
    firsts = [view.model().index(i, titles.index("flag")).data() for i in range(view.model().rowCount())]
    n_rejected = sum(t.flagged for t in report.orientation_tests)
    assert firsts[:n_rejected] == ["rejected"] * n_rejected and "rejected" not in firsts[n_rejected:]
    w_after = [abs(float(view.model().index(i, titles.index("w")).data())) for i in range(n_rejected, len(firsts))]
    assert w_after == sorted(w_after, reverse=True)
    solve_text = window.results.text.toPlainText()  # the Solve dock names them too
    assert f"GNSS/INS rejected {n_rejected}: {p.id} X0 (GNSS)" in solve_text
    assert "camera synthetic" in solve_text and "the table is in the Camera dock" in solve_text
    assert f"{len(report.orientation_tests)} GNSS/INS observations, {n_rejected} rejected" in panel.status.text()
    window.controller.replace_project(gnss_block(1, 6).project, None)  # no solve: no GNSS tab
    qtbot.waitUntil(lambda: not panel.tabs.isTabVisible(panel.TABLES.index("orientation")))
