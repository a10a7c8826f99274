"""`triplet-at gui PROJECT --screenshot FILE.png`: the window rendered headless, photos shown."""
from __future__ import annotations

import numpy as np
from PIL import Image

from triplet_at.core.samples import SYNTHETIC_PROJECT


def test_screenshot_shows_the_photo(qapp, tmp_path, capsys):
    from triplet_at.app.gui.main import run_gui

    out = tmp_path / "main.png"
    assert run_gui(str(SYNTHETIC_PROJECT), screenshot=str(out)) == 0
    img = np.asarray(Image.open(out).convert("L"), float)
    assert img.shape == (1000, 1600)
    # the measurement view (the middle of the window) shows the textured photo, not a blank canvas
    centre = img[300:600, 500:1000]
    assert centre.std() > 20, centre.std()
    assert "wrote" in capsys.readouterr().out


def test_screenshot_of_a_broken_project_still_renders(qapp, tmp_path):
    from triplet_at.app.gui.main import run_gui

    bad = tmp_path / "bad.tat"
    bad.write_text('{"format": "triplet-at project", "schema_version": 1, "photos": 3}')
    out = tmp_path / "bad.png"
    assert run_gui(str(bad), screenshot=str(out)) == 0
    assert Image.open(out).size == (1600, 1000)


def test_screenshot_after_a_solve_shows_the_vectors_and_flagged_rows(qapp, tmp_path, capsys):
    """The README picture: `gui SAMPLE --photo 1-06 --triplet --solve triplets --screenshot FILE`."""
    from triplet_at.app.cli import build_parser
    from triplet_at.app.gui.main import run_gui
    from triplet_at.app.gui.plots import BLUNDER_COLOUR
    from triplet_at.app.gui.residuals_panel import ROW_COLOURS

    args = build_parser().parse_args(["gui", str(SYNTHETIC_PROJECT), "--photo", "1-06", "--triplet", "--solve",
                                      "triplets", "--screenshot", str(tmp_path / "x.png")])
    assert (args.photo, args.triplet, args.solve) == ("1-06", True, "triplets")
    before = SYNTHETIC_PROJECT.read_bytes()
    out = tmp_path / "solved.png"
    assert run_gui(str(SYNTHETIC_PROJECT), screenshot=str(out), solve="triplets", photo="1-06", triplet=True) == 0
    assert SYNTHETIC_PROJECT.read_bytes() == before, "a screenshot leaves the project alone"
    img = np.asarray(Image.open(out).convert("RGB"), int)
    assert img.shape == (1000, 1600, 3)

    def share(region, rgb, tol=12):
        return float((np.abs(region - np.array(rgb)).max(axis=2) <= tol).mean())

    photos, tables = img[60:540, 300:1180], img[560:960, 0:1000]
    # the rejected blunder 1-06U: a long vector in the blunder colour on the middle photo
    assert share(photos, BLUNDER_COLOUR, tol=40) > 2e-4
    # the two rejected rows, highlighted, at the top of the residual table
    assert share(tables, ROW_COLOURS["blunder"].getRgb()[:3], tol=4) > 0.01
    assert "wrote" in capsys.readouterr().out


def test_screenshot_has_one_tab_bar_per_dock_group(qapp, tmp_path, monkeypatch):
    """The picture is what the operator sees: QMainWindow's replaced tab bars (a deferred delete, which a bare
    processEvents loop never carries out) are not drawn over the Strip dock."""
    from PySide6.QtWidgets import QTabBar

    from triplet_at.app.gui.main import run_gui
    from triplet_at.app.gui.main_window import MainWindow

    seen = []
    grab = MainWindow.grab

    def grab_and_look(self, *args):
        seen.append(sorted(tuple(b.tabText(i) for i in range(b.count()))
                           for b in self.findChildren(QTabBar) if b.isVisible() and b.parent() is self))
        return grab(self, *args)

    monkeypatch.setattr(MainWindow, "grab", grab_and_look)
    assert run_gui(str(SYNTHETIC_PROJECT), screenshot=str(tmp_path / "w.png")) == 0
    (groups,) = seen
    assert len(groups) == len(set(groups)), groups
    assert ("Undo history", "To measure") in groups
    assert not any(set(g) < set(h) for g in groups for h in groups), groups  # no stale part of a group
