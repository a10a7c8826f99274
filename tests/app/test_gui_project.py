"""Project handling in the window: save/reopen, broken files, recovery, missing images, closing."""
from __future__ import annotations

from pathlib import Path

import pytest
from PySide6.QtCore import QSettings
from PySide6.QtWidgets import QMessageBox

from triplet_at.core.commands import SetGroundPoint
from triplet_at.core.model import GroundPoint, Measurement
from triplet_at.core.project_file import dumps, load_project, save_project
from triplet_at.core.samples import strasbourg_project

from triplet_at.app.gui.autosave import pending_recovery, recovery_path_for


@pytest.fixture
def strasbourg_file(tmp_path):
    """The Strasbourg project (numeric only: its images are not copied)."""
    path = tmp_path / "sxb.tat"
    save_project(strasbourg_project(with_images=False), path, keep_backup=False)
    return path


def test_save_reopen_identical(window, qtbot, strasbourg_file, tmp_path):
    c = window.controller
    assert window.open_path(strasbourg_file)
    assert window.windowTitle().startswith("sxb.tat[*]") and not window.isWindowModified()
    c.set_mode("measure")
    c.set_current_point("9001")
    assert c.place("8936", 1234.5, 2345.25)
    assert c.push(SetGroundPoint("9001", GroundPoint("9001", 1.0, 2.0, 3.0, (0.1, 0.1, None), "check")))
    assert window.isWindowModified()
    out = tmp_path / "copy" / "saved.tat"
    out.parent.mkdir()
    assert window.save_as(out)
    assert not window.isWindowModified()
    assert "saved.tat" in window.windowTitle()
    before = dumps(c.project)
    assert window.open_path(out)
    assert dumps(window.controller.project) == before
    assert load_project(out).photo("8936").find("9001").x == 1234.5
    assert str(out.resolve()) == window.recent_files()[0]
    first = [a.text() for a in window.recent_menu.actions()][0]
    assert first.startswith("&1 saved.tat") and first.endswith(f"({out.resolve().parent})".replace("&", "&&"))


def test_broken_project_file_shows_the_problems_and_keeps_the_window(window, qtbot, strasbourg_file, tmp_path):
    assert window.open_path(strasbourg_file)
    broken = tmp_path / "broken.tat"
    text = strasbourg_file.read_text().replace('"x": 5007.666667', '"x": "five thousand"', 1)
    text = text.replace('"focal_mm": 123.939', '"focal_mm": -1', 1)
    broken.write_text(text)
    assert not window.open_path(broken)
    level, message = window.last_message
    assert level == "error"
    assert "broken.tat" in message and "measurements" in message and "focal_mm" in message
    box = window.findChild(QMessageBox)
    assert box is not None and box.isVisible()
    box.close()
    # the previous project is still there and editable
    assert window.controller.path == strasbourg_file
    assert window.controller.place  # still usable
    window.controller.set_mode("measure")
    assert window.controller.place("8811", 10.0, 20.0)
    # not JSON at all
    (tmp_path / "junk.tat").write_text("{ not json")
    assert not window.open_path(tmp_path / "junk.tat")
    assert "invalid JSON" in window.last_message[1]


def test_recovery_offered_after_a_crash(qtbot, strasbourg_file):
    from triplet_at.app.gui.main_window import MainWindow

    first = MainWindow()
    qtbot.addWidget(first)
    assert first.open_path(strasbourg_file)
    first.controller.set_mode("measure")
    first.controller.set_current_point("777")
    first.controller.place("8937", 100.0, 200.0)
    rec = first.autosaver.autosave()
    assert rec == recovery_path_for(strasbourg_file) and rec.is_file()
    assert pending_recovery(strasbourg_file) == rec
    # "crash": the process dies without closing the window: nothing discards the recovery file
    first.autosaver.stop()
    first.controller.modified_changed.disconnect(first.autosaver._on_modified)
    first.log_panel.detach()
    first.ask_save = lambda: "discard"
    first.hide()

    second = MainWindow()
    qtbot.addWidget(second)
    questions = []
    second.ask = lambda title, q: questions.append(q) or True
    second.ask_save = lambda: "discard"
    assert second.open_path(strasbourg_file)
    assert questions and "not closed properly" in questions[0]
    assert second.controller.project.photo("8937").find("777") is not None
    assert second.isWindowModified(), "recovered work is unsaved work"
    assert second.controller.path == strasbourg_file
    assert second.save()
    assert not rec.exists(), "saving removes the recovery file"
    assert load_project(strasbourg_file).photo("8937").find("777") is not None
    second.log_panel.detach()


def test_recovery_declined_opens_the_file_as_saved(window, qtbot, strasbourg_file):
    project = load_project(strasbourg_file)
    project.photo("8811").measurements.append(Measurement("555", 1.0, 2.0))
    save_project(project, recovery_path_for(strasbourg_file), keep_backup=False)
    window.ask = lambda title, q: False
    assert window.open_path(strasbourg_file)
    assert window.controller.project.photo("8811").find("555") is None
    assert pending_recovery(strasbourg_file) is None


def test_autosave_right_after_each_edit(window, qtbot, strasbourg_file):
    """The recovery copy is written at once after an edit (issue 10: no longer after 20 edits or 60 s)."""
    window.open_path(strasbourg_file)
    c = window.controller
    c.set_mode("measure")
    rec = recovery_path_for(strasbourg_file)
    assert not rec.exists()
    for k in range(3):
        c.set_current_point(f"88{k}")
        c.place("8811", 50.0 + k, 60.0)
        assert rec.exists() and load_project(rec).photo("8811").find(f"88{k}") is not None
    for _ in range(3):
        c.stack.undo()
    assert not rec.exists(), "back at the saved state: nothing to recover"


