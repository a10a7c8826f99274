"""Memory before a solve: an estimate of what a method needs for a project, the memory the machine
(or its cgroup) has available, and a refusal with a message instead of being killed mid-solve.

The estimate follows what the solvers hold at their peak (measured with tracemalloc on synthetic
strips and blocks, ``tests/core/test_resources.py`` keeps it within a factor of 2):

* per image observation: its Jacobian blocks, weights, residuals and the statistics over them
  (redundancy numbers, w / tau, the snooping rounds): ``BYTES_PER_OBSERVATION``, scaled by the
  method (pairs hold fewer windows at a time than triplets, quads more; the strip methods' peak is
  their windows', about 3, 6 and 10 kB an observation for pairs, triplets and quads);
* the reduced camera system and its selected inverse: 6 x 6 blocks over the band that the
  reverse Cuthill-McKee ordering of the photos gives (photos sharing a point are neighbours),
  ``BAND_COPIES`` times its storage (band, factor, inverse blocks). A strip has a narrow band,
  a block one of about two strips. The strip methods' model adjustment holds a block-tridiagonal
  system of about the same width over the models, factorised and inverted in place of it:
  ``STRIP_SYSTEM_SHARE`` of the bundle's.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from .model import Project
from .report import SolveError

BYTES_PER_OBSERVATION = 8.7e3  # the unit: the bundle with its triplet start as first measured (strips of 300 and 1000)
# the strip methods relative to the bundle, measured on blocks 6 x 25, 10 x 50 and 20 x 50 and strips of 200
# and 1000 photos (estimate / tracemalloc peak 1.0-1.5); the bundle's own peak since its triplet start (the
# windows) became lighter: 0.45 of the unit (strips of 200-1000 photos, blocks 6 x 25 and 10 x 50: ratio 1.0-1.1)
METHOD_FACTOR = {"pairs": 0.33, "triplets": 0.63, "quads": 1.15, "bundle": 0.45}
STRIP_SYSTEM_SHARE = 0.4  # the model adjustment's level system against the bundle's band (the strip methods)
BAND_COPIES = 3.7  # band storage, its factor and the selected inverse (10 x 50 and 20 x 50 blocks)
BASE_BYTES = 2e6  # the working set of any solve, however small
CAMERA_UNKNOWNS = 6


class MemoryLimitError(SolveError):
    """The chosen method would need more memory than is available; nothing was started."""


@dataclass(frozen=True)
class MemoryEstimate:
    """What a solve of ``method`` is expected to hold at its peak (bytes), and of what."""

    method: str
    photos: int
    points: int
    observations: int
    observations_bytes: float  # observations and their statistics
    camera_system_bytes: float  # the reduced camera system, its factor and selected inverse
    base_bytes: float = BASE_BYTES

    @property
    def total_bytes(self) -> float:
        return self.base_bytes + self.observations_bytes + self.camera_system_bytes

    def line(self) -> str:
        return (f"{self.method} needs about {size_text(self.total_bytes)} for this project ({self.photos} photos, "
                f"{self.points} points, {self.observations} image observations: {size_text(self.observations_bytes)} "
                f"for the observations and their statistics, {size_text(self.camera_system_bytes)} for the reduced "
                "camera system)")


def estimate_memory(project: Project, method: str) -> MemoryEstimate:
    """The peak memory a solve of ``method`` is expected to need for ``project``."""
    from itertools import chain

    import numpy as np
    import scipy.sparse as sp
    from scipy.sparse import csgraph

    per_photo = [[m.point_id for m in ph.measurements if m.kind != "fiducial" and m.active] for ph in project.photos]
    photo_index = np.repeat(np.arange(len(per_photo)), [len(ids) for ids in per_photo])
    names = list(chain.from_iterable(per_photo))
    points = {q: i for i, q in enumerate(dict.fromkeys(names))}  # numbered in the order first seen
    point_index = np.fromiter(map(points.__getitem__, names), np.intp, len(names))
    n_photos, n_obs = len(project.photos), len(photo_index)
    band = 0
    if n_obs:
        incidence = sp.csr_matrix((np.ones(n_obs), (photo_index, point_index)), shape=(n_photos, len(points)))
        graph = (incidence @ incidence.T).tocsr()
        order = csgraph.reverse_cuthill_mckee(graph, symmetric_mode=True)
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        coo = graph.tocoo()
        band = int(np.abs(rank[coo.row] - rank[coo.col]).max())
    factor = METHOD_FACTOR.get(method, 1.0)
    return MemoryEstimate(method, n_photos, len(points), n_obs, factor * BYTES_PER_OBSERVATION * n_obs,
                          factor * _system_bytes(method, n_photos, band))


def _system_bytes(method: str, n_photos: int, band: int) -> float:
    """The reduced camera system of ``n_photos`` with ``band`` photos off the diagonal, its factor and selected
    inverse (before the method's factor); the strip methods' level system is a share of the bundle's band."""
    system = BAND_COPIES * 8.0 * CAMERA_UNKNOWNS ** 2 * n_photos * (band + 1)
    return system * STRIP_SYSTEM_SHARE if method != "bundle" else system


def available_memory_bytes(proc: str = "/proc", cgroup: str = "/sys/fs/cgroup") -> Optional[float]:
    """The memory a new allocation can have: ``MemAvailable`` of ``/proc/meminfo``, or less when the
    process's cgroup (v2 ``memory.max``, v1 ``memory/memory.limit_in_bytes``) leaves less; None when
    neither can be read."""
    values = []
    try:
        m = re.search(r"^MemAvailable:\s+(\d+)\s*kB", Path(proc, "meminfo").read_text(), re.M)
        if m:
            values.append(int(m.group(1)) * 1024.0)
    except OSError:
        pass
    for limit_file, usage_file in (("memory.max", "memory.current"),
                                   ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes")):
        try:
            limit = Path(cgroup, limit_file).read_text().strip()
            usage = Path(cgroup, usage_file).read_text().strip()
        except OSError:
            continue
        if limit.isdigit() and usage.isdigit() and int(limit) < 2 ** 60:  # "max" or a huge number: no limit
            values.append(max(0.0, float(int(limit) - int(usage))))
        break
    return min(values) if values else None


def parse_size(text: str) -> float:
    """Bytes of a size such as ``512M``, ``2G``, ``1.5GB`` or ``800000000``; ValueError otherwise."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([kKmMgGtT]?)(?:i?[bB])?\s*", text or "")
    if not m:
        raise ValueError(f"{text!r} is not a size (e.g. 512M, 2G)")
    value = float(m.group(1)) * 1024.0 ** " KMGT".index(m.group(2).upper() or " ")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{text!r} is not a positive size")
    return value


def size_text(nbytes: float) -> str:
    """``1.5 GB``, ``320 MB``, ``12 kB`` (powers of 1024)."""
    for unit, scale in (("GB", 1024.0 ** 3), ("MB", 1024.0 ** 2), ("kB", 1024.0)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes:.0f} B"


def largest_estimate_bytes(project: Project, method: str) -> float:
    """An upper bound of ``estimate_memory``'s total, without its graph: every measurement an observation and
    the band as wide as the photos."""
    n_photos = len(project.photos)
    n_obs = sum(len(ph.measurements) for ph in project.photos)
    system = _system_bytes(method, n_photos, max(n_photos - 1, 0))
    return BASE_BYTES + METHOD_FACTOR.get(method, 1.0) * (BYTES_PER_OBSERVATION * n_obs + system)


def check_memory(project: Project, method: str, max_memory_bytes: Optional[float] = None,
                 available: Optional[float] = None, quick: bool = False) -> Optional[MemoryEstimate]:
    """The estimate, or MemoryLimitError naming the method, the estimate and the memory available
    (the smaller of ``max_memory_bytes`` and the machine's / cgroup's), with the methods that fit.
    ``quick``: None without estimating where even ``largest_estimate_bytes`` fits (the same refusals)."""
    free = available_memory_bytes() if available is None else available
    limits = [(v, why) for v, why in ((max_memory_bytes, "--max-memory"), (free, "available")) if v is not None]
    if quick and (not limits or largest_estimate_bytes(project, method) <= min(limits)[0]):
        return None
    est = estimate_memory(project, method)
    if not limits:
        return est
    limit, why = min(limits)
    if est.total_bytes <= limit:
        return est
    others = [(estimate_memory(project, m).total_bytes, m) for m in METHOD_FACTOR if m != method]
    fitting = [f"{m} (about {size_text(b)})" for b, m in sorted(others) if b <= limit]
    hint = (f"try method {' or '.join(fitting)}" if fitting else
            "no method fits: split the block into parts, or solve on a machine with more memory")
    where = f"--max-memory {size_text(limit)}" if why == "--max-memory" else f"{size_text(limit)} available"
    raise MemoryLimitError(f"{est.line()}, more than the {where}; not started: {hint}")
