"""The one registry of the orientation methods: their names, what they are, and the module whose
stage solves them. The CLI's choices, the project-file validator, the GUI's method box and the
dispatcher (``core.solve``) all read it; a new method is one entry here and a stage in its module.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

Method = Literal["pairs", "triplets", "quads", "bundle"]


@dataclass(frozen=True)
class MethodInfo:
    name: str
    label: str  # for menus and tables
    module: str  # the module (relative to triplet_at.core) that registers the stage
    window_photos: Optional[int]  # k photos a window (2, 3, 4), None for the grand adjustment
    summary: str  # one line for help texts and tooltips


REGISTRY: dict[str, MethodInfo] = {m.name: m for m in (
    MethodInfo("pairs", "Pairs", "strip", 2, "relative orientation of stereo pairs (the classic C&GS method)"),
    MethodInfo("triplets", "Triplets", "strip", 3, "three photos oriented at once, x-parallax checked (Mikhail 1961)"),
    MethodInfo("quads", "Quadruplets", "strip", 4, "four photos oriented at once (the paper's extension)"),
    MethodInfo("bundle", "Bundle adjustment", "bundle", None, "the grand adjustment of every ray (sparse, full statistics)"),
)}

METHODS: tuple[str, ...] = tuple(REGISTRY)  # in the order of the paper's comparison
