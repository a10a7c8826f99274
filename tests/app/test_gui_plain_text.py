"""Ids and paths from a project file are drawn as plain text in the GUI, never as markup, and a
5000-character image path is a missing image, not a traceback (issue 16)."""
from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QLabel, QTreeWidget

from triplet_at.core.commands import SetResults
from triplet_at.core.project_file import save_project
from triplet_at.core.samples import strasbourg_project

EVIL_PHOTO = '<img src="/etc/passwd">'
EVIL_POINT = '"><img onerror=alert(1) src=x>'


def evil_project(tmp_path):
    p = strasbourg_project(with_images=False)
    old = p.photos[0].id
    p.photos[0].id = EVIL_PHOTO
    p.photos[1].image = "d/" * 2500 + "x.jpg"  # 5000 characters
    for ph in p.photos:
        for m in ph.measurements:
            if m.point_id == ph.measurements[-1].point_id:
                m.point_id = EVIL_POINT
    SetResults("<b>bold</b>", {"usable": True}).do(p)
    path = tmp_path / "evil.tat"
    save_project(p, path, keep_backup=False)
    return path, old


def _markup_labels(window):
    """Labels whose text holds the markup of an id and that Qt would render as rich text."""
    bad = []
    for label in window.findChildren(QLabel):
        text = label.text()
        if ("<img" in text or "<b>" in text) and label.textFormat() != Qt.TextFormat.PlainText:
            bad.append(text[:80])
    return bad


def test_ids_and_paths_are_plain_text(window, qtbot, tmp_path):
    path, _ = evil_project(tmp_path)
    assert window.open_path(path)
    c = window.controller
    c.set_current_photo(EVIL_PHOTO)
    c.set_current_point(EVIL_POINT)
    qtbot.wait(50)
    window.measure.refresh()
    shown = [label.text() for label in window.findChildren(QLabel)]
    assert any(EVIL_PHOTO in t for t in shown), "the id is shown (as text)"
    assert not _markup_labels(window)
    # the missing 5000-character image is named, elided, in the banner
    banner = window.banner_label.text()
    assert "image(s) not found" in banner and "…" in banner and len(banner) < 1000
    # tooltips of the strip tree are escaped
    for tree in window.findChildren(QTreeWidget):
        it = tree.topLevelItem(0)
        while it is not None and it.childCount():
            it = it.child(0)
        if it is not None and it.toolTip(0):
            assert "<img" not in it.toolTip(0).replace("&lt;img", "")


def test_error_message_box_is_plain_text(window, qtbot, tmp_path):
    window.show_message("error", f"cannot read {EVIL_PHOTO}")
    box = window._message_box
    assert box.textFormat() == Qt.TextFormat.PlainText and EVIL_PHOTO in box.text()
    box.close()


def test_gui_save_failure_is_a_message(window, qtbot, tmp_path):
    path, _ = evil_project(tmp_path)
    assert window.open_path(path)
    path.chmod(0o444)
    try:
        assert not window.controller.save()
        level, text = window.last_message
        assert level == "error" and "read-only" in text
    finally:
        path.chmod(0o644)
        if getattr(window, "_message_box", None) is not None:
            window._message_box.close()


def test_gui_notices_a_file_changed_on_disk(window, qtbot, tmp_path):
    from triplet_at.core.project_file import load_project

    path, _ = evil_project(tmp_path)
    assert window.open_path(path)
    other = load_project(path)
    other.name = "saved by another program"
    save_project(other, path)
    asked = []
    window.controller.confirm = lambda q: asked.append(q) or False
    assert not window.controller.save()
    assert asked and "changed on disk" in asked[0]
    assert load_project(path).name == "saved by another program"
    window.controller.confirm = lambda q: True
    assert window.controller.save()
    assert load_project(path).name != "saved by another program"


def test_images_outside_the_folder_are_shown(window, qtbot, tmp_path):
    from triplet_at.core.project_file import images_outside_folder

    p = strasbourg_project(with_images=False)
    p.photos[0].image = "../../elsewhere/a.jpg"
    p.photos[1].image = "/etc/hostname"
    path = tmp_path / "out.tat"
    save_project(p, path, keep_backup=False)
    assert [pid for pid, _ in images_outside_folder(p, path)] == [p.photos[0].id, p.photos[1].id]
    messages = []
    window.controller.message.connect(lambda level, text: messages.append((level, text)))
    assert window.open_path(path)
    assert any(level == "warning" and "2 image path(s) point outside" in text for level, text in messages)
