"""Per-user folders (``app.view.paths``) with their environment overrides, and the rotating log
file the entry points install (``app.view.log_file``)."""
import logging
import os
import subprocess
import sys
from pathlib import Path

import platformdirs
import pytest

from triplet_at.app.view import log_file, paths
from triplet_at.app.view.log_file import LogFileHandler, install_log_file
from triplet_at.core.samples import STRASBOURG_PROJECT


@pytest.fixture
def root_logger():
    """The root logger and sys.excepthook as they were, after the test."""
    root = logging.getLogger()
    level, handlers = root.level, {h: h.level for h in root.handlers}
    hook = sys.excepthook
    yield root
    for h in [h for h in root.handlers if isinstance(h, LogFileHandler)]:
        root.removeHandler(h)
        h.close()
    for h, lv in handlers.items():
        h.setLevel(lv)
    root.setLevel(level)
    sys.excepthook = hook


def _text(path: Path) -> str:
    for h in logging.getLogger().handlers:
        h.flush()
    return path.read_text(encoding="utf-8")


@pytest.mark.parametrize("function, variable", [
    (paths.cache_dir, "TRIPLET_AT_CACHE_DIR"),
    (paths.log_dir, "TRIPLET_AT_LOG_DIR"),
    (paths.recovery_dir, "TRIPLET_AT_RECOVERY_DIR"),
])
def test_each_folder_is_overridden_by_its_variable(monkeypatch, tmp_path, function, variable):
    monkeypatch.setenv(variable, str(tmp_path / "elsewhere"))
    assert function() == tmp_path / "elsewhere"
    monkeypatch.setenv(variable, "")  # empty: as if unset
    assert function() != tmp_path / "elsewhere"


def test_defaults_follow_the_platform(monkeypatch):
    for v in ("TRIPLET_AT_CACHE_DIR", "TRIPLET_AT_LOG_DIR", "TRIPLET_AT_RECOVERY_DIR"):
        monkeypatch.delenv(v, raising=False)
    assert paths.cache_dir() == Path(platformdirs.user_cache_dir("triplet-at", appauthor=False))
    assert paths.log_dir() == Path(platformdirs.user_log_dir("triplet-at", appauthor=False))
    assert paths.recovery_dir() == Path(platformdirs.user_data_dir("triplet-at", appauthor=False)) / "recovery"


def test_untitled_recovery_goes_to_the_recovery_folder(monkeypatch, tmp_path):
    from triplet_at.app.gui.autosave import recovery_path_for

    monkeypatch.setenv("TRIPLET_AT_RECOVERY_DIR", str(tmp_path / "rec"))
    assert recovery_path_for(None) == tmp_path / "rec" / "untitled.recovery.tat"
    assert recovery_path_for(tmp_path / "a.tat") == tmp_path / "a.tat.recovery"  # a saved project: next to it


def test_log_file_is_written_at_info(root_logger, monkeypatch, tmp_path):
    monkeypatch.setenv("TRIPLET_AT_LOG_DIR", str(tmp_path / "log"))
    path = install_log_file()
    assert path == tmp_path / "log" / "triplet-at.log"
    logging.getLogger("triplet_at.core.solve").info("solved %d photos", 5)
    text = _text(path)
    assert "triplet-at " in text.splitlines()[0]  # the version and the command line first
    assert "INFO" in text and "triplet_at.core.solve: solved 5 photos" in text


def test_install_twice_keeps_one_handler(root_logger, tmp_path):
    install_log_file(folder=tmp_path / "a")
    path = install_log_file(folder=tmp_path / "b")
    ours = [h for h in root_logger.handlers if isinstance(h, LogFileHandler)]
    assert len(ours) == 1 and Path(ours[0].baseFilename) == path


def test_log_file_rotates(root_logger, monkeypatch, tmp_path):
    monkeypatch.setattr(log_file, "MAX_BYTES", 2000)
    path = install_log_file(folder=tmp_path)
    for i in range(300):
        logging.getLogger("triplet_at").warning("line %04d of a long session", i)
    names = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("triplet-at"))
    assert names == ["triplet-at.log", "triplet-at.log.1", "triplet-at.log.2", "triplet-at.log.3"]
    assert path.stat().st_size <= 2000
    assert "line 0299" in _text(path)


def test_unwritable_folder_costs_only_the_log_file(root_logger, tmp_path):
    blocker = tmp_path / "a file"
    blocker.write_text("")
    assert install_log_file(folder=blocker / "log") is None
    assert not [h for h in root_logger.handlers if isinstance(h, LogFileHandler)]


def test_uncaught_exceptions_are_logged(root_logger, tmp_path):
    seen = []
    sys.excepthook = lambda *exc_info: seen.append(exc_info[1])  # stands for the default hook (stderr)
    path = install_log_file(folder=tmp_path)
    install_log_file(folder=tmp_path)  # chained once only
    try:
        raise RuntimeError("boom in a slot")
    except RuntimeError:
        sys.excepthook(*sys.exc_info())
    text = _text(path)
    assert "CRITICAL" in text and "RuntimeError: boom in a slot" in text
    assert text.count("boom in a slot") == 2  # one traceback: its raise line and its last line
    assert [str(e) for e in seen] == ["boom in a slot"]  # the previous hook still gets it


def test_console_stays_as_quiet_as_before(root_logger):
    console = logging.StreamHandler()
    root_logger.addHandler(console)
    root_logger.setLevel(logging.WARNING)
    try:
        install_log_file(folder=os.environ["TRIPLET_AT_LOG_DIR"])
        assert root_logger.level == logging.INFO and console.level == logging.WARNING
    finally:
        root_logger.removeHandler(console)


def test_command_line_writes_the_log_file(tmp_path):
    env = dict(os.environ, TRIPLET_AT_LOG_DIR=str(tmp_path / "log"))
    r = subprocess.run([sys.executable, "-m", "triplet_at", "info", str(STRASBOURG_PROJECT)],
                       capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""  # the INFO records go to the file, not the console
    text = (tmp_path / "log" / "triplet-at.log").read_text(encoding="utf-8")
    assert "triplet-at " in text and " info " in text


def test_gui_entry_point_installs_the_log_file(root_logger, monkeypatch, tmp_path):
    from triplet_at.app.gui import main as gui_main

    monkeypatch.setenv("TRIPLET_AT_LOG_DIR", str(tmp_path))
    opened = []
    monkeypatch.setattr(gui_main, "run_gui", lambda project: opened.append(project) or 0)
    assert gui_main.main(["some.tat"]) == 0 and opened == ["some.tat"]
    assert (tmp_path / "triplet-at.log").is_file()
    assert any(isinstance(h, LogFileHandler) for h in root_logger.handlers)
