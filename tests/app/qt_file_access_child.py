"""Run by tests/app/test_qt_file_access.py under strace: the main window opens a project whose ids,
names and paths are <img src=SENTINEL> markup, solves, and shows every tab, table cell, tooltip,
label and the report; with ``--control`` one label is (wrongly) set as rich text, so that the test
sees that strace would catch an access. Prints "done" at the end."""
from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def evil_project(folder: Path):
    from triplet_at.core.commands import SetResults
    from triplet_at.core.samples import strasbourg_project

    def img(what):
        return f'<img src="{folder}/SENTINEL-{what}.png">'

    p = strasbourg_project(with_images=False)
    p.name = img("project")
    p.photos[0].id = img("photo")
    p.photos[1].image = img("path") + ".jpg"
    cam = next(iter(p.cameras.values()))
    cam.name = img("camera")
    target = p.photos[0].measurements[-1].point_id
    for ph in p.photos:
        for m in ph.measurements:
            if m.point_id == target:
                m.point_id = img("point")
    g = next(g for g in p.points.values() if g.role == "control")
    g.name = img("pointname")
    SetResults(img("method"), {"usable": True}).do(p)
    return p


def main(argv):
    folder, control = Path(argv[0]), "--control" in argv
    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtWidgets import QAbstractItemView, QApplication, QLabel, QTabWidget, QToolTip, QWidget

    from triplet_at.core.project_file import save_project

    app = QApplication([])
    from triplet_at.app.gui.main import solve_and_wait
    from triplet_at.app.gui.main_window import MainWindow
    from triplet_at.app.view.report_export import write_report

    project = evil_project(folder)
    path = folder / "evil.tat"
    save_project(project, path, keep_backup=False)
    w = MainWindow()
    w.ask_save = lambda: "discard"
    w.ask = lambda title, question: False
    w.resize(1400, 900)
    w.show()
    assert w.open_path(path)
    solve_and_wait(app, w, "triplets")
    c = w.controller
    for ph in c.project.photos:
        c.set_current_photo(ph.id)
        app.processEvents()
    c.set_current_point(f'<img src="{folder}/SENTINEL-point.png">')
    if control:
        bad = QLabel(w)
        bad.setTextFormat(Qt.TextFormat.RichText)
        bad.setText(f'<img src="{folder}/SENTINEL-control.png">')
        bad.show()
    for tabs in w.findChildren(QTabWidget):
        for i in range(tabs.count()):
            tabs.setCurrentIndex(i)
            app.processEvents()
    for view in w.findChildren(QAbstractItemView):  # every cell's text and tooltip, as drawn and shown
        model = view.model()
        if model is None:
            continue
        for r in range(min(model.rowCount(), 200)):
            for col in range(model.columnCount()):
                index = model.index(r, col)
                for role in (Qt.ItemDataRole.DisplayRole, Qt.ItemDataRole.ToolTipRole):
                    text = model.data(index, role)
                    if role == Qt.ItemDataRole.ToolTipRole and isinstance(text, str) and text:
                        QToolTip.showText(QPoint(20, 20), text, view)
                        app.processEvents()
        view.viewport().repaint()
    for widget in w.findChildren(QWidget):
        if widget.toolTip():
            QToolTip.showText(QPoint(20, 20), widget.toolTip(), widget)
            app.processEvents()
    for label in w.findChildren(QLabel):
        label.repaint()
    w.grab()
    app.processEvents()
    write_report(c.project, c.report, folder / "report.html", with_3d=False)
    c.stack.setClean()
    w.close()
    app.processEvents()
    print("done", flush=True)
    os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1:])
