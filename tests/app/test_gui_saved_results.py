"""What is saved is what is shown (issue 10, section 3): the automatic re-solve after a rejection
is stored; an edit without a new solve marks the stored result stale in the GUI, the project
file and `triplet-at info`; a reopened project gets its method and residual tables back."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from triplet_at.core.project_file import load_project, save_project
from triplet_at.core.solve_state import is_stale
from triplet_at.core.synthetic import make_strip

ROOT = Path(__file__).resolve().parents[2]


def _open_strip(window, qtbot, tmp_path, name="strip.tat"):
    s = make_strip(5, seed=12)
    path = tmp_path / name
    save_project(s.project, path)
    assert window.open_path(str(path), offer_recovery=False)
    return s, path


def _solve(window, qtbot, method):
    i = window.results.method_box.findData(method)
    window.results.method_box.setCurrentIndex(i)
    assert window.results.solve()
    qtbot.waitUntil(lambda: not window.results.is_running() and window.controller.report is not None, timeout=30000)
    return window.controller.report


def test_the_re_solve_after_a_rejection_is_what_is_saved(window, qtbot, tmp_path):
    _s, path = _open_strip(window, qtbot, tmp_path)
    c = window.controller
    first = _solve(window, qtbot, "quads")
    assert is_stale(c.project, c.project.results["quads"]) is False
    photo = c.project.photos[2]
    point = photo.points()[0].point_id
    c.push(__import__("triplet_at.core.commands", fromlist=["SetMeasurementActive"]).SetMeasurementActive([(photo.id, point)], False))
    resolver = window.analysis.resolver
    qtbot.waitUntil(lambda: c.report is not first and not resolver.is_running(), timeout=30000)
    shown = c.report
    assert c.project.results["quads"]["sigma0"] == shown.sigma0, "the stored result is the one shown"
    assert is_stale(c.project, c.project.results["quads"]) is False
    assert window.save()
    saved = load_project(path)
    assert saved.results["quads"]["sigma0"] == shown.sigma0 and is_stale(saved, saved.results["quads"]) is False


def test_an_edit_without_a_solve_is_marked_stale_everywhere(window, qtbot, tmp_path):
    _s, path = _open_strip(window, qtbot, tmp_path)
    c = window.controller
    _solve(window, qtbot, "triplets")
    window.analysis.resolver.enabled = False  # no automatic re-solve: the stored result falls behind
    photo = c.project.photos[1]
    m = photo.points()[0]
    assert c.move(photo.id, m.point_id, m.x + 3.0, m.y)
    qtbot.waitUntil(lambda: "STALE" in window.stale_label.text(), timeout=3000)
    assert "out of date" in window.results.text.toPlainText()
    assert window.save()
    out = subprocess.run([sys.executable, "-m", "triplet_at", "info", str(path)], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and "stored solve triplets" in out.stdout and "STALE" in out.stdout, out.stdout
    c.stack.undo()  # back to the solved state: current again
    qtbot.waitUntil(lambda: window.stale_label.text() == "stored solve: current", timeout=3000)


def test_reopening_restores_the_method_and_the_residual_tables(window, qtbot, tmp_path):
    _s, path = _open_strip(window, qtbot, tmp_path)
    c = window.controller
    rep = _solve(window, qtbot, "pairs")
    obs = window.analysis.residuals.models["observations"]
    qtbot.waitUntil(lambda: obs.rowCount() > 0, timeout=5000)
    n_rows = obs.rowCount()
    assert window.save()
    window.controller.new_project()
    assert window.open_path(str(path), offer_recovery=False)
    assert window.results.method_box.currentData() == "pairs", "the method box shows the stored method"
    qtbot.waitUntil(lambda: c.report is not None, timeout=30000)
    assert c.report.method == "pairs" and abs(c.report.sigma0 - rep.sigma0) < 1e-9
    qtbot.waitUntil(lambda: window.analysis.residuals.models["observations"].rowCount() == n_rows, timeout=5000)
    assert not window.isWindowModified(), "restoring the shown solve is not an edit"


def test_undoing_back_to_the_saved_state_after_a_re_solve_is_unmodified(window, qtbot, tmp_path):
    """The re-solve's stored result belongs to the edit that caused it: undoing the edit brings
    back the saved result, and the window is no longer marked modified."""
    from triplet_at.core.commands import SetMeasurementActive

    _s, path = _open_strip(window, qtbot, tmp_path)
    c = window.controller
    resolver = window.analysis.resolver
    first = _solve(window, qtbot, "triplets")
    assert window.save() and not window.isWindowModified()
    saved = load_project(path).results["triplets"]
    photo = c.project.photos[2]
    assert c.push(SetMeasurementActive([(photo.id, photo.points()[0].point_id)], False))
    qtbot.waitUntil(lambda: c.report is not first and not resolver.is_running() and not resolver.timer.isActive(),
                    timeout=30000)
    edited = c.project.results["triplets"]
    assert edited["input_digest"] != saved["input_digest"] and window.isWindowModified()
    runs = resolver.runs
    c.stack.undo()
    qtbot.waitUntil(lambda: resolver.runs > runs and not resolver.is_running() and not resolver.timer.isActive(),
                    timeout=30000)
    assert c.project.results["triplets"] == saved, "undo brings back the saved result"
    assert not c.is_modified() and not window.isWindowModified()
    c.stack.redo()  # and redo brings back the re-solve's result
    qtbot.waitUntil(lambda: resolver.runs > runs + 1 and not resolver.is_running() and not resolver.timer.isActive(),
                    timeout=30000)
    assert c.project.results["triplets"]["input_digest"] == edited["input_digest"] and window.isWindowModified()


def test_the_stored_solve_state_is_never_cut_in_a_crowded_status_bar(window, qtbot, tmp_path):
    _s, _path = _open_strip(window, qtbot, tmp_path)
    _solve(window, qtbot, "pairs")
    label = window.stale_label
    qtbot.waitUntil(lambda: label.text() == "stored solve: current", timeout=3000)
    window.solve_label.setText("restoring triplets " + "and a long status " * 4)  # the status bar crowded
    window.cursor_label.setText("1-01: col 2383.47  row 38.57 px  x 238.347  y -3.857 mm  next fiducial: F3")
    window.resize(1100, 800)
    qtbot.wait(50)
    assert label.width() >= label.fontMetrics().horizontalAdvance(label.text())
