"""The command line's conventions (issue 13): --version, python -m triplet_at, the method
choices from the registry, user errors as one line."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from triplet_at import __version__
from triplet_at.app.cli import build_parser, main
from triplet_at.core.methods import METHODS


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"triplet-at {__version__}"


def test_python_dash_m():
    r = subprocess.run([sys.executable, "-m", "triplet_at", "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == f"triplet-at {__version__}"


def test_method_choices_come_from_the_registry():
    ap = build_parser()
    sub = next(a for a in ap._actions if a.dest == "command")
    for name in ("solve", "report"):
        method = next(a for a in sub.choices[name]._actions if a.dest == "method")
        assert tuple(method.choices) == METHODS


def test_a_user_error_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.tat"
    bad.write_text("{not json")
    assert main(["info", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("triplet-at: error: ") and err.count("\n") == 1


def test_solve_imports_only_what_it_uses(tmp_path):
    """The start-up of ``solve``: not the automatic measurement (scipy.signal, ndimage, stats), not the
    exchange formats, not Qt -- they cost more than the solve of a large strip."""
    import shutil

    from triplet_at.core.samples import SYNTHETIC_PROJECT

    p = tmp_path / "p.tat"
    shutil.copy(SYNTHETIC_PROJECT, p)
    code = ("import sys\nfrom triplet_at.app.cli import main\n"
            f"code = main(['solve', {str(p)!r}, '--method', 'bundle', '--save'])\n"
            "heavy = ('scipy.signal', 'scipy.ndimage', 'scipy.stats', 'scipy.optimize', 'triplet_at.core.auto', "
            "'triplet_at.core.formats.registry', 'PySide6', 'pyvista', 'pyproj')\n"
            "from threadpoolctl import threadpool_info\n"
            "print(code, sorted(m for m in sys.modules if m.startswith(heavy)), "
            "sorted({i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'}))\n")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    # ... and the bundle's one BLAS thread chosen before numpy started a pool of them
    assert r.stdout.strip().splitlines()[-1] == "0 [] [1]"
    ap = build_parser()  # the full parser still has every command
    sub = next(a for a in ap._actions if a.dest == "command")
    assert {"solve", "info", "import", "export", "report", "fiducials", "autotie"} <= set(sub.choices)


def test_info_counts_strips_and_photos_from_1_as_the_gui_does(capsys):
    """The file keeps 0-based strip indices and positions; ``info`` shows them as the GUI does, from 1."""
    from triplet_at.core.project_file import load_project
    from triplet_at.core.samples import SYNTHETIC_PROJECT

    first = min(load_project(SYNTHETIC_PROJECT).photos, key=lambda p: (p.strip, p.position))
    assert (first.strip, first.position) == (0, 0)
    assert main(["info", str(SYNTHETIC_PROJECT)]) == 0
    lines = [ln.split() for ln in capsys.readouterr().out.splitlines() if ln.startswith("  strip ")]
    assert lines[0][:4] == ["strip", "1", "#1", first.id] and not any(ln[1] == "0" for ln in lines)
