"""core/ must import and work with Qt unavailable (the napari-style contract)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

BLOCK = r"""
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in ('PySide6', 'PyQt5', 'PyQt6', 'pyqtgraph', 'pyvistaqt', 'qtpy', 'shiboken6'):
            raise ImportError('Qt is blocked in this test: ' + name)
sys.meta_path.insert(0, Block())
import pkgutil
import triplet_at.core as core
for m in pkgutil.walk_packages(core.__path__, 'triplet_at.core.'):
    importlib.import_module(m.name)
from triplet_at.core.samples import strasbourg_project
from triplet_at.core.observations import collect
obs = collect(strasbourg_project())
assert obs.n == 47, obs.n
loaded = [m for m in sys.modules if m.split('.')[0] in ('PySide6', 'pyqtgraph', 'pyvistaqt')]
assert not loaded, loaded
print('ok')
"""


def test_core_imports_with_qt_blocked():
    out = subprocess.run([sys.executable, "-c", BLOCK], cwd=ROOT / "tests", capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_no_qt_import_statement_in_core():
    offenders = []
    for path in (ROOT / "core").rglob("*.py"):
        for line in path.read_text(encoding="utf-8").splitlines():
            s = line.strip()
            if s.startswith(("import ", "from ")) and any(q in s.split()[1] for q in ("PySide", "PyQt", "pyqtgraph", "pyvistaqt", "qtpy")):
                offenders.append(f"{path}: {s}")
    assert not offenders
