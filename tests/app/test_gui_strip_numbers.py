"""One strip numbering everywhere (issue 10): operators count strips and photos from 1 -- the
Strip dock, the strip-order editor of the wizard and the Project menu, the measuring panes' titles
and the residuals' photo table -- while the project file keeps its 0-based indices."""
from __future__ import annotations

import re

from triplet_at.core.project_file import save_project
from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic import make_strip


def test_every_window_numbers_strips_from_one(window, qtbot, tmp_path):
    from PySide6.QtCore import Qt

    from triplet_at.app.gui.strip_order import StripOrderEditor

    s = make_strip(4, seed=1, n_strips=2)
    assert sorted({p.strip for p in s.project.photos}) == [0, 1], "the file's indices are 0-based"
    path = tmp_path / "two.tat"
    save_project(s.project, path)
    assert window.open_path(str(path), offer_recovery=False)
    c = window.controller
    tree = window.strip.tree
    dock = [tree.topLevelItem(k).text(0) for k in range(tree.topLevelItemCount())]
    editor = StripOrderEditor(c.project)
    qtbot.addWidget(editor)
    wizard = [editor.tree.topLevelItem(k).text(0).split("  (")[0] for k in range(editor.tree.topLevelItemCount())]
    assert dock == wizard == ["Strip 1", "Strip 2"]
    c.set_current_photo("2-3")  # strip index 1, position 2: strip 2, photo 3 of it (as its synthetic id says)
    qtbot.waitUntil(lambda: any("Photo 2-3 " in p.title.text() for p in window.measure.panes), timeout=3000)
    title = next(p.title.text() for p in window.measure.panes if "Photo 2-3 " in p.title.text())
    assert re.search(r"strip 2 #3\b", title), title
    c.report = solve_project(c.project, "triplets")
    c.report_changed.emit()
    photos = window.analysis.residuals.models["photos"]
    qtbot.waitUntil(lambda: photos.rowCount() == 8, timeout=5000)
    col = next(j for j in range(photos.columnCount()) if photos.headerData(j, Qt.Orientation.Horizontal) == "strip")
    shown = {photos.index(i, 0).data(): photos.index(i, col).data() for i in range(photos.rowCount())}
    assert shown["1-1"] == "1" and shown["2-3"] == "2", shown
