"""The process's memory settings at start-up (app.view.allocator): numpy's huge-page advice off and glibc
keeping freed blocks for reuse, so the solvers' arrays do not fault their pages in again every step."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

CHILD = """
import json, sys
from triplet_at.app.view.allocator import tune_allocator
done = tune_allocator()
import numpy
from numpy._core import multiarray
print(json.dumps({"done": done, "hugepage": bool(multiarray._get_madvise_hugepage())}))
"""


def _child(env_extra: dict, code: str = CHILD) -> dict:
    env = {k: v for k, v in os.environ.items() if not (k.startswith("MALLOC_") or k == "NUMPY_MADVISE_HUGEPAGE")}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_huge_page_advice_off_before_numpy_loads():
    got = _child({})
    assert got["hugepage"] is False
    assert got["done"]["numpy_hugepage"] is False


def test_huge_page_advice_off_after_numpy_loaded():
    got = _child({}, "import numpy\n" + CHILD)
    assert got["hugepage"] is False and got["done"]["numpy_hugepage"] is False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's")
def test_glibc_thresholds_set_on_linux():
    from triplet_at.app.view.allocator import MMAP_THRESHOLD_BYTES, TRIM_THRESHOLD_BYTES

    got = _child({})
    assert got["done"]["mmap_threshold"] == MMAP_THRESHOLD_BYTES
    assert got["done"]["trim_threshold"] == TRIM_THRESHOLD_BYTES


def test_the_users_own_settings_win():
    got = _child({"NUMPY_MADVISE_HUGEPAGE": "1", "MALLOC_ARENA_MAX": "2"})
    assert got["hugepage"] is True
    assert got["done"] == {}


def test_the_command_line_applies_them():
    """``triplet-at`` itself (main()) sets them before numpy loads: a solve runs with the advice off."""
    code = ("import sys, json\nfrom triplet_at.app.cli import main\nrc = main(['--version'])\n"
            "from numpy._core import multiarray\nprint(json.dumps({'done': {}, 'hugepage': "
            "bool(multiarray._get_madvise_hugepage())}))")
    code = code.replace("rc = main(['--version'])", "try:\n    main(['--version'])\nexcept SystemExit:\n    pass")
    assert _child({}, code)["hugepage"] is False
