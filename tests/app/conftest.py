"""Fixtures of the GUI tests: the offscreen platform, QSettings and the recovery folder isolated
per test, the image-pyramid cache in a temporary folder, and a rendered synthetic photo."""
from __future__ import annotations

import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import pytest  # noqa: E402

GUI_FIXTURES = {"qtbot", "qapp", "window"}


@pytest.fixture(scope="session", autouse=True)
def _pyramid_cache(tmp_path_factory):
    """Image pyramids of the test photos are cached in a session folder, not the user's cache."""
    if "TRIPLET_AT_CACHE_DIR" not in os.environ:
        os.environ["TRIPLET_AT_CACHE_DIR"] = str(tmp_path_factory.mktemp("pyramids"))
    yield


@pytest.fixture(autouse=True)
def _isolated_recovery(monkeypatch, tmp_path):
    """Recovery copies of untitled projects go to a folder of this test only."""
    monkeypatch.setenv("TRIPLET_AT_RECOVERY_DIR", str(tmp_path / "recovery"))


@pytest.fixture(autouse=True)
def _isolated_qsettings(request, tmp_path):
    """QSettings of GUI tests go to an INI file of this test only (recent files, layout, ...)."""
    if not GUI_FIXTURES & set(request.fixturenames):
        yield
        return
    from PySide6.QtCore import QCoreApplication, QSettings, QStandardPaths

    folder = tmp_path / "settings"
    folder.mkdir()
    QStandardPaths.setTestModeEnabled(True)  # per-user recovery folder etc. under a test location
    QSettings.setDefaultFormat(QSettings.Format.IniFormat)
    QSettings.setPath(QSettings.Format.IniFormat, QSettings.Scope.UserScope, str(folder))
    QCoreApplication.setOrganizationName("triplet-at-tests")
    QCoreApplication.setApplicationName(f"triplet-at-{request.node.name[:40]}")
    yield folder


@pytest.fixture
def window(qtbot):
    """A real main window, shown, closed (without questions) at the end of the test."""
    from triplet_at.app.gui.main_window import MainWindow

    w = MainWindow()
    w.ask_save = lambda: "discard"
    w.ask = lambda title, question: False
    qtbot.addWidget(w)
    w.resize(1400, 900)
    w.show()
    qtbot.waitExposed(w)
    yield w
    from triplet_at.app.gui import gc_guard

    gc_guard.collect_now()  # Qt garbage collected here, in the GUI thread, not in a later test's worker
    w.results.shutdown()
    w.autosaver.stop()
    w.log_panel.detach()


@pytest.fixture(scope="session")
def synthetic_photo(tmp_path_factory):
    """A three-photo synthetic strip measured in px (0.25 mm pixels), its first photo rendered to PNG.

    Returns (strip, folder, project path, photo id). The project file refers to the PNG.
    """
    from PIL import Image

    from triplet_at.core.project_file import save_project
    from triplet_at.core.synthetic import make_strip, render_photo

    folder = tmp_path_factory.mktemp("synthetic")
    strip = make_strip(n_photos=3, pixel_size_mm=0.25, seed=3)
    photo = strip.project.photos[0]
    Image.fromarray(render_photo(strip, photo.id)).save(folder / "photo1.png")
    photo.image = "photo1.png"
    path = folder / "synthetic.tat"
    save_project(strip.project, path, keep_backup=False)
    return strip, folder, path, photo.id


@pytest.fixture(scope="session", autouse=True)
def _garbage_collected_in_the_gui_thread(qapp):
    """As the application does (app/gui/gc_guard.py): no automatic collection, which a worker thread could
    start and free Qt objects in; the GUI thread collects, on its timer and after every test."""
    from triplet_at.app.gui import gc_guard

    gc_guard.install()
    yield


@pytest.fixture(autouse=True)
def _collect_after_each_test():
    yield
    from triplet_at.app.gui import gc_guard

    gc_guard.collect_now()
