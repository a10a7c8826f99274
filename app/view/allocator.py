"""How the program's process takes memory from the system, set once at start-up (CLI and GUI).

The solvers work on many arrays of a few to a few tens of MB that live for one step and come back the
next (the normal equations of every iteration, the statistics' blocks). Two defaults made the first
touch of that memory the slowest part of a solve on a machine with transparent huge pages in
``madvise`` mode (measured on the 20 x 50 block, ``solve --method triplets``, fresh process, 3 runs):

* numpy asks for huge pages on every large array (``madvise(MADV_HUGEPAGE)``); the kernel may then
  compact memory while the page fault waits: 0.5-1.2 s of system time, the solve 1.9-2.9 s;
* glibc gives every block above its (adaptive) mmap threshold back to the system when it is freed, so
  the next array of that size faults all its pages in again.

With numpy's huge-page advice off and glibc keeping freed blocks up to ``MMAP_THRESHOLD_BYTES`` in its
heap, the same solve takes 1.36-1.37 s with 0.1 s of system time. The memory is reused by the process,
not lost: the peak is unchanged.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

MMAP_THRESHOLD_BYTES = 32 << 20  # glibc's upper limit for this setting on 64-bit systems
TRIM_THRESHOLD_BYTES = 512 << 20  # freed heap kept for reuse before it is given back
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameters (malloc.h)


def tune_allocator() -> dict:
    """Apply the settings above where they exist (Linux with glibc; numpy's advice on any system); what was
    set, for the log and the tests. A user's own ``NUMPY_MADVISE_HUGEPAGE`` or ``MALLOC_*`` setting wins."""
    done = {}
    if "NUMPY_MADVISE_HUGEPAGE" not in os.environ:
        if "numpy" in sys.modules:
            from numpy._core import multiarray

            setter = getattr(multiarray, "_set_madvise_hugepage", None)
            if setter is not None:
                setter(False)
                done["numpy_hugepage"] = False
        else:
            os.environ["NUMPY_MADVISE_HUGEPAGE"] = "0"  # read when numpy is imported
            done["numpy_hugepage"] = False
    if sys.platform.startswith("linux") and not any(k.startswith("MALLOC_") for k in os.environ):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            mallopt = libc.mallopt
        except (OSError, AttributeError):  # not glibc (musl has no mallopt)
            return done
        mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
        if mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1:
            done["mmap_threshold"] = MMAP_THRESHOLD_BYTES
        if mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1:
            done["trim_threshold"] = TRIM_THRESHOLD_BYTES
    return done
