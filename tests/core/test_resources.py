"""Memory before a solve (issue 16): the estimate per method, the memory available (meminfo and
cgroups), the refusal with a message, and the estimate against the measured peak."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from triplet_at.core import resources
from triplet_at.core.resources import MemoryLimitError, available_memory_bytes, check_memory, parse_size
from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic_block import make_block


def test_tiny_limit_refuses_naming_method_estimate_and_limit():
    block, _ = make_block(2, 8, seed=3)
    with pytest.raises(MemoryLimitError) as e:
        solve_project(block.project, "bundle", max_memory_bytes=1e6)
    msg = str(e.value)
    assert msg.startswith("bundle needs about ") and "16 photos" in msg and "--max-memory 977 kB" in msg
    assert "not started" in msg and "\n" not in msg


def test_refusal_names_the_methods_that_fit():
    block, _ = make_block(4, 20, seed=3)
    p = block.project
    pairs, quads = (resources.estimate_memory(p, m).total_bytes for m in ("pairs", "quads"))
    assert pairs < quads
    with pytest.raises(MemoryLimitError, match=r"quads needs about .* available; not started: try method pairs"):
        check_memory(p, "quads", available=(pairs + quads) / 2)
    assert check_memory(p, "pairs", available=(pairs + quads) / 2).method == "pairs"


@pytest.mark.parametrize("method", ["pairs", "triplets", "quads", "bundle"])
def test_the_quick_check_refuses_as_the_estimate_does(method):
    """The solve's quick check skips the estimate (its photo graph) only where the largest the project could
    need fits: every limit below the estimate is still refused, every limit above it passes."""
    block, _ = make_block(3, 12, seed=5)
    p = block.project
    est = resources.estimate_memory(p, method).total_bytes
    bound = resources.largest_estimate_bytes(p, method)
    assert bound >= est
    assert check_memory(p, method, available=bound, quick=True) is None  # no estimate needed
    assert check_memory(p, method, available=(est + bound) / 2, quick=True).total_bytes == est
    with pytest.raises(MemoryLimitError):
        check_memory(p, method, available=0.99 * est, quick=True)


def test_enough_memory_solves():
    block, _ = make_block(2, 8, seed=3)
    assert solve_project(block.project, "triplets", max_memory_bytes=parse_size("4G")).usable


def test_available_memory_from_meminfo_and_cgroups(tmp_path):
    proc, v1, v2 = tmp_path / "proc", tmp_path / "v1", tmp_path / "v2"
    proc.mkdir()
    (proc / "meminfo").write_text("MemTotal: 24000000 kB\nMemFree: 1000 kB\nMemAvailable:   2000000 kB\n")
    (v1 / "memory").mkdir(parents=True)
    (v1 / "memory" / "memory.limit_in_bytes").write_text("9223372036854771712\n")  # no limit
    (v1 / "memory" / "memory.usage_in_bytes").write_text("6588829696\n")
    assert available_memory_bytes(proc, v1) == 2000000 * 1024.0
    v2.mkdir()
    (v2 / "memory.max").write_text("1073741824\n")
    (v2 / "memory.current").write_text("73741824\n")
    assert available_memory_bytes(proc, v2) == 1e9  # the cgroup leaves less than the machine
    (v2 / "memory.max").write_text("max\n")
    assert available_memory_bytes(proc, v2) == 2000000 * 1024.0
    assert available_memory_bytes(tmp_path / "none", tmp_path / "none") is None
    assert available_memory_bytes() > 0  # this machine's


def test_parse_size():
    assert parse_size("512M") == 512 * 1024 ** 2 and parse_size("2G") == 2 * 1024 ** 3
    assert parse_size("1.5GB") == 1.5 * 1024 ** 3 and parse_size("3 GiB") == 3 * 1024 ** 3 and parse_size("100") == 100
    for bad in ("", "1X", "-1G", "0", "G"):
        with pytest.raises(ValueError):
            parse_size(bad)


PEAK = """
import gc, json, sys, tracemalloc
from triplet_at.core.resources import estimate_memory
from triplet_at.core.solve import solve_project
from triplet_at.core.synthetic_block import make_block
strips, photos, method = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
warm, _ = make_block(2, 6, seed=0)
solve_project(warm.project, method)  # imports and first calls out of the peak
block, _ = make_block(strips, photos, seed=1)
estimate = estimate_memory(block.project, method).total_bytes
gc.collect()
tracemalloc.start()
solve_project(block.project, method)
print(json.dumps({"peak": tracemalloc.get_traced_memory()[1], "estimate": estimate}))
"""


@pytest.mark.parametrize("strips,photos,method", [(1, 200, "bundle"), (6, 25, "bundle"), (6, 25, "triplets"),
                                                  (6, 25, "pairs")])
def test_estimate_within_a_factor_of_two_of_the_peak(strips, photos, method):
    out = subprocess.run([sys.executable, "-c", PEAK, str(strips), str(photos), method], capture_output=True,
                         text=True, timeout=600, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert 0.5 <= r["estimate"] / r["peak"] <= 2.0, r