def test_a_slow_autosave_is_debounced(window, qtbot, strasbourg_file, monkeypatch):
    """Where writing the copy is slow (a big project), it is written once after the burst of edits."""
    import triplet_at.app.gui.main_window as mw
    window.open_path(strasbourg_file)
    window._autosave_seconds = 10 * mw.AUTOSAVE_AT_ONCE_S  # as if the last write had been slow
    c = window.controller
    c.set_mode("measure")
    rec = recovery_path_for(strasbourg_file)
    for k in range(3):
        c.set_current_point(f"88{k}")
        c.place("8811", 50.0 + k, 60.0)
    assert not rec.exists() and window._autosave_timer.isActive()
    qtbot.waitUntil(rec.exists, timeout=mw.AUTOSAVE_DEBOUNCE_MS + 2000)
    assert load_project(rec).photo("8811").find("882") is not None


def test_missing_images_are_reported_and_relocated_undoably(window, qtbot, tmp_path):
    project = strasbourg_project(with_images=True)
    path = tmp_path / "moved" / "sxb.tat"
    path.parent.mkdir()
    save_project(project, path, keep_backup=False)  # images/… does not exist next to it
    assert window.open_path(path)
    c = window.controller
    missing = c.missing_images()
    assert [pid for pid, _ in missing] == c.project.photo_ids()
    assert window.banner.isVisible() and "5 image(s) not found" in window.banner_label.text()
    assert "8811" in window.banner_label.text()
    # numeric work is possible
    c.set_mode("measure")
    assert c.place("8811", 1.0, 2.0)
    # relocate: a folder holding two of them (empty stand-in files are enough to be found)
    folder = tmp_path / "scans"
    folder.mkdir()
    for name in ("8936.jpg", "8937.jpg"):
        (folder / name).write_bytes(b"")
    assert window.relocate_images(folder) == 2
    assert {pid for pid, _ in c.missing_images()} == {"8811", "8938", "9111"}
    assert c.project.photo("8936").image == str(Path("..") / "scans" / "8936.jpg")
    c.stack.undo()
    assert len(c.missing_images()) == 5


def test_close_asks_before_dropping_unsaved_work(qtbot, strasbourg_file):
    from triplet_at.app.gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    w.open_path(strasbourg_file)
    w.controller.set_mode("measure")
    w.controller.place("8811", 5.0, 5.0)
    answers = ["cancel"]
    w.ask_save = lambda: answers.pop(0)
    assert not w.close(), "cancel keeps the window"
    assert w.isVisible()
    w.ask_save = lambda: "save"
    assert w.close()
    assert load_project(strasbourg_file).photo("8811").find(w.controller.current_point_id) is not None


def test_layout_is_remembered(qtbot, strasbourg_file):
    from triplet_at.app.gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    w.docks["logDock"].hide()
    w.act_triplet.setChecked(True)
    w.resize(711, 477)  # the offscreen screen is 800 x 600: restoreGeometry keeps a window inside it
    size = (w.width(), w.height())
    assert w.close()
    assert QSettings().value("window/state") is not None
    w2 = MainWindow()
    qtbot.addWidget(w2)
    w2.show()
    assert not w2.docks["logDock"].isVisibleTo(w2)
    assert w2.act_triplet.isChecked() and w2.measure.triplet
    assert (w2.width(), w2.height()) == size
    assert size[0] == 711
    w2.log_panel.detach()


def test_shortcuts(window):
    def keys(action):
        return {s.toString() for s in action.shortcuts()}

    assert "Ctrl+Z" in keys(window.act_undo)
    assert {"Ctrl+Shift+Z", "Ctrl+Y"} <= keys(window.act_redo)
    assert {"F5", "Ctrl+R"} <= keys(window.act_solve)
    assert keys(window.act_measure) == {"M"}
    assert keys(window.act_next) == {"PgDown"} and keys(window.act_prev) == {"PgUp"}
    assert keys(window.act_save_as) == {"Ctrl+Shift+S"}
    assert "Ctrl+S" in keys(window.act_save) and "Ctrl+O" in keys(window.act_open) and "Ctrl+N" in keys(window.act_new)


def test_reopened_project_shows_its_saved_solution(window, tmp_path):
    """A project saved after a solve shows its photos as oriented ("saved") and predicts from the
    stored solution when it is opened again, before any new solve."""
    from triplet_at.app.view.prediction import photo_orientations
    from triplet_at.core.project_file import save_project
    from triplet_at.core.commands import SetResults
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic import make_strip

    s = make_strip(6, seed=31)
    rep = solve_project(s.project, "triplets")
    SetResults("triplets", rep.summary()).do(s.project)
    path = tmp_path / "solved.tat"
    save_project(s.project, path)
    assert window.open_path(str(path), offer_recovery=False)
    c = window.controller
    assert c.report is None
    eo = photo_orientations(c.project, None)
    assert set(eo) == {p.id for p in c.project.photos}
    window.strip.rebuild()
    texts = [window.strip.tree.topLevelItem(0).child(i).text(3) for i in range(6)]
    assert texts == ["saved"] * 6
