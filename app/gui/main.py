"""Start the workstation: ``run_gui(project, screenshot=None, solve=None, photo=None, triplet=None)``.

With ``screenshot`` the window is rendered off-screen (the ``offscreen`` Qt platform
unless another one is set), events are processed until the photos are displayed (and,
with ``solve``, until that solve is shown), the grab is written to the PNG and the
function returns 0 -- used for the README picture and for checks:

    triplet-at gui resources/synthetic/synthetic-strip.tat --photo 1-06 --triplet --solve triplets \
        --screenshot resources/screenshot.png
"""
from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path
from typing import Optional

log = logging.getLogger(__name__)

ORGANISATION = "triplet-at"
APPLICATION = "triplet-at"


def application():
    """The QApplication (created once, with the names QSettings uses)."""
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance()
    if app is None:
        app = QApplication(sys.argv[:1])
    app.setOrganizationName(ORGANISATION)
    app.setApplicationName(APPLICATION)
    app.setDesktopFileName(APPLICATION)  # resources/triplet-at.desktop: the window's entry on Wayland
    if app.windowIcon().isNull():
        app.setWindowIcon(application_icon())
    return app


def application_icon():
    """The application icon (``resources/icons/triplet-at.svg``, with its 256 px rendering)."""
    from importlib.resources import files

    from PySide6.QtGui import QIcon

    icons = files("triplet_at.resources") / "icons"
    icon = QIcon(str(icons / "triplet-at.png"))
    icon.addFile(str(icons / "triplet-at.svg"))
    return icon


def run_gui(project_path: Optional[str], screenshot: Optional[str] = None, solve: Optional[str] = None,
            photo: Optional[str] = None, triplet: Optional[bool] = None) -> int:
    """The window on ``project_path``; ``photo`` made current, ``triplet`` view on/off, and a
    ``solve`` with that method (the Solve dock's worker) once the photos are shown. With
    ``screenshot`` the window is grabbed to that PNG after all of it and closed (nothing saved)."""
    if screenshot:
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    app = application()
    from triplet_at.app.gui.main_window import MainWindow

    window = MainWindow(restore_layout=not screenshot)
    if project_path:
        if not Path(project_path).exists():
            log.error("no such project: %s", project_path)
            window.show_message("error", f"No such project file: {project_path}")
        else:
            window.open_path(project_path, offer_recovery=not screenshot)
    if photo:
        if photo in window.controller.project.photo_ids():
            window.controller.set_current_photo(photo)
        else:
            log.error("no photo %s in the project", photo)
            print(f"triplet-at: warning: no photo {photo} in the project", file=sys.stderr)
    if triplet is not None:
        window.act_triplet.setChecked(bool(triplet))
        window.measure.set_triplet(bool(triplet))
    if screenshot:
        return _screenshot(app, window, Path(screenshot), solve)
    window.show()
    if solve:
        from PySide6.QtCore import QTimer

        QTimer.singleShot(0, lambda: window.results.solve(solve))
    code = app.exec()
    _leave_quickly(code)
    return code  # (not reached)


def _leave_quickly(code: int) -> None:
    """End the process once the window has closed: its work is saved (closeEvent), so what remains is
    the interpreter tearing down Qt, VTK and numpy objects one by one, which took 1-3 s. Settings,
    logs and output are flushed first; nothing else is pending (the project file and the recovery
    copy are written with fsync when they are written)."""
    from PySide6.QtCore import QSettings

    QSettings().sync()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def wait_until_displayed(app, window, timeout_s: float = 20.0) -> bool:
    """Process events until every visible photo view has drawn its image (or the timeout)."""
    deadline = time.monotonic() + timeout_s
    views = window.measure.views()
    while time.monotonic() < deadline:
        app.processEvents()
        pending = [v for v in views if _is_loading(v)]
        if not pending:
            break
        time.sleep(0.02)
    # a few more rounds for the deferred refreshes and the last paint
    for _ in range(5):
        app.processEvents()
        time.sleep(0.01)
    return not any(_is_loading(v) for v in views)


def _is_loading(view) -> bool:
    """Whether a photo view still waits for the first level of its image pyramid."""
    pyramid = getattr(view, "pyramid", None)
    if pyramid is None or getattr(pyramid, "error", None):
        return False
    return pyramid.finest_available is None


def solve_and_wait(app, window, method: str, timeout_s: float = 120.0) -> bool:
    """Solve with ``method`` through the Solve dock (its worker thread) and process events until
    the report is shown; False (with the reason on stderr) if it failed or timed out."""
    if not window.results.solve(method):
        print(f"triplet-at: warning: cannot solve with {method}: {window.results.last_error}", file=sys.stderr)
        return False
    deadline = time.monotonic() + timeout_s
    while window.results.is_running() and time.monotonic() < deadline:
        app.processEvents()
        time.sleep(0.01)
    for _ in range(10):  # the deferred refreshes of the tables, plots and photos
        app.processEvents()
        time.sleep(0.01)
    report = window.controller.report
    if report is None or report.method != method:
        print(f"triplet-at: warning: the {method} solve failed: {window.results.last_error or 'timed out'}",
              file=sys.stderr)
        return False
    return True


def _settle(ms: int = 50) -> None:
    """Run a real event loop for ``ms``: unlike processEvents it also carries out deferred deletes, so the tab
    bars QMainWindow replaced while the docks were arranged are gone (else they stay drawn over the docks)."""
    from PySide6.QtCore import QEventLoop, QTimer

    loop = QEventLoop()
    QTimer.singleShot(ms, loop.quit)
    loop.exec()


def _screenshot(app, window, path: Path, solve: Optional[str] = None) -> int:
    window.resize(1600, 1000)
    window.show()
    _settle()
    window.measure.fit_all()
    done = wait_until_displayed(app, window)
    if solve:
        solve_and_wait(app, window, solve)
    window.measure.fit_all()
    wait_until_displayed(app, window, timeout_s=5)
    if not done:
        log.warning("the images were still loading when the screenshot was taken")
    image = window.grab()
    path.parent.mkdir(parents=True, exist_ok=True)
    ok = image.save(str(path))
    window.controller.stack.setClean()
    window.save_layout = lambda: None  # a screenshot leaves the operator's layout alone
    window.close()
    if not ok:
        print(f"triplet-at: error: cannot write {path}", file=sys.stderr)
        return 1
    print(f"wrote {path} ({image.width()} x {image.height()})")
    return 0


def main(argv=None) -> int:
    """The ``triplet-at-gui`` entry point (desktop file, start menus): the window on an optional
    project file, the bundled sample otherwise; errors go to the log and a message box."""
    from triplet_at.app.view.allocator import tune_allocator
    from triplet_at.app.view.log_file import install_log_file

    tune_allocator()
    from triplet_at.core.samples import default_sample

    install_log_file()
    args = list(sys.argv[1:] if argv is None else argv)
    project = args[0] if args else str(default_sample())
    return run_gui(project)
