"""Where to write the point labels beside their marks so that they do not cover each other or other marks.

``place_labels(marks, sizes, bounds)``: for each mark (centre and symbol radius in widget pixels) and its label's
size (width, height; the text's ascent is at the top), the label's rectangle (left, top, width, height).
Marks are taken in the order given (the most important first: the selected mark, then the others); each
label goes to the first of eight places around its mark -- right above (the usual place), right below, left
above, left below, right, left, above, below -- where it overlaps no label already placed, no mark and
stays inside ``bounds``; where every place is taken, to the one that covers least. A grid of cells keeps
the search local (300 marks scattered over a photo pane: about 20 ms of CPU); more than ``MAX_PLACED``
labels are a crowd no placement makes readable, and all go to the usual place at once (zoom in to read them).
"""
from __future__ import annotations

from typing import Iterable, Sequence

Rect = tuple[float, float, float, float]  # left, top, width, height

GAP_PX = 3.0  # between a mark's symbol and its label
CELL_PX = 48.0
MAX_PLACED = 300


def candidate_rects(x: float, y: float, w: float, h: float, radius: float, gap: float = GAP_PX) -> list[Rect]:
    """The eight places of a w x h label around a mark of ``radius`` at (x, y), the usual one first."""
    right, left = x + radius + gap, x - radius - gap - w
    above, below = y - radius - h + 0.3 * h, y + radius - 0.3 * h  # a little into the symbol's corner band
    return [(right, above, w, h), (right, below, w, h), (left, above, w, h), (left, below, w, h),
            (right, y - h / 2, w, h), (left, y - h / 2, w, h),
            (x - w / 2, y - radius - gap - h, w, h), (x - w / 2, y + radius + gap, w, h)]


def _overlap(a: Rect, b: Rect) -> float:
    dx = min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0])
    dy = min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1])
    return dx * dy if dx > 0 and dy > 0 else 0.0


def _outside(r: Rect, bounds: Rect) -> float:
    """The area of ``r`` outside ``bounds`` (exactly 0 inside: no rounding residue to weigh)."""
    if bounds[0] <= r[0] and r[0] + r[2] <= bounds[0] + bounds[2] and bounds[1] <= r[1] and r[1] + r[3] <= bounds[1] + bounds[3]:
        return 0.0
    return r[2] * r[3] - _overlap(r, bounds)


class _Grid:
    """Rectangles bucketed by the cells they touch."""

    def __init__(self, cell: float = CELL_PX):
        self.cell = cell
        self.cells: dict[tuple[int, int], list[Rect]] = {}

    def _keys(self, r: Rect) -> Iterable[tuple[int, int]]:
        c = self.cell
        for i in range(int(r[0] // c), int((r[0] + r[2]) // c) + 1):
            for j in range(int(r[1] // c), int((r[1] + r[3]) // c) + 1):
                yield i, j

    def add(self, r: Rect) -> None:
        for k in self._keys(r):
            self.cells.setdefault(k, []).append(r)

    def covered(self, r: Rect) -> float:
        seen: set[int] = set()
        total = 0.0
        for k in self._keys(r):
            for other in self.cells.get(k, ()):
                if id(other) not in seen:
                    seen.add(id(other))
                    total += _overlap(r, other)
        return total


def place_labels(marks: Sequence[tuple[float, float, float]], sizes: Sequence[tuple[float, float]],
                 bounds: Rect) -> list[Rect]:
    """The rectangle of each mark's label (see the module's docstring); ``marks`` (x, y, radius) and ``sizes``
    (width, height) in one order."""
    if len(marks) > MAX_PLACED:
        return [candidate_rects(x, y, w, h, radius)[0] for (x, y, radius), (w, h) in zip(marks, sizes)]
    symbols = _Grid()
    for x, y, radius in marks:
        symbols.add((x - radius, y - radius, 2 * radius, 2 * radius))
    labels = _Grid()
    out: list[Rect] = []
    for (x, y, radius), (w, h) in zip(marks, sizes):
        best, best_cost = None, None
        for r in candidate_rects(x, y, w, h, radius):
            cost = labels.covered(r) + symbols.covered(r) + _outside(r, bounds)
            if best_cost is None or cost < best_cost:
                best, best_cost = r, cost
            if cost == 0.0:
                break
        labels.add(best)
        out.append(best)
    return out
