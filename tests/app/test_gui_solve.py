"""Solving from the window: a worker thread with progress and Cancel; errors as messages."""
from __future__ import annotations

import threading
import time

import pytest
from PySide6.QtCore import QThread

from triplet_at.core.project_file import save_project
from triplet_at.core.report import SolveError
from triplet_at.core.samples import strasbourg_project


@pytest.fixture
def opened(window, tmp_path):
    path = tmp_path / "sxb.tat"
    save_project(strasbourg_project(with_images=False), path, keep_backup=False)
    assert window.open_path(path)
    return window


def test_a_slow_stage_runs_off_the_gui_thread_and_can_be_cancelled(opened, qtbot):
    w = opened
    gui_thread = threading.get_ident()
    seen = {}
    release = threading.Event()

    def slow_stage(project, method, progress=None, cancelled=None):
        seen["thread"] = threading.get_ident()
        seen["is_copy"] = project is not w.controller.project
        for k in range(200):  # 200 x 25 ms = 5 s unless cancelled
            progress(k / 200, f"step {k}")
            if cancelled():
                raise SolveError("cancelled by the operator")
            if k == 2:
                release.set()
            time.sleep(0.025)
        raise AssertionError("the stage was not cancelled")

    w.results.solve_function = slow_stage
    assert w.results.solve("triplets")
    assert w.results.is_running() and w.results.cancel_button.isEnabled()
    qtbot.waitUntil(release.is_set, timeout=3000)
    # the window stays responsive: the event loop runs and edits go on while it solves
    qtbot.waitUntil(lambda: w.results.progress.value() > 0, timeout=3000)
    w.controller.set_mode("measure")
    assert w.controller.place("8811", 10.0, 10.0)
    t0 = time.monotonic()
    w.results.cancel_button.click()
    qtbot.waitUntil(lambda: not w.results.is_running(), timeout=3000)
    assert time.monotonic() - t0 < 1.0
    assert seen["thread"] != gui_thread and seen["is_copy"]
    assert "cancelled" in w.results.progress.format()
    assert w.solve_label.text().endswith("cancelled")
    assert w.results.solve_button.isEnabled()
    assert w.controller.project.results == {}
    assert w.last_message[0] != "error"


def test_a_failing_solve_becomes_a_message(opened, qtbot):
    w = opened

    def broken(project, method, progress=None, cancelled=None):
        raise SolveError("photo 8937: fewer than 5 tie points with 8936", photos=["8937"])

    w.results.solve_function = broken
    w.results.solve("pairs")
    qtbot.waitUntil(lambda: not w.results.is_running(), timeout=3000)
    level, text = w.last_message
    assert level == "error" and "8937" in text and "fewer than 5" in text

    def crash(project, method, progress=None, cancelled=None):
        return {}["no such key"]

    w.results.solve_function = crash
    w.results.solve("pairs")
    qtbot.waitUntil(lambda: not w.results.is_running(), timeout=3000)
    assert "KeyError" in w.last_message[1]
    assert w.isVisible()


def test_a_real_bundle_solve_stores_its_results(opened, qtbot):
    w = opened
    w.act_solve.trigger() if w.results.method() == "bundle" else w.results.solve("bundle")
    qtbot.waitUntil(lambda: not w.results.is_running() and "bundle" in w.controller.project.results, timeout=20000)
    s = w.controller.project.results["bundle"]
    # DBAT's adjustment of these data: sigma0 close to 1 with a 1 px (6 um) image sigma
    assert 0.8 < s["sigma0"] < 1.2
    assert s["control_rmse_m"][2] < 0.05
    assert "σ0" in w.results.text.toPlainText()
    assert w.controller.report is not None
    # the result is an undoable step like any other
    assert w.controller.stack.undoText() == "store solve results"
    w.controller.stack.undo()
    assert "bundle" not in w.controller.project.results
    # the strip panel shows the photos solved
    w.controller.stack.redo()
    qtbot.waitUntil(lambda: w.strip._items["8936"].text(3) == "solved")


def test_an_unavailable_method_says_so(opened, qtbot, monkeypatch):
    from triplet_at.core import solve

    monkeypatch.setitem(solve.METHOD_MODULES, "quads", "triplet_at.core.no_such_module")
    monkeypatch.delitem(solve.STAGES, "quads", raising=False)
    w = opened
    assert not w.results.solve("quads")
    level, text = w.last_message
    assert level == "error" and "quads" in text and "not available" in text


def test_closing_during_a_solve_waits_for_the_worker(qtbot, tmp_path):
    from triplet_at.app.gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    path = tmp_path / "sxb.tat"
    save_project(strasbourg_project(with_images=False), path, keep_backup=False)
    w.open_path(path)

    def slow(project, method, progress=None, cancelled=None):
        while not cancelled():
            time.sleep(0.01)
        raise SolveError("cancelled")

    w.results.solve_function = slow
    w.results.solve("pairs")
    thread: QThread = w.results.runner.thread
    assert w.close()
    assert thread.isFinished()
