"""kill -9 right after an edit loses nothing the recovery offer cannot bring back (issue 10, section 3).

A real window runs in a child process (offscreen) on a copy of the Strasbourg project; it makes
one edit through the controller and reports it on stdout; the test kills it with SIGKILL at once.
Reopening the project then offers the recovery copy, which holds the edit.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent("""
    import sys, time
    from PySide6.QtWidgets import QApplication
    app = QApplication([])
    from triplet_at.app.gui.main_window import MainWindow
    w = MainWindow(restore_layout=False)
    w.show()
    assert w.open_path(sys.argv[1], offer_recovery=False)
    c = w.controller
    c.set_mode("measure")
    c.set_current_point("crash1")
    assert c.place("8811", 123.25, 456.5)
    print("edited", flush=True)
    while True:  # an operator who goes on working: the event loop keeps running until the kill
        app.processEvents()
        time.sleep(0.01)
""")


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_kill_9_right_after_an_edit_is_recovered(window, tmp_path):
    from triplet_at.app.gui.autosave import pending_recovery
    from triplet_at.core.project_file import load_project

    src = ROOT / "resources" / "strasbourg"
    job = tmp_path / "sxb"
    shutil.copytree(src, job, ignore=shutil.ignore_patterns("*.jpg", "*.tif", "*.png"))
    project = next(job.glob("*.tat"))
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", PYTHONPATH=str(ROOT))
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(project)], cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = child.stdout.readline()
        assert line.strip() == "edited"
        os.kill(child.pid, signal.SIGKILL)  # right after the edit
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    assert load_project(project).photo("8811").find("crash1") is None, "the project file itself was not saved"
    rec = pending_recovery(project)
    assert rec is not None, "a recovery copy is offered"
    window.ask = lambda title, question: "Recover" in title
    assert window.open_path(str(project))
    m = window.controller.project.photo("8811").find("crash1")
    assert m is not None and (m.x, m.y) == (123.25, 456.5)
    assert window.isWindowModified(), "recovered work is unsaved until saved"
