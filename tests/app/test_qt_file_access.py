"""Qt never opens a file named in an id, a name or a path (issue 16): the GUI runs in a subprocess
under ``strace -f -e trace=%file`` on a project whose ids, names and image path are
``<img src="…/SENTINEL-….png">`` markup (the sentinel files exist, so that Qt would read them if it
rendered the markup), shows the photos, every tab, table cell, tooltip and label, solves and writes
the report; no file access names a sentinel. A control run with one rich-text label shows that
strace sees such an access."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

CHILD = Path(__file__).with_name("qt_file_access_child.py")
ROOT = Path(__file__).resolve().parents[2]
SENTINELS = ("project", "photo", "path", "camera", "point", "pointname", "method", "control")

pytestmark = pytest.mark.skipif(shutil.which("strace") is None,
                                reason="strace is not installed (scripts/setup.sh installs it on Debian): "
                                       "Qt's file access cannot be traced")


def traced_sentinels(folder: Path, *extra: str) -> set[str]:
    """The sentinels whose file the GUI child accessed (any file system call naming it)."""
    from PIL import Image

    for name in SENTINELS:
        Image.new("RGB", (4, 4), (255, 0, 0)).save(folder / f"SENTINEL-{name}.png")
    log = folder / "strace.log"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", PYTHONPATH=str(ROOT))
    out = subprocess.run(["strace", "-f", "-qq", "-e", "trace=%file", "-o", str(log), sys.executable, str(CHILD),
                          str(folder), *extra], capture_output=True, text=True, timeout=600, env=env, cwd=str(folder))
    if "done" not in out.stdout:
        if "ptrace" in out.stderr or "Operation not permitted" in out.stderr:
            pytest.skip(f"strace cannot trace here: {out.stderr.strip()[:200]}")
        raise AssertionError(f"the GUI child failed: {out.stderr[-2000:]}")
    text = log.read_text(errors="replace")
    assert "openat(" in text  # the trace holds the child's file accesses
    pattern = re.compile(r'"' + re.escape(str(folder)) + r'/SENTINEL-(\w+)\.png"')
    return set(pattern.findall(text))


def test_qt_opens_no_file_named_in_ids_names_or_paths(tmp_path):
    assert traced_sentinels(tmp_path) == set()


def test_strace_sees_a_rich_text_label_open_its_image(tmp_path):
    assert traced_sentinels(tmp_path, "--control") == {"control"}
