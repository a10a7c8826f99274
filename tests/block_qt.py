"""A pytest plugin for the run of tests/core: any import of Qt, pyqtgraph, pyvista or VTK fails, so
that the core's tests are known to need none of them (``scripts/test`` loads it with ``-p``)."""
import importlib.abc
import sys

BLOCKED = ("PySide6", "shiboken6", "PyQt5", "PyQt6", "pyqtgraph", "pyvista", "pyvistaqt", "vtk", "vtkmodules", "qtpy")


class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked: tests/core must run without Qt and GL libraries")
        return None


sys.meta_path.insert(0, _Block())
