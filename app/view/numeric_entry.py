"""Numeric entry of image coordinates (the comparator workflow), validated cell by cell.

An operator reading a comparator types or pastes rows ``point x y [sigma_um] [kind]``
(tab, semicolon, blank or comma separated -- see ``split_cells`` for the decimal
comma; a header line is skipped). Every cell is
checked on its own and every problem is reported with its line and column, so one
bad figure does not silently drop or shift a row.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Optional

from triplet_at.core.errors import TripletError
from triplet_at.core.model import MEASUREMENT_KINDS, POINT_ROLES, UNITS

_TABS = re.compile(r"[\t;]")


def split_cells(line: str) -> list[str]:
    """Cells of one row: tab/semicolon separated (a decimal comma is then allowed), else
    blank separated when no cell ends in a comma ("7 1,5 2,25"), else comma separated."""
    if _TABS.search(line):
        return [c.strip() for c in _TABS.split(line) if c.strip()]
    blank = line.split()
    if "," in line and any(c.endswith(",") or c.startswith(",") for c in blank) or (len(blank) == 1 and "," in line):
        return [c.strip() for c in line.split(",") if c.strip()]
    return blank


class EntryError(TripletError, ValueError):
    """A cell that is not acceptable; the message says what was expected."""


def parse_number(text: str, what: str, allow_empty: bool = False, positive: bool = False) -> Optional[float]:
    """A finite number (decimal comma accepted when there is no dot)."""
    t = str(text).strip()
    if not t:
        if allow_empty:
            return None
        raise EntryError(f"{what}: a number is needed")
    if "," in t and "." not in t:
        t = t.replace(",", ".")
    try:
        v = float(t)
    except ValueError:
        raise EntryError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise EntryError(f"{what}: {text!r} is not a finite number")
    if positive and v <= 0:
        raise EntryError(f"{what}: must be positive, not {v:g}")
    return v


def parse_point_id(text: str, what: str = "point") -> str:
    t = str(text).strip()
    if not t:
        raise EntryError(f"{what}: an id is needed")
    if any(c.isspace() for c in t):
        raise EntryError(f"{what}: {t!r} contains blanks")
    return t


def parse_choice(text: str, choices, what: str) -> str:
    t = str(text).strip().lower()
    if t not in choices:
        raise EntryError(f"{what}: {text!r} is not one of {', '.join(choices)}")
    return t


def parse_bool(text: str, what: str) -> bool:
    t = str(text).strip().lower()
    if t in ("1", "true", "yes", "y", "on", "x", "✓"):
        return True
    if t in ("0", "false", "no", "n", "off", ""):
        return False
    raise EntryError(f"{what}: {text!r} is not yes/no")


def parse_kind(text: str) -> str:
    return parse_choice(text, MEASUREMENT_KINDS, "kind")


def parse_role(text: str) -> str:
    return parse_choice(text, POINT_ROLES, "role")


def parse_unit(text: str) -> str:
    return parse_choice(text, UNITS, "unit")


@dataclass
class EntryRow:
    """One typed or pasted measurement."""

    line: int
    point_id: str
    x: float
    y: float
    sigma_um: Optional[float] = None
    kind: Optional[str] = None


def parse_rows(text: str) -> tuple[list[EntryRow], list[str]]:
    """Rows and problems (``line 3, x: 'l2.5' is not a number``) of pasted text."""
    rows: list[EntryRow] = []
    problems: list[str] = []
    lines = str(text).splitlines()
    for n, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = split_cells(line)
        if n == 1 and len(cells) >= 3 and _is_header(cells):
            continue
        if len(cells) < 3:
            problems.append(f"line {n}: {len(cells)} column(s); point x y [sigma_um] [kind] expected")
            continue
        if len(cells) > 5:
            problems.append(f"line {n}: {len(cells)} columns; at most 5 (point x y sigma_um kind)")
            continue
        try:
            pid = parse_point_id(cells[0])
            x = parse_number(cells[1], "x")
            y = parse_number(cells[2], "y")
            sigma = None
            kind = None
            for extra in cells[3:]:
                if extra.lower() in MEASUREMENT_KINDS:
                    kind = extra.lower()
                else:
                    sigma = parse_number(extra, "sigma_um", positive=True)
        except EntryError as exc:
            problems.append(f"line {n}, {exc}")
            continue
        rows.append(EntryRow(n, pid, x, y, sigma, kind))
    dup = _duplicates([r.point_id for r in rows])
    for d in dup:
        problems.append(f"point {d} is given more than once")
    return rows, problems


def _is_header(cells) -> bool:
    try:
        float(cells[1].replace(",", "."))
        return False
    except ValueError:
        return True


def _duplicates(ids):
    seen, dup = set(), []
    for i in ids:
        if i in seen and i not in dup:
            dup.append(i)
        seen.add(i)
    return dup
